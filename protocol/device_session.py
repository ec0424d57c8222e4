"""The device side of a session: what a router must answer, and how.

Sans-IO: bytes from the host go into :meth:`DeviceSession.receive_data` with the device clock;
bytes for the host come out of :meth:`DeviceSession.data_to_send`. The session answers every
request itself (ACK, NACK, DEVICE_INFO, TIME_SYNC_RESPONSE, HEARTBEAT) and tells the application,
through the returned events, what changed or what it must do (start streaming, calibrate, report
status). Nothing the host sends can raise out of it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum

from .catalogue import (
    MESSAGES,
    Ack,
    Calibrate,
    CalibrationResult,
    DeviceInfo,
    Direction,
    GetStatus,
    Heartbeat,
    Hello,
    Message,
    MsgType,
    Nack,
    NackCode,
    SetMagCalibration,
    SetOutputMode,
    SetRanges,
    SetRate,
    StartStream,
    StopStream,
    TimeSyncRequest,
    TimeSyncResponse,
)
from .codec import PROTOCOL_MAJOR, Decoder, Flags, Frame, encode
from .payload import Malformed, Unknown

__all__ = [
    "HOST_SILENCE_US",
    "CalibrationRequested",
    "ConfigChanged",
    "DeviceEvent",
    "DeviceSession",
    "DeviceState",
    "MagCalibrationStored",
    "StatusRequested",
    "StreamingChanged",
]

#: A streaming device that hears nothing from the host for this long stops streaming.
HOST_SILENCE_US = 5_000_000


class DeviceState(Enum):
    IDLE = "idle"  #: no session: only HELLO and the always-allowed requests are taken
    SESSION = "session"
    STREAMING = "streaming"


@dataclass(frozen=True)
class DeviceEvent:
    """Base of what the device session reports to the application."""


@dataclass(frozen=True)
class StreamingChanged(DeviceEvent):
    streaming: bool
    reason: str


@dataclass(frozen=True)
class ConfigChanged(DeviceEvent):
    info: DeviceInfo


@dataclass(frozen=True)
class CalibrationRequested(DeviceEvent):
    kind: int
    sensor_mask: int
    duration_ms: int
    ref_seq: int


@dataclass(frozen=True)
class MagCalibrationStored(DeviceEvent):
    request: SetMagCalibration


@dataclass(frozen=True)
class StatusRequested(DeviceEvent):
    ref_seq: int


# Requests allowed without a session (HELLO opens one).
_ANY_STATE = {MsgType.HELLO, MsgType.STOP_STREAM, MsgType.HEARTBEAT, MsgType.TIME_SYNC_REQUEST,
              MsgType.GET_STATUS}


class DeviceSession:
    """Answers a host as the spec says. ``info`` gives the capabilities and initial settings."""

    def __init__(self, info: DeviceInfo) -> None:
        self.info = dataclasses.replace(info, streaming=0)
        self.state = DeviceState.IDLE
        self.decoder = Decoder(keep_unknown=True, keep_invalid=True)
        self._out = bytearray()
        self._seq = 0
        self._unsynced = True  # SEQ_RESET on every frame from boot until a HELLO is taken
        self._last_heard_us: int | None = None
        self.calibrating: int | None = None  #: ref_seq of the running CALIBRATE, if any
        self.nacks_sent: dict[int, int] = {}

    # -- output ---------------------------------------------------------------------------------

    def send(self, message: Message, now_us: int, *, ref_seq: int | None = None) -> None:
        """Queue a frame for the host (stream frames, STATUS, LOG, SENSOR_EVENT, ...)."""
        flags = 0
        if ref_seq is not None:
            flags |= Flags.RESPONSE
        if self._unsynced:
            flags |= Flags.SEQ_RESET
        self._out += encode(message, seq=self._seq, time_us=now_us & 0xFFFFFFFF, flags=flags,
                            ref_seq=ref_seq or 0)
        self._seq = (self._seq + 1) & 0xFFFF

    def next_seq(self) -> int:
        return self._seq

    def data_to_send(self) -> bytes:
        data = bytes(self._out)
        self._out.clear()
        return data

    def reboot(self) -> None:
        """Power cycle: counter from 0 with SEQ_RESET, no session, stream stopped."""
        self._seq = 0
        self._unsynced = True
        self.state = DeviceState.IDLE
        self.info = dataclasses.replace(self.info, streaming=0)
        self.decoder.reset()
        self.calibrating = None
        self._out.clear()
        self._last_heard_us = None

    @property
    def streaming(self) -> bool:
        return self.state is DeviceState.STREAMING

    # -- input ----------------------------------------------------------------------------------

    def receive_data(self, data: bytes, now_us: int) -> list[DeviceEvent]:
        events: list[DeviceEvent] = []
        for frame in self.decoder.feed(data):
            self._last_heard_us = now_us
            self._handle(frame, now_us, events)
        return events

    def tick(self, now_us: int) -> list[DeviceEvent]:
        """Let time pass: a streaming device stops after :data:`HOST_SILENCE_US` of silence."""
        events: list[DeviceEvent] = []
        if self._last_heard_us is None:
            self._last_heard_us = now_us
        if self.streaming and now_us - self._last_heard_us > HOST_SILENCE_US:
            self._set_streaming(False, "host silent", events)
        return events

    def finish_calibration(self, result: CalibrationResult, now_us: int) -> None:
        """Report the end of the running calibration to the host."""
        ref = self.calibrating
        self.calibrating = None
        self.send(result, now_us, ref_seq=ref if ref is not None else 0)

    # -- request handling -----------------------------------------------------------------------

    def _nack(self, req_type: int, code: NackCode, ref: int, now_us: int, field: int = 255) -> None:
        self.nacks_sent[int(code)] = self.nacks_sent.get(int(code), 0) + 1
        self.send(Nack(req_type & 0xFF, int(code), field), now_us, ref_seq=ref)

    def _set_streaming(self, on: bool, reason: str, events: list[DeviceEvent]) -> None:
        if on == self.streaming:
            return
        self.state = DeviceState.STREAMING if on else DeviceState.SESSION
        self.info = dataclasses.replace(self.info, streaming=int(on))
        events.append(StreamingChanged(on, reason))

    def _handle(self, frame: Frame, now_us: int, events: list[DeviceEvent]) -> None:
        msg = frame.message
        ref = frame.seq
        if frame.is_response:
            return  # replies from the host (none are defined) are not requests
        if isinstance(msg, Unknown):
            self._nack(msg.msg_type, NackCode.UNKNOWN_MESSAGE, ref, now_us)
            return
        if isinstance(msg, Malformed):
            if MESSAGES[msg.msg_type].DIRECTION is Direction.DEVICE_TO_HOST:
                # not a request, whatever its payload: the spec's answer to any such type
                self._nack(msg.msg_type, NackCode.UNKNOWN_MESSAGE, ref, now_us)
                return
            err = msg.error
            code = NackCode.BAD_LENGTH if err.bad_length else NackCode.BAD_PARAMETER
            self._nack(msg.msg_type, code, ref, now_us, err.field_index)
            return
        t = msg.TYPE
        if msg.DIRECTION is Direction.DEVICE_TO_HOST:
            self._nack(t, NackCode.UNKNOWN_MESSAGE, ref, now_us)
            return
        if self.state is DeviceState.IDLE and t not in _ANY_STATE:
            self._nack(t, NackCode.WRONG_STATE, ref, now_us)
            return
        info = self.info
        if isinstance(msg, Hello):
            if msg.host_version >> 4 != PROTOCOL_MAJOR:
                self._nack(t, NackCode.UNSUPPORTED_VERSION, ref, now_us, 0)
                return
            self._set_streaming(False, "hello", events)
            self.state = DeviceState.SESSION
            self._unsynced = False
            self.send(self.info, now_us, ref_seq=ref)
        elif isinstance(msg, StartStream):
            self._set_streaming(True, "start", events)
            self.send(Ack(t), now_us, ref_seq=ref)
        elif isinstance(msg, StopStream):
            self._set_streaming(False, "stop", events)
            self.send(Ack(t), now_us, ref_seq=ref)
        elif isinstance(msg, Heartbeat):
            self.send(Heartbeat(), now_us, ref_seq=ref)
        elif isinstance(msg, TimeSyncRequest):
            self.send(TimeSyncResponse(msg.host_time_us, now_us & 0xFFFFFFFF,
                                       now_us & 0xFFFFFFFF), now_us, ref_seq=ref)
        elif isinstance(msg, GetStatus):
            events.append(StatusRequested(ref))
        elif isinstance(msg, (SetRate, SetRanges, SetOutputMode)):
            if self.streaming:
                self._nack(t, NackCode.WRONG_STATE, ref, now_us)
                return
            if isinstance(msg, SetRate):
                if msg.rate_hz not in info.rates_hz:
                    self._nack(t, NackCode.BAD_PARAMETER, ref, now_us, 0)
                    return
                self.info = dataclasses.replace(info, rate_hz=msg.rate_hz)
            elif isinstance(msg, SetRanges):
                for i, (value, allowed) in enumerate(
                    ((msg.acc_range_g, info.acc_ranges_g), (msg.gyr_range_dps, info.gyr_ranges_dps),
                     (msg.mag_range_ut, info.mag_ranges_ut))):
                    if value not in allowed:
                        self._nack(t, NackCode.BAD_PARAMETER, ref, now_us, i)
                        return
                self.info = _with_ranges(info, msg)
            else:
                self.info = dataclasses.replace(info, output_mode=msg.mode)
            self.send(Ack(t), now_us, ref_seq=ref)
            events.append(ConfigChanged(self.info))
        elif isinstance(msg, Calibrate):
            if msg.sensor_mask >> info.sensor_count:
                self._nack(t, NackCode.BAD_PARAMETER, ref, now_us, 1)
                return
            if self.calibrating is not None:
                self._nack(t, NackCode.BUSY, ref, now_us)
                return
            self.calibrating = ref
            self.send(Ack(t), now_us, ref_seq=ref)
            events.append(CalibrationRequested(msg.kind, msg.sensor_mask, msg.duration_ms, ref))
        elif isinstance(msg, SetMagCalibration):
            if msg.sensor >= info.sensor_count:
                self._nack(t, NackCode.BAD_PARAMETER, ref, now_us, 0)
                return
            self.send(Ack(t), now_us, ref_seq=ref)
            events.append(MagCalibrationStored(msg))
        else:  # pragma: no cover - every host-to-device type is handled above
            self._nack(t, NackCode.INTERNAL, ref, now_us)


def _with_ranges(info: DeviceInfo, msg: SetRanges) -> DeviceInfo:
    """New ranges and the LSB scales that follow from them (int16 spans ±full scale)."""
    return dataclasses.replace(
        info,
        acc_range_g=msg.acc_range_g,
        gyr_range_dps=msg.gyr_range_dps,
        mag_range_ut=msg.mag_range_ut,
        acc_lsb_g=msg.acc_range_g / 32768.0,
        gyr_lsb_dps=msg.gyr_range_dps / 32768.0,
        mag_lsb_ut=msg.mag_range_ut / 32768.0,
    )
