"""``suitlink host``, ``suitlink listen`` and ``suitlink demo``: the daemon from the command line."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import numpy as np

from .emulator.faults import FaultError, FaultPlan
from .emulator.motion import MotionError
from .emulator.router import Router, RouterConfig
from .emulator.runner import motion_source, serve
from .fusion.euler import quat_to_euler
from .fusion.skeleton import SEGMENTS
from .host.config import ConfigError, load_config
from .host.daemon import Daemon, DaemonConfig
from .host.listen import Listener
from .host.outputs import FORMATS, make_outputs, parse_address
from .host.status import status_line
from .host.web import WEB_TOKEN_ENV
from .protocol.catalogue import OutputMode
from .transport import LinkError, PtyEndpoint

if TYPE_CHECKING:
    from .host.dispatch import Listener as PoseListener
    from .host.floor import Floor
    from .host.studio import Studio

__all__ = ["run_demo", "run_host", "run_listen", "run_replay"]

NATIVE_PORT, VMC_PORT, MXTP_PORT = (FORMATS[f][1] for f in ("native", "vmc", "mxtp"))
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


_HOST_DEFAULTS: dict[str, Any] = {
    "udp": [], "vmc": [], "mxtp": [], "udp_rate": 60.0, "rate": 100, "mode": "raw",
    "record": None, "bvh_fps": None, "bvh_names": "xsens", "capture": None, "euler_csv": None,
    "poses": None, "control": None, "vmc_rest": "npose", "calibration": None,
    "calibrate": None, "web": None, "record_dir": ".", "lsl": None, "actor": "suit",
    "actor_id": 0,
    "duration": None, "stats_json": None, "status_every": 5.0, "url": None, "height": 1.75,
}


def host_settings(args: argparse.Namespace) -> dict[str, Any]:
    """Defaults, then the config file, then the command line."""
    settings = dict(_HOST_DEFAULTS)
    if args.config is not None:
        settings.update(load_config(args.config))
    for key in _HOST_DEFAULTS:
        value = getattr(args, key, None)
        if value is not None:
            settings[key] = value
    if not settings["url"]:
        raise ConfigError("no router link: give URL on the command line or url in --config")
    return settings


def _path(v: object) -> Path | None:
    return Path(str(v)) if v is not None else None


def _daemon_config(s: dict[str, Any]) -> DaemonConfig:
    return DaemonConfig(
        str(s["url"]), rate_hz=int(s["rate"]), output_mode=MODES[s["mode"]],
        udp=_addresses(s["udp"], NATIVE_PORT), vmc=_addresses(s["vmc"], VMC_PORT),
        mxtp=_addresses(s["mxtp"], MXTP_PORT), udp_rate_hz=float(s["udp_rate"]),
        vmc_rest=str(s["vmc_rest"]),
        record_bvh=_path(s["record"]),
        bvh_fps=None if s["bvh_fps"] is None else float(s["bvh_fps"]),
        bvh_names=str(s["bvh_names"]), capture=_path(s["capture"]),
        euler_csv=_path(s["euler_csv"]), poses=_path(s["poses"]), control=_control(s["control"]),
        height_m=float(s["height"]), calibration_file=_calibration_file(s["calibration"]),
        start_calibration=s["calibrate"], web=_web(s["web"]),
        web_token=os.environ.get(WEB_TOKEN_ENV) or None,
        record_dir=Path(str(s["record_dir"])),
        lsl_actor=None if s["lsl"] is None else (s["lsl"] or str(s["actor"])),
        actor=str(s["actor"]), actor_id=_actor_id(s["actor_id"]))


def _actor_id(value: object) -> int:
    if not isinstance(value, int) or not 0 <= value <= 255:
        raise ValueError(f"actor_id {value!r}: must be 0..255")
    return value


def _web(text: str | None) -> tuple[str, int] | None:
    if not text or text == "none":
        return None
    return parse_address(text, 8751, allow_zero=True)


def _calibration_file(value: str | None) -> Path | None:
    """The calibration file: the default path unless told otherwise, none for no file."""
    from .formats.calfile import default_path

    if value is None:
        return default_path()
    return None if value == "none" else Path(value)


def _control(text: str | None) -> tuple[str, int] | str | None:
    if not text:
        return None
    if text.startswith("unix:"):
        if len(text) == 5:
            raise ValueError("control unix: needs a path (unix:/run/user/UID/suitlink.sock)")
        return text[5:]
    return parse_address(text, 9751, allow_zero=True)


def run_host(args: argparse.Namespace) -> int:
    from .host.lsl import LslUnavailable

    try:
        settings = host_settings(args)
        daemon = Daemon(_daemon_config(settings))
    except (ValueError, OSError, LslUnavailable) as e:
        print(f"suitlink host: {e}", file=sys.stderr)
        return 2
    stop = _stop_on_signals()
    reload = threading.Event()
    signal.signal(signal.SIGHUP, lambda signum, frame: reload.set())
    if daemon.control is not None:
        print(f"control: {daemon.control.address_text}", file=sys.stderr, flush=True)
        if daemon.control.token_file is not None:
            print(f"control token: {daemon.control.token_file}", file=sys.stderr, flush=True)
    if daemon.web is not None:
        print(f"live view: {daemon.web.url}", file=sys.stderr, flush=True)
    duration, status_every = settings["duration"], float(settings["status_every"])
    start = time.monotonic()
    next_status = status_every
    try:
        while not stop.is_set():
            now = time.monotonic() - start
            if duration is not None and now >= duration:
                break
            if reload.is_set():
                reload.clear()
                _reload_outputs(daemon, args)
            daemon.step(now)
            if status_every and now >= next_status:
                next_status += status_every
                daemon.check_health(now)
                print(status_line(now, daemon.status()), file=sys.stderr, flush=True)
    finally:
        daemon.check_health(time.monotonic() - start)
        status = daemon.status()
        daemon.close()
    if settings["stats_json"] is not None:
        try:
            Path(settings["stats_json"]).write_text(json.dumps(status, indent=1))
        except OSError as e:
            print(json.dumps(status), flush=True)
            print(f"suitlink host: --stats-json {settings['stats_json']}: {e}", file=sys.stderr)
            return 2
    print(json.dumps(status), flush=True)
    if status["connects"] == 0:
        print(f"suitlink host: the router link never opened: {status['link_error']}",
              file=sys.stderr)
        return 1
    return 0


def _reload_outputs(daemon: Daemon, args: argparse.Namespace) -> None:
    """SIGHUP: read the config file again and replace the UDP outputs; keep everything else."""
    try:
        cfg = _daemon_config(host_settings(args))
    except (ValueError, OSError) as e:
        daemon.errors.append(f"reload refused: {e}")
        print(f"suitlink host: reload refused: {e}", file=sys.stderr, flush=True)
        return
    daemon.replace_outputs(cfg)
    print("suitlink host: outputs reloaded", file=sys.stderr, flush=True)


def run_listen(address: str, duration: float | None, as_json: bool, fmt: str = "native") -> int:
    try:
        host, port = parse_address(address, FORMATS[fmt][1], allow_zero=True)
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


def run_demo(motion: str, duration: float | None, faults: str, rate: int,
             web: str | None = "127.0.0.1:0", suits: int = 1) -> int:
    """The emulator on a real pty, the daemon reading it, UDP to a listener: all in one."""
    if suits > 1:
        return _run_demo_studio(motion, duration, faults, rate, web, suits)
    try:
        (router,), (endpoint,) = _emulated(motion, faults, rate, 1)
        listener = Listener("127.0.0.1", 0)
        web_address = _web(web)
    except (MotionError, FaultError, LinkError, OSError, ValueError) as e:
        print(f"suitlink demo: {e}", file=sys.stderr)
        return 2
    stop = _stop_on_signals()
    (emu,) = _serve_all([router], [endpoint], stop)
    try:
        daemon = Daemon(DaemonConfig(endpoint.path, rate_hz=rate, udp=(listener.address,),
                                     web=web_address))
    except OSError as e:
        stop.set()
        print(f"suitlink demo: {e}", file=sys.stderr)
        return 2
    print(f"emulated router on {endpoint.path} ({motion}, {rate} Hz); daemon reading it; "
          f"native UDP to {listener.address[0]}:{listener.address[1]}", flush=True)
    if daemon.web is not None:
        print(f"live view: {daemon.web.url}", flush=True)
        router.truth_tap = daemon.web_listener.on_truth if daemon.web_listener else None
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
               udp_rate: float, record: Path | None, bvh_fps: float | None,
               euler_csv: Path | None, poses: Path | None = None,
               height_m: float = 1.75, bvh_names: str = "xsens") -> int:
    """A capture through the same reader logic, pipeline and listeners, as fast as it goes."""
    from .formats.capture import CaptureError
    from .fusion.skeleton import BodyModel
    from .host.bvh_recorder import BvhRecorder
    from .host.euler_csv import EulerCsv
    from .host.poses import PoseTake
    from .host.replay import replay

    listeners: list[PoseListener] = []
    try:
        model = BodyModel.from_height(height_m)
        listeners += make_outputs({"native": _addresses(udp, NATIVE_PORT),
                                   "vmc": _addresses(vmc, VMC_PORT),
                                   "mxtp": _addresses(mxtp, MXTP_PORT)}, udp_rate, model)
        recorder = BvhRecorder(record, model, bvh_fps, bvh_names) if record else None
        if recorder is not None:
            listeners.append(recorder)
        if euler_csv:
            listeners.append(EulerCsv(euler_csv))
        if poses:
            listeners.append(PoseTake(poses, height_m))
    except (ValueError, OSError) as e:
        for x in listeners:
            x.close()
        print(f"suitlink replay: {e}", file=sys.stderr)
        return 2
    try:
        report = replay(path, listeners=listeners, height_m=height_m)
    except CaptureError as e:
        print(f"suitlink replay: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"chunks": report.chunks, "frames": report.frames, "poses": report.poses,
                      "truncated": report.truncated, "decoder": report.decoder,
                      "bvh_frames": recorder.frames if recorder else None,
                      "detached": list(report.detached)}), flush=True)
    return 1 if report.detached else 0


def run_reprocess(capture: Path, out: Path, height_m: float, bvh_names: str,
                  recalibrate: bool = True, skeleton_pass: bool = False,
                  save_calibration: Path | None = None,
                  calibration_file: Path | None = None) -> int:
    from .formats.capture import CaptureError
    from .host.reprocess import ReprocessError, reprocess

    try:
        r = reprocess(capture, out, height_m, bvh_names, recalibrate, skeleton_pass,
                      save_calibration, calibration_file)
    except (CaptureError, ReprocessError, OSError) as e:
        print(f"suitlink reprocess: {e}", file=sys.stderr)
        return 2
    sensors = None if r.sensors is None else {
        "magnetometers": sum(c is not None for c in r.sensors.mag),
        "accelerometers_from_file": sum(c is not None for c in r.sensors.acc),
        "kept": r.sensors.kept}
    print(json.dumps({"frames": r.frames, "poses": r.poses, "calibrations": r.calibrations,
                      "rate_hz": r.rate_hz, "recalibrated": sensors, "output": str(out)}),
          flush=True)
    return 0 if r.poses else 1


def run_conformance_cli(url: str, json_path: Path | None, stream_s: float) -> int:
    from .host.conformance import run_conformance
    from .transport import open_link

    try:
        link = open_link(url)
    except LinkError as e:
        print(f"suitlink conformance: {e}", file=sys.stderr)
        return 2
    try:
        report = run_conformance(link, stream_s=stream_s)
    except LinkError as e:
        print(f"suitlink conformance: the link failed during the checks: {e}", file=sys.stderr)
        return 1
    finally:
        link.close()
    print(report.text(), flush=True)
    if json_path is not None:
        json_path.write_text(json.dumps(report.as_dict(), indent=1))
    return 0 if report.passed else 1


def run_studio(path: Path, duration: float | None, stats_json: Path | None,
               run_dir: Path | None) -> int:
    """Supervise one daemon per suit until the duration, SIGINT or SIGTERM."""
    import tempfile

    from .host.studio import Studio, StudioError, load_studio

    try:
        studio_cfg, suits = load_studio(path)
    except StudioError as e:
        print(f"suitlink studio: {e}", file=sys.stderr)
        return 2
    folder = run_dir or Path(tempfile.mkdtemp(prefix="suitlink-studio-"))
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    start = time.monotonic()
    studio = Studio(suits, folder, clock=lambda: time.monotonic() - start)
    status_every = float(studio_cfg.get("status_every", 5.0))
    print(f"studio: {len(suits)} suits ({', '.join(s.actor for s in suits)}); daemons' "
          f"configs, logs and control sockets in {folder}", flush=True)
    stop = _stop_on_signals()
    try:
        floor = _open_floor(studio, studio_cfg.get("web"))
    except (OSError, ValueError) as e:
        print(f"suitlink studio: the floor's live view: {e}", file=sys.stderr)
        return 2
    try:
        final = _supervise(studio, stop, start, duration, status_every, lambda: stop.wait(0.1))
    finally:
        studio.stop()
        floor_stats = floor.stats() if floor is not None else None
        if floor is not None:
            floor.close()
    report = {"suits": final, "floor": floor_stats}
    print(json.dumps(report, default=str), flush=True)
    if stats_json is not None:
        stats_json.write_text(json.dumps(report, indent=1, default=str))
    return 0


def _open_floor(studio: Studio, web: str | None) -> Floor | None:
    """Every actor on one page, when the studio has a ``web`` address; says where."""
    address = _web(web)
    if address is None:
        return None
    floor = studio.floor(*address)
    print(f"live view: {floor.url}", flush=True)
    return floor


def _emulated(motion: str, faults: str, rate: int, n: int) \
        -> tuple[list[Router], list[PtyEndpoint]]:
    """N emulated routers, each on its own pty with its own serial and seed (the faults on
    the first)."""
    source = motion_source(motion)
    plan = FaultPlan.parse(faults) if faults else FaultPlan()
    routers = [Router(source, RouterConfig(rate_hz=rate, seed=k, serial=0x5117 + k),
                      plan if k == 0 else FaultPlan()) for k in range(n)]
    return routers, [PtyEndpoint() for _ in range(n)]


def _serve_all(routers: list[Router], endpoints: list[PtyEndpoint],
               stop: threading.Event) -> list[threading.Thread]:
    """Each router served on its endpoint by a thread of its own, until ``stop``."""
    threads = [threading.Thread(target=serve, args=(r, ep), kwargs={"stop": stop},
                                name=f"emulator {k}", daemon=True)
               for k, (r, ep) in enumerate(zip(routers, endpoints, strict=True))]
    for t in threads:
        t.start()
    return threads


def _run_demo_studio(motion: str, duration: float | None, faults: str, rate: int,
                     web: str | None, n: int) -> int:
    """``demo --suits N``: N emulated routers (threads here, each on its own pty, its own serial
    and seed), one daemon process per suit under the studio's supervisor, every suit's native
    datagrams to one listener (the actor id tells them apart)."""
    import tempfile

    from .host.floor import SPACING_M
    from .host.studio import Studio, Suit

    try:
        routers, endpoints = _emulated(motion, faults, rate, n)
        listener = Listener("127.0.0.1", 0)
        web_address = _web(web)
    except (MotionError, FaultError, LinkError, OSError, ValueError) as e:
        print(f"suitlink demo: {e}", file=sys.stderr)
        return 2
    stop = _stop_on_signals()
    threads = _serve_all(routers, endpoints, stop)
    folder = Path(tempfile.mkdtemp(prefix="suitlink-demo-"))
    suits = []
    for k, ep in enumerate(endpoints):
        settings: dict[str, Any] = {
            "url": ep.path, "rate": rate, "calibration": "none", "actor": f"actor{k + 1}",
            "actor_id": k + 1, "udp": [f"{listener.address[0]}:{listener.address[1]}"],
            "record_dir": str(folder / f"actor{k + 1}")}
        if web_address is not None:
            settings["web"] = "127.0.0.1:0"  # the floor relays it
        suits.append(Suit(f"actor{k + 1}", k + 1, settings, floor=(SPACING_M * k, 0.0)))
    start = time.monotonic()
    studio = Studio(suits, folder, clock=lambda: time.monotonic() - start)
    print(f"{n} emulated routers ({motion}, {rate} Hz) on "
          f"{', '.join(ep.path for ep in endpoints)}; a daemon per suit (logs in {folder}); "
          f"native UDP to {listener.address[0]}:{listener.address[1]}", flush=True)
    try:
        floor = _open_floor(studio, web)
    except (OSError, ValueError) as e:
        print(f"suitlink demo: the floor's live view: {e}", file=sys.stderr)
        floor = None
    try:
        final = _supervise(studio, stop, start, duration, 1.0, lambda: listener.poll(0.05))
    finally:
        studio.stop()
        if floor is not None:
            floor.close()
        stop.set()
        for t in threads:
            t.join(timeout=5)
        for ep in endpoints:
            ep.close()
        udp = listener.stats.summary()
        listener.close()
    print(json.dumps({"suits": final, "udp": udp}, default=str), flush=True)
    return 0 if all((e.get("status") or {}).get("poses", 0) > 0 for e in final.values()) else 1


def _supervise(studio: Studio, stop: threading.Event, start: float, duration: float | None,
               status_every: float, wait: Callable[[], object]) -> dict[str, Any]:
    """The studio's loop (``suitlink studio``, ``demo --suits``): start and restart daemons,
    a status line per actor every ``status_every`` s, ``wait`` between turns; returns the
    final status of every suit."""
    from .host.studio import status_line

    next_status = status_every
    while not stop.is_set():
        now = time.monotonic() - start
        if duration is not None and now >= duration:
            break
        for line in studio.poll():
            print(f"{now:6.1f}s {line}", file=sys.stderr, flush=True)
        if status_every and now >= next_status:
            next_status += status_every
            for actor, entry in studio.ask_status(0.5).items():
                print(f"{now:6.1f}s {status_line(actor, entry)}", flush=True)
        wait()
    return studio.ask_status()
