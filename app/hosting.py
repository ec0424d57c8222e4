"""``suitlink host``, ``suitlink listen`` and ``suitlink demo``: the daemon from the command line."""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType

import numpy as np

from .emulator.faults import FaultError, FaultPlan
from .emulator.motion import MotionError
from .emulator.router import Router, RouterConfig
from .emulator.runner import motion_source, serve
from .fusion.euler import quat_to_euler
from .fusion.skeleton import SEGMENTS
from .host.daemon import Daemon, DaemonConfig
from .host.listen import Listener
from .host.outputs import parse_address
from .protocol.catalogue import OutputMode
from .transport import LinkError, PtyEndpoint

__all__ = ["run_demo", "run_host", "run_listen"]

NATIVE_PORT = 9750
MODES = {"raw": OutputMode.RAW, "orientation": OutputMode.ORIENTATION}


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def _addresses(values: list[str] | None, default_port: int) -> tuple[tuple[str, int], ...]:
    return tuple(parse_address(v, default_port) for v in values or [])


def run_host(url: str, udp: list[str] | None, udp_rate: float, rate: int, mode: str,
             duration: float | None, stats_json: Path | None, status_every: float,
             record: Path | None = None, bvh_fps: float = 24.0, vmc: list[str] | None = None,
             mxtp: list[str] | None = None, capture: Path | None = None,
             euler_csv: Path | None = None) -> int:
    try:
        config = DaemonConfig(url, rate_hz=rate, output_mode=MODES[mode],
                              udp=_addresses(udp, NATIVE_PORT), udp_rate_hz=udp_rate,
                              vmc=_addresses(vmc, 39539), mxtp=_addresses(mxtp, 9763),
                              record_bvh=record, bvh_fps=bvh_fps, capture=capture,
                              euler_csv=euler_csv)
        daemon = Daemon(config)
    except ValueError as e:
        print(f"suitlink host: {e}", file=sys.stderr)
        return 2
    stop = _stop_on_signals()
    start = time.monotonic()
    next_status = status_every
    try:
        while not stop.is_set():
            now = time.monotonic() - start
            if duration is not None and now >= duration:
                break
            daemon.step(now)
            if status_every and now >= next_status:
                next_status += status_every
                st = daemon.status()
                print(f"{now:7.1f}s {st['state']:<11} frames {st['frames']} poses {st['poses']} "
                      f"lost {st['decoder']['seq_lost']} reconnects {st['connects'] - 1} "
                      f"latency {st['latency']}", file=sys.stderr, flush=True)
    finally:
        status = daemon.status()
        daemon.close()
    if stats_json is not None:
        stats_json.write_text(json.dumps(status, indent=1))
    print(json.dumps(status), flush=True)
    return 0


def run_listen(address: str, duration: float | None, as_json: bool, fmt: str = "native") -> int:
    try:
        host, port = parse_address(address, {"native": NATIVE_PORT, "vmc": 39539,
                                             "mxtp": 9763}[fmt])
        listener = Listener(host, port, fmt)
    except (ValueError, OSError) as e:
        print(f"suitlink listen: {e}", file=sys.stderr)
        return 2
    print(f"listening: {listener.address[0]}:{listener.address[1]}", flush=True)
    stop = _stop_on_signals()
    start = time.monotonic()
    next_print = 1.0
    while not stop.is_set():
        now = time.monotonic() - start
        if duration is not None and now >= duration:
            break
        listener.poll(0.05)
        if not as_json and now >= next_print:
            next_print += 1.0
            s = listener.stats.summary()
            print(f"{now:6.1f}s received {s['received']} lost {s['lost']} invalid {s['invalid']} "
                  f"rate {s['rate_hz']} Hz latency p50 {s['latency_p50_us']} µs", flush=True)
    listener.close()
    print(json.dumps(listener.stats.summary()), flush=True)
    return 0


def _angles(q_local: np.ndarray) -> str:
    """A few joint angles for the live view, degrees."""
    e = np.degrees(quat_to_euler(q_local))
    parts = []
    for name, seg in (("L knee", "LeftLowerLeg"), ("R knee", "RightLowerLeg"),
                      ("L elbow", "LeftForeArm"), ("R elbow", "RightForeArm")):
        parts.append(f"{name} {abs(e[SEGMENTS.index(seg), 1]):5.1f}")
    return "  ".join(parts)


def run_demo(motion: str, duration: float | None, faults: str, rate: int) -> int:
    """The emulator on a real pty, the daemon reading it, UDP to a listener: all in one."""
    try:
        source = motion_source(motion)
        plan = FaultPlan.parse(faults) if faults else FaultPlan()
        router = Router(source, RouterConfig(rate_hz=rate), plan)
        endpoint = PtyEndpoint()
        listener = Listener("127.0.0.1", 0)
    except (MotionError, FaultError, LinkError, OSError, ValueError) as e:
        print(f"suitlink demo: {e}", file=sys.stderr)
        return 2
    stop = _stop_on_signals()
    emu = threading.Thread(target=serve, args=(router, endpoint), kwargs={"stop": stop},
                           name="emulator", daemon=True)
    emu.start()
    daemon = Daemon(DaemonConfig(endpoint.path, rate_hz=rate, udp=(listener.address,)))
    print(f"emulated router on {endpoint.path} ({motion}, {rate} Hz); daemon reading it; "
          f"native UDP to {listener.address[0]}:{listener.address[1]}", flush=True)
    start = time.monotonic()
    next_view = 1.0
    try:
        while not stop.is_set():
            now = time.monotonic() - start
            if duration is not None and now >= duration:
                break
            daemon.step(now, read_timeout_s=0.002)
            listener.poll()
            if now >= next_view:
                next_view += 1.0
                st = daemon.status()
                ls = listener.stats.summary()
                pose = daemon.last_pose
                sensors = int(pose.present.sum()) if pose is not None else 0
                view = _angles(pose.q_local) if pose is not None else ""
                p50 = ls["latency_p50_us"]
                lat = f"{p50 / 1000:.2f} ms" if isinstance(p50, float) else "-"
                cal = "calibrated" if st["calibrated"] else "N-pose…"
                print(f"{now:5.1f}s {st['state']:<10} {cal:<10} sensors {sensors}/17  "
                      f"frames {st['frames']}  UDP {ls['received']} (lost {ls['lost']}, "
                      f"latency {lat})  {view}", flush=True)
    finally:
        stop.set()
        emu.join(timeout=5)
        status = daemon.status()
        daemon.close()
        endpoint.close()
        summary = listener.stats.summary()
        listener.close()
    print(json.dumps({"daemon": status, "udp": summary}), flush=True)
    return 0 if status["poses"] > 0 else 1


def run_replay(path: Path, udp: list[str] | None, vmc: list[str] | None, mxtp: list[str] | None,
               udp_rate: float, record: Path | None, bvh_fps: float,
               euler_csv: Path | None) -> int:
    """A capture through the same pipeline and outputs, as fast as it goes."""
    from .host.bvh_recorder import BvhRecorder
    from .host.capture import CaptureError, replay
    from .host.euler_csv import EulerCsv
    from .host.outputs import UdpOutput
    from .host.pipeline import Pipeline, Pose

    try:
        pipeline = Pipeline()
        outputs = [UdpOutput(list(_addresses(d, port)), udp_rate, fmt, pipeline.model)
                   for fmt, d, port in (("native", udp, NATIVE_PORT), ("vmc", vmc, 39539),
                                        ("mxtp", mxtp, 9763)) if d]
        recorder = BvhRecorder(record, pipeline.model, bvh_fps) if record else None
        euler = EulerCsv(euler_csv) if euler_csv else None
    except ValueError as e:
        print(f"suitlink replay: {e}", file=sys.stderr)
        return 2

    def on_pose(pose: Pose) -> None:
        t = pose.device_time_us / 1e6
        for o in outputs:
            o.offer(pose, t, time.time_ns() // 1000)
        if recorder is not None and pose.calibrated:
            recorder.offer(pose)
        if euler is not None:
            euler.write(pose)

    try:
        report = replay(path, pipeline, on_pose)
    except CaptureError as e:
        print(f"suitlink replay: {e}", file=sys.stderr)
        return 2
    finally:
        for sink in (recorder, euler, *outputs):
            if sink is not None:
                sink.close()
    print(json.dumps({"chunks": report.chunks, "frames": report.frames, "poses": report.poses,
                      "truncated": report.truncated, "decoder": report.decoder,
                      "bvh_frames": recorder.frames if recorder else None}), flush=True)
    return 0
