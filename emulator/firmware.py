"""The router firmware (``firmware/``, C on a Cortex-M3) under QEMU, fed by the Python sensors.

:class:`FirmwareRouter` starts ``qemu-system-arm -M mps2-an385`` with the firmware image and
two links, both on unix sockets in a private folder:

* the board's **UART0** is the router's host link. This process relays it to the endpoint the
  user connects to (the pty or TCP port that ``suitlink emulate`` prints), through the same
  link faults as the Python router (bit flips, drops, stalls, link drops), so the endpoint
  outlives QEMU: a QEMU restart is a router reboot, and the host sees the device come back on
  the same pty, as with a USB-serial adapter that stays plugged in while the board resets;
* the board's **Ethernet controller** carries the radio (fw/radio.h): :class:`SensorRadio` plays
  the sensor model of :mod:`.sensors` (the same motions, BVH playback, sensor faults and ground
  truth as the Python router) and sends one SAMPLES packet per period, a few periods ahead of
  the firmware's scheduler; the firmware reports every sample it takes (TAKEN), which paces the
  feed and gives the ground truth its device time and sequence number.

Why not a second UART for the radio, as a router with a UART-attached transceiver would have:
QEMU 7.2's CMSDK UART takes one byte per main-loop iteration (its receive buffer is a single
byte): benchmarks/firmware.py measures 19 kB/s on one UART, 61 kB/s over four at once, where 17
sensors' samples at 240 Hz are 73 kB/s. The board layer
hides the difference: a port implements ``board_radio_read`` over whatever its radio is on.
"""

from __future__ import annotations

import select
import shutil
import socket
import struct
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..firmware import FirmwareError, qemu
from ..protocol import Decoder, encode
from ..protocol.catalogue import Heartbeat, Hello, Message, SetOutputMode, StartStream
from ..protocol.codec import PROTOCOL_VERSION, Flags, Frame
from ..protocol.sequence import TimeUnwrapper
from .faults import FaultCounters, FaultPlan, LinkFaults
from .misbehave import Misbehaviour
from .motion import MotionClip
from .router import MAGNET_UT, RouterConfig, sensor_health, truth_row, write_truth
from .runner import Endpoint, ServeReport
from .sensors import Ranges, Suit

__all__ = ["LEAD", "MISBEHAVIOUR_BITS", "Cost", "FirmwareRouter", "LinkProbe", "Radio", "ReplayRadio",
           "SensorRadio"]

N = 17
LEAD = 6  #: samples sent ahead of the firmware's scheduler (its queue holds 8)
ETHERTYPE = 0x88B5
BROADCAST = b"\xff" * 6
SENSOR_MAC = bytes([0x02, 0x53, 0x55, 0x49, 0x54, 0x4C])  # locally administered
MISBEHAVIOUR_BITS = {"bad_crc": 0x01, "skip_seq": 0x02, "wrong_nack": 0x04, "late_reply": 0x08,
                     "rate_off": 0x10}
LINK_SAMPLE, LINK_LOST, LINK_DISCONNECTED = 0, 1, 2
SATURATED, MAG_DISTURBED = 0x01, 0x04
_SAMPLES_HEAD = struct.Struct("<BBBBII")
_ENTRIES = np.dtype([("link", "u1"), ("status", "u1"), ("counts", "<i2", (9,))])
_CONFIG = struct.Struct("<BBHBHHB")
_TAKEN = struct.Struct("<BBBBIIH")
_COST = struct.Struct("<BxxxIIIIII")
_CONTROL = struct.Struct("<BBIIHB")


@dataclass
class Cost:
    """The firmware's own cost counters (board timer ticks), from its COST reports."""

    steps: int = 0
    fuse_ticks: int = 0
    encode_ticks: int = 0
    frames: int = 0
    tick_hz: int = 0
    stack_used: int = 0  #: bytes, the stack's high-water mark


@dataclass
class _Pending:
    q_sensor: npt.NDArray[np.float64]
    q_segment: npt.NDArray[np.float64]
    root_m: npt.NDArray[np.float64]
    present: npt.NDArray[np.bool_]
    saturated: npt.NDArray[np.bool_]


class Radio:
    """The sensors' end of the radio, as the firmware sees it: configuration from its CONFIG
    reports, a feed kept ``LEAD`` samples ahead of what it has TAKEN, and the TAKEN reports
    themselves. Subclasses say what sample ``index`` is."""

    def __init__(self, config: RouterConfig) -> None:
        self.config = config
        self.epoch = -1  #: the firmware's configuration epoch (-1: not heard from yet)
        self.rate_hz = 0
        self.ranges: Ranges | None = None
        self.next_index = 0  #: the sample the next SAMPLES packet carries
        self.taken_index = -1  #: the last sample the firmware took
        self.taken = 0
        self.stale = 0
        self.boots = 0
        self.cost = Cost()
        self.log: list[tuple[int, int, int, int]] = []  #: (index, device µs, seq, flags) taken
        self.keep_log = False
        self._unwrap = TimeUnwrapper()

    def control_packet(self) -> bytes:
        c = self.config
        bits = 0
        for kind in Misbehaviour.parse(c.misbehave).kinds:
            bits |= MISBEHAVIOUR_BITS[kind]
        return _CONTROL.pack(0x03, bits, c.serial, c.clock_start_us & 0xFFFFFFFF, c.rate_hz,
                             int(c.output_mode))

    def on_packet(self, pkt: bytes, host_s: float) -> list[bytes]:
        """A packet from the firmware; returns packets to send back at once."""
        if not pkt:
            return []
        kind = pkt[0]
        if kind == 0x81 and len(pkt) == _CONFIG.size:
            _, epoch, rate, acc, gyr, mag, flags = _CONFIG.unpack(pkt)
            reply = []
            if flags & 2:  # booted: its clock and its queue start again
                self.boots += 1
                self._unwrap.reset()
                self.epoch = -1
                reply.append(self.control_packet())
            ranges = Ranges(acc, gyr, mag)
            if epoch != self.epoch or rate != self.rate_hz or ranges != self.ranges:
                self.configure(rate, ranges)
                self.epoch, self.rate_hz, self.ranges = epoch, rate, ranges
                # samples made for the old configuration are void: make them again
                self.next_index = self.taken_index + 1
            return reply
        if kind == 0x82 and len(pkt) == _TAKEN.size:
            _, epoch, flags, _, index, time_us, seq = _TAKEN.unpack(pkt)
            if epoch == self.epoch & 0xFF:
                self.taken += 1
                self.stale += bool(flags & 2)
                self.taken_index = max(self.taken_index, index)
                t_us = self._unwrap.unwrap(time_us)
                if self.keep_log:
                    self.log.append((index, t_us, seq, flags))
                self.on_taken(index, t_us, seq, bool(flags & 1))
            return []
        if kind == 0x83 and len(pkt) == _COST.size:
            self.cost = Cost(*_COST.unpack(pkt)[1:])
        return []

    def due(self, host_s: float, device_us: int) -> list[bytes]:
        """Packets to send now: samples up to LEAD ahead of the firmware."""
        out: list[bytes] = []
        if self.epoch < 0:
            return out
        while self.next_index - self.taken_index <= LEAD:
            pkt = self.sample_packet(self.next_index, host_s)
            if pkt is None:
                break
            out.append(pkt)
            self.next_index += 1
        return out

    def packet(self, index: int, link: np.ndarray, status: np.ndarray, counts: np.ndarray,
               dt_us: int = 0, no_mag: bool = False) -> bytes:
        entries = np.zeros(N, _ENTRIES)
        entries["link"] = link
        entries["status"] = status
        entries["counts"] = counts
        return _SAMPLES_HEAD.pack(0x01, self.epoch & 0xFF, 1 if no_mag else 0, N,
                                  index & 0xFFFFFFFF, dt_us) + entries.tobytes()

    # -- what a subclass says ----------------------------------------------------------------

    def configure(self, rate_hz: int, ranges: Ranges) -> None:
        """The firmware samples at a new rate or ranges from now on."""

    def sample_packet(self, index: int, host_s: float) -> bytes | None:
        raise NotImplementedError

    def on_taken(self, index: int, time_us: int, seq: int, sent: bool) -> None:
        """The firmware took sample ``index`` at device time ``time_us`` (stream frame ``seq``
        if ``sent``)."""


class SensorRadio(Radio):
    """The Python sensor model on the radio: the motion, the sensor faults, the ground truth."""

    def __init__(self, motion: Callable[[float], MotionClip], config: RouterConfig,
                 faults: FaultPlan, counters: FaultCounters, *, record_truth: bool = False) -> None:
        super().__init__(config)
        self.motion, self.faults, self.counters = motion, faults, counters
        self.record_truth = record_truth
        self.suit: Suit | None = None
        self.truth: dict[str, list[Any]] = {
            k: [] for k in ("time_us", "seq", "q_sensor", "q_segment", "root_m", "present",
                            "saturated")}
        self._pending: dict[int, _Pending] = {}
        self._rng = np.random.default_rng(config.seed + 3)
        self._last_health_s = -1.0

    def configure(self, rate_hz: int, ranges: Ranges) -> None:
        if self.suit is None or rate_hz != self.rate_hz or ranges != self.ranges:
            self.suit = Suit(self.motion(float(rate_hz)), seed=self.config.seed,
                             errors=self.config.errors, site=self.config.site, ranges=ranges,
                             session=self.config.session)
        self._pending = {k: v for k, v in self._pending.items() if k <= self.taken_index}

    def due(self, host_s: float, device_us: int) -> list[bytes]:
        out = super().due(host_s, device_us)
        if self.epoch >= 0 and host_s - self._last_health_s >= 1.0:
            self._last_health_s = host_s
            body = b"".join(struct.pack("<Bbh", *sensor_health(i, device_us)) for i in range(N))
            out.append(bytes([0x02, N]) + body)
        return out

    def sample_packet(self, index: int, host_s: float) -> bytes:
        suit, f = self.suit, self.faults
        assert suit is not None
        for w in f.magnets:
            suit.disturbance_ut[w.sensor] = MAGNET_UT if w.active(host_s) else 0.0
        sample = suit.sample(index)
        link = np.zeros(N, np.uint8)
        for w in f.dropouts:
            if w.active(host_s):
                link[w.sensor] = LINK_DISCONNECTED
        dropped = link == LINK_DISCONNECTED
        self.counters.dropout_samples += int(dropped.sum())
        if f.loss:
            lost = ~dropped & (self._rng.random(N) < f.loss)
            link[lost] = LINK_LOST
            self.counters.radio_lost += int(lost.sum())
        present = link == LINK_SAMPLE
        self.counters.per_sensor_missing += ~present
        status = np.where(sample.saturated, SATURATED, 0).astype(np.uint8)
        for w in f.magnets:
            if w.active(host_s):
                status[w.sensor] |= MAG_DISTURBED
                self.counters.magnet_samples += 1
        if self.record_truth:
            self._pending[index] = _Pending(sample.q_sensor, sample.q_segment, sample.root_m,
                                            present, sample.saturated)
        return self.packet(index, link, status, sample.counts)

    def on_taken(self, index: int, time_us: int, seq: int, sent: bool) -> None:
        p = self._pending.pop(index, None)
        if p is not None and sent and self.record_truth:
            truth_row(self.truth, time_us, seq, p, p.present)


class ReplayRadio(Radio):
    """A recorded sensor sequence on the radio, sample by sample, then silence: ``counts``
    (n, 17, 9) int16 (acc, gyr, mag), ``present`` (n, 17), and per sample the period the
    sensors measured over (``dt_us``, 0: the configured one) and whether the magnetometers
    read (``mag``)."""

    def __init__(self, config: RouterConfig, counts: np.ndarray, present: np.ndarray | None = None,
                 *, dt_us: int = 0, mag: bool = True) -> None:
        super().__init__(config)
        self.counts = np.asarray(counts, np.int16)
        self.present = np.ones(self.counts.shape[:2], bool) if present is None else present
        self.dt_us, self.mag = dt_us, mag
        self.keep_log = True

    def sample_packet(self, index: int, host_s: float) -> bytes | None:
        if index >= len(self.counts):
            return None
        link = np.where(self.present[index], LINK_SAMPLE, LINK_LOST).astype(np.uint8)
        return self.packet(index, link, np.zeros(N, np.uint8), self.counts[index], self.dt_us,
                           not self.mag)


class LinkProbe:
    """A minimal host on the firmware's UART (no daemon): requests out, heartbeats twice a
    second, every frame decoded (without sequence tracking: a held-back reply is seen too). For
    tests and benchmarks that talk to the firmware directly."""

    def __init__(self, fr: FirmwareRouter, clock: Callable[[], float] = time.monotonic) -> None:
        self.fr, self.seq, self.clock = fr, 0, clock
        self.t0 = clock()
        self.decoder = Decoder(keep_unknown=True, keep_invalid=True, track_sequence=False)
        self.frames: list[Frame] = []

    def now(self) -> float:
        return self.clock() - self.t0

    def send(self, msg: Message) -> None:
        self.fr.receive(encode(msg, seq=self.seq, flags=Flags.SEQ_RESET if self.seq == 0 else 0),
                        self.now())
        self.seq += 1

    def run(self, seconds: float, until: Callable[[LinkProbe], bool] | None = None) -> None:
        """Pump for ``seconds`` or until ``until(self)`` holds."""
        end = self.now() + seconds
        beat = -1.0
        while self.now() < end:
            if self.now() - beat > 0.5:
                beat = self.now()
                self.send(Heartbeat())
            self.frames += self.decoder.feed(self.fr.pump(self.now(), 0.001))
            if until is not None and until(self):
                return
            select.select(self.fr.fds(), [], [], 0.001)

    def stream(self, mode: int, until: Callable[[LinkProbe], bool], timeout_s: float = 30.0,
               before: tuple[Message, ...] = ()) -> None:
        """Boot the board, open a session in output ``mode`` (the requests ``before`` sent
        first, a calibration to store, say) and stream until ``until``."""
        self.fr.start(self.now())
        self.run(5.0, lambda p: p.fr.radio.epoch >= 1)  # booted, took the bench's settings
        self.send(Hello(PROTOCOL_VERSION))
        for msg in before:
            self.send(msg)
        self.send(SetOutputMode(mode))
        self.send(StartStream())
        self.run(timeout_s, until)


class FirmwareRouter:
    """One router: the firmware image under QEMU, the Python sensors on its radio."""

    def __init__(self, image: Path, motion: Callable[[float], MotionClip],
                 config: RouterConfig | None = None, faults: FaultPlan | None = None, *,
                 qemu_args: tuple[str, ...] = (), radio: Radio | None = None) -> None:
        tool = qemu()
        if tool is None:
            raise FirmwareError("qemu-system-arm not found (Debian: apt-get install "
                                "qemu-system-arm): the firmware cannot run here")
        self.image = Path(image)
        if not self.image.is_file():
            raise FirmwareError(f"{self.image}: no such firmware image")
        self.config = config or RouterConfig()
        self.faults = faults or FaultPlan()
        self.counters = FaultCounters()
        self.radio = radio or SensorRadio(motion, self.config, self.faults, self.counters,
                                          record_truth=self.config.record_truth)
        self._qemu_cmd = tool
        self._qemu_args = qemu_args
        self._link_faults = LinkFaults(self.faults, self.counters, self.config.seed + 7)
        self._dir = Path(tempfile.mkdtemp(prefix="suitlink-fw-"))
        self._link_path = self._dir / "uart0"
        self._radio_fw = self._dir / "radio-fw"
        self._radio_py = self._dir / "radio-py"
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._listener.bind(str(self._link_path))
        self._listener.listen(1)
        self._radio = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._radio.bind(str(self._radio_py))
        self._radio.setblocking(False)
        self._proc: subprocess.Popen[bytes] | None = None
        self._link: socket.socket | None = None
        self._to_qemu = bytearray()
        self._from_qemu = bytearray()
        self._boot_s = 0.0
        self.boots = 0

    # -- QEMU ----------------------------------------------------------------------------------

    def command(self) -> list[str]:
        return [self._qemu_cmd, "-M", "mps2-an385", "-display", "none", "-monitor", "none",
                "-kernel", str(self.image),
                "-chardev", f"socket,id=link,path={self._link_path}", "-serial", "chardev:link",
                "-netdev", f"dgram,id=radio,local.type=unix,local.path={self._radio_fw},"
                           f"remote.type=unix,remote.path={self._radio_py}",
                "-net", "nic,netdev=radio,model=lan9118", *self._qemu_args]

    def start(self, host_s: float = 0.0) -> None:
        """Power the board up (QEMU starts; the firmware boots)."""
        if self._radio_fw.exists():
            self._radio_fw.unlink()
        self._proc = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self._listener.settimeout(10.0)
        try:
            conn, _ = self._listener.accept()
        except OSError:
            err = self._stop_qemu()
            raise FirmwareError(f"QEMU did not connect to the router's UART in 10 s: {err}") from None
        conn.setblocking(False)
        self._link = conn
        self._to_qemu.clear()
        self._from_qemu.clear()
        self._boot_s = host_s
        self.boots += 1

    def _stop_qemu(self) -> str:
        err = ""
        if self._link is not None:
            self._link.close()
            self._link = None
        if self._proc is not None:
            self._proc.kill()
            try:
                _, stderr = self._proc.communicate(timeout=5)
                err = stderr.decode(errors="replace").strip()
            except subprocess.TimeoutExpired:
                err = "QEMU did not exit"
            self._proc = None
        return err

    def restart(self, host_s: float) -> None:
        """Power cycle: QEMU stops and starts again (a router reboot)."""
        self._stop_qemu()
        self.counters.reboots += 1
        self.start(host_s)

    def close(self) -> None:
        self._stop_qemu()
        self._listener.close()
        self._radio.close()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> FirmwareRouter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    # -- bytes -----------------------------------------------------------------------------------

    def _device_us(self, host_s: float) -> int:
        return self.config.clock_start_us + int((host_s - self._boot_s) * 1e6)

    def receive(self, data: bytes, host_s: float) -> None:
        """Bytes from the host, for the firmware's UART."""
        if data and not self._link_faults.link_down(host_s):
            self._to_qemu += data

    def pump(self, host_s: float, dt_s: float) -> bytes:
        """Move what is ready between QEMU and this process; returns bytes for the host."""
        link = self._link
        if link is None:
            return b""
        if self._to_qemu:
            try:
                n = link.send(self._to_qemu)
                del self._to_qemu[:n]
            except BlockingIOError:
                pass
        try:
            while True:
                chunk = link.recv(65536)
                if not chunk:
                    break
                self._from_qemu += chunk
        except BlockingIOError:
            pass
        while True:
            try:
                pkt = self._radio.recv(2048)
            except BlockingIOError:
                break
            if len(pkt) < 14 or struct.unpack_from(">H", pkt, 12)[0] != ETHERTYPE:
                continue
            for reply in self.radio.on_packet(pkt[14:], host_s):
                self._send_radio(reply)
        for pkt in self.radio.due(host_s, self._device_us(host_s)):
            self._send_radio(pkt)
        cut = self._from_qemu.rfind(b"\x00") + 1  # whole frames only through the link faults
        if not cut:
            return b""
        wire = bytes(self._from_qemu[:cut])
        del self._from_qemu[:cut]
        self.counters.frames_sent += sum(1 for body in wire.split(b"\x00") if body)
        return self._link_faults.apply(wire, host_s, dt_s)

    def _send_radio(self, payload: bytes) -> None:
        frame = BROADCAST + SENSOR_MAC + struct.pack(">H", ETHERTYPE) + payload
        try:
            self._radio.sendto(frame, str(self._radio_fw))
        except (BlockingIOError, FileNotFoundError, ConnectionRefusedError):
            return  # QEMU is not up (or is restarting): the packet is lost, as over the air

    def fds(self) -> list[int]:
        out = [self._radio.fileno()]
        if self._link is not None:
            out.append(self._link.fileno())
        return out

    # -- the loop -----------------------------------------------------------------------------

    def serve(self, endpoint: Endpoint, *, duration_s: float | None = None,
              stop: threading.Event | None = None,
              clock: Callable[[], float] = time.monotonic) -> ServeReport:
        """Relay between ``endpoint`` and the firmware until the duration or ``stop``."""
        start = clock()
        if self._proc is None:
            self.start(0.0)
        iterations = bytes_in = bytes_out = 0
        reboots_done = 0
        now = last = 0.0
        ep_fd = getattr(endpoint, "fileno", None)
        while not (stop is not None and stop.is_set()):
            now = clock() - start
            if duration_s is not None and now >= duration_s:
                break
            for t in self.faults.reboots[reboots_done:]:
                if now >= t:
                    reboots_done += 1
                    self.restart(now)
            if not self.alive:
                raise FirmwareError(f"QEMU stopped: {self._stop_qemu()}")
            fds = self.fds() + ([ep_fd()] if callable(ep_fd) else [])
            select.select(fds, [], [], 0.002 if callable(ep_fd) else 0.001)
            data = endpoint.read(65536, timeout_s=0.0)
            bytes_in += len(data)
            now = clock() - start
            self.receive(data, now)
            out = self.pump(now, now - last)
            last = now
            if out:
                endpoint.write(out)
                bytes_out += len(out)
            iterations += 1
        return ServeReport(now, iterations, bytes_in, bytes_out)

    def save_truth(self, path: Path) -> int:
        """The ground truth of every sample the firmware sent (as Router.save_truth)."""
        radio = self.radio
        if not isinstance(radio, SensorRadio) or radio.suit is None:
            raise FirmwareError("no ground truth: the radio is not the sensor model, or the "
                                "firmware never configured it")
        return write_truth(path, radio.truth, radio.suit.mount, radio.rate_hz)

