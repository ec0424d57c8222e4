"""Orientation accuracy on the BROAD trials: suitlink's filters beside VQF, imufusion and ahrs.

For every trial in ../shared/data/broad, the benchmark's own metric (README of that folder;
Laidig et al., "BROAD — A Benchmark for Robust Inertial Orientation Estimation", Data 6(7):72,
2021, doi:10.3390/data6070072, CC BY 4.0): total, heading and inclination RMSE over the
``movement`` samples, NaN ground truth skipped, no heading offset removed; then the mean.

Contenders, all 9-axis, all in this one run:

* ``suitlink-ekf``    — the multiplicative EKF (float), default parameters
* ``suitlink-fixed``  — its integer twin, on the recording quantised to int16 counts
* ``euler6``          — the seed paper's Euler-angle EKF
* ``vqf``             — PyPI ``vqf``, default parameters (``VQF(Ts).updateBatch``)
* ``imufusion``       — PyPI ``imufusion`` (x-io Fusion), ENU, default gains
* ``ahrs-ekf``        — PyPI ``ahrs``, ``filters.EKF``, ENU, default noises, the field's dip
  from the first sample (slow: ~2 min)

    python benchmarks/broad.py [--only NAME,...] [--trials 01,24] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from suitlink.fusion.metrics import rmse_deg
from suitlink.fusion.offline import fuse

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
Trial = dict[str, np.ndarray]
Array = np.ndarray


def load(names: list[str] | None) -> dict[str, Trial]:
    files = sorted(DATA.glob("*.npz"))
    if not files:
        raise SystemExit(f"no BROAD trials in {DATA}: check out ../shared beside the repository")
    out = {}
    for f in files:
        if names and f.name[:2] not in names:
            continue
        with np.load(f) as z:
            out[f.stem] = {k: z[k] for k in z.files}
    return out


def padded(trials: dict[str, Trial], key: str) -> Array:
    """(T_max, N, 3), NaN after each trial's end."""
    t_max = max(t[key].shape[0] for t in trials.values())
    out = np.full((t_max, len(trials), 3), np.nan)
    for i, t in enumerate(trials.values()):
        out[: t[key].shape[0], i] = t[key]
    return out


def batched(name: str) -> Callable[[dict[str, Trial]], list[Array]]:
    """One of our filters, every trial at once as N sensors of one filter."""
    def run(trials: dict[str, Trial]) -> list[Array]:
        rates = {float(t["sampling_rate"]) for t in trials.values()}
        if len(rates) != 1:
            raise SystemExit(f"trials have different rates {rates}")
        q = fuse(padded(trials, "imu_gyr"), padded(trials, "imu_acc"), padded(trials, "imu_mag"),
                 rates.pop(), name)  # type: ignore[arg-type]
        return [q[: t["imu_gyr"].shape[0], i] for i, t in enumerate(trials.values())]
    return run


def per_trial(fn: Callable[[Trial], Array]) -> Callable[[dict[str, Trial]], list[Array]]:
    return lambda trials: [fn(t) for t in trials.values()]


def vqf_9d(t: Trial) -> Array:
    from vqf import VQF

    v = VQF(1.0 / float(t["sampling_rate"]))
    out = v.updateBatch(np.ascontiguousarray(t["imu_gyr"]), np.ascontiguousarray(t["imu_acc"]),
                        np.ascontiguousarray(t["imu_mag"]))
    return np.asarray(out["quat9D"])


def imufusion_9d(t: Trial) -> Array:
    import imufusion

    ahrs = imufusion.Ahrs()
    s = imufusion.AhrsSettings()
    s.convention = imufusion.CONVENTION_ENU
    s.sample_rate = round(float(t["sampling_rate"]))
    ahrs.set_settings(s)
    ahrs.set_sample_period(1.0 / float(t["sampling_rate"]))
    gyr = np.degrees(t["imu_gyr"])
    acc = t["imu_acc"] / 9.80665
    mag = t["imu_mag"]
    out = np.empty((gyr.shape[0], 4))
    for k in range(gyr.shape[0]):
        ahrs.update(gyr[k], acc[k], mag[k])
        out[k] = ahrs.get_quaternion()
    return out


def ahrs_ekf(t: Trial) -> Array:
    """ahrs's ENU EKF reads the accelerometer as gravity pointing down (fed +specific force it
    turns upside down) and wants the field's dip angle: we pass −acc and the dip of the first
    sample, the best configuration we found for it."""
    from ahrs.filters import EKF

    from suitlink.fusion.ekf import initial_orientation
    from suitlink.fusion.quaternion import rotate

    m_e = rotate(initial_orientation(t["imu_acc"][0], t["imu_mag"][0]), t["imu_mag"][0])
    dip_deg = float(np.degrees(np.arctan2(-m_e[2], np.hypot(m_e[0], m_e[1]))))
    f = EKF(gyr=t["imu_gyr"], acc=-t["imu_acc"], mag=t["imu_mag"],
            frequency=float(t["sampling_rate"]), frame="ENU", magnetic_ref=dip_deg)
    return np.asarray(f.Q)


CONTENDERS: dict[str, Callable[[dict[str, Trial]], list[Array]]] = {
    "suitlink-ekf": batched("ekf"),
    "suitlink-fixed": batched("ekf-fixed"),
    "euler6": batched("euler6"),
    "vqf": per_trial(vqf_9d),
    "imufusion": per_trial(imufusion_9d),
    "ahrs-ekf": per_trial(ahrs_ekf),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", help="comma-separated contenders (default: all)")
    ap.add_argument("--trials", help="comma-separated trial numbers, e.g. 01,24 (default: all)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    names = args.only.split(",") if args.only else list(CONTENDERS)
    unknown = set(names) - set(CONTENDERS)
    if unknown:
        raise SystemExit(f"unknown contender(s) {sorted(unknown)}; choose from {list(CONTENDERS)}")
    trials = load(args.trials.split(",") if args.trials else None)
    results: dict[str, dict[str, list[float]]] = {}
    for name in names:
        t0 = time.perf_counter()
        quats = CONTENDERS[name](trials)
        secs = time.perf_counter() - t0
        results[name] = {}
        for (trial, t), q in zip(trials.items(), quats, strict=True):
            results[name][trial] = list(rmse_deg(q, t["opt_quat"], t["movement"]))
        print(f"# {name}: {secs:.1f} s", flush=True)

    print(f"\nBROAD, {len(trials)} trials: RMSE in degrees, total / heading / inclination\n")
    print(f"{'trial':42s}" + "".join(f"{n:>22s}" for n in names))
    for trial in trials:
        print(f"{trial:42s}" + "".join(
            "{:>8.2f}{:>7.2f}{:>7.2f}".format(*results[n][trial]) for n in names))
    means = {n: np.mean(list(results[n].values()), axis=0).tolist() for n in names}
    print(f"{'MEAN':42s}" + "".join("{:>8.2f}{:>7.2f}{:>7.2f}".format(*means[n]) for n in names))
    if "suitlink-ekf" in means and "vqf" in means:
        ours, vqf = means["suitlink-ekf"][0], means["vqf"][0]
        verdict = "met" if ours <= vqf else f"MISSED by {ours - vqf:.2f}°"
        print(f"\ntarget: mean total ≤ VQF's: {ours:.2f}° vs {vqf:.2f}° — {verdict}")
    if "suitlink-ekf" in results and "suitlink-fixed" in results:
        gap = max(abs(a[0] - b[0]) for a, b in zip(results["suitlink-ekf"].values(),
                                                   results["suitlink-fixed"].values(), strict=True))
        verdict = "met" if gap <= 0.1 else f"MISSED by {gap - 0.1:.2f}°"
        print(f"target: fixed twin within 0.1° of float on every trial: max gap {gap:.3f}° — {verdict}")
    if args.json:
        args.json.write_text(json.dumps({"per_trial": results, "mean": means}, indent=1))


if __name__ == "__main__":
    main()
