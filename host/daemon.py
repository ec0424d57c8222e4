"""The daemon: a reader, the pipeline, a dispatcher of listeners — composed, and kept running.

* the **reader** (:mod:`.reader`) brings session events: a live link (opened by URL, reopened
  with a backoff, one HostSession per connection, counters that survive reconnects) or a capture
  file read back through the same session logic, which makes replay the live path by
  construction;
* the **pipeline** (:mod:`.pipeline`) fuses each stream frame and makes a pose; it is the
  validation boundary, so nothing non-finite reaches a listener;
* the **dispatcher** (:mod:`.dispatch`) offers each pose to every listener (UDP outputs, BVH,
  Euler CSV, callbacks) and detaches one that fails;
* the control language (:mod:`.commands`), the control server (:mod:`.control`) and the status
  and metrics (:mod:`.status`) live in their own modules; this one only wires them together.

The clock and the link factory are injected, so tests run it against the emulator in simulated
time. Nothing that arrives from the device or a client, and nothing a listener does, can make
:meth:`Daemon.step` raise.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..formats.calfile import CalibrationFileError, load_stored, save_calibrations
from ..formats.capture import CONFIG, CaptureError, CaptureWriter
from ..fusion.ekf import GRAVITY_M_S2
from ..fusion.skeleton import SENSOR_NAMES, BodyModel
from ..protocol import OrientationFrame, RawFrame, encode
from ..protocol.catalogue import (
    Calibrate,
    CalibrationKind,
    CalibrationResult,
    OutputMode,
    SensorStatusBits,
    Status,
)
from ..protocol.host_session import (
    Configured,
    Connected,
    DeviceRebooted,
    HostConfig,
    HostEvent,
    HostSession,
    HostState,
    Notice,
    StreamFrame,
)
from ..transport import Link, open_link
from . import commands
from .bvh_recorder import BvhRecorder
from .commands import RECORDINGS
from .control import ControlServer
from .dispatch import Callback, Dispatcher, Listener
from .euler_csv import EulerCsv
from .outputs import UdpOutput, make_outputs
from .pipeline import DeviceInfoError, Pipeline, Pose
from .poses import PoseTake
from .reader import CaptureReader, LinkDown, LinkOpened, LinkReader
from .status import Health, prometheus
from .web import WebHub, WebListener, WebServer, new_token

__all__ = ["Daemon", "DaemonConfig", "DaemonStats"]


@dataclass(frozen=True)
class DaemonConfig:
    url: str
    rate_hz: int = 100
    output_mode: OutputMode = OutputMode.RAW
    udp: tuple[tuple[str, int], ...] = ()
    udp_rate_hz: float = 60.0
    vmc: tuple[tuple[str, int], ...] = ()
    vmc_rest: str = "npose"  #: the VMC avatar's rest pose: npose, or tpose (VRM)
    mxtp: tuple[tuple[str, int], ...] = ()
    backoff_min_s: float = 0.05
    backoff_max_s: float = 1.0
    auto_calibrate_s: float = 1.5
    height_m: float = 1.75  #: the subject's height: the body model, BVH offsets, translation
    #: a guided calibration (npose or tpose, a 3 s countdown) as soon as a router streams,
    #: instead of the automatic one at the first still moment
    start_calibration: str | None = None
    record_bvh: Path | None = None
    bvh_fps: float | None = None  #: None: the device's sample rate
    bvh_names: str = "xsens"  #: joint-name preset (host/bvh_recorder.PRESETS)
    capture: Path | None = None
    euler_csv: Path | None = None
    poses: Path | None = None  #: the pose take file (.npz)
    record_dir: Path = Path(".")  #: where recordings started by a command go
    calibration_file: Path | None = None  #: sensor calibrations per router (formats/calfile)
    calibration_readonly: bool = False  #: read the calibration file, never write it (a replay)
    control: tuple[str, int] | str | None = None  #: (host, port), or a Unix socket path
    control_token_file: Path | None = None  #: where the TCP control token goes (default: runtime dir)
    control_max_clients: int = 16
    web: tuple[str, int] | None = None  #: the live view's address (host, port; port 0: any free)
    web_max_pose_hz: float = 120.0  #: poses a second to each page, at most
    web_token: str | None = None  #: the live view's token (None: a new one each run)
    lsl_actor: str | None = None  #: an LSL outlet (type MoCap) for this actor, or none
    actor: str = "suit"  #: who wears the suit: in the status, the metrics, recordings' names
    actor_id: int = 0  #: the studio's number for the actor, in native and MXTP datagrams
    max_backlog: int = 4  #: more stream frames than this in one read: pose only the newest
    link_options: dict[str, Any] = field(default_factory=dict)


@dataclass
class DaemonStats:
    """The daemon's own counters, over its whole life (reconnects included)."""

    connects: int = 0
    link_losses: int = 0
    open_failures: int = 0
    reboots_seen: int = 0
    frames: int = 0
    poses: int = 0
    latency_us: deque[float] = field(default_factory=lambda: deque(maxlen=4096))

    def latency_percentiles(self) -> dict[str, float]:
        if not self.latency_us:
            return {}
        a = np.array(self.latency_us)
        return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
                "max_us": float(a.max())}


Reader = LinkReader | CaptureReader


class Daemon:
    def __init__(self, config: DaemonConfig, *, clock: Callable[[], float] = time.monotonic,
                 wall_us: Callable[[], int] = lambda: time.time_ns() // 1000,
                 link_factory: Callable[..., Link] = open_link,
                 reader: Reader | None = None) -> None:
        self.config = config
        self.clock = clock
        self._origin = clock()  #: the daemon's clock at the caller's now = 0 (set each step)
        self.wall_us = wall_us
        self.stats = DaemonStats()
        self.errors: deque[str] = deque(maxlen=50)  #: the latest problems, for the status view
        self.pipeline = Pipeline(BodyModel.from_height(config.height_m),
                                 auto_calibrate_s=config.auto_calibrate_s)
        self.health = Health()
        self.calibration: dict[str, Any] = {}
        self.sensor_health: dict[int, dict[str, Any]] = {}  #: from the router's STATUS
        self.last_pose: Pose | None = None
        self.link_error: str | None = None  #: why the link is down, while it is
        #: the calibration file: its path, the router it was read for, what was loaded and saved
        self.calfile: dict[str, Any] = {
            "path": None if config.calibration_file is None else str(config.calibration_file),
            "serial": None, "loaded": 0, "loaded_acc": 0, "saved": 0, "saved_acc": 0,
            "error": None}
        self._cal_pending: set[int] = set()
        self._acc_pending: set[int] = set()
        self._start_calibration_asked = False
        self._cal_saved_at = -1e9
        listeners: list[Listener] = list(self._make_outputs(config))
        self.recorder = BvhRecorder(config.record_bvh, self.pipeline.model, config.bvh_fps,
                                    config.bvh_names) if config.record_bvh is not None else None
        if self.recorder is not None:
            listeners.append(self.recorder)
        if config.euler_csv is not None:
            listeners.append(EulerCsv(config.euler_csv))
        if config.poses is not None:
            listeners.append(PoseTake(config.poses, config.height_m))
        if config.lsl_actor is not None:
            from .lsl import LslOutlet  # pylsl is optional: only a daemon that asks imports it

            # the daemon's clock on its poses' scale (the caller's now), for LSL's offset
            listeners.append(LslOutlet(config.lsl_actor,
                                       clock=lambda: self.clock() - self._origin))
        self.dispatcher = Dispatcher(listeners)
        if reader is None:
            capture = CaptureWriter(config.capture) if config.capture is not None else None
            reader = LinkReader(
                config.url, HostConfig(rate_hz=config.rate_hz, output_mode=config.output_mode,
                                       stream_on_connect=True),
                link_factory=link_factory, link_options=config.link_options,
                backoff_min_s=config.backoff_min_s, backoff_max_s=config.backoff_max_s,
                capture=capture, on_problem=self.errors.append)
        self.reader: Reader = reader
        self.control = self._make_control(config)
        self.web: WebServer | None = None
        self.web_listener: WebListener | None = None
        self._web_status_at = -1e9
        if config.web is not None:
            hub = WebHub(config.web_token or new_token(), max_pose_hz=config.web_max_pose_hz)
            self.web = WebServer(hub, *config.web, clock=self.clock)
            self.web_listener = WebListener(hub, lambda: self.pipeline.model)
            self.dispatcher.add(self.web_listener)

    def _make_control(self, config: DaemonConfig) -> ControlServer | None:
        if config.control is None:
            return None
        return ControlServer(config.control, self.command, max_clients=config.control_max_clients,
                             token_file=config.control_token_file)

    # -- composition ------------------------------------------------------------------------------

    def _make_outputs(self, config: DaemonConfig) -> list[UdpOutput]:
        vmc = "vmc-tpose" if config.vmc_rest == "tpose" else "vmc"
        return make_outputs({"native": config.udp, vmc: config.vmc, "mxtp": config.mxtp},
                            config.udp_rate_hz, self.pipeline.model, config.actor_id)

    @property
    def outputs(self) -> list[UdpOutput]:
        return [x for x in self.dispatcher.listeners if isinstance(x, UdpOutput)]

    def replace_outputs(self, config: DaemonConfig) -> None:
        """New UDP outputs (SIGHUP); the link, the session and the pipeline go on."""
        new = self._make_outputs(config)
        for o in self.outputs:
            self.dispatcher.remove(o)
        for o in new:
            self.dispatcher.add(o)

    def add_listener(self, listener: Listener) -> None:
        self.dispatcher.add(listener)

    @property
    def on_pose(self) -> None:
        return None

    @on_pose.setter
    def on_pose(self, fn: Callable[[Pose], object]) -> None:
        """Shorthand: a function called with every pose, as one more listener."""
        self.dispatcher.add(Callback("on_pose", fn))

    @property
    def session(self) -> HostSession:
        return self.reader.session

    @property
    def link(self) -> Link | None:
        return self.reader.link if isinstance(self.reader, LinkReader) else None

    # -- the loop -------------------------------------------------------------------------------

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        start = self.clock()
        try:
            while not (stop is not None and stop.is_set()):
                now = self.clock() - start
                if duration_s is not None and now >= duration_s:
                    break
                self.step(now)
        finally:
            self.close()

    def step(self, now: float, read_timeout_s: float = 0.005) -> None:
        """One turn: control requests, one read from the reader, its events handled."""
        self.health.step(now)
        if self.control is not None:
            self.control.poll(now)
        if self.web is not None:
            self._poll_web(now)
        origin = self._origin = self.clock() - now  # the daemon's clock on the caller's scale
        events = self.reader.poll(now, read_timeout_s, clock=lambda: self.clock() - origin)
        if events:
            self.handle(events, now, self.clock())

    def handle(self, events: list[HostEvent], now: float, arrival: float) -> None:
        """One read's events. Bounded latency: when the CPU fell behind and a read brings a
        backlog, every frame is still fused (the filter needs every sample) but only the newest
        becomes a pose; the others are counted in ``poses_skipped``."""
        frames = [i for i, ev in enumerate(events) if isinstance(ev, StreamFrame)]
        pose_from = frames[-1] if len(frames) > self.config.max_backlog else -1
        for i, ev in enumerate(events):
            if isinstance(ev, StreamFrame):
                self._on_frame(ev, now, arrival, want_pose=i >= pose_from)
            else:
                self._on_event(ev, now)

    def _on_event(self, ev: HostEvent, now: float) -> None:
        if isinstance(ev, LinkOpened):
            self.stats.connects += 1
            self.link_error = None
            self.pipeline.restart()
        elif isinstance(ev, LinkDown):
            if ev.opening:
                self.stats.open_failures += 1
            else:
                self.stats.link_losses += 1
            self.link_error = ev.reason
            self.errors.append(f"{now:.2f}s {ev.reason}")
        elif isinstance(ev, (Connected, Configured)):
            try:
                self.pipeline.configure(ev.info)
            except DeviceInfoError as e:
                self.errors.append(f"{now:.2f}s {e}")
            else:
                self.dispatcher.configure(ev.info.rate_hz, now)
                self.dispatcher.device(ev.info.serial, ev.info.rate_hz, now)
                self._load_calibrations(ev.info.serial, now)
                if self.config.start_calibration and not self._start_calibration_asked:
                    self._start_calibration_asked = True
                    self.errors.append(f"{now:.2f}s " + self.pipeline.request_calibration(
                        self.config.start_calibration, 3.0))
        elif isinstance(ev, DeviceRebooted):
            self.stats.reboots_seen += 1
            self.pipeline.restart()
        elif isinstance(ev, Notice) and isinstance(ev.frame.message, Status):
            for rec in ev.frame.message.sensors:
                self.sensor_health[rec.sensor] = {
                    "battery_pct": rec.battery_pct, "rssi_dbm": rec.rssi_dbm,
                    "temperature_c": rec.temperature_cc / 100, "radio_lost": rec.radio_lost}
        elif isinstance(ev, Notice) and isinstance(ev.frame.message, CalibrationResult):
            r = ev.frame.message
            try:
                kind = CalibrationKind(r.kind).name.lower()
            except ValueError:
                kind = f"unknown kind {r.kind}"
            self.calibration = {"kind": kind, "ok_mask": r.ok_mask, "failed_mask": r.failed_mask,
                                "quality": r.quality, "state": "done"}

    def _on_frame(self, ev: StreamFrame, now: float, arrival: float, want_pose: bool) -> None:
        msg = ev.frame.message
        if not isinstance(msg, (RawFrame, OrientationFrame)):
            return
        self.stats.frames += 1
        pose = self.pipeline.push(msg, ev.frame.seq, ev.device_time_us, ev.host_time_s,
                                  arrival, want_pose=want_pose)
        pl = self.pipeline
        if pl.mag_accepted or pl.gyro_accepted or pl.acc_accepted or self._cal_pending or \
                self._acc_pending:
            self._save_calibrations(now)
        if pose is None:
            return
        self.stats.poses += 1
        self.last_pose = pose
        before = len(self.dispatcher.detached)
        if self.dispatcher.dispatch(pose, now, self.wall_us()):
            self.stats.latency_us.append((self.clock() - arrival) * 1e6)
        for d in self.dispatcher.detached[before:]:
            self.errors.append(f"{d.at_s:.2f}s {d.name} detached: {d.reason}")
            if self.recorder is not None and d.name == self.recorder.name:
                self.recorder = None

    # -- the calibration file ------------------------------------------------------------------

    def _load_calibrations(self, serial: int, now: float) -> None:
        """The stored magnetometer calibrations of this router, for the sensors this run has not
        calibrated yet."""
        path = self.config.calibration_file
        if path is None or serial == self.calfile["serial"]:
            return
        self.calfile.update(serial=serial, loaded=0, loaded_acc=0, error=None)
        try:
            stored = load_stored(path, serial)
        except CalibrationFileError as e:
            self.calfile["error"] = str(e)
            self.errors.append(f"{now:.2f}s {e}")
            return
        ac = self.pipeline.acccal
        for slot, acc in stored.acc.items():
            if slot < ac.n and ac.state[slot].calibration is None:
                ac.load(slot, acc)
                self.calfile["loaded_acc"] += 1
        mc, gc = self.pipeline.magcal, self.pipeline.gyrocal
        for slot, cal in stored.mag.items():
            if slot < mc.n and not mc.calibrated[slot]:
                mc.load(slot, cal)
                self.calfile["loaded"] += 1
        for slot, (g, sigma) in stored.gyro.items():  # (with its magnetometer's, or the turns')
            if slot < gc.n and gc.state[slot].calibration is None:
                gc.load(slot, g, sigma, turns=stored.gyro_from[slot] == "turns")

    def _save_calibrations(self, now: float, force: bool = False) -> None:
        """Write the sensors calibrated since the last write: at most every 2 s while a routine
        improves them fit after fit, and at the end."""
        pl = self.pipeline
        self._cal_pending.update(pl.mag_accepted)
        self._cal_pending.update(pl.gyro_accepted)
        self._acc_pending.update(pl.acc_accepted)
        pl.mag_accepted.clear()
        pl.gyro_accepted.clear()
        pl.acc_accepted.clear()
        path, serial = self.config.calibration_file, self.calfile["serial"]
        if self.config.calibration_readonly:
            self._cal_pending.clear()
            self._acc_pending.clear()
            return
        if path is None or serial is None or not (self._cal_pending or self._acc_pending) or \
                (not force and now - self._cal_saved_at < 2.0):
            return
        # a sensor's entry is written whole: its magnetometer, and its gyroscope once fitted
        # (from the field, or from the accelerometer routine's turns, which may come alone);
        # an accelerometer on its own (its routine is another, off the body)
        cals = {s: c for s in sorted(self._cal_pending)
                if (c := pl.magcal.state[s].calibration) is not None}
        gc = pl.gyrocal
        gyro = {s: (fit.matrix, fit.sigma_max) for s in sorted(self._cal_pending)
                if (fit := gc.state[s].calibration) is not None and
                gc.state[s].source in ("fit", "turns")}  # this run's
        gyro_from = {s: "turns" if gc.turns[s] else "field" for s in gyro}
        acc = {s: a for s in sorted(self._acc_pending)
               if (a := pl.acccal.state[s].calibration) is not None}
        self._cal_pending.clear()
        self._acc_pending.clear()
        self._cal_saved_at = now
        try:
            save_calibrations(path, serial, cals, SENSOR_NAMES, gyro, acc, gyro_from)
            self.calfile["saved"] += len(cals)
            self.calfile["saved_acc"] += len(acc)
        except CalibrationFileError as e:
            self.calfile["error"] = str(e)
            self.errors.append(f"{now:.2f}s {e}")

    def _poll_web(self, now: float) -> None:
        """The live view: its pages' requests carried out, the status four times a second."""
        assert self.web is not None
        hub = self.web.hub
        for req in hub.take_requests():
            reply = self.command(req.line, req.authorised)
            try:
                body: Any = json.loads(reply)
            except ValueError:
                body = reply  # metrics: text
            hub.answer(req, {"ok": not (isinstance(body, dict) and "error" in body),
                             "command": req.line, "reply": body})
        if now - self._web_status_at >= 0.25:
            self._web_status_at = now
            hub.publish_status(json.dumps({"t": "status", "at_s": now, **self.status()}))

    # -- what the control language acts on -------------------------------------------------------

    def command(self, line: str, authorised: bool = True) -> str:
        """One control command (see :mod:`.commands`); returns the reply line."""
        return commands.execute(self, line, authorised)

    def record(self, action: str, kind: str) -> str:
        """Start or stop a recording (``record`` in the control language): the file is named
        by the daemon, in ``record_dir``, after the wall clock."""
        if action == "stop":
            kinds = RECORDINGS if kind == "all" else (kind,)
            words = [d for d in map(self._stop_recording, kinds) if d]
            if not words:
                raise ValueError(f"no {'' if kind == 'all' else kind + ' '}recording is running")
            return "; ".join(words)
        if self._recording(kind) is not None:
            raise ValueError(f"a {kind} recording is already running: "
                             f"{self._recording_path(kind)}")
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(self.wall_us() / 1e6))
        suffix = {"bvh": ".bvh", "capture": ".slcap", "poses": ".npz"}[kind]
        path = self.config.record_dir / f"take-{self.config.actor}-{stamp}{suffix}"
        try:
            self.config.record_dir.mkdir(parents=True, exist_ok=True)
            if kind == "bvh":
                self.recorder = BvhRecorder(path, self.pipeline.model, self.config.bvh_fps,
                                            self.config.bvh_names)
                if self.session.info is not None:
                    self.recorder.on_configure(self.session.info.rate_hz)
                self.dispatcher.add(self.recorder)
            elif kind == "poses":
                self.dispatcher.add(PoseTake(path, self.config.height_m))
            else:
                if not isinstance(self.reader, LinkReader):
                    raise ValueError("a capture records a live link; this daemon replays one")
                self.reader.capture = CaptureWriter(path)
                if self.session.info is not None:  # what a replay configures from
                    self.reader.record(self.clock(), encode(self.session.info, seq=0, time_us=0),
                                       CONFIG)
        except (OSError, CaptureError) as e:
            raise ValueError(f"cannot record to {path}: {e}") from None
        return f"recording {kind} to {path}"

    def _recording(self, kind: str) -> object | None:
        if kind == "bvh":
            return self.recorder
        if kind == "poses":
            return next((x for x in self.dispatcher.listeners if isinstance(x, PoseTake)), None)
        return self.reader.capture if isinstance(self.reader, LinkReader) else None

    def _recording_path(self, kind: str) -> str | None:
        rec = self._recording(kind)
        return None if rec is None else str(rec.path)  # type: ignore[attr-defined]

    def _stop_recording(self, kind: str) -> str | None:
        rec = self._recording(kind)
        if rec is None:
            return None
        where = self._recording_path(kind)
        if kind == "capture":
            assert isinstance(self.reader, LinkReader) and self.reader.capture is not None
            records = self.reader.capture.records
            self.reader.capture.close()
            self.reader.capture = None
            return f"capture: {records} records in {where}"
        self.dispatcher.remove(rec)  # type: ignore[arg-type]
        if kind == "bvh":
            frames = self.recorder.frames if self.recorder is not None else 0
            self.recorder = None
            return f"BVH: {frames} frames in {where}"
        return f"poses: take in {where}"

    def calibrate_pose(self, kind: str, countdown_s: float = 0.0) -> str:
        return self.pipeline.request_calibration(kind, countdown_s)

    def calibrate_router(self, kind: str, duration_ms: int) -> str:
        if kind == "acc":
            if self.config.output_mode is not OutputMode.RAW:
                raise RuntimeError("the router fuses (orientation mode): its accelerometers "
                                   "are its own to calibrate; run the daemon in raw mode")
            self.pipeline.acccal.restart()
            return ("accelerometer calibration: lay the sensors still (2 s each) on each of "
                    "their six sides, then on their edges; see 'status' for what each sensor "
                    "still needs")
        if kind == "mag" and self.config.output_mode is OutputMode.RAW:
            # the daemon fuses, so it calibrates: the routine starts afresh
            self.pipeline.magcal.restart()
            return ("magnetometer calibration: turn every limb through every direction (bow, "
                    "lean, swing the arms, raise each knee, turn round); see 'status' for what "
                    "each sensor still needs")
        if self.link is None or self.session.state is not HostState.STREAMING:
            raise RuntimeError("no router connected")
        k = CalibrationKind.GYRO_BIAS if kind == "gyro" else CalibrationKind.MAGNETOMETER
        self.session.request(Calibrate(int(k), (1 << 17) - 1, duration_ms), self.clock())
        self.calibration = {"kind": kind, "state": "running", "duration_ms": duration_ms}
        return f"{kind} calibration started for {duration_ms} ms"

    def heading_reset(self) -> str:
        if self.pipeline.s2s is None or self.last_pose is None:
            raise RuntimeError("not calibrated yet")
        self.pipeline.heading_reset()
        return "heading reset"

    def metrics(self) -> str:
        return prometheus(self.status())

    def check_health(self, now: float) -> dict[str, Any]:
        """Close a health window now (the status line calls this every interval)."""
        p = self.pipeline.stats
        outs = [(o.format, o.stats.sent // max(len(o.destinations), 1), o.rate_hz)
                for o in self.outputs]
        lat = self.stats.latency_percentiles()
        rep = self.health.report(now, self.stats.frames, self.stats.poses, p.poses_skipped, outs,
                                 lat.get("p99_us"), self.session.state is HostState.STREAMING,
                                 lost=self.reader.decoder_totals["seq_lost"])
        return rep.as_dict()

    def status(self) -> dict[str, Any]:
        """A JSON-able snapshot: link, session, decoder, pipeline, outputs, latency, health."""
        p = self.pipeline.stats
        health = self.health.last
        return {
            "state": self.session.state.value,
            "connects": self.stats.connects, "link_losses": self.stats.link_losses,
            "open_failures": self.stats.open_failures, "reboots_seen": self.stats.reboots_seen,
            "link_error": self.link_error,
            "frames": self.stats.frames, "poses": self.stats.poses,
            "rate_hz": self.pipeline.info.rate_hz if self.pipeline.info else None,
            "calibrated": self.pipeline.s2s is not None,
            "calibration_state": self._calibration_words(),
            "decoder": self.reader.decoder_totals,
            "decoder_this_link": self.session.decoder.stats.as_dict(),
            "missing_samples": p.missing_samples, "poses_skipped": p.poses_skipped,
            "saturated_samples": p.saturated_samples,
            "mag_disturbed_samples": p.mag_disturbed_samples,
            "frames_refused": p.frames_refused, "frames_unconfigured": p.frames_unconfigured,
            "invalid_samples": p.invalid_samples.tolist(),
            "invalid_samples_total": int(p.invalid_samples.sum()),
            "nonfinite_poses": p.nonfinite_poses,
            "device_info_refused": self.pipeline.refused_info,
            "device_info_refused_total": p.device_info_refused,
            "calibration_failures": p.calibration_failures,
            "calibration_error": self.pipeline.calibration_error,
            "outputs": [{"format": o.format, "destinations": [f"{h}:{pt}" for h, pt in o.destinations],
                         "sent": o.stats.sent, "send_errors": o.stats.send_errors,
                         "skipped": o.stats.skipped} for o in self.outputs],
            "listeners": [x.name for x in self.dispatcher.listeners],
            "detached": [{"name": d.name, "at_s": round(d.at_s, 3), "reason": d.reason}
                         for d in self.dispatcher.detached],
            "latency": self.stats.latency_percentiles(),
            "health": health.as_dict() if health is not None else None,
            "bvh_frames": self.recorder.frames if self.recorder is not None else None,
            "recordings": {k: self._recording_path(k) for k in RECORDINGS},
            "recent_errors": list(self.errors)[-5:],
            "calibration": self.calibration,
            "pose_calibration": self.pipeline.quality,
            "pose_refreshes": self.pipeline.plan.refreshes,
            "magnetometers": self._mag_states(),
            "gyroscopes": self._gyro_states(),
            "accelerometers": self._acc_states(),
            "calibration_file": self.calfile,
            "sensors": self._sensor_states(),
            "sensor_health": {str(k): v for k, v in sorted(self.sensor_health.items())},
            "actor": self.config.actor, "actor_id": self.config.actor_id,
            "clock": self._clock_words(),
            "web": None if self.web is None else {
                "address": f"{self.web.host}:{self.web.port}", "refused_http":
                self.web.refused_http, **self.web.hub.stats()},
            "control": None if self.control is None else {
                "address": self.control.address_text, "clients": self.control.clients,
                "token_file": str(self.control.token_file) if self.control.token_file else None,
                **self.control.stats.__dict__},
        }

    def _clock_words(self) -> dict[str, float] | None:
        """The router's clock against the host's (TIME_SYNC): offset, drift, best round trip."""
        try:
            est = self.session.clock.estimate()
        except AttributeError:  # a capture being replayed has no session clock
            return None
        if est is None:
            return None
        return {"offset_us": round(est.device_ref_us - est.host_ref_us, 1),
                "drift_ppm": round(est.drift * 1e6, 2), "round_trip_us": round(est.round_trip_us),
                "exchanges": est.samples}

    def _calibration_words(self) -> str:
        pl = self.pipeline
        if pl.refused_info is not None:
            return "no usable device info"
        plan = pl.plan.words(self.last_pose.device_time_us if self.last_pose else None)
        if plan:
            return plan
        if pl.s2s is not None:
            return "calibrated"
        if pl.calibration_error is not None:
            return f"calibration failed: {pl.calibration_error}"
        return "waiting for the N-pose"

    def _mag_states(self) -> list[dict[str, Any]]:
        """Per sensor: the magnetometer calibration in use (and where from), and while it is
        being collected, the cells filled and the axes the field has not been along yet."""
        out = []
        for st in self.pipeline.magcal.state:
            c = st.calibration
            out.append({"calibrated": c is not None, "source": st.source or None,
                        "hard_iron_ut": None if c is None else np.round(c.hard_iron_ut, 2).tolist(),
                        "residual_pct": None if c is None else round(c.residual_pct, 2),
                        "coverage": None if c is None else round(c.coverage, 2),
                        "cells": st.cells, "missing": st.missing, "refused": st.refused or None})
        return out

    def _gyro_states(self) -> list[dict[str, Any]]:
        """Per sensor: the gyroscope's scale and misalignment calibration in use (and where from):
        each axis' scale correction and the largest uncertainty of the matrix, in percent."""
        out = []
        for st in self.pipeline.gyrocal.state:
            c = st.calibration
            out.append({"calibrated": c is not None, "source": st.source or None,
                        "scale_pct": None if c is None else
                        np.round(100 * (np.diag(c.matrix) - 1.0), 2).tolist(),
                        "sigma_pct": None if c is None else round(100 * c.sigma_max, 2),
                        "refused": st.refused or None})
        return out

    def _acc_states(self) -> list[dict[str, Any]]:
        """Per sensor: the accelerometer calibration in use (and where from), its bias in
        milli-g, the still poses kept and the sides not yet lain on; the turns between them
        kept for the gyroscope, and why its latest fit from them was refused."""
        ac = self.pipeline.acccal
        out = []
        for s, st in enumerate(ac.state):
            c = st.calibration
            out.append({"calibrated": c is not None, "source": st.source or None,
                        "bias_mg": None if c is None else
                        np.round(1e3 * c.bias_m_s2 / GRAVITY_M_S2, 2).tolist(),
                        "sigma_mg": None if c is None else
                        round(1e3 * c.sigma_m_s2 / GRAVITY_M_S2, 3),
                        "poses": len(st.poses), "missing": ac.missing(s),
                        "refused": st.refused or None, "turns": len(st.turns),
                        "gyro_refused": st.gyro_refused or None})
        return out

    def _sensor_states(self) -> list[str]:
        """Per sensor: ok, lost (not seen for 0.5 s), stale, invalid (its value was refused),
        saturated or mag-disturbed (this sample)."""
        pose = self.last_pose
        if pose is None:
            return []
        seen = self.pipeline.stats.last_seen_us
        invalid = self.pipeline.invalid
        out = []
        for i in range(17):
            if invalid[i]:
                out.append("invalid value")
            elif seen[i] < 0 or pose.device_time_us - seen[i] > 500_000:
                out.append("lost")
            elif not pose.present[i]:
                out.append("stale")
            elif pose.status[i] & SensorStatusBits.SATURATED:
                out.append("saturated")
            elif pose.status[i] & SensorStatusBits.MAG_DISTURBED:
                out.append("magnetic disturbance")
            else:
                out.append("ok")
        return out

    def close(self) -> None:
        self._save_calibrations(self.clock(), force=True)
        self.reader.close()
        if self.control is not None:
            self.control.close()
            self.control = None
        if self.web is not None:
            self.web.close()
            self.web = None
        self.dispatcher.close()

