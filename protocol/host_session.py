"""The host side of a session: handshake, configuration, streaming, liveness.

Sans-IO and driven by an injected clock (``now`` in seconds, any monotonic origin)::

    DISCONNECTED --connect()--> HANDSHAKE --DEVICE_INFO--> CONFIGURING --all ACKed--> CONFIGURED
    CONFIGURED --start_streaming()--> STREAMING --stop_streaming()--> CONFIGURED
    any state --silence > link_timeout_s, or a request out of retries--> DISCONNECTED (LinkLost)
    any connected state --frame with SEQ_RESET--> HANDSHAKE (DeviceRebooted; configuration replayed)
    DISCONNECTED --observe()--> OBSERVING (a recorded stream read back: nothing sent, no timeouts)

Every state change goes through one table, :data:`TRANSITIONS` (cause, from-state → to-state),
and one method, ``_move``, which refuses a change the table does not name and is the only place
that resets what a change forgets (the decoder with the link; the device's clock and settings
with the device).

Requests are matched to replies by sequence number (the reply's ``ref_seq``). A request without a
reply within ``timeout_s`` is sent again, up to ``retries`` times, each time with a fresh sequence
number; replies to superseded copies are still accepted. Every request the spec defines is
idempotent, so a retry that crosses a late reply is harmless.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from .catalogue import (
    Ack,
    CalibrationResult,
    DeviceInfo,
    Heartbeat,
    Hello,
    Log,
    Message,
    MsgType,
    Nack,
    NackCode,
    OrientationFrame,
    OutputMode,
    RawFrame,
    SensorEvent,
    SetOutputMode,
    SetRanges,
    SetRate,
    StartStream,
    Status,
    StopStream,
    TimeSyncRequest,
    TimeSyncResponse,
)
from .codec import PROTOCOL_VERSION, Decoder, Flags, Frame, encode
from .sequence import TimeUnwrapper
from .timesync import ClockEstimate, ClockSync

__all__ = [
    "TRANSITIONS",
    "Cause",
    "Configured",
    "Connected",
    "DeviceRebooted",
    "HostConfig",
    "HostEvent",
    "HostSession",
    "HostState",
    "LinkLost",
    "Notice",
    "ReplyReceived",
    "RequestFailed",
    "StreamFrame",
    "StreamingChanged",
    "TimeSynced",
]


_TYPE_IDS = frozenset(int(t) for t in MsgType)


class HostState(Enum):
    DISCONNECTED = "disconnected"
    HANDSHAKE = "handshake"
    CONFIGURING = "configuring"
    CONFIGURED = "configured"
    STREAMING = "streaming"
    OBSERVING = "observing"


class Cause(Enum):
    """Why the state changes; the keys of :data:`TRANSITIONS`."""

    CONNECT = "connect"  #: a link was opened: handshake from scratch
    DEVICE_INFO = "device info"  #: the reply to HELLO
    CONFIG_DONE = "config done"  #: every configuration request answered
    STREAM_ON = "stream on"  #: START_STREAM acknowledged
    STREAM_OFF = "stream off"  #: STOP_STREAM acknowledged
    REBOOT = "reboot"  #: a device frame with SEQ_RESET after the handshake
    LOST = "lost"  #: silence, or a request out of retries
    CLOSE = "close"  #: the link was closed locally
    OBSERVE = "observe"  #: reading a recorded stream back


_S = HostState
_CONNECTED = (_S.HANDSHAKE, _S.CONFIGURING, _S.CONFIGURED, _S.STREAMING)
#: (cause, from) → to. Anything not here is a bug in the caller, and raises.
TRANSITIONS: dict[tuple[Cause, HostState], HostState] = {
    **{(Cause.CONNECT, s): _S.HANDSHAKE for s in HostState},
    (Cause.DEVICE_INFO, _S.HANDSHAKE): _S.CONFIGURING,
    (Cause.CONFIG_DONE, _S.CONFIGURING): _S.CONFIGURED,
    (Cause.STREAM_ON, _S.CONFIGURED): _S.STREAMING,
    (Cause.STREAM_OFF, _S.STREAMING): _S.CONFIGURED,
    **{(Cause.REBOOT, s): _S.HANDSHAKE for s in _CONNECTED},
    (Cause.REBOOT, _S.OBSERVING): _S.OBSERVING,
    **{(Cause.LOST, s): _S.DISCONNECTED for s in _CONNECTED},
    **{(Cause.CLOSE, s): _S.DISCONNECTED for s in HostState},
    **{(Cause.OBSERVE, s): _S.OBSERVING for s in HostState},
}
#: what each cause forgets: "link" (decoder, pending requests, outgoing bytes) and/or
#: "device" (its settings, clock estimate and time unwrapping)
_FORGETS: dict[Cause, frozenset[str]] = {
    Cause.CONNECT: frozenset({"link", "device"}),
    Cause.LOST: frozenset({"link", "device"}),
    Cause.CLOSE: frozenset({"link", "device"}),
    Cause.OBSERVE: frozenset({"link", "device"}),
    Cause.REBOOT: frozenset({"device"}),
}


@dataclass(frozen=True)
class HostConfig:
    """What the host asks of the device, and its patience."""

    rate_hz: int | None = None  #: None keeps the device's rate
    ranges: tuple[int, int, int] | None = None  #: (acc g, gyr °/s, mag µT); None keeps them
    output_mode: OutputMode | None = OutputMode.RAW
    stream_on_connect: bool = False
    timeout_s: float = 0.25
    retries: int = 3
    heartbeat_s: float = 0.5
    link_timeout_s: float = 1.5
    time_sync_s: float = 1.0
    #: exchanges at the start of each link, ``time_sync_s / 8`` apart, before the steady pace:
    #: a good offset within a second instead of a noisy one from the first two exchanges
    time_sync_burst: int = 8

    def __post_init__(self) -> None:
        for name in ("timeout_s", "heartbeat_s", "link_timeout_s", "time_sync_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"HostConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.retries < 0:
            raise ValueError(f"HostConfig.retries must be ≥ 0, got {self.retries}")


@dataclass(frozen=True)
class HostEvent:
    """Base of what the host session reports."""


@dataclass(frozen=True)
class Connected(HostEvent):
    info: DeviceInfo


@dataclass(frozen=True)
class Configured(HostEvent):
    info: DeviceInfo
    refused: tuple[tuple[str, int], ...]  #: (request name, NACK code) of settings refused


@dataclass(frozen=True)
class StreamingChanged(HostEvent):
    streaming: bool


@dataclass(frozen=True)
class StreamFrame(HostEvent):
    """A RAW_FRAME or ORIENTATION_FRAME, with the host time of its sample instant."""

    frame: Frame
    device_time_us: int  #: unwrapped device clock
    host_time_s: float | None  #: None until the clock is synchronised


@dataclass(frozen=True)
class ReplyReceived(HostEvent):
    request: Message
    reply: Frame


@dataclass(frozen=True)
class RequestFailed(HostEvent):
    request: Message
    reason: str  #: "nack" or "timeout"
    nack_code: int | None = None


@dataclass(frozen=True)
class LinkLost(HostEvent):
    reason: str


@dataclass(frozen=True)
class DeviceRebooted(HostEvent):
    pass


@dataclass(frozen=True)
class TimeSynced(HostEvent):
    estimate: ClockEstimate


@dataclass(frozen=True)
class Notice(HostEvent):
    """STATUS, SENSOR_EVENT, LOG or CALIBRATION_RESULT from the device."""

    frame: Frame


@dataclass
class _Pending:
    message: Message
    seqs: list[int]
    sent_at: float
    tries: int
    on_done: Callable[[Frame | None], None] | None = None


@dataclass
class HostCounters:
    requests: int = 0
    retries: int = 0
    timeouts: int = 0
    nacks: int = 0
    link_losses: int = 0
    reboots: int = 0
    heartbeats: int = 0


class HostSession:
    """The host's protocol state machine."""

    def __init__(self, config: HostConfig | None = None) -> None:
        self.config = config or HostConfig()
        self.state = HostState.DISCONNECTED
        self.decoder = Decoder()
        self.info: DeviceInfo | None = None
        self.counters = HostCounters()
        self.clock = ClockSync()
        self.estimate: ClockEstimate | None = None
        self._unwrap = TimeUnwrapper()
        self._out = bytearray()
        self._seq = 0
        self._unsynced = True  # SEQ_RESET on every frame until the device answers HELLO
        self._pending: dict[int, _Pending] = {}  # by every seq sent for it
        self._config_queue: list[Message] = []
        self._refused: list[tuple[str, int]] = []
        self._last_rx = 0.0
        self._last_hb = 0.0
        self._last_sync = 0.0
        self._syncs_sent = 0  #: since the link (re)started: the first few come in a burst
        self._events: list[HostEvent] = []
        self._want_stream = False

    # -- public API -----------------------------------------------------------------------------

    def connect(self, now: float) -> None:
        """Start (or restart) the handshake on a freshly opened link."""
        self._move(Cause.CONNECT, now)
        self._request(Hello(PROTOCOL_VERSION, 0), now, self._on_hello)

    def disconnect(self) -> None:
        """The link was closed locally."""
        self._move(Cause.CLOSE, 0.0)

    def observe(self, now: float) -> None:
        """Read a recorded device stream back (a capture): decode and report exactly as when
        connected, but send nothing, expect no reply and never time out. Replies are taken
        as they come: a TIME_SYNC_RESPONSE still refines the clock, a CALIBRATION_RESULT is a
        Notice."""
        self._move(Cause.OBSERVE, now)

    def _move(self, cause: Cause, now: float) -> None:
        """The one place the state changes and the one place that forgets."""
        to = TRANSITIONS.get((cause, self.state))
        if to is None:
            raise RuntimeError(f"{cause.value} is not possible in state {self.state.value}")
        forgets = _FORGETS.get(cause, frozenset())
        if "link" in forgets:
            self.decoder.reset()
            self._out.clear()
            self._last_rx = self._last_hb = self._last_sync = now
            self._unsynced = True
        if forgets:
            self._pending.clear()
            self._config_queue.clear()
            self._unwrap.reset()
            self.clock = ClockSync()
            self._syncs_sent = 0
            self.estimate = None
            self.info = None
        self.state = to

    def start_streaming(self, now: float) -> None:
        if self.state not in (HostState.CONFIGURED, HostState.STREAMING):
            raise RuntimeError(f"cannot start streaming in state {self.state.value}")
        self._want_stream = True
        self._request(StartStream(), now, self._on_start)

    def stop_streaming(self, now: float) -> None:
        self._want_stream = False
        if self.state in (HostState.DISCONNECTED, HostState.OBSERVING):
            return
        self._request(StopStream(), now, self._on_stop)

    def request(self, message: Message, now: float) -> int:
        """Send any request; its outcome arrives as ReplyReceived or RequestFailed. Returns seq."""
        if self.state in (HostState.DISCONNECTED, HostState.OBSERVING):
            raise RuntimeError("not connected")
        return self._request(message, now, None)

    def data_to_send(self) -> bytes:
        data = bytes(self._out)
        self._out.clear()
        return data

    @property
    def streaming(self) -> bool:
        return self.state is HostState.STREAMING

    @property
    def pending_requests(self) -> list[Message]:
        seen: list[Message] = []
        for p in self._pending.values():
            if all(p.message is not s for s in seen):
                seen.append(p.message)
        return seen

    def receive_data(self, data: bytes, now: float) -> list[HostEvent]:
        events = self._events
        observing = self.state is HostState.OBSERVING
        for frame in self.decoder.feed(data):
            if self.state is HostState.DISCONNECTED:
                continue
            self._last_rx = now
            if frame.flags & Flags.SEQ_RESET and self.info is not None:
                self.counters.reboots += 1
                events.append(DeviceRebooted())
                self._restart_handshake(now)
                if not frame.is_response:
                    continue
            if observing:
                self._observe_frame(frame, now)
            else:
                self._dispatch(frame, now)
        return self._take_events()

    def tick(self, now: float) -> list[HostEvent]:
        """Let time pass: retries, heartbeats, time sync, link-loss detection."""
        if self.state in (HostState.DISCONNECTED, HostState.OBSERVING):
            return self._take_events()
        cfg = self.config
        if now - self._last_rx > cfg.link_timeout_s:
            self._lose(f"no frame from the device for {now - self._last_rx:.3f} s", now)
            return self._take_events()
        for p in list({id(p): p for p in self._pending.values()}.values()):
            if now - p.sent_at >= cfg.timeout_s:
                if p.tries > cfg.retries:
                    self._finish(p)
                    self.counters.timeouts += 1
                    self._events.append(RequestFailed(p.message, "timeout"))
                    self._lose(f"{p.message.TYPE.name} got no reply after {p.tries} tries", now)
                    return self._take_events()
                self.counters.retries += 1
                self._send_copy(p, now)
        if self.info is not None and now - self._last_hb >= cfg.heartbeat_s:
            self._last_hb = now
            self.counters.heartbeats += 1
            self._request(Heartbeat(), now, None, quiet=True)
        pace = cfg.time_sync_s / 8 if self._syncs_sent < cfg.time_sync_burst else cfg.time_sync_s
        if self.info is not None and now - self._last_sync >= pace:
            self._last_sync = now
            self._syncs_sent += 1
            self._request(TimeSyncRequest(int(now * 1e6)), now, None, quiet=True)
        return self._take_events()

    # -- internals ------------------------------------------------------------------------------

    def _take_events(self) -> list[HostEvent]:
        events, self._events = self._events, []
        return events

    def _restart_handshake(self, now: float) -> None:
        self._move(Cause.REBOOT, now)
        if self.state is HostState.HANDSHAKE:
            self._request(Hello(PROTOCOL_VERSION, 0), now, self._on_hello)

    def _lose(self, reason: str, now: float) -> None:
        self.counters.link_losses += 1
        self._move(Cause.LOST, now)
        self._events.append(LinkLost(reason))

    def _observe_frame(self, frame: Frame, now: float) -> None:
        """A frame of a recorded stream: as :meth:`_dispatch`, without requests to match."""
        msg = frame.message
        if isinstance(msg, (RawFrame, OrientationFrame)) or not frame.is_response:
            self._dispatch(frame, now)
        elif isinstance(msg, TimeSyncResponse):
            self._on_time_sync(msg, now)
        elif isinstance(msg, CalibrationResult):
            self._events.append(Notice(frame))
        elif isinstance(msg, DeviceInfo):
            self.info = msg

    def _send_frame(self, message: Message, now: float) -> int:
        seq = self._seq
        flags = Flags.SEQ_RESET if self._unsynced else 0
        self._out += encode(message, seq=seq, time_us=int(now * 1e6) & 0xFFFFFFFF, flags=flags)
        self._seq = (seq + 1) & 0xFFFF
        return seq

    def _request(self, message: Message, now: float,
                 on_done: Callable[[Frame | None], None] | None, quiet: bool = False) -> int:
        if not quiet:
            self.counters.requests += 1
        p = _Pending(message, [], now, 0, on_done)
        return self._send_copy(p, now)

    def _send_copy(self, p: _Pending, now: float) -> int:
        seq = self._send_frame(p.message, now)
        p.seqs.append(seq)
        p.sent_at = now
        p.tries += 1
        self._pending[seq] = p
        return seq

    def _finish(self, p: _Pending) -> None:
        for s in p.seqs:
            self._pending.pop(s, None)

    def _dispatch(self, frame: Frame, now: float) -> None:
        msg = frame.message
        if isinstance(msg, (RawFrame, OrientationFrame)):
            dev_us = self._unwrap.unwrap(frame.time_us)
            host_s = None
            if self.estimate is not None:
                host_s = self.estimate.device_to_host_us(dev_us) / 1e6
            self._events.append(StreamFrame(frame, dev_us, host_s))
            return
        if frame.is_response and isinstance(msg, CalibrationResult):
            # the end of a CALIBRATE whose ACK already closed the request
            self._events.append(Notice(frame))
            return
        if frame.is_response:
            p = self._pending.get(frame.ref_seq)
            if p is None:
                return  # a late reply to a request already answered or abandoned
            self._finish(p)
            if isinstance(msg, Nack):
                self.counters.nacks += 1
                if p.on_done is not None:
                    p.on_done(frame)
                else:
                    self._events.append(RequestFailed(p.message, "nack", msg.code))
                return
            if isinstance(msg, TimeSyncResponse):
                self._on_time_sync(msg, now)
            if p.on_done is not None:
                p.on_done(frame)
            elif not isinstance(msg, (Heartbeat, TimeSyncResponse)):
                self._events.append(ReplyReceived(p.message, frame))
            return
        if isinstance(msg, (Status, SensorEvent, Log, CalibrationResult)):
            self._events.append(Notice(frame))

    def _on_time_sync(self, msg: TimeSyncResponse, now: float) -> None:
        t4 = now * 1e6
        t2 = self._unwrap.unwrap(msg.device_rx_us)
        t3 = self._unwrap.unwrap(msg.device_tx_us)
        try:
            est = self.clock.add(float(msg.host_time_us), float(t2), float(t3), t4)
        except ValueError:
            return  # an exchange that contradicts itself (clock stepped): not used
        if est is not None:
            self.estimate = est
            self._events.append(TimeSynced(est))

    # -- handshake and configuration ------------------------------------------------------------

    def _on_hello(self, frame: Frame | None) -> None:
        msg = frame.message if frame is not None else None
        if isinstance(msg, Nack):
            self._events.append(RequestFailed(Hello(PROTOCOL_VERSION), "nack", msg.code))
            self._lose(f"device refused HELLO: {NackCode(msg.code).name}", self._last_rx)
            return
        if not isinstance(msg, DeviceInfo):
            return
        self._unsynced = False
        self._move(Cause.DEVICE_INFO, self._last_rx)
        self.info = msg
        self._events.append(Connected(msg))
        cfg = self.config
        queue: list[Message] = []
        if cfg.output_mode is not None:
            queue.append(SetOutputMode(int(cfg.output_mode)))
        if cfg.rate_hz is not None:
            queue.append(SetRate(cfg.rate_hz))
        if cfg.ranges is not None:
            queue.append(SetRanges(*cfg.ranges))
        self._config_queue = queue
        self._refused = []
        self._next_config(self._last_rx)

    def _next_config(self, now: float) -> None:
        if self._config_queue:
            self._request(self._config_queue.pop(0), now, self._on_config)
            return
        self._move(Cause.CONFIG_DONE, now)
        assert self.info is not None
        self._events.append(Configured(self.info, tuple(self._refused)))
        if self._want_stream or self.config.stream_on_connect:
            self.start_streaming(now)

    def _on_config(self, frame: Frame | None) -> None:
        if frame is None:
            return
        msg = frame.message
        if isinstance(msg, Nack):
            name = MsgType(msg.req_type).name if msg.req_type in _TYPE_IDS else str(msg.req_type)
            self._refused.append((name, msg.code))
        elif isinstance(msg, Ack) and self.info is not None:
            self.info = _apply(self.info, msg.req_type, self.config)
        self._next_config(self._last_rx)

    def _on_start(self, frame: Frame | None) -> None:
        if frame is not None and isinstance(frame.message, Ack):
            if self.state is HostState.CONFIGURED:
                self._move(Cause.STREAM_ON, self._last_rx)
                self._events.append(StreamingChanged(True))
        elif frame is not None and isinstance(frame.message, Nack):
            self._want_stream = False
            self._events.append(RequestFailed(StartStream(), "nack", frame.message.code))

    def _on_stop(self, frame: Frame | None) -> None:
        ok = frame is not None and isinstance(frame.message, Ack)
        if ok and self.state is HostState.STREAMING:
            self._move(Cause.STREAM_OFF, self._last_rx)
            self._events.append(StreamingChanged(False))


def _apply(info: DeviceInfo, req_type: int, cfg: HostConfig) -> DeviceInfo:
    """The device's settings after an ACKed configuration request."""
    if req_type == MsgType.SET_RATE and cfg.rate_hz is not None:
        return dataclasses.replace(info, rate_hz=cfg.rate_hz)
    if req_type == MsgType.SET_OUTPUT_MODE and cfg.output_mode is not None:
        return dataclasses.replace(info, output_mode=int(cfg.output_mode))
    if req_type == MsgType.SET_RANGES and cfg.ranges is not None:
        a, g, m = cfg.ranges
        return dataclasses.replace(info, acc_range_g=a, gyr_range_dps=g, mag_range_ut=m,
                                   acc_lsb_g=a / 32768.0, gyr_lsb_dps=g / 32768.0,
                                   mag_lsb_ut=m / 32768.0)
    return info

