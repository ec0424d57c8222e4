"""Cost of one 17-sensor fusion step, suitlink's filters beside VQF, in one run.

One step = predict + accelerometer + magnetometer updates for all 17 sensors of a suit. Inputs
are a recorded BROAD trial when ../shared is present (the same samples fed to every sensor, each
sensor started at a different sample), else a synthetic tumble; the filters run warm. Contenders:

* ``suitlink-ekf``   — :class:`Ekf` (float), one call for the 17 sensors, on the C core
  (native/src/ekf.c) and on the pure-Python core (numpy, vectorised over the sensors)
* ``suitlink-fixed`` — :class:`EkfFixed` (the integer twin), likewise on both cores
* ``vqf x17``        — PyPI ``vqf`` (C++ core), 17 instances, ``update(gyr, acc, mag)`` once per
  sensor per sample: what a host driving one VQF per sensor pays
* ``vqf batch x17``  — the same 17 filters through ``updateBatch`` over the whole recording, per
  sample: VQF's own floor, without Python's per-call cost (an offline figure: no host can
  batch samples it has not received yet)

Prints µs per 17-sensor step (best of ``--repeat``), the share of one core at 1000 Hz, and the
targets: float step ≤ 17 VQF calls; fixed step ≤ float step; 17 sensors at 1000 Hz in under a
quarter of one core.

    python benchmarks/fusion_speed.py [--steps N] [--repeat R] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from suitlink.fusion.ekf import GRAVITY_M_S2, Ekf
from suitlink.fusion.ekf_fixed import EkfFixed, SensorScales
from suitlink.fusion.offline import quantise
from suitlink.fusion.synthetic import imu_from_rates

N = 17
TRIAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad" / \
    "06_undisturbed_fast_rotation_A.npz"


def inputs(steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, str]:
    """(steps, 17, 3) gyr, acc, mag and dt."""
    if TRIAL.exists():
        with np.load(TRIAL) as z:
            g, a, m, rate = z["imu_gyr"], z["imu_acc"], z["imu_mag"], float(z["sampling_rate"])
        source = f"BROAD {TRIAL.stem}"
    else:
        t = np.arange(steps + 1000 * N) * 0.001
        rates = np.stack([np.sin(t), np.cos(0.7 * t), 0.5 * np.sin(0.3 * t)], 1)
        tr = imu_from_rates(rates, 0.001, gyr_noise=0.01, acc_noise=0.05, mag_noise=0.5)
        g, a, m, rate = tr.gyr_rad_s, tr.acc_m_s2, tr.mag_ut, 1000.0
        source = "synthetic tumble (../shared absent)"
    starts = np.arange(N) * 1000
    idx = (starts[None, :] + np.arange(steps)[:, None]) % (g.shape[0])
    return g[idx], a[idx], m[idx], 1.0 / rate, source


def best_of(repeat: int, fn: Callable[[], None], steps: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / steps * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    g, a, m, dt, source = inputs(args.steps)
    sc = SensorScales()
    gc = quantise(g, np.radians(sc.gyr_lsb_dps))
    ac = quantise(a, sc.acc_lsb_g * GRAVITY_M_S2)
    mc = quantise(m, sc.mag_lsb_ut)
    dt_us = round(dt * 1e6)

    gc16, ac16, mc16 = (x.astype(np.int16) for x in (gc, ac, mc))  # what a RAW_FRAME carries
    results: dict[str, float] = {}
    cores = [True, False] if Ekf(1).native else [False]
    if not Ekf(1).native:
        print("# the C core is not built (or SUITLINK_PURE_PYTHON is set): pure-Python rows only")
    for native in cores:
        label = "C core" if native else "pure"
        ekf = Ekf(N, native=native)
        fx = EkfFixed(N, scales=sc, native=native)
        for k in range(200):  # warm up: initialised, references learned
            ekf.step(g[k], a[k], m[k], dt)
            fx.step(gc16[k], ac16[k], mc16[k], dt_us)

        def run_ekf(ekf: Ekf = ekf) -> None:
            for k in range(args.steps):
                ekf.step(g[k], a[k], m[k], dt)

        # the integer twin is slow in numpy: fewer steps there
        fixed_steps = args.steps if native else max(args.steps // 4, 100)

        def run_fixed(fx: EkfFixed = fx, steps: int = fixed_steps) -> None:
            for k in range(steps):
                fx.step(gc16[k], ac16[k], mc16[k], dt_us)

        results[f"suitlink-ekf ({label})"] = best_of(args.repeat, run_ekf, args.steps)
        results[f"suitlink-fixed ({label})"] = best_of(max(args.repeat // (1 if native else 2), 1),
                                                       run_fixed, fixed_steps)
    try:
        from vqf import VQF
    except ImportError:
        print("# vqf not installed (pip install -e '.[bench]'): no anchor in this run")
    else:
        filters = [VQF(dt) for _ in range(N)]
        gs = [np.ascontiguousarray(g[:, i]) for i in range(N)]
        as_ = [np.ascontiguousarray(a[:, i]) for i in range(N)]
        ms = [np.ascontiguousarray(m[:, i]) for i in range(N)]

        def run_vqf() -> None:
            for k in range(args.steps):
                for i in range(N):
                    filters[i].update(gs[i][k], as_[i][k], ms[i][k])

        results["vqf x17"] = best_of(args.repeat, run_vqf, args.steps)

        def run_vqf_batch() -> None:
            for i in range(N):
                VQF(dt).updateBatch(gs[i][:args.steps], as_[i][:args.steps], ms[i][:args.steps])

        results["vqf batch x17"] = best_of(args.repeat, run_vqf_batch, args.steps)

    print(f"input: {source}; {platform.python_implementation()} {platform.python_version()}, "
          f"numpy {np.__version__}, {platform.machine()}")
    print(f"{'contender':26s}{'µs / 17-sensor step':>22s}{'core share at 1000 Hz':>24s}")
    for name, us in results.items():
        print(f"{name:26s}{us:>22.1f}{us / 1000:>23.1%}")
    best = "C core" if cores[0] else "pure"
    ours = results[f"suitlink-ekf ({best})"]
    fixed = results[f"suitlink-fixed ({best})"]
    if "vqf x17" in results:
        v = results["vqf x17"]
        verdict = "met" if ours <= v else f"MISSED: {ours / v:.1f}× slower"
        print(f"\ntarget: float step ≤ 17 VQF calls: {ours:.1f} vs {v:.1f} µs — {verdict}")
    verdict = "met" if fixed <= ours else f"MISSED: {fixed / ours:.1f}× the float step"
    print(f"target: fixed step ≤ the float step: {fixed:.1f} vs {ours:.1f} µs — {verdict}")
    verdict = "met" if ours < 250 else f"MISSED by {ours - 250:.0f} µs"
    print(f"target: 17 sensors at 1000 Hz under 25 % of a core (< 250 µs): {ours:.1f} µs — "
          f"{verdict}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
