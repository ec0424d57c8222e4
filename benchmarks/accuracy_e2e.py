"""End-to-end accuracy: real human motion through the emulated suit and the daemon, scored
against the emulator's ground truth.

The emulator plays ../shared/data/bvh (CMU subject 131, "start, walk, stop"; a procedural walk
if ../shared is absent) through its realistic sensor model (mounting offsets, noise, biases,
scale and misalignment errors, quantisation) at 100 Hz; the daemon (:class:`Daemon`, in
simulated time over a mem:// cable) fuses, calibrates and builds the skeleton. Calibration: one
static instant 2.5 s into the stream, at which the true pose is given to the daemon (what an
N-pose does in the studio, with the pose known exactly); the take is preceded by 3 s of standing
still in its first pose, as a subject stands before a take. Then every pose the daemon produces
is scored against the truth of the same sample: per sensed segment, RMSE and max of the rotation
angle between estimate and truth (absolute, heading included), and the mean over segments.

Beside it, the seed system's published figures, which measured forwarding only (the error
between the BVH it sent and the bones Unity showed): max 1.0089°, RMSE 0.3885°.
TARGET: ≤ 1° RMSE on the sensed segments after calibration.

    python benchmarks/accuracy_e2e.py [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from suitlink.emulator.bvh import JointMap, bvh_motion, parse_bvh
from suitlink.emulator.motion import MotionClip, build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.fusion.quaternion import angle_between
from suitlink.fusion.skeleton import SEGMENTS, SENSOR_SEGMENTS
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.protocol.catalogue import SensorStatusBits

BVH = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh" / "cmu_131_01_walk.bvh"
RATE = 100
HOLD_S = 3.0  # the subject stands still in the first BVH pose before the take
CAL_S = 2.5  # calibration instant, inside the still period


def motion() -> tuple[Callable[[float], MotionClip], str]:
    if BVH.exists():
        base = bvh_motion(parse_bvh(BVH.read_text(), str(BVH)), JointMap.cmu())
        return ((lambda r: base.resample(r).with_hold(HOLD_S)),
                f"BVH {BVH.name} ({base.duration_s:.1f} s, after {HOLD_S:.0f} s standing still)")
    return (lambda r: build_script("npose:2,walk:15", r)), "procedural walk (../shared absent)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    source, name = motion()
    router = Router(source, RouterConfig(rate_hz=RATE, seed=args.seed, record_truth=True))
    duration = router.suit.clip.duration_s
    cable = SimulatedCable(router)
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=RATE, auto_calibrate_s=1e9),
                    clock=lambda: clock[0], link_factory=cable.factory)
    seq_index: dict[int, int] = {}
    est: dict[int, np.ndarray] = {}
    sat: dict[int, np.ndarray] = {}  # per scored pose: which sensors' samples saturated
    calibrated_at = None
    t = 0.0
    first_us = None
    while t < duration + 1.0:
        t += 0.005
        clock[0] = t
        cable.advance(t)
        before = daemon.last_pose
        daemon.step(t)
        pose = daemon.last_pose
        if pose is None or pose is before:
            continue
        truth = router.truth
        if len(seq_index) < len(truth["seq"]):
            for i in range(len(seq_index), len(truth["seq"])):
                seq_index[int(truth["seq"][i])] = i  # type: ignore[call-overload]
        first_us = pose.device_time_us if first_us is None else first_us
        i = seq_index.get(pose.seq)
        if i is None:
            continue
        q_true = np.asarray(truth["q_segment"][i])
        if calibrated_at is None and pose.device_time_us - first_us >= CAL_S * 1e6:
            daemon.pipeline.calibrate_to(q_true[list(SENSOR_SEGMENTS)])
            calibrated_at = pose.seq
            continue
        if calibrated_at is not None:
            est[i] = pose.q_global
            sat[i] = (pose.status & SensorStatusBits.SATURATED) != 0
    idx = sorted(est)
    q_est = np.array([est[i] for i in idx])
    q_true = np.array([router.truth["q_segment"][i] for i in idx])
    err = np.degrees(angle_between(q_est, q_true))  # (T, 23)
    saturated = np.array([sat[i] for i in idx])  # (T, 17)
    sensed = list(SENSOR_SEGMENTS)
    rmse = np.sqrt(np.mean(err ** 2, axis=0))
    mx = err.max(axis=0)
    print(f"motion: {name}; {len(idx)} scored poses at {RATE} Hz after calibration at {CAL_S} s\n")
    print(f"{'segment':16s}{'RMSE °':>9s}{'max °':>9s}")
    for s in sensed:
        print(f"{SEGMENTS[s]:16s}{rmse[s]:>9.2f}{mx[s]:>9.2f}")
    mean_rmse = float(np.sqrt(np.mean(err[:, sensed] ** 2)))
    print(f"{'all sensed':16s}{mean_rmse:>9.2f}{float(mx[sensed].max()):>9.2f}")
    # Segments whose gyro saturated (the true rate beyond its range) are reported apart, with
    # the time from the end of their last saturated sample until the error is within 5° (first)
    # and stays there to the end of the take.
    hit = [k for k in range(len(sensed)) if saturated[:, k].any()]
    in_range = [sensed[k] for k in range(len(sensed)) if k not in hit]
    in_range_rmse = float(np.sqrt(np.mean(err[:, in_range] ** 2))) if in_range else float("nan")
    print(f"{'within range':16s}{in_range_rmse:>9.2f}"
          f"{float(mx[in_range].max()) if in_range else float('nan'):>9.2f}"
          f"   ({len(in_range)} segments whose gyro never saturated)")
    reacquire: dict[str, dict[str, float | None]] = {}
    for k in hit:
        seg = sensed[k]
        last = int(np.flatnonzero(saturated[:, k])[-1])
        after = err[last + 1:, seg]
        first = np.flatnonzero(after < 5.0)
        outside = np.flatnonzero(after >= 5.0)
        stays = 0 if outside.size == 0 else int(outside[-1]) + 1
        at_2s = float(after[min(2 * RATE, after.size - 1)]) if after.size else None
        reacquire[SEGMENTS[seg]] = {
            "saturated_samples": int(saturated[:, k].sum()), "error_2s_after_deg": at_2s,
            "first_within_5deg_s": float(first[0]) / RATE if first.size else None,
            "stays_within_5deg_s": stays / RATE if stays < after.size else None}
        r = reacquire[SEGMENTS[seg]]
        print(f"  {SEGMENTS[seg]}: {r['saturated_samples']} saturated samples; after the last, "
              f"within 5° after {r['first_within_5deg_s']} s, for good after "
              f"{r['stays_within_5deg_s']} s; {at_2s:.1f}° 2 s after (or at the end of the take)")
    print("\nseed system (forwarding only, not fusion): RMSE 0.3885°, max 1.0089°")
    verdict = "met" if mean_rmse <= 1.0 else f"MISSED by {mean_rmse - 1.0:.2f}°"
    print(f"target: ≤ 1° RMSE on sensed segments after calibration — {mean_rmse:.2f}°: {verdict}")
    if args.json:
        args.json.write_text(json.dumps({
            "motion": name, "rmse_deg": {SEGMENTS[s]: float(rmse[s]) for s in sensed},
            "max_deg": {SEGMENTS[s]: float(mx[s]) for s in sensed}, "mean_rmse_deg": mean_rmse,
            "within_range_rmse_deg": in_range_rmse, "reacquire": reacquire,
        }, indent=1))


if __name__ == "__main__":
    main()
