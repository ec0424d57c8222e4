"""End-to-end accuracy: real human motion through the emulated suit and the daemon, scored
against the emulator's ground truth.

The emulator plays ../shared/data/bvh (CMU subject 131, "start, walk, stop"), a procedural
take and a held-out procedural take on another suit (never tuned on) through its realistic
sensor model (mounting offsets, noise, biases, hard and soft iron, scale and misalignment
errors, quantisation) at 100 Hz, each after the studio routine
``npose:3,magcal:20,npose:3``; the daemon (:class:`Daemon`, in simulated time over a mem://
cable) fuses, calibrates and builds the skeleton with no help from the truth: its first
calibration at the first still moment, its magnetometers from the routine, the body calibration
refreshed at the second N-pose (as a subject facing north, the emulator's default). Then every
pose of the take is scored against the truth of the same sample: per sensed segment, RMSE and
max of the rotation angle between estimate and truth (absolute, heading included), and the
mean over segments.

Beside it, in the same run: VQF (the ``vqf`` package, default parameters, one instance per
sensor) and our fixed-point twin (the router's on-device filter) on exactly the samples the
daemon received (tapped off the cable), their magnetometer and gyroscope samples corrected as
the daemon's filter got them (its field calibration, and the gyroscope scale and misalignment
fitted from it), calibrated as the daemon was at the same instants
(``SensorToSegment.from_pose``, an N-pose facing as the daemon took it), their segments derived
by the same skeleton code; offline, ``suitlink reprocess`` itself on the capture the daemon
wrote of the run (its take file scored against the truth by sequence number, as any user would),
beside ``vqf.offlineVQF`` calibrated as the causal filters are; and
the seed system's published figures, which measured forwarding only (the error between the BVH
it sent and the bones Unity showed): max 1.0089°, RMSE 0.3885°.
TARGETS: ≤ 1° RMSE over the segments whose gyro stays within its range, on every motion, and at
or below VQF on the same data; offline ≤ 0.7° and below offline VQF; segments that saturated
are reported apart, with the time to re-acquire within 5° after the saturation ends: after the
last saturated sample, and after each burst on its own (runs closer than 0.5 s are one burst,
each timed until the next begins; the target, within 2 s, is counted over the bursts). The root
is scored beside the rotations: drift per metre walked and, per phase, the pelvis's and feet's
height, with what the placement rule alone gives on the true rotations (what no fusion removes).

    python benchmarks/accuracy_e2e.py [--seed N | --seeds 1,11,21] [--second-take | --acc-routine]
                                      [--skeleton-pass] [--sensor-errors FIELD=VALUE,...]
                                      [--json FILE]

``--acc-routine``: a studio that also calibrated its accelerometers, another day (session 1 of
the same suit: their biases moved by ``acc_bias_session_sigma`` since): before each take, the
emulator plays ``ACC_ROUTINE`` (the sensors off the body, their case on each side and edge),
a daemon of its own fuses it and saves the calibration file; the file keeps only what that
routine fitted (the accelerometers, and the gyroscopes from the turns between its poses: the
take's magnetometers come from its own routine, as without the option), and the take's daemon
and ``suitlink reprocess --calibration`` start from it. What the routine recovered is printed
against the emulator's truth of that day.

One suit's figures can move by a tenth of a degree with the suit's draw alone (its mountings,
biases, iron, scale and misalignment errors): ``--seeds`` runs several and sums them up, the
way to judge a change to the fusion. ``--sensor-errors`` is a diagnostic, not a result: the
same suits with one part of the sensor model changed (``acc_bias_sigma=0``: accelerometers
with no bias; every other draw of the suit as before, the random streams consumed alike;
``mag_distortion=0``: ideal magnetometer axes, the other kinds' as drawn), to measure what that
error costs the whole flow.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from suitlink.emulator.bvh import JointMap, bvh_motion, parse_bvh
from suitlink.emulator.motion import MotionClip, build_script
from suitlink.emulator.router import Router, RouterConfig, default_device_info
from suitlink.emulator.sensors import SensorErrors
from suitlink.emulator.sim import SimulatedCable
from suitlink.formats.bvh import Bvh
from suitlink.formats.take import load_take
from suitlink.fusion.calibration import SensorToSegment
from suitlink.fusion.ekf import GRAVITY_M_S2, EkfParams
from suitlink.fusion.ekf_fixed import EkfFixed, SensorScales
from suitlink.fusion.metrics import orientation_errors
from suitlink.fusion.quaternion import angle_between, conj, mul, rotate, rotate_inverse
from suitlink.fusion.skeleton import (
    SEGMENTS,
    SENSOR_SEGMENTS,
    BodyModel,
    segments_from_sensors,
)
from suitlink.fusion.translation import contact_points, root_trajectory
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.host.pipeline import SUIT_EKF_PARAMS, reheaded_stretches
from suitlink.host.reprocess import reprocess
from suitlink.protocol import Decoder, RawFrame
from suitlink.protocol.catalogue import SensorStatusBits

BVH = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh" / "cmu_131_01_walk.bvh"
RATE = 100
LEG_FRACTION = 0.245 + 0.246  # the body model's thigh and shank, as fractions of height
#: the studio routine before every take: an N-pose, the magnetometer routine, an N-pose again
ROUTINE = "npose:3,magcal:20,npose:3"
ACC_ROUTINE = "acccal:57"  #: the accelerometers' routine off the body: 19 positions, 3 s each
TAKE_S = 26.0  #: where the take starts, after the routine (the scoring starts there)
SCRIPT = "walk:10,turn:4,squat:6,arms:6"  # the procedural moves, one after another
#: the procedural take's phases for the translation figures: (name, start s, end s) in it
SCRIPT_PHASES = (("walk", 0.0, 10.0), ("squat", 14.0, 20.0))
#: a held-out take: other moves in another order, another suit (seed + 2: other mountings,
#: biases, iron and scale errors); never tuned on, run to see that the figures carry over
HELD_OUT = "arms:6,walk:8,squat:5,turn:4,walk:5"
HELD_OUT_PHASES = (("walk", 6.0, 14.0), ("squat", 14.0, 19.0))


def subject_height(bvh: Bvh, jmap: JointMap) -> float:
    """The height a user would give for the take's subject: the BVH's leg length (hip to knee
    to ankle, both legs averaged) over the body model's leg fraction."""
    legs = []
    for side in ("Right", "Left"):
        knee, ankle = (bvh.joints[bvh.index(jmap.segments[f"{side}{s}"])]
                       for s in ("LowerLeg", "Foot"))
        legs.append(np.linalg.norm(knee.offset) + np.linalg.norm(ankle.offset))
    return float(np.mean(legs)) * jmap.scale_m / LEG_FRACTION


Motion = tuple[Callable[[float], MotionClip], str, float, tuple[Any, ...], int]


def motions() -> list[Motion]:
    """The CMU take (when ../shared is there), the procedural script and the held-out one:
    (source, name, the subject's height, phases for the translation figures, seed offset)."""
    out: list[Motion] = []
    if BVH.exists():
        jmap = JointMap.cmu()
        bvh = parse_bvh(BVH.read_text(), str(BVH))
        base = bvh_motion(bvh, jmap)
        script = f"{ROUTINE},bvh:{BVH}"
        height = subject_height(bvh, jmap)
        body = BodyModel.from_height(height)  # the routine done by the take's subject
        out.append(((lambda r: build_script(script, r, body, recorded=lambda _p, rr:
                                            base.resample(rr))),
                    f"BVH {BVH.name} ({base.duration_s:.1f} s, after the routine {ROUTINE} "
                    "and a 1 s blend into its first pose)", height,
                    (("take", 1.0, 1.0 + base.duration_s),), 0))
    else:
        print(f"(no {BVH}: the CMU take is skipped; check out ../shared beside the repository)")
    out.append(((lambda r: build_script(f"{ROUTINE},{SCRIPT}", r)),
                f"procedural {SCRIPT}, after the routine {ROUTINE}", 1.75, SCRIPT_PHASES, 0))
    out.append(((lambda r: build_script(f"{ROUTINE},{HELD_OUT}", r)),
                f"held out: procedural {HELD_OUT}, another suit (seed + 2), after the routine "
                f"{ROUTINE}", 1.75, HELD_OUT_PHASES, 2))
    return out


class Tap:
    """The host end of the cable, keeping a copy of every RAW_FRAME that passes."""

    def __init__(self, link: Any) -> None:
        self.link, self.name = link, link.name
        self.decoder = Decoder()
        self.frames: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}  # seq → (µs, counts, ok)

    def read(self, max_bytes: int = 65536, timeout_s: float | None = 0.0) -> bytes:
        data: bytes = self.link.read(max_bytes, timeout_s)
        for fr in self.decoder.feed(data):
            if isinstance(fr.message, RawFrame):
                samples, _, present = fr.message.to_slots(17)
                self.frames[fr.seq] = (fr.time_us, samples.astype(np.float64), present)
        return data

    def counts(self) -> np.ndarray:
        """(T, 17, 9) the frames' raw counts, in arrival order: the order the daemon fused
        them in."""
        return np.array([c for _, c, _ in self.frames.values()])

    def write(self, data: bytes) -> None:
        self.link.write(data)

    def close(self) -> None:
        self.link.close()


def other_filter_segments(tap: Tap, seqs: list[int], cal_seqs: list[tuple[int, float]],
                          fixed: np.ndarray, rates: np.ndarray, which: str,
                          events: list[list[int]] | None = None,
                          fixes: Sequence[tuple[int, int, np.ndarray]] = (),
                          forces: np.ndarray | None = None,
                          params: EkfParams = SUIT_EKF_PARAMS,
                          preloaded: Sequence[int] = ()) -> np.ndarray:
    """VQF per sensor (``vqf``, or ``offline-vqf`` over the whole take), our fixed-point twin
    for all 17 (``fixed``), over the tapped samples (in arrival order), given the magnetometer
    and gyroscope samples exactly as the daemon's filter got them (``fixed``, (T, 17, 3) µT,
    ``rates``, (T, 17, 3) rad/s, and ``forces``, (T, 17, 3) m/s², the pelvis's acceleration
    taken off:
    calibrated as the routine went; the twin is also told, before each sample, which
    magnetometer calibrations the daemon had just accepted, ``events``, and which it had from
    the calibration file before the first, ``preloaded``) and calibrated as
    the daemon was: at each of ``cal_seqs`` (seq, facing), as an N-pose facing that way, each
    calibration serving the samples after it, its mounts turned from where the daemon turned
    its own (``fixes``: (seq, sensor, the field at the pose), host/pipeline.py), the twin with
    the daemon's filter ``params``; returns the 23 segments' orientations for each of
    ``seqs``."""
    order = list(tap.frames)  # arrival order: the order the daemon fused them in
    counts = tap.counts()
    info = default_device_info(RATE)
    counts[..., 6:9] = np.round(fixed / info.mag_lsb_ut)
    counts[..., 3:6] = np.round(rates / np.radians(info.gyr_lsb_dps))
    if forces is not None:  # the accelerometer as the daemon's filter got it (the pelvis's
        counts[..., 0:3] = np.round(forces / (info.acc_lsb_g * GRAVITY_M_S2))  # acceleration off)
    if which in ("vqf", "offline-vqf"):
        from vqf import VQF, offlineVQF

        q = np.empty((len(order), 17, 4))
        acc = counts[..., 0:3] * info.acc_lsb_g * GRAVITY_M_S2
        gyr = rates
        mag = fixed
        for s in range(17):
            g, a, m = (np.ascontiguousarray(x[:, s]) for x in (gyr, acc, mag))
            out = VQF(1.0 / RATE).updateBatch(g, a, m) if which == "vqf" else \
                offlineVQF(g, a, m, 1.0 / RATE)
            q[:, s] = out["quat9D"]
    else:  # the integer twin, as the router's firmware runs it
        q = np.empty((len(order), 17, 4))
        twin = EkfFixed(17, params, SensorScales(info.acc_lsb_g, info.gyr_lsb_dps,
                                                          info.mag_lsb_ut))
        c = counts.astype(np.int64)
        twin.state.mag_calibrated[list(preloaded)] = True
        for k in range(len(order)):
            if events and events[k]:  # magnetometer calibrations accepted before this sample
                twin.state.mag_calibrated[events[k]] = True
                twin.relearn_field(events[k])
            twin.step(c[k, :, 3:6], c[k, :, 0:3], c[k, :, 6:9], round(1e6 / RATE))
            q[k] = twin.quaternion()
    at = {seq: i for i, seq in enumerate(order)}
    starts = [at[c] for c, _ in cal_seqs] + [len(order)]
    # each calibration's mounts turned where the daemon turned its own (a magnetometer
    # calibrated after the pose), by what this filter's orientations at the pose say
    moved = [(at[seq], sensor, f) for seq, sensor, f in fixes]
    stretches = [st for (_, facing), k0, k1 in zip(cal_seqs, starts, starts[1:], strict=False)
                 for st in reheaded_stretches(SensorToSegment.from_pose(q[k0], facing, "npose"),
                                              q[k0], k0, k1, moved)]
    out = []
    for seq in seqs:
        k = at[seq]
        s2s = [s for start, _, s in stretches if start <= k][-1]
        out.append(segments_from_sensors(s2s.apply(q[k])))
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--seed", type=int, default=1, help="the suit's draw (the held-out take's "
                    "is this + 2)")
    ap.add_argument("--seeds", type=lambda text: [int(x) for x in text.split(",")],
                    help="several suits, e.g. 1,11,21: each run as --seed would, then a summary "
                    "over all of them")
    ap.add_argument("--second-take", action="store_true",
                    help="each take again, the daemon started from the calibration file "
                    "suitlink reprocess --save-calibration wrote of another take of the same "
                    "suit (a studio that calibrated yesterday): its causal figure beside the "
                    "first's")
    ap.add_argument("--acc-routine", action="store_true",
                    help="each take's daemon (and reprocess) started from the accelerometer "
                    "calibrations of the acccal routine, played with the same suit on another "
                    "day")
    ap.add_argument("--skeleton-pass", action="store_true",
                    help="the offline figure with suitlink reprocess --skeleton-pass")
    ap.add_argument("--sensor-errors", type=sensor_errors, default=None,
                    metavar="FIELD=VALUE,...",
                    help="a diagnostic: the emulator's sensor model with these fields of "
                    "SensorErrors changed (e.g. acc_bias_sigma=0: parts with no accelerometer "
                    "bias), every other draw of the suit as without it")
    args = ap.parse_args()
    if args.acc_routine and args.second_take:
        ap.error("--acc-routine and --second-take each start a take from a calibration file: "
                 "one at a time")
    seeds = args.seeds or [args.seed]
    results: dict[int, list[dict[str, Any]]] = {}
    for seed in seeds:
        takes = motions()
        cals: list[Path | None] = [
            Path(tempfile.mkdtemp(prefix="suitlink-calfile-")) / "calibration.json"
            if args.second_take or args.acc_routine else None for _ in takes]
        if args.acc_routine:
            for (*_, offset), cal in zip(takes, cals, strict=True):
                assert cal is not None
                accelerometer_routine(cal, seed + offset, args.sensor_errors)
        results[seed] = [run(source, name, seed + offset, height, phases,
                             calibration_file=cal if args.acc_routine else None,
                             save_calibration=None if args.acc_routine else cal,
                             skeleton_pass=args.skeleton_pass, errors=args.sensor_errors)
                         for (source, name, height, phases, offset), cal in zip(takes, cals,
                                                                               strict=True)]
        if args.second_take:
            # each take again, from the calibration file another take of the same suit left
            # (the CMU and procedural takes share one: each is calibrated from the other's), or
            # where no other take has that suit, its own
            for j, (source, name, height, phases, offset) in enumerate(takes):
                other = [k for k, t in enumerate(takes) if t[4] == offset and k != j]
                src = other[0] if other else j
                again = run(source, name, seed + offset, height, phases,
                            calibration_file=cals[src], skeleton_pass=args.skeleton_pass,
                            errors=args.sensor_errors)
                results[seed][j]["second_take_within_range_rmse_deg"] = \
                    again["within_range_rmse_deg"]
                results[seed][j]["second_take_fixed_within_range_rmse_deg"] = \
                    again["fixed_within_range_rmse_deg"]
                results[seed][j]["second_take_calibrated_from"] = \
                    "another take" if other else "the same take"
                results[seed][j]["second_take_reacquire"] = again["reacquire"]
        for cal in cals:
            if cal is not None:
                shutil.rmtree(cal.parent)
    if len(seeds) > 1 or args.second_take:
        summary(results)
    if args.json:
        args.json.write_text(json.dumps(results if len(seeds) > 1 else results[seeds[0]],
                                        indent=1))


def summary(results: dict[int, list[dict[str, Any]]]) -> None:
    """Every suit-and-motion pair's within-range figures, and how many meet each target."""
    print("summary over suits (within the gyro's range, degrees): causal ours, VQF on the same "
          "samples, twin; offline reprocess, offline VQF")
    second = any("second_take_within_range_rmse_deg" in r for rr in results.values() for r in rr)
    print(f"{'seed':>4}  {'motion':11s}{'ours':>7}{'VQF':>7}{'twin':>7}{'offline':>9}"
          f"{'off VQF':>9}" + (f"{'2nd take':>10}" if second else ""))
    rows = []
    for seed, takes in results.items():
        for r in takes:
            motion = r["motion"]
            short = "CMU walk" if motion.startswith("BVH") else \
                "held out" if motion.startswith("held out") else "procedural"
            row = (r["within_range_rmse_deg"], r["vqf"]["within_range_rmse_deg"],
                   r["fixed_within_range_rmse_deg"],
                   r["offline"]["reprocess"]["within_range_rmse_deg"],
                   r["offline"]["offline_vqf"]["within_range_rmse_deg"],
                   r.get("second_take_within_range_rmse_deg", float("nan")),
                   r.get("second_take_fixed_within_range_rmse_deg", float("nan")))
            rows.append(row)
            print(f"{seed:>4}  {short:11s}" + "".join(f"{x:>7.2f}" for x in row[:3]) +
                  "".join(f"{x:>9.2f}" for x in row[3:5]) +
                  (f"{row[5]:>10.2f}  (from {r['second_take_calibrated_from']})"
                   if np.isfinite(row[5]) else ""))
    a = np.array(rows)
    n = len(a)
    print(f"causal ≤ 1°: {int((a[:, 0] <= 1.0).sum())} of {n} (mean {a[:, 0].mean():.2f}°, worst "
          f"{a[:, 0].max():.2f}°); at or below VQF: {int((a[:, 0] <= a[:, 1]).sum())} of {n}; "
          f"twin within 0.1°: {int((np.abs(a[:, 2] - a[:, 0]) <= 0.1).sum())} of {n}")
    print(f"offline ≤ 0.7°: {int((a[:, 3] <= 0.7).sum())} of {n} (mean {a[:, 3].mean():.2f}°, "
          f"best {a[:, 3].min():.2f}°); below offline VQF: {int((a[:, 3] < a[:, 4]).sum())} of "
          f"{n}")
    for key, label in (("reacquire", ""), ("second_take_reacquire", "second takes: ")):
        bursts = [(b["first_within_5deg_s"], b["error_2s_after_deg"])
                  for takes in results.values() for r in takes
                  for seg in r.get(key, {}).values() for b in seg.get("bursts", [])]
        if bursts:
            met = sum(t is not None and t <= 2.0 for t, _ in bursts)
            late = [e for t, e in bursts if (t is None or t > 2.0) and e is not None]
            print(f"{label}re-acquisition within 5° within 2 s of each saturation burst's end: "
                  f"{met} of {len(bursts)} bursts" +
                  (f" (the others {min(late):.0f}°–{max(late):.0f}° off 2 s after)"
                   if late else ""))
    if second:
        print(f"second take, from the first's saved calibrations: causal ≤ 1°: "
              f"{int((a[:, 5] <= 1.0).sum())} of {n} (mean {a[:, 5].mean():.2f}°, worst "
              f"{a[:, 5].max():.2f}°); twin within 0.1°: "
              f"{int((np.abs(a[:, 6] - a[:, 5]) <= 0.1).sum())} of {n}")


def accelerometer_routine(path: Path, seed: int, errors: SensorErrors | None) -> None:
    """``ACC_ROUTINE`` with the suit ``seed`` on another day (session 1), through a daemon
    that saves its calibrations in ``path``, of which the accelerometers' are kept."""
    router = Router(lambda rate: build_script(ACC_ROUTINE, rate),
                    RouterConfig(rate_hz=RATE, seed=seed, session=1,
                                 errors=errors or SensorErrors()))
    cable = SimulatedCable(router)
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=RATE, calibration_file=path),
                    clock=lambda: clock[0], link_factory=cable.factory)
    t = 0.0
    while t < router.suit.clip.duration_s + 1.0:
        t += 0.005
        clock[0] = t
        cable.advance(t)
        daemon.step(t)
    daemon.close()  # the file written
    # against the truth: the part reads D (f + b), so its calibration's bias is D b; the
    # gyroscope's matrix, fitted into the calibrated accelerometer's axes, M D_acc D_gyr⁻¹
    suit, pl = router.suit, daemon.pipeline
    acc = [st.calibration for st in pl.acccal.state]
    bias_err = [float(np.abs(c.bias_m_s2 - suit.distortion[s, 0] @ suit.acc_bias[s]).max())
                for s, c in enumerate(acc) if c is not None]
    gyro_err = [float(np.abs(pl.gyrocal.matrix[s] - c.matrix @ suit.distortion[s, 0] @
                             np.linalg.inv(suit.distortion[s, 1])).max())
                for s, c in enumerate(acc) if c is not None and pl.gyrocal.turns[s]]
    print(f"accelerometer routine ({ACC_ROUTINE}, session 1): {len(bias_err)}/17 "
          "accelerometers calibrated, bias within "
          f"{1e3 * max(bias_err, default=np.nan) / GRAVITY_M_S2:.2f} mg of the truth; "
          f"{len(gyro_err)}/17 gyroscopes from its turns, within "
          f"{100 * min(gyro_err, default=np.nan):.3f}–{100 * max(gyro_err, default=np.nan):.3f} "
          "% of it")
    data = json.loads(path.read_text())
    for router_entry in data["routers"].values():
        for entry in router_entry["sensors"].values():
            routine = ("acc_",) + (("gyro_",) if entry.get("gyro_from") == "turns" else ())
            for key in [k for k in entry if k != "name" and not k.startswith(routine)]:
                del entry[key]
    path.write_text(json.dumps(data))


def sensor_errors(text: str) -> SensorErrors:
    """``FIELD=VALUE,...`` into the default sensor model with those fields changed."""
    fields = {f.name for f in dataclasses.fields(SensorErrors)}
    changes: dict[str, float] = {}
    for item in text.split(","):
        name, eq, value = item.partition("=")
        if not eq or name.strip() not in fields:
            raise argparse.ArgumentTypeError(
                f"{item!r}: give FIELD=VALUE with FIELD one of {', '.join(sorted(fields))}")
        try:
            changes[name.strip()] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{item!r}: {value!r} is not a number") from None
    return dataclasses.replace(SensorErrors(), **changes)


def run(source: Callable[[float], MotionClip], name: str, seed: int, height_m: float,
        phases: tuple[Any, ...], calibration_file: Path | None = None,
        save_calibration: Path | None = None, skeleton_pass: bool = False,
        errors: SensorErrors | None = None) -> dict[str, Any]:
    """One motion through the emulated suit and the daemon (starting from
    ``calibration_file`` if given); prints its table, returns it; ``save_calibration``:
    where reprocess stores the whole take's sensor calibrations; ``skeleton_pass``: its
    option of that name; ``errors``: the sensor model (the emulator's default if None)."""
    router = Router(source, RouterConfig(rate_hz=RATE, seed=seed, record_truth=True,
                                         errors=errors or SensorErrors()))
    duration = router.suit.clip.duration_s
    cable = SimulatedCable(router)
    clock = [0.0]
    taps: list[Tap] = []

    def tapped(url: str, **kw: object) -> Tap:
        taps.append(Tap(cable.factory(url, **kw)))
        return taps[-1]

    work = Path(tempfile.mkdtemp(prefix="suitlink-accuracy-"))
    capture = work / "take.slcap"  # for the offline figure: suitlink reprocess on it
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=RATE, height_m=height_m, capture=capture,
                                 calibration_file=calibration_file),
                    clock=lambda: clock[0], link_factory=tapped)  # type: ignore[arg-type]
    daemon.pipeline.filter_tap = []  # the rates and field as its filter gets them
    daemon.pipeline.frame_tap = []  # for the mounts it turns (heading_log)
    calibrations: list[tuple[int, float]] = []  # the daemon's body calibrations: (µs, facing)
    seq_index: dict[int, int] = {}
    est: dict[int, np.ndarray] = {}
    sat: dict[int, np.ndarray] = {}  # per scored pose: which sensors' samples saturated
    est_seq: dict[int, int] = {}
    est_root: dict[int, np.ndarray] = {}  # in the truth's frame (the output frame's yaw undone)
    preloaded: list[int] | None = None
    t = 0.0
    while t < duration + 1.0:
        t += 0.005
        clock[0] = t
        cable.advance(t)
        before = daemon.last_pose
        daemon.step(t)
        if preloaded is None and daemon.pipeline.filter_tap:
            # the magnetometers calibrated from the file before the first sample (the filter
            # shares the flags; the twin must be told, as of the routine's later fits)
            preloaded = [int(s) for s in np.flatnonzero(daemon.pipeline.magcal.calibrated)
                         if s not in daemon.pipeline.filter_tap[0][3]]
        pose = daemon.last_pose
        if pose is None or pose is before or not pose.calibrated:
            continue
        q = daemon.pipeline.quality
        if not calibrations or calibrations[-1][0] != q["device_time_us"]:
            calibrations.append((int(q["device_time_us"]),  # type: ignore[call-overload]
                                 np.radians(float(q["facing_deg"]))))  # type: ignore[arg-type]
        truth = router.truth
        seqs, times = (cast("Sequence[int]", truth[k]) for k in ("seq", "time_us"))
        if len(seq_index) < len(seqs):
            for j in range(len(seq_index), len(seqs)):
                seq_index[int(seqs[j])] = j
        i = seq_index.get(pose.seq)
        if i is None or (pose.device_time_us - int(times[0])) / 1e6 < TAKE_S:
            continue  # the routine is not scored: the take after it is
        est[i] = mul(conj(pose.world), pose.q_global)  # the truth's frame
        est_seq[i] = pose.seq
        est_root[i] = rotate(conj(pose.world), pose.root_m).reshape(3)
        sat[i] = (pose.status & SensorStatusBits.SATURATED) != 0
    # the daemon's own calibrations (the first, and the refreshes), and the magnetometer samples
    # as its filter got them: VQF and the twin get the same
    by_time = {us: seq for seq, (us, _, _) in taps[0].frames.items()}
    cal_seqs = [(by_time[us], facing) for us, facing in calibrations]
    mags = daemon.pipeline.magcal
    sphere = sum(st.calibration is not None and np.allclose(st.calibration.soft_iron, np.eye(3))
                 for st in mags.state)
    print(f"daemon's calibration: {sum(mags.calibrated)}/17 magnetometers ({sphere} hard iron "
          "only), body calibrated in the N-pose at " +
          ", ".join(f"{(us - cast('Sequence[int]', router.truth['time_us'])[0]) / 1e6:.2f} s"
                    for us, _ in calibrations))
    idx = sorted(est)
    q_est = np.array([est[i] for i in idx])
    q_true = np.array([router.truth["q_segment"][i] for i in idx])
    err = np.degrees(angle_between(q_est, q_true))  # (T, 23)
    assert len(taps) == 1 and calibrations, "one connection, calibrated"
    scored = [est_seq[i] for i in idx]
    fed_in = daemon.pipeline.filter_tap or []  # one per fused frame, in the taps' order
    rates, fed, acc_in = (np.array([x[i] for x in fed_in]) for i in (1, 2, 4))
    accepted = [x[3] for x in fed_in]
    frames = daemon.pipeline.frame_tap
    fixes = [(frames[k][0], sensor, f) for k, sensor, f in daemon.pipeline.heading_log]
    q_vqf = other_filter_segments(taps[0], scored, cal_seqs, fed, rates, "vqf", fixes=fixes,
                                  forces=acc_in)
    err_vqf = np.degrees(angle_between(q_vqf, q_true))
    rmse_vqf = np.sqrt(np.mean(err_vqf ** 2, axis=0))
    q_fix = other_filter_segments(taps[0], scored, cal_seqs, fed, rates, "fixed",
                                  events=accepted, preloaded=preloaded or [], fixes=fixes,
                                  forces=acc_in,
                                  params=daemon.pipeline.ekf.params)
    # offline: suitlink reprocess on the capture the daemon wrote, and offline VQF on the
    # samples its filter got
    daemon.close()  # the capture complete
    offline_cals = reprocess(capture, work / "offline.npz", height_m,
                             skeleton_pass=skeleton_pass, save_calibration=save_calibration,
                             calibration_file=calibration_file).sensors
    tk = load_take(work / "offline.npz")
    row = {int(q): k for k, q in enumerate(tk["seq"]) if tk["calibrated"][k]}
    shutil.rmtree(work)
    q_rts = np.array([tk["q_segment"][row[q]].astype(np.float64) if q in row else
                      np.full((23, 4), np.nan) for q in scored])
    if np.isnan(q_rts).any():
        print(f"(the reprocessed take lacks {int(np.isnan(q_rts[:, 0, 0]).sum())} scored poses)")
    # offline VQF on the samples as reprocess calibrated them (the whole take's fits, from the
    # first sample: no mount to mend), or as the daemon's filter got them
    ovqf_field, ovqf_rates, ovqf_fixes = fed, rates, fixes
    if offline_cals is not None:
        counts = taps[0].counts()
        info = default_device_info(RATE)
        ovqf_field = counts[..., 6:9] * info.mag_lsb_ut
        for s, cal in enumerate(offline_cals.mag):
            if cal is not None:
                ovqf_field[:, s] = cal.apply(ovqf_field[:, s])
        ovqf_rates = np.einsum("nij,tnj->tni", offline_cals.gyro,
                               counts[..., 3:6] * np.radians(info.gyr_lsb_dps))
        ovqf_fixes = []
    q_ovqf = other_filter_segments(taps[0], scored, cal_seqs, ovqf_field, ovqf_rates,
                                   "offline-vqf", fixes=ovqf_fixes, forces=acc_in)
    err_fix = np.degrees(angle_between(q_fix, q_true))
    saturated = np.array([sat[i] for i in idx])  # (T, 17)
    sensed = list(SENSOR_SEGMENTS)
    rmse = np.sqrt(np.mean(err ** 2, axis=0))
    mx = err.max(axis=0)
    print(f"motion: {name}; {len(idx)} scored poses at {RATE} Hz, the take after the "
          "routine\n")
    # ours split into the error about earth-up (heading) and the tilt of it (inclination):
    # what a magnetometer or the body calibration's facing gets wrong against what the
    # accelerometer's calibration and the tilt's tracking get wrong
    _, head, incl = (np.degrees(np.sqrt(np.mean(e ** 2, axis=0)))
                     for e in orientation_errors(q_est, q_true))
    print(f"{'segment':16s}{'RMSE °':>9s}{'max °':>9s}{'heading °':>11s}{'incl °':>8s}"
          f"{'VQF RMSE °':>12s}{'VQF max °':>11s}")
    for s in sensed:
        print(f"{SEGMENTS[s]:16s}{rmse[s]:>9.2f}{mx[s]:>9.2f}{head[s]:>11.2f}{incl[s]:>8.2f}"
              f"{rmse_vqf[s]:>12.2f}{err_vqf[:, s].max():>11.2f}")
    mean_rmse = float(np.sqrt(np.mean(err[:, sensed] ** 2)))
    vqf_all = float(np.sqrt(np.mean(err_vqf[:, sensed] ** 2)))
    head_all, incl_all = (float(np.sqrt(np.mean(x[sensed] ** 2))) for x in (head, incl))
    print(f"{'all sensed':16s}{mean_rmse:>9.2f}{float(mx[sensed].max()):>9.2f}{head_all:>11.2f}"
          f"{incl_all:>8.2f}{vqf_all:>12.2f}{float(err_vqf[:, sensed].max()):>11.2f}")
    # Segments whose gyro saturated (the true rate beyond its range) are reported apart, with
    # the time from the end of their last saturated sample until the error is within 5° (first)
    # and stays there to the end of the take.
    hit = [k for k in range(len(sensed)) if saturated[:, k].any()]
    in_range = [sensed[k] for k in range(len(sensed)) if k not in hit]
    in_range_rmse = float(np.sqrt(np.mean(err[:, in_range] ** 2))) if in_range else float("nan")
    vqf_in_range = float(np.sqrt(np.mean(err_vqf[:, in_range] ** 2))) if in_range else \
        float("nan")
    print(f"{'within range':16s}{in_range_rmse:>9.2f}"
          f"{float(mx[in_range].max()) if in_range else float('nan'):>9.2f}"
          f"{vqf_in_range:>12.2f}   ({len(in_range)} segments whose gyro never saturated)")
    fix_in_range = float(np.sqrt(np.mean(err_fix[:, in_range] ** 2))) if in_range else \
        float("nan")
    gap = fix_in_range - in_range_rmse
    print(f"fixed-point twin (the router's filter) within range: {fix_in_range:.2f}° "
          f"({gap:+.2f}° from the float; target within 0.1°: "
          f"{'met' if abs(gap) <= 0.1 else 'MISSED'})")
    offline: dict[str, dict[str, Any]] = {}
    for label, qq in (("reprocess", q_rts), ("offline_vqf", q_ovqf)):
        e = np.degrees(angle_between(qq, q_true))
        offline[label] = {
            "within_range_rmse_deg": float(np.sqrt(np.mean(e[:, in_range] ** 2))),
            "rmse_deg": {SEGMENTS[s]: float(np.sqrt(np.mean(e[:, s] ** 2))) for s in sensed}}
    o_ours, o_vqf = (float(offline[k]["within_range_rmse_deg"])
                     for k in ("reprocess", "offline_vqf"))
    print(f"offline, within range: suitlink reprocess {o_ours:.2f}°, offline VQF {o_vqf:.2f}° "
          f"(targets: ≤ 0.7°: {'met' if o_ours <= 0.7 else f'MISSED by {o_ours - 0.7:.2f}°'}; "
          f"below offline VQF: {'met' if o_ours < o_vqf else 'MISSED'})")
    # the filter's re-acquisition test on its own input, each scored sample (docs/fusion.md,
    # "Saturation"), and how far that sample's force is from the true gravity
    row_of = {seq: r for r, seq in enumerate(taps[0].frames)}
    rows = np.array([row_of[s] for s in scored])  # each scored pose's fused frame
    ep = daemon.pipeline.ekf.params
    quiet = (np.abs(np.linalg.norm(acc_in[rows], axis=2) / GRAVITY_M_S2 - 1.0) <
             ep.reacquire_acc_tol) & (np.linalg.norm(rates[rows], axis=2) < ep.reacquire_rate_rad_s)
    up_true = rotate_inverse(np.array([router.truth["q_sensor"][i] for i in idx]),
                             np.array([0.0, 0.0, 1.0]))
    force_off = np.degrees(angle_between_vectors(acc_in[rows], up_true))
    reacquire: dict[str, dict[str, Any]] = {}
    for k in hit:
        seg = sensed[k]
        last = int(np.flatnonzero(saturated[:, k])[-1])
        after = err[last + 1:, seg]
        first = np.flatnonzero(after < 5.0)
        outside = np.flatnonzero(after >= 5.0)
        stays = 0 if outside.size == 0 else int(outside[-1]) + 1
        at_2s = float(after[min(2 * RATE, after.size - 1)]) if after.size else None
        # the worst error after the saturation, and when the error first fell to half of it
        peak_i = int(np.argmax(after)) if after.size else 0
        peak = float(after[peak_i]) if after.size else None
        halved = np.flatnonzero(after[peak_i:] < 0.5 * after[peak_i]) if after.size else \
            np.zeros(0, np.intp)
        half_s = (peak_i + int(halved[0])) / RATE if len(halved) else None
        reacquire[SEGMENTS[seg]] = {
            "saturated_samples": int(saturated[:, k].sum()), "error_2s_after_deg": at_2s,
            "peak_after_deg": peak, "peak_halved_after_s": half_s,
            "first_within_5deg_s": float(first[0]) / RATE if first.size else None,
            "stays_within_5deg_s": stays / RATE if stays < after.size else None}
        r = reacquire[SEGMENTS[seg]]
        print(f"  {SEGMENTS[seg]}: {r['saturated_samples']} saturated samples; after the last, "
              f"within 5° after {r['first_within_5deg_s']} s, for good after "
              f"{r['stays_within_5deg_s']} s; peak {peak:.1f}°, halved {half_s} s after the "
              f"saturation; {at_2s:.1f}° 2 s after (or at the end of the take)")
        bursts = saturation_bursts(saturated[:, k], err[:, seg], quiet[:, k], force_off[:, k])
        r["bursts"] = bursts
        for b in bursts:
            took, q_s = b["first_within_5deg_s"], b["first_quiet_s"]
            print(f"    burst of {b['samples']} saturated samples ending at sample {b['end']}: "
                  + (f"within 5° after {took:.2f} s" if took is not None else
                     f"not within 5° in the {b['until_s']:.2f} s before "
                     f"{'the next burst' if b['next_burst'] else 'the take ends'}")
                  + (f", {b['error_2s_after_deg']:.1f}° 2 s after" if
                     b["error_2s_after_deg"] is not None else "")
                  + f" (target within 2 s: {'met' if took is not None and took <= 2.0 else 'MISSED'})"
                  + ("; the re-acquisition test first passed after "
                     f"{q_s:.2f} s, on a force {b['first_quiet_force_deg']:.1f}° from gravity"
                     if q_s is not None else "; the re-acquisition test never passed"))
    # what the daemon took off every accelerometer as the pelvis's acceleration (docs/daemon.md:
    # by the feet; at the pelvis's own sensor, the routine's samples included)
    raw_pelvis = taps[0].counts()[:, 0, 0:3] * (default_device_info(RATE).acc_lsb_g * GRAVITY_M_S2)
    taken = np.linalg.norm(raw_pelvis - acc_in[:, 0], axis=1)
    print(f"\npelvis acceleration taken off by the daemon: median {np.median(taken):.2f} m/s², "
          f"{int((taken > 5 * GRAVITY_M_S2).sum())} of {taken.size} samples above 5 g, peak "
          f"{taken.max() / GRAVITY_M_S2:.0f} g")
    moved = translation(np.array([est_root[i] for i in idx]),
                        np.array([router.truth["root_m"][i] for i in idx]), q_est, q_true,
                        (np.array([router.truth["time_us"][i] for i in idx]) -
                         router.truth["time_us"][0]) / 1e6 - TAKE_S, phases,
                        height_m)
    print("\nseed system (forwarding only, not fusion): RMSE 0.3885°, max 1.0089°")
    verdict = "met" if in_range_rmse <= 1.0 else f"MISSED by {in_range_rmse - 1.0:.2f}°"
    print(f"target: ≤ 1° RMSE over the segments within the gyro's range — {in_range_rmse:.2f}°: "
          f"{verdict}")
    verdict = "met" if in_range_rmse <= vqf_in_range else "MISSED"
    print(f"target: at or below VQF on the same data — {in_range_rmse:.2f}° vs "
          f"{vqf_in_range:.2f}°: {verdict}")
    print()
    return {
            "motion": name, "rmse_deg": {SEGMENTS[s]: float(rmse[s]) for s in sensed},
            "max_deg": {SEGMENTS[s]: float(mx[s]) for s in sensed}, "mean_rmse_deg": mean_rmse,
            "heading_rmse_deg": {SEGMENTS[s]: float(head[s]) for s in sensed},
            "inclination_rmse_deg": {SEGMENTS[s]: float(incl[s]) for s in sensed},
            "within_range_rmse_deg": in_range_rmse, "reacquire": reacquire,
            "vqf": {"rmse_deg": {SEGMENTS[s]: float(rmse_vqf[s]) for s in sensed},
                    "all_rmse_deg": vqf_all, "within_range_rmse_deg": vqf_in_range},
            "fixed_within_range_rmse_deg": fix_in_range, "translation": moved,
            "offline": offline,
    }


def angle_between_vectors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The angle (rad) between vectors along the last axis."""
    c = np.einsum("...i,...i", a, b) / np.maximum(
        np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
    return np.asarray(np.arccos(np.clip(c, -1.0, 1.0)))


def saturation_bursts(saturated: np.ndarray, err: np.ndarray, quiet: np.ndarray,
                      force_off_deg: np.ndarray, merge_s: float = 0.5) -> list[dict[str, Any]]:
    """Each burst of one segment's saturated samples (runs closer than ``merge_s`` are one
    burst: one fast movement) and how the filter came back from it: the time from its last
    saturated sample to the first within 5°, counted only until the next burst starts (a
    re-acquisition the next saturation interrupted is not one), the error 2 s after, and the
    first sample after it that passes the re-acquisition test (``quiet``) with how far its
    force is from the true gravity (``force_off_deg``): the sample the filter starts again
    from."""
    idx = np.flatnonzero(saturated)
    if idx.size == 0:
        return []
    cut = np.flatnonzero(np.diff(idx) > merge_s * RATE)
    starts, ends = idx[np.r_[0, cut + 1]], idx[np.r_[cut, idx.size - 1]]
    out: list[dict[str, Any]] = []
    for j, (a, b) in enumerate(zip(starts, ends, strict=True)):
        stop = int(starts[j + 1]) if j + 1 < len(starts) else len(err)
        after = err[b + 1:stop]
        within = np.flatnonzero(after < 5.0)
        passed = np.flatnonzero(quiet[b + 1:stop])
        out.append({"start": int(a), "end": int(b), "samples": int(saturated[a:b + 1].sum()),
                    "first_quiet_s": float(passed[0]) / RATE if passed.size else None,
                    "first_quiet_force_deg": float(force_off_deg[b + 1 + passed[0]])
                    if passed.size else None,
                    "first_within_5deg_s": float(within[0]) / RATE if within.size else None,
                    "until_s": after.size / RATE, "next_burst": j + 1 < len(starts),
                    "error_2s_after_deg": float(after[2 * RATE - 1]) if after.size >= 2 * RATE
                    else None})
    return out


def translation(est: np.ndarray, true: np.ndarray, q_est: np.ndarray, q_true: np.ndarray,
                t_s: np.ndarray, phases: tuple[Any, ...], height_m: float) -> dict[str, Any]:
    """Root translation against the truth's (``t_s``: seconds from the take's start, which the
    phases use): horizontal drift per metre walked (both from the first scored sample), and per
    phase the pelvis height error and each foot's lowest point, estimated (our pose, our root)
    against true (the true pose on the true root, through our body model), both as changes from
    the phase's first sample."""
    model = BodyModel.from_height(height_m)
    d_est, d_true = est - est[0], true - true[0]
    # the distance walked along the truth's path at 4 Hz (the pelvis' sway and the optical
    # solve's jitter are not distance walked)
    step = RATE // 4
    path = np.linalg.norm(np.diff(true[::step, :2], axis=0), axis=1)
    walked = np.interp(np.arange(len(true)), np.arange(0, len(true), step),
                       np.concatenate([[0.0], np.cumsum(path)]))
    err_xy = np.linalg.norm(d_est[:, :2] - d_true[:, :2], axis=1)
    # the contact points in the earth frame, (T, 4, 3): our pose on our root, the truth's on its
    pts_est = contact_points(q_est, model) + est[:, None, :]
    pts_true = contact_points(q_true, model) + true[:, None, :]
    # each foot's lowest point, (T, 2)
    feet = [p[:, :, 2].reshape(-1, 2, 2).min(axis=2) for p in (pts_est, pts_true)]
    out: dict[str, Any] = {"walked_m": float(walked[-1]),
                           "drift_m": float(err_xy[-1]),
                           "drift_pct": float(100 * err_xy[-1] / max(walked[-1], 1e-9))}
    far = walked > 1.0
    out["worst_drift_pct"] = float(100 * (err_xy[far] / walked[far]).max()) if far.any() else None
    print(f"\nroot translation (subject {height_m:.2f} m): walked {walked[-1]:.2f} m, "
          f"horizontal drift {err_xy[-1]:.3f} m = {out['drift_pct']:.2f} % "
          f"(worst {out['worst_drift_pct'] or 0:.2f} % past the first metre; target ≤ 2 %: "
          f"{'met' if out['drift_pct'] <= 2.0 else 'MISSED'})")
    # the rule alone, on the truth's own rotations: what the placement costs without any
    # fusion error (the body model, the contact points, the take's own feet)
    rule = root_trajectory(q_true, model)
    d_rule = rule - rule[0]
    out["rule_on_truth_drift_pct"] = float(
        100 * np.linalg.norm(d_rule[-1, :2] - d_true[-1, :2]) / max(walked[-1], 1e-9))
    print(f"  the rule alone on the truth's rotations: drift "
          f"{out['rule_on_truth_drift_pct']:.2f} %")
    # how the truth's feet land: where the lowest contact point passes to the other foot, that
    # point's speed over the sample before (a foot that lands at rest: a few cm/s)
    lowest = np.argmin(pts_true[:, :, 2], axis=1)
    lands = np.flatnonzero(lowest[1:] // 2 != lowest[:-1] // 2) + 1
    lands = lands[np.isclose(t_s[lands] - t_s[lands - 1], 1.0 / RATE)]
    if lands.size:
        v = (pts_true[lands, lowest[lands]] - pts_true[lands - 1, lowest[lands]]) * RATE
        horiz, down = np.linalg.norm(v[:, :2], axis=1), -v[:, 2]
        out["landing_speed_m_s"] = {"n": int(lands.size), "horizontal_median": float(np.median(horiz)),
                                    "horizontal_max": float(horiz.max()),
                                    "down_median": float(np.median(down)),
                                    "down_max": float(down.max())}
        print(f"  the truth's feet: {lands.size} hand-overs of the lowest point to the other "
              f"foot, the landing point's speed the sample before: horizontal median "
              f"{np.median(horiz):.2f} m/s (max {horiz.max():.2f}), down median "
              f"{np.median(down):.2f} m/s (max {down.max():.2f})")
    # the rule's pelvis acceleration (what the daemon takes off every accelerometer) against
    # the truth's, over consecutive samples: the rule's corners, and the truth's own pelvis
    even = np.isclose(np.diff(t_s), 1.0 / RATE)
    run3 = np.flatnonzero(even[:-1] & even[1:])  # the first of three consecutive samples

    def second_difference(x: np.ndarray) -> np.ndarray:
        return np.asarray((x[run3 + 2] - 2 * x[run3 + 1] + x[run3]) * RATE ** 2)

    a_true, a_rule = second_difference(true), second_difference(rule)
    n_true = np.linalg.norm(a_true, axis=1)
    out["rule_pelvis_acc_median_err_m_s2"] = float(np.median(np.linalg.norm(a_rule - a_true,
                                                                             axis=1)))
    out["pelvis_acc_median_m_s2"] = float(np.median(n_true))
    print(f"  its pelvis acceleration off the truth's by a median "
          f"{out['rule_pelvis_acc_median_err_m_s2']:.2f} m/s² (taking nothing off: "
          f"{out['pelvis_acc_median_m_s2']:.2f}); the truth's pelvis: "
          f"{int((n_true > 5 * GRAVITY_M_S2).sum())} of {n_true.size} samples above 5 g, peak "
          f"{n_true.max() / GRAVITY_M_S2:.1f} g")
    for phase, a, b in phases:
        w = (t_s >= a) & (t_s < b)
        if not w.any():
            continue
        # heights as changes from the phase's first sample: where a take's skeleton puts its
        # hip joint is not our pelvis, and a recorded take starts after a blend
        k = int(np.flatnonzero(w)[0])
        err_z = (est[w, 2] - est[k, 2]) - (true[w, 2] - true[k, 2])
        z = float(np.sqrt(np.mean(err_z ** 2)))
        zmax = float(np.abs(err_z).max())
        foot = float(np.abs((feet[0][w] - feet[0][k]) - (feet[1][w] - feet[1][k])).max())
        # the rule alone on the true rotations, and the truth's own lowest foot point through
        # our body model: what of the height error no fusion could remove
        rule_z = (rule[w, 2] - rule[k, 2]) - (true[w, 2] - true[k, 2])
        low_true = feet[1][w].min(axis=1) - feet[1][k].min()
        out[phase] = {"pelvis_height_rmse_m": z, "pelvis_height_max_m": zmax,
                      "foot_height_max_err_m": foot,
                      "rule_on_truth_height_rmse_m": float(np.sqrt(np.mean(rule_z ** 2))),
                      "rule_on_truth_height_max_m": float(np.abs(rule_z).max()),
                      "truth_lowest_point_m": [float(low_true.min()), float(low_true.max())]}
        print(f"  {phase:9s} pelvis height error RMSE {100 * z:.1f} cm, max {100 * zmax:.1f} cm "
              f"(target ≤ 3 cm); feet's height error max {100 * foot:.1f} cm (target ≤ 2 cm)")
        print(f"  {'':9s} the rule alone on the truth's rotations: RMSE "
              f"{100 * out[phase]['rule_on_truth_height_rmse_m']:.1f} cm, max "
              f"{100 * out[phase]['rule_on_truth_height_max_m']:.1f} cm; the truth's lowest "
              f"foot point (our body model on its pose and root) from {100 * low_true.min():+.1f} "
              f"to {100 * low_true.max():+.1f} cm")
    return out


if __name__ == "__main__":
    main()
