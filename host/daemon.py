"""The daemon: a reader, a session, a pipeline and outputs, kept running whatever the link does.

:class:`Daemon` opens the link by URL (any transport of suitlink.transport), runs the protocol's
:class:`HostSession` (handshake, configuration, streaming, heartbeats, time sync, reboot
detection), feeds stream frames through the :class:`Pipeline` and offers each pose to every
output. When the link fails (EIO, unplug, silence) it closes it and reopens with a backoff from
0.05 s up to 1 s, and resumes; the daemon itself never exits on a link or consumer error. The
clock and the link factory are injected, so tests run it against the emulator in simulated time.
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
    HostSession,
    LinkLost,
    Notice,
    StreamFrame,
)
from ..transport import Link, LinkError, open_link
from .bvh_recorder import BvhRecorder
from .capture import CONFIG, RESTART, ROUTER, CaptureWriter
from .control import ControlServer
from .euler_csv import EulerCsv
from .outputs import UdpOutput, make_outputs
from .pipeline import Pipeline, Pose

__all__ = ["Daemon", "DaemonConfig", "DaemonStats"]


@dataclass(frozen=True)
class DaemonConfig:
    url: str
    rate_hz: int = 100
    output_mode: OutputMode = OutputMode.RAW
    udp: tuple[tuple[str, int], ...] = ()
    udp_rate_hz: float = 60.0
    vmc: tuple[tuple[str, int], ...] = ()
    mxtp: tuple[tuple[str, int], ...] = ()
    backoff_min_s: float = 0.05
    backoff_max_s: float = 1.0
    auto_calibrate_s: float = 1.5
    record_bvh: Path | None = None
    bvh_fps: float = 24.0
    capture: Path | None = None
    euler_csv: Path | None = None
    control: tuple[str, int] | None = None
    max_backlog: int = 4  #: more stream frames than this in one read: pose only the newest
    link_options: dict[str, Any] = field(default_factory=dict)


@dataclass
class DaemonStats:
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


class Daemon:
    def __init__(self, config: DaemonConfig, *, clock: Callable[[], float] = time.monotonic,
                 wall_us: Callable[[], int] = lambda: time.time_ns() // 1000,
                 link_factory: Callable[..., Link] = open_link) -> None:
        self.config = config
        self.clock = clock
        self.wall_us = wall_us
        self.link_factory = link_factory
        self.stats = DaemonStats()
        self.pipeline = Pipeline(auto_calibrate_s=config.auto_calibrate_s)
        self.outputs: list[UdpOutput] = []
        self.outputs = self._make_outputs(config)
        self.recorder = BvhRecorder(config.record_bvh, self.pipeline.model, config.bvh_fps) \
            if config.record_bvh is not None else None
        self.capture = CaptureWriter(config.capture) if config.capture is not None else None
        self.euler = EulerCsv(config.euler_csv) if config.euler_csv is not None else None
        self.on_pose: Callable[[Pose], None] | None = None  #: called with every pose
        self.control = ControlServer(*config.control, self.command) if config.control else None
        self.calibration: dict[str, Any] = {}
        self.sensor_health: dict[int, dict[str, Any]] = {}  #: from the router's STATUS
        self.session = self._new_session()
        self.link: Link | None = None
        self._retry_at = 0.0
        self._backoff = config.backoff_min_s
        self.last_pose: Pose | None = None
        self.errors: deque[str] = deque(maxlen=50)  #: the latest problems, for the status view

    def _make_outputs(self, config: DaemonConfig) -> list[UdpOutput]:
        return make_outputs({"native": config.udp, "vmc": config.vmc, "mxtp": config.mxtp},
                            config.udp_rate_hz, self.pipeline.model)

    def replace_outputs(self, config: DaemonConfig) -> None:
        """New UDP outputs (SIGHUP); the link, the session and the pipeline go on."""
        new = self._make_outputs(config)
        for o in self.outputs:
            o.close()
        self.outputs = new

    def _new_session(self) -> HostSession:
        c = self.config
        return HostSession(HostConfig(rate_hz=c.rate_hz, output_mode=c.output_mode,
                                      stream_on_connect=True))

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
        """One turn: (re)connect if due, read, run the session, push poses out."""
        if self.control is not None:
            self.control.poll()
        if self.link is None:
            if now < self._retry_at:
                return
            self._open(now)
            if self.link is None:
                return
        try:
            out = self.session.data_to_send()
            if out:
                self.link.write(out)
            data = self.link.read(65536, timeout_s=read_timeout_s)
        except LinkError as e:
            self._lost(now, f"link error: {e}")
            return
        arrival = self.clock()
        self._capture(now, data, ROUTER)
        events = self.session.receive_data(data, now) + self.session.tick(now)
        # Bounded latency: when the CPU fell behind and a read brings a backlog, every frame is
        # still fused (the filter needs every sample) but only the newest becomes a pose; the
        # others are dropped from the skeleton and the outputs, and counted.
        frames = [i for i, ev in enumerate(events) if isinstance(ev, StreamFrame)]
        pose_from = frames[-1] if len(frames) > self.config.max_backlog else -1
        for i, ev in enumerate(events):
            self._on_event(ev, now, arrival, want_pose=i >= pose_from)

    def _capture(self, now: float, data: bytes, kind: int) -> None:
        if self.capture is None:
            return
        try:
            self.capture.write(now, data, kind)
        except OSError as e:  # disk full: stop capturing, keep running
            self.errors.append(f"{now:.2f}s capture stopped: {e}")
            self.capture = None

    def _open(self, now: float) -> None:
        try:
            self.link = self.link_factory(self.config.url, **self.config.link_options)
        except LinkError as e:
            self.stats.open_failures += 1
            self.errors.append(f"{now:.2f}s open failed: {e}")
            self._retry_at = now + self._backoff
            self._backoff = min(self._backoff * 2, self.config.backoff_max_s)
            return
        self.stats.connects += 1
        self._backoff = self.config.backoff_min_s
        self.session = self._new_session()
        self.session.connect(now)
        self.pipeline.restart()
        self._capture(now, b"", RESTART)

    def _lost(self, now: float, why: str) -> None:
        self.stats.link_losses += 1
        self.errors.append(f"{now:.2f}s {why}")
        self._close_link(f"{now:.2f}s")
        self._retry_at = now + self._backoff

    def _close_link(self, when: str) -> None:
        if self.link is not None:
            try:
                self.link.close()
            except OSError as e:
                self.errors.append(f"{when} close failed: {e}")
        self.link = None

    def _on_event(self, ev: object, now: float, arrival: float, want_pose: bool = True) -> None:
        if isinstance(ev, (Connected, Configured)):
            self.pipeline.configure(ev.info)
            self._capture(now, encode(ev.info, seq=0, time_us=0), CONFIG)
        elif isinstance(ev, DeviceRebooted):
            self.stats.reboots_seen += 1
            self.pipeline.restart()
            self._capture(now, b"", RESTART)
        elif isinstance(ev, Notice) and isinstance(ev.frame.message, Status):
            for rec in ev.frame.message.sensors:
                self.sensor_health[rec.sensor] = {
                    "battery_pct": rec.battery_pct, "rssi_dbm": rec.rssi_dbm,
                    "temperature_c": rec.temperature_cc / 100, "radio_lost": rec.radio_lost}
        elif isinstance(ev, Notice) and isinstance(ev.frame.message, CalibrationResult):
            r = ev.frame.message
            self.calibration = {"kind": CalibrationKind(r.kind).name.lower(),
                                "ok_mask": r.ok_mask, "failed_mask": r.failed_mask,
                                "quality": r.quality, "state": "done"}
        elif isinstance(ev, LinkLost):
            self._lost(now, f"session: {ev.reason}")
        elif isinstance(ev, StreamFrame):
            msg = ev.frame.message
            if not isinstance(msg, (RawFrame, OrientationFrame)):
                return
            self.stats.frames += 1
            pose = self.pipeline.push(msg, ev.frame.seq, ev.device_time_us, ev.host_time_s,
                                      arrival, want_pose=want_pose)
            if pose is None:
                return
            self.stats.poses += 1
            self.last_pose = pose
            wall = self.wall_us()
            sent = False
            for o in self.outputs:
                sent |= o.offer(pose, now, wall)
            if sent:
                self.stats.latency_us.append((self.clock() - arrival) * 1e6)
            if self.on_pose is not None:
                self.on_pose(pose)
            if self.euler is not None:
                try:
                    self.euler.write(pose)
                except OSError as e:
                    self.errors.append(f"{now:.2f}s Euler CSV stopped: {e}")
                    self.euler = None
            if self.recorder is not None and pose.calibrated:
                try:
                    self.recorder.offer(pose)
                except OSError as e:  # disk full, file removed: stop recording, keep running
                    self.errors.append(f"{now:.2f}s BVH recording stopped: {e}")
                    self.recorder = None

    def command(self, line: str) -> str:
        """One control command (see :mod:`.control`); returns the reply line."""
        words = line.split()
        if not words:
            return json.dumps({"error": "empty command"})
        cmd = words[0]
        if cmd == "status":
            return json.dumps(self.status())
        if cmd == "metrics":
            return self.metrics()
        if cmd == "heading-reset":
            if self.pipeline.s2s is None or self.last_pose is None:
                return json.dumps({"error": "not calibrated yet"})
            self.pipeline.heading_reset()
            return json.dumps({"ok": "heading reset"})
        if cmd == "calibrate" and len(words) >= 2:
            kind = words[1]
            if kind in ("npose", "tpose"):
                self.pipeline.request_calibration(kind)
                return json.dumps({"ok": f"{kind} taken at the next sample"})
            if kind in ("gyro", "mag"):
                try:
                    ms = int(words[2]) if len(words) > 2 else (2000 if kind == "gyro" else 15000)
                except ValueError:
                    return json.dumps({"error": f"duration {words[2]!r} is not whole ms"})
                if not 100 <= ms <= 65535:
                    return json.dumps({"error": "duration must be 100..65535 ms"})
                if self.link is None:
                    return json.dumps({"error": "no router connected"})
                k = CalibrationKind.GYRO_BIAS if kind == "gyro" else CalibrationKind.MAGNETOMETER
                self.session.request(Calibrate(int(k), (1 << 17) - 1, ms), self.clock())
                self.calibration = {"kind": kind, "state": "running", "duration_ms": ms}
                return json.dumps({"ok": f"{kind} calibration started for {ms} ms"})
            return json.dumps({"error": f"unknown calibration {kind!r}: npose, tpose, gyro, "
                                        "mag"})
        if cmd == "help":
            return json.dumps({"commands": ["status", "metrics", "heading-reset",
                                            "calibrate npose", "calibrate tpose",
                                            "calibrate gyro [MS]",
                                            "calibrate mag [MS]"]})
        return json.dumps({"error": f"unknown command {cmd!r}; try help"})

    def metrics(self) -> str:
        """Counters and gauges in the Prometheus text format."""
        st = self.status()
        lines = [f"suitlink_streaming {int(st['state'] == 'streaming')}",
                 f"suitlink_frames_total {st['frames']}", f"suitlink_poses_total {st['poses']}",
                 f"suitlink_connects_total {st['connects']}",
                 f"suitlink_link_losses_total {st['link_losses']}",
                 f"suitlink_frames_lost_total {st['decoder']['seq_lost']}",
                 f"suitlink_crc_errors_total {st['decoder']['crc_errors']}",
                 f"suitlink_missing_samples_total {st['missing_samples']}"]
        for o in st["outputs"]:
            lines.append(f'suitlink_datagrams_sent_total{{format="{o["format"]}"}} {o["sent"]}')
            lines.append(f'suitlink_send_errors_total{{format="{o["format"]}"}} '
                         f'{o["send_errors"]}')
        for k, v in st["latency"].items():
            lines.append(f'suitlink_latency_us{{quantile="{k}"}} {v:.1f}')
        return "\n".join(lines)

    def status(self) -> dict[str, Any]:
        """A JSON-able snapshot: link, session, decoder, pipeline, outputs, latency."""
        p = self.pipeline.stats
        d = self.session.decoder.stats
        return {
            "state": self.session.state.value,
            "connects": self.stats.connects, "link_losses": self.stats.link_losses,
            "open_failures": self.stats.open_failures, "reboots_seen": self.stats.reboots_seen,
            "frames": self.stats.frames, "poses": self.stats.poses,
            "rate_hz": self.pipeline.info.rate_hz if self.pipeline.info else None,
            "calibrated": self.pipeline.s2s is not None,
            "decoder": d.as_dict(),
            "missing_samples": p.missing_samples, "poses_skipped": p.poses_skipped,
            "saturated_samples": p.saturated_samples,
            "mag_disturbed_samples": p.mag_disturbed_samples,
            "outputs": [{"format": o.format, "destinations": [f"{h}:{pt}" for h, pt in o.destinations],
                         "sent": o.stats.sent, "send_errors": o.stats.send_errors,
                         "skipped": o.stats.skipped} for o in self.outputs],
            "latency": self.stats.latency_percentiles(),
            "bvh_frames": self.recorder.frames if self.recorder is not None else None,
            "recent_errors": list(self.errors)[-5:],
            "calibration": self.calibration,
            "sensors": self._sensor_states(),
            "sensor_health": {str(k): v for k, v in sorted(self.sensor_health.items())},
        }

    def _sensor_states(self) -> list[str]:
        """Per sensor: ok, lost (not seen for 0.5 s), saturated or mag-disturbed (this sample)."""
        pose = self.last_pose
        if pose is None:
            return []
        seen = self.pipeline.stats.last_seen_us
        out = []
        for i in range(17):
            if seen[i] < 0 or pose.device_time_us - seen[i] > 500_000:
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
        self._close_link("at exit")
        if self.control is not None:
            self.control.close()
        for sink in (self.recorder, self.capture, self.euler):
            if sink is not None:
                sink.close()
        for o in self.outputs:
            o.close()
