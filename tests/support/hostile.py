"""A hostile router for tests: a real DeviceSession on a mem:// cable in simulated time, whose
every frame and every byte a test can shape.

It answers the host as the spec says (handshake, configuration, heartbeats, time sync) and,
while streaming, sends one stream frame per period made by ``make_frame(k)`` (a RAW_FRAME of a
suit standing still by default). A test can replace the DEVICE_INFO it announces, queue raw bytes
(``inject``), jump or reorder its sequence numbers (``seq_script``), reboot it, or make it fall
silent; it counts what it did, so a test can check the daemon's status counts the same.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from suitlink.emulator.router import default_device_info
from suitlink.protocol import Decoder, DeviceInfo, Message, RawFrame
from suitlink.protocol.device_session import DeviceSession
from suitlink.transport import LinkError, MemLink, mem_pair

N = 17
#: a sensor at rest, flat, in a 20 µT horizontal / 40 µT vertical field (default scales)
_ACC_1G = round(1 / (16 / 32768))
_MAG_H = round(20 / (4900 / 32768))
_MAG_V = round(-40 / (4900 / 32768))
REST = np.tile(np.array([0, 0, _ACC_1G, 0, 0, 0, 0, _MAG_H, _MAG_V], np.int16), (N, 1))


def rest_frame(k: int) -> Message:
    return RawFrame.from_slots(REST)


@dataclass
class HostileCounts:
    stream_frames: int = 0  #: stream frames put on the wire
    injected: int = 0  #: raw byte chunks put on the wire
    seq_skipped: int = 0  #: sequence numbers never sent (frames the host must count lost)


@dataclass
class HostileRouter:
    info: DeviceInfo = field(default_factory=lambda: default_device_info(100))
    make_frame: Callable[[int], Message] = rest_frame
    #: k → the sequence number to send stream frame k with (None: the session's own counter)
    seq_script: Callable[[int], int] | None = None
    silent: bool = False
    counts: HostileCounts = field(default_factory=HostileCounts)

    def __post_init__(self) -> None:
        self.session = DeviceSession(self.info)
        self.device: MemLink | None = None
        self.plugged = True
        self.k = 0
        self._t_us = 0
        self._next_us: int | None = None
        self._inject: list[bytes] = []
        #: every sequence number this router put on the wire, replies included (read back from
        #: the wire itself, so a test knows exactly which numbers were never sent)
        self.sent_seqs: list[int] = []
        self._wire = Decoder(keep_unknown=True, keep_invalid=True, track_sequence=False)

    # -- the cable ---------------------------------------------------------------------------------

    def factory(self, url: str, **_: object) -> MemLink:
        if not self.plugged:
            raise LinkError(f"{url}: no such device")
        host, self.device = mem_pair("hostile")
        return host

    def inject(self, data: bytes) -> None:
        """Bytes to put on the wire at the next advance, as they are."""
        self._inject.append(data)

    def reboot(self) -> None:
        self.session.reboot()
        self._next_us = None

    def advance(self, t_s: float) -> None:
        now_us = round(t_s * 1e6)
        dev = self.device
        if dev is None or dev.closed:
            return
        try:
            data = dev.read()
        except LinkError:  # the host closed its end: this cable is dead, wait for a new one
            self.device = None
            return
        self.session.receive_data(data, now_us)
        self.session.tick(now_us)
        period = round(1e6 / self.session.info.rate_hz)
        if self.session.streaming and not self.silent:
            if self._next_us is None:
                self._next_us = now_us
            while self._next_us <= now_us:
                self._send_stream(self._next_us)
                self._next_us += period
        else:
            self._next_us = None
        out = self.session.data_to_send()
        self.sent_seqs += [f.seq for f in self._wire.feed(out)]
        for chunk in self._inject:
            out += chunk
            self.counts.injected += 1
        self._inject.clear()
        if out and not self.silent:
            try:
                dev.write(out)
            except LinkError:
                self.device = None

    def _send_stream(self, t_us: int) -> None:
        msg = self.make_frame(self.k)
        if self.seq_script is None:
            self.session.send(msg, t_us)
        else:  # the replies that follow go on from the scripted number
            self.session._seq = self.seq_script(self.k) & 0xFFFF
            self.session.send(msg, t_us)
        self.k += 1
        self.counts.stream_frames += 1


def run(daemon, router: HostileRouter, clock: list[float], seconds: float,  # type: ignore[no-untyped-def]
        dt: float = 0.005, each: Callable[[], object] | None = None) -> float:
    """Step the daemon and the hostile router together in simulated time (and ``each`` after
    every step: a test draining its UDP socket)."""
    t = clock[0]
    for _ in range(round(seconds / dt)):
        t += dt
        clock[0] = t
        router.advance(t)
        daemon.step(t)
        if each is not None:
            each()
    return t
