"""The router as a sans-IO device model: host bytes in (with the host's clock), device bytes out.

:class:`Router` wraps the protocol's :class:`DeviceSession` (which answers every request as the
spec says) with what a real router adds: a sample clock on its own drifting crystal, the 17
sensors of a :class:`~.sensors.Suit` on a moving body, radio loss, status reports, sensor events,
calibration, on-device fusion with the fixed-point EKF, and the faults of a
:class:`~.faults.FaultPlan`. It reads no clock and owns no socket: the runner passes the time in
and moves the bytes. The ground truth of every sample sent can be saved as .npz.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from ..fusion.calibration import CalibrationError, fit_magnetometer
from ..fusion.ekf_fixed import EkfFixed, SensorScales
from ..fusion.skeleton import SEGMENTS, SENSOR_NAMES
from ..protocol import DeviceInfo
from ..protocol.catalogue import (
    CalibrationKind,
    CalibrationResult,
    OrientationFrame,
    OutputMode,
    RawFrame,
    SensorEvent,
    SensorEventKind,
    SensorStatus,
    SensorStatusBits,
    Status,
)
from ..protocol.device_session import (
    CalibrationRequested,
    ConfigChanged,
    DeviceSession,
    MagCalibrationStored,
    StatusRequested,
)
from .faults import FaultCounters, FaultPlan, LinkFaults
from .misbehave import Misbehaviour
from .motion import MotionClip
from .sensors import Ranges, SensorErrors, Site, Suit

__all__ = ["Router", "RouterConfig", "default_device_info", "sensor_health", "truth_row",
           "write_truth"]

N = 17
MAGNET_UT = np.array([60.0, -35.0, 45.0])  # about 85 µT, beside the sensor


def default_device_info(rate_hz: int = 100, serial: int = 0x5117) -> DeviceInfo:
    return DeviceInfo(
        fw_major=0, fw_minor=1, fw_patch=0, protocol_version=0x10, serial=serial,
        sensor_count=N, placements=tuple(range(N)),
        rates_hz=(60, 100, 120, 200, 240, 500, 1000),
        acc_ranges_g=(2, 4, 8, 16), gyr_ranges_dps=(250, 500, 1000, 2000), mag_ranges_ut=(4900,),
        rate_hz=rate_hz, acc_range_g=16, gyr_range_dps=2000, mag_range_ut=4900,
        acc_lsb_g=16 / 32768, gyr_lsb_dps=2000 / 32768, mag_lsb_ut=4900 / 32768,
        output_mode=int(OutputMode.RAW), streaming=0,
    )


@dataclass(frozen=True)
class RouterConfig:
    rate_hz: int = 100
    seed: int = 0
    session: int = 0  #: another session of the same suit (emulator/sensors.py: ``Suit``)
    serial: int = 0x5117
    output_mode: OutputMode = OutputMode.RAW
    status_period_s: float = 1.0
    errors: SensorErrors = dataclasses.field(default_factory=SensorErrors)
    site: Site = dataclasses.field(default_factory=Site)
    record_truth: bool = False
    misbehave: str = ""  #: see :mod:`.misbehave` (for conformance testing)
    clock_start_us: int = 0  #: the device clock at boot (near 2**32 to show the wrap soon)


@dataclass
class _Calibration:
    kind: int
    mask: int
    end_us: int
    samples: list[npt.NDArray[np.int16]]


class Router:
    """One emulated router. ``motion(rate_hz)`` gives the clip to play at a rate."""

    def __init__(self, motion: Callable[[float], MotionClip], config: RouterConfig | None = None,
                 faults: FaultPlan | None = None) -> None:
        self.config = config or RouterConfig()
        self.faults = faults or FaultPlan()
        self.counters = FaultCounters()
        self._motion = motion
        c = self.config
        info = dataclasses.replace(default_device_info(c.rate_hz, c.serial),
                                   output_mode=int(c.output_mode))
        self.session = DeviceSession(info)
        self._link = LinkFaults(self.faults, self.counters, c.seed + 7)
        self.misbehaviour = Misbehaviour.parse(c.misbehave)
        self._rng = np.random.default_rng(c.seed + 3)
        self._boot_host_s = 0.0
        self._reboots_done = 0
        self._suit: Suit | None = None
        self._build_suit()
        self._sample_k = 0
        self._next_us = 0.0
        self._last_status_us = 0
        self._last_t_s = 0.0
        self._dropped_prev = np.zeros(N, bool)
        self._radio_lost = np.zeros(N, np.int64)
        self._gyro_offset = np.zeros((N, 3), np.int64)
        # stored magnetometer calibrations, applied to every sample in one call: identity and
        # zero offset for the sensors without one
        self._mag_hard = np.zeros((N, 3))
        self._mag_soft = np.tile(np.eye(3), (N, 1, 1))
        self._mag_calibrated = np.zeros(N, bool)
        self._calibration: _Calibration | None = None
        self._fusion: EkfFixed | None = None
        #: told the truth of every sample sent, as it is sent: (device µs, seq, the 23 segments'
        #: orientations, root position), both in the magnetic-field ENU frame of ``--truth``
        #: (the demo shows it as a ghost in the live view)
        self.truth_tap: Callable[[int, int, npt.NDArray[np.float64],
                                  npt.NDArray[np.float64]], None] | None = None
        self.truth: dict[str, list[object]] = {k: [] for k in
                                               ("time_us", "seq", "q_sensor", "q_segment",
                                                "root_m", "present", "saturated")}

    # -- clocks ---------------------------------------------------------------------------------

    def device_us(self, host_s: float) -> int:
        """The router's clock: from its boot, on a crystal ``drift_ppm`` fast."""
        return self.config.clock_start_us + \
            int((host_s - self._boot_host_s) * 1e6 * (1 + self.faults.drift_ppm * 1e-6))

    @property
    def suit(self) -> Suit:
        assert self._suit is not None
        return self._suit

    def _build_suit(self) -> None:
        info = self.session.info
        clip = self._motion(float(info.rate_hz))
        self._suit = Suit(clip, seed=self.config.seed, errors=self.config.errors,
                          site=self.config.site, session=self.config.session,
                          ranges=Ranges(info.acc_range_g, info.gyr_range_dps, info.mag_range_ut))

    # -- I/O ------------------------------------------------------------------------------------

    def receive(self, data: bytes, host_s: float) -> None:
        """Bytes from the host. Nothing they contain can raise out of here."""
        if self._link.link_down(host_s) or not data:
            return
        now = self.device_us(host_s)
        for ev in self.session.receive_data(data, now):
            self._on_event(ev, now)

    def data_to_send(self, host_s: float) -> bytes:
        dt = max(host_s - self._last_t_s, 0.0)
        self._last_t_s = host_s
        wire = self.misbehaviour.apply(self.session.data_to_send(), host_s)
        self.counters.frames_sent += wire.count(b"\x00") // 2
        return self._link.apply(wire, host_s, dt)

    def advance(self, host_s: float) -> None:
        """Let time pass to ``host_s``: reboots, samples due, status, calibration, silence."""
        for t in self.faults.reboots[self._reboots_done:]:
            if host_s >= t:
                self._reboot(t)
        now = self.device_us(host_s)
        for ev in self.session.tick(now):
            self._on_event(ev, now)
        period = 1e6 / self.session.info.rate_hz * self.misbehaviour.rate_factor
        sampling = self.session.streaming or self._calibration is not None
        if not sampling:
            self._next_us = now + period
        while sampling and self._next_us <= now:
            jitter = self._rng.normal(0, self.faults.jitter_us) if self.faults.jitter_us else 0.0
            t_us = int(max(self._next_us + jitter, 0))
            self._emit_sample(t_us, host_s)
            self._next_us += period
        if self.session.streaming and now - self._last_status_us >= \
                self.config.status_period_s * 1e6:
            self._send_status(now, None)
        cal = self._calibration
        if cal is not None and now >= cal.end_us:
            self._finish_calibration(cal, now)

    def _reboot(self, at_s: float) -> None:
        self._reboots_done += 1
        self.counters.reboots += 1
        self.session.reboot()
        self._boot_host_s = at_s
        self._calibration = None
        self._fusion = None
        self._last_status_us = 0
        self._dropped_prev[:] = False

    # -- events from the session -----------------------------------------------------------

    def _on_event(self, ev: object, now: int) -> None:
        if isinstance(ev, ConfigChanged):
            old = self.suit.clip.rate_hz
            if ev.info.rate_hz != old or Ranges(ev.info.acc_range_g, ev.info.gyr_range_dps,
                                                ev.info.mag_range_ut) != self.suit.ranges:
                self._build_suit()
            self._fusion = None
        elif isinstance(ev, StatusRequested):
            self._send_status(now, ev.ref_seq)
        elif isinstance(ev, CalibrationRequested):
            self._calibration = _Calibration(ev.kind, ev.sensor_mask,
                                             now + ev.duration_ms * 1000, [])
        elif isinstance(ev, MagCalibrationStored):
            r = ev.request
            self._store_mag_cal(r.sensor, np.array(r.hard_iron_ut),
                                np.array(r.soft_iron).reshape(3, 3))

    def _store_mag_cal(self, sensor: int, hard: npt.NDArray[np.float64],
                       soft: npt.NDArray[np.float64]) -> None:
        self._mag_hard[sensor] = hard
        self._mag_soft[sensor] = soft
        # a zero offset and the identity clear it (SET_MAG_CALIBRATION's own words)
        self._mag_calibrated[sensor] = not (np.all(hard == 0) and np.array_equal(soft, np.eye(3)))
        if self._fusion is not None:  # its reference and heading were learned on the old field
            self._fusion.relearn_field([sensor])

    def _send_status(self, now: int, ref: int | None) -> None:
        self._last_status_us = now
        sensors = tuple(SensorStatus(i, *sensor_health(i, now), int(self._radio_lost[i]))
                        for i in range(N) if not self._dropped_prev[i])
        self.session.send(Status(now // 1000 & 0xFFFFFFFF, 0, sensors), now, ref_seq=ref)

    def _finish_calibration(self, cal: _Calibration, now: int) -> None:
        self._calibration = None
        ok = failed = 0
        worst = 0.0
        data = np.array(cal.samples) if cal.samples else np.zeros((0, N, 9), np.int16)
        for i in range(N):
            if not cal.mask >> i & 1:
                continue
            if cal.kind == CalibrationKind.GYRO_BIAS:
                g = data[:, i, 3:6].astype(np.float64)
                if g.shape[0] < 10 or g.std(axis=0).max() > 40:  # moved: σ above ~2.4 °/s
                    failed |= 1 << i
                    continue
                # the samples were taken with the stored offset applied: add what remains
                self._gyro_offset[i] += np.round(g.mean(axis=0)).astype(np.int64)
                worst = max(worst, float(g.std(axis=0).max()) / 40)
                ok |= 1 << i
            else:
                try:
                    fit = fit_magnetometer(data[:, i, 6:9].astype(np.float64) *
                                           self.session.info.mag_lsb_ut)
                except CalibrationError:
                    failed |= 1 << i
                    continue
                if not fit.good:
                    failed |= 1 << i
                    continue
                self._store_mag_cal(i, fit.hard_iron_ut, fit.soft_iron / fit.field_ut *
                                    float(np.linalg.norm(self.config.site.field_enu())))
                worst = max(worst, fit.residual_pct / 100)
                ok |= 1 << i
        self.session.finish_calibration(CalibrationResult(cal.kind, ok, failed, worst), now)

    # -- streaming --------------------------------------------------------------------------

    def _emit_sample(self, t_us: int, host_s: float) -> None:
        suit, f = self.suit, self.faults
        t_s = host_s
        for w in f.magnets:
            suit.disturbance_ut[w.sensor] = MAGNET_UT if w.active(t_s) else 0.0
        sample = suit.sample(self._sample_k)
        self._sample_k += 1
        counts = sample.counts.astype(np.int64)
        counts[:, 3:6] -= self._gyro_offset
        if self._mag_calibrated.any():
            lsb = self.session.info.mag_lsb_ut
            fixed = np.einsum("nij,nj->ni", self._mag_soft, counts[:, 6:9] * lsb - self._mag_hard)
            counts[:, 6:9] = np.where(self._mag_calibrated[:, None],
                                      np.round(fixed / lsb).astype(np.int64), counts[:, 6:9])
        counts16 = np.clip(counts, -32768, 32767).astype(np.int16)
        if self._calibration is not None:
            self._calibration.samples.append(counts16)
        if not self.session.streaming:
            return  # sampled for a calibration only: nothing is sent, nothing counted
        # dropouts: the sensor leaves the radio network (SENSOR_EVENT LOST) and comes back
        dropped = np.zeros(N, bool)
        for w in f.dropouts:
            dropped[w.sensor] |= w.active(t_s)
        for s in np.flatnonzero(dropped != self._dropped_prev).tolist():
            kind = SensorEventKind.LOST if dropped[s] else SensorEventKind.CONNECTED
            self.session.send(SensorEvent(s, int(kind)), t_us)
        self._dropped_prev = dropped
        self.counters.dropout_samples += int(dropped.sum())
        present = ~dropped
        if f.loss:  # random radio loss: the sample is missing, the sensor still connected
            lost = present & (self._rng.random(N) < f.loss)
            present &= ~lost
            self._radio_lost += lost
            self.counters.radio_lost += int(lost.sum())
        self.counters.per_sensor_missing += ~present
        status = np.where(sample.saturated, int(SensorStatusBits.SATURATED), 0).astype(np.uint8)
        for w in f.magnets:
            if w.active(t_s):
                status[w.sensor] |= int(SensorStatusBits.MAG_DISTURBED)
                self.counters.magnet_samples += 1
        mode = self.session.info.output_mode
        seq = self.session.next_seq()
        if mode in (OutputMode.RAW, OutputMode.BOTH):
            self.session.send(RawFrame.from_slots(counts16, status, present), t_us)
        if mode in (OutputMode.ORIENTATION, OutputMode.BOTH):
            self.session.send(OrientationFrame.from_slots(self._fuse(counts16, present), status,
                                                          present), t_us)
        if self.config.record_truth:
            truth_row(self.truth, t_us, seq, sample, present)
        if self.truth_tap is not None:
            self.truth_tap(t_us, seq, sample.q_segment, sample.root_m)

    def _fuse(self, counts: npt.NDArray[np.int16], present: npt.NDArray[np.bool_]) -> \
            npt.NDArray[np.int64]:
        info = self.session.info
        if self._fusion is None:
            self._fusion = EkfFixed(N, scales=SensorScales(info.acc_lsb_g, info.gyr_lsb_dps,
                                                           info.mag_lsb_ut))
        c = np.where(present[:, None], counts, np.int16(0))  # int16, as the filter reads them
        self._fusion.state.mag_calibrated[:] = self._mag_calibrated  # as the firmware's filter
        return self._fusion.step(c[:, 3:6], c[:, 0:3], c[:, 6:9], round(1e6 / info.rate_hz))

    def save_truth(self, path: Path) -> int:
        """Write the ground truth of every sample sent; returns the number of samples."""
        return write_truth(path, self.truth, self.suit.mount, self.session.info.rate_hz)


def sensor_health(sensor: int, now_us: int) -> tuple[int, int, int]:
    """What a sensor reports of itself at device time ``now_us``: battery %, RSSI dBm and
    temperature in 0.01 °C (slow, plausible curves: a battery that lasts about 6.7 hours, a
    signal that wavers, a board that warms up)."""
    hours = now_us / 3.6e9
    return (max(0, int(100 - 15 * hours)), int(-52 - 3 * np.sin(sensor + now_us / 7e6)),
            int(3050 + 400 * (1 - np.exp(-now_us / 6e8)) + 10 * sensor))


class _TruthSample(Protocol):
    @property
    def q_sensor(self) -> npt.NDArray[np.float64]: ...
    @property
    def q_segment(self) -> npt.NDArray[np.float64]: ...
    @property
    def root_m(self) -> npt.NDArray[np.float64]: ...
    @property
    def saturated(self) -> npt.NDArray[np.bool_]: ...


def truth_row(tr: dict[str, list[object]], t_us: int, seq: int, sample: _TruthSample,
              present: npt.NDArray[np.bool_]) -> None:
    """Append the truth of one sample sent at device time ``t_us`` in stream frame ``seq``."""
    tr["time_us"].append(t_us)
    tr["seq"].append(seq)
    tr["q_sensor"].append(sample.q_sensor)
    tr["q_segment"].append(sample.q_segment)
    tr["root_m"].append(sample.root_m)
    tr["present"].append(present)
    tr["saturated"].append(sample.saturated)


def write_truth(path: Path, tr: dict[str, list[object]], mount: npt.NDArray[np.float64],
                rate_hz: int) -> int:
    """Save the ground truth of the samples sent (docs/emulator.md); returns their number."""
    n = len(tr["time_us"])
    np.savez_compressed(
        path,
        time_us=np.array(tr["time_us"], np.int64).reshape(n),
        seq=np.array(tr["seq"], np.int64).reshape(n),
        q_sensor=np.array(tr["q_sensor"]).reshape(n, N, 4),
        q_segment=np.array(tr["q_segment"]).reshape(n, len(SEGMENTS), 4),
        root_m=np.array(tr["root_m"]).reshape(n, 3),
        present=np.array(tr["present"], bool).reshape(n, N),
        saturated=np.array(tr["saturated"], bool).reshape(n, N),
        mount=mount,
        rate_hz=np.array(rate_hz),
        segments=np.array(SEGMENTS),
        sensors=np.array(SENSOR_NAMES),
    )
    return n
