"""The message catalogue: one table that describes every message of the wire protocol.

Each message is a frozen dataclass whose ``FIELDS`` lists its payload in wire order, with the wire
type, unit, valid range and meaning of every field. The codec (:mod:`.codec`), the construct
definitions (:mod:`.declarative`), ``suitlink spec`` and the tables of docs/protocol.md are all derived
from, or checked against, this table.

Wire types: ``u8 i8 u16 i16 u32 i32 u64 f32`` little-endian; ``T[n]`` a fixed array of n items;
``T[]`` a list of items after a u8 count; ``str`` UTF-8 text after a u8 byte length; a record name
(``SensorStatus``) stands for its own fields in order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

__all__ = [
    "MESSAGES",
    "ORIENTATION_ENTRY",
    "RAW_ENTRY",
    "SENSOR_SLOTS",
    "Ack",
    "Calibrate",
    "CalibrationKind",
    "CalibrationResult",
    "DeviceInfo",
    "Direction",
    "Field",
    "GetStatus",
    "Heartbeat",
    "Hello",
    "Log",
    "LogLevel",
    "Message",
    "MsgType",
    "Nack",
    "NackCode",
    "OrientationFrame",
    "OutputMode",
    "Placement",
    "RawFrame",
    "Record",
    "SensorEvent",
    "SensorEventKind",
    "SensorStatus",
    "SensorStatusBits",
    "SetMagCalibration",
    "SetOutputMode",
    "SetRanges",
    "SetRate",
    "StartStream",
    "Status",
    "StopStream",
    "TimeSyncRequest",
    "TimeSyncResponse",
    "message_class",
]

#: Sensor slots of the suit. The wire format allows up to 32 (the presence mask is a u32).
SENSOR_SLOTS = 17
MAX_SENSORS = 32


class MsgType(IntEnum):
    """Message type ids. 0x01-0x7F travel host -> device, 0x80-0xFF device -> host;
    HEARTBEAT travels both ways."""

    HELLO = 0x01
    START_STREAM = 0x02
    STOP_STREAM = 0x03
    SET_RATE = 0x04
    SET_RANGES = 0x05
    SET_OUTPUT_MODE = 0x06
    CALIBRATE = 0x07
    SET_MAG_CALIBRATION = 0x08
    TIME_SYNC_REQUEST = 0x09
    HEARTBEAT = 0x0A
    GET_STATUS = 0x0B
    DEVICE_INFO = 0x80
    ACK = 0x81
    NACK = 0x82
    TIME_SYNC_RESPONSE = 0x83
    STATUS = 0x84
    SENSOR_EVENT = 0x85
    LOG = 0x86
    CALIBRATION_RESULT = 0x87
    RAW_FRAME = 0x90
    ORIENTATION_FRAME = 0x91


class Direction(IntEnum):
    HOST_TO_DEVICE = 1
    DEVICE_TO_HOST = 2
    BOTH = 3


class NackCode(IntEnum):
    """Why a request was refused."""

    UNKNOWN_MESSAGE = 1  #: the device does not implement this message type
    BAD_LENGTH = 2  #: the payload is shorter or longer than the message allows
    BAD_PARAMETER = 3  #: a field is out of range or not supported by this device
    WRONG_STATE = 4  #: the request is not allowed in the device's current state
    BUSY = 5  #: the device cannot take the request now (e.g. calibrating); retry later
    INTERNAL = 6  #: the device failed while carrying the request out
    UNSUPPORTED_VERSION = 7  #: HELLO named a major protocol version the device does not speak


class OutputMode(IntEnum):
    RAW = 1  #: RAW_FRAME only; the host runs the filter
    ORIENTATION = 2  #: ORIENTATION_FRAME only; the router runs the filter
    BOTH = 3  #: both frames for every sample, RAW_FRAME first


class CalibrationKind(IntEnum):
    GYRO_BIAS = 1  #: hold still; the device averages the gyroscope
    MAGNETOMETER = 2  #: rotate each sensor through all orientations; the device fits an ellipsoid


class SensorEventKind(IntEnum):
    CONNECTED = 1
    LOST = 2


class LogLevel(IntEnum):
    DEBUG = 0
    INFO = 1
    WARNING = 2
    ERROR = 3


class SensorStatusBits(IntEnum):
    """Bits of the per-sensor status byte of RAW_FRAME and ORIENTATION_FRAME."""

    SATURATED = 0x01  #: an axis of this sample reached its full-scale limit
    STALE = 0x02  #: no new sample arrived from the sensor; the values repeat the last one
    MAG_DISTURBED = 0x04  #: the magnetometer reading is flagged as disturbed


class Placement(IntEnum):
    """Where a sensor slot sits on the body (the 17-sensor layout)."""

    PELVIS = 0
    T8 = 1
    HEAD = 2
    RIGHT_SHOULDER = 3
    RIGHT_UPPER_ARM = 4
    RIGHT_FOREARM = 5
    RIGHT_HAND = 6
    LEFT_SHOULDER = 7
    LEFT_UPPER_ARM = 8
    LEFT_FOREARM = 9
    LEFT_HAND = 10
    RIGHT_UPPER_LEG = 11
    RIGHT_LOWER_LEG = 12
    RIGHT_FOOT = 13
    LEFT_UPPER_LEG = 14
    LEFT_LOWER_LEG = 15
    LEFT_FOOT = 16
    UNASSIGNED = 255


_INT_LIMITS: dict[str, tuple[int, int]] = {
    "u8": (0, 0xFF),
    "i8": (-0x80, 0x7F),
    "u16": (0, 0xFFFF),
    "i16": (-0x8000, 0x7FFF),
    "u32": (0, 0xFFFFFFFF),
    "i32": (-0x80000000, 0x7FFFFFFF),
    "u64": (0, 0xFFFFFFFFFFFFFFFF),
}
SCALAR_FORMATS: dict[str, str] = {
    "u8": "B",
    "i8": "b",
    "u16": "H",
    "i16": "h",
    "u32": "I",
    "i32": "i",
    "u64": "Q",
    "f32": "f",
}


@dataclass(frozen=True)
class Field:
    """One payload field in wire order.

    ``wire`` is a scalar type; ``count`` > 1 makes a fixed array; ``prefixed`` a u8-counted list;
    ``record`` a list of records; ``text`` a u8-length-prefixed UTF-8 string. ``lo``/``hi`` bound every
    item (inclusive); ``choices`` restricts it to an enum's values.
    """

    name: str
    wire: str
    unit: str = ""
    doc: str = ""
    lo: float | None = None
    hi: float | None = None
    count: int = 1
    prefixed: bool = False
    max_items: int = 255
    record: type[Record] | None = None
    choices: type[IntEnum] | None = None
    text: bool = False

    @property
    def type_name(self) -> str:
        """The wire type as written in the spec."""
        if self.text:
            return "str"
        base = self.record.__name__ if self.record is not None else self.wire
        if self.prefixed:
            return f"{base}[]"
        if self.count > 1:
            return f"{base}[{self.count}]"
        return base

    @property
    def range_text(self) -> str:
        """The valid range as written in the spec."""
        if self.choices is not None:
            return ", ".join(f"{int(c)}={c.name}" for c in self.choices)
        if self.text:
            return f"≤ {self.max_items} bytes"
        if self.record is not None:
            return f"≤ {self.max_items} items"
        lo, hi = self.bounds()
        if self.wire != "f32" or (math.isfinite(lo) and math.isfinite(hi)):
            rng = f"{_num(lo)}..{_num(hi)}"
        elif math.isfinite(lo):
            rng = f"≥ {_num(lo)}"
        else:
            rng = "finite"
        if self.prefixed:
            return f"≤ {self.max_items} items, each {rng}"
        return rng

    def bounds(self) -> tuple[float, float]:
        if self.wire == "f32":
            lo = -math.inf if self.lo is None else self.lo
            hi = math.inf if self.hi is None else self.hi
            return lo, hi
        wlo, whi = _INT_LIMITS[self.wire]
        return (wlo if self.lo is None else self.lo, whi if self.hi is None else self.hi)

    def check_item(self, value: Any) -> str | None:
        """Why ``value`` is not a valid item of this field, or None."""
        if self.choices is not None:
            try:
                self.choices(value)
            except ValueError:
                return f"{self.name}={value!r} is not one of {self.range_text}"
            return None
        lo, hi = self.bounds()
        if self.wire == "f32":
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                return f"{self.name}={value!r} is not a finite number"
        elif not isinstance(value, int) or isinstance(value, bool):
            return f"{self.name}={value!r} is not an integer"
        if not lo <= value <= hi:
            return f"{self.name}={value!r} is outside {_num(lo)}..{_num(hi)}"
        return None


def _num(x: float) -> str:
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return str(x)


class Record:
    """Base of fixed-layout records that appear in lists inside a payload."""

    FIELDS: ClassVar[tuple[Field, ...]] = ()


class Message:
    """Base of every message; subclasses are frozen dataclasses registered in :data:`MESSAGES`."""

    TYPE: ClassVar[MsgType]
    DIRECTION: ClassVar[Direction]
    FIELDS: ClassVar[tuple[Field, ...]] = ()
    #: Whether the receiver answers this message (ACK, NACK or a named reply).
    REPLY: ClassVar[str] = ""
    DOC: ClassVar[str] = ""


MESSAGES: dict[int, type[Message]] = {}


def _register(cls: type[Message]) -> type[Message]:
    if cls.TYPE in MESSAGES:
        raise RuntimeError(f"duplicate message type {cls.TYPE!r}")
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    expected = [f.name for f in cls.FIELDS]
    if cls.TYPE not in (MsgType.RAW_FRAME, MsgType.ORIENTATION_FRAME) and names != expected:
        raise RuntimeError(f"{cls.__name__}: dataclass fields {names} != FIELDS {expected}")
    MESSAGES[cls.TYPE] = cls
    return cls


def message_class(msg_type: int) -> type[Message] | None:
    """The class registered for a type id, or None."""
    return MESSAGES.get(msg_type)


# --------------------------------------------------------------------------------------------------
# Host -> device requests


@_register
@dataclass(frozen=True, slots=True)
class Hello(Message):
    TYPE = MsgType.HELLO
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "DEVICE_INFO"
    DOC = (
        "Opens a session. The device stops streaming, keeps its configuration and answers "
        "DEVICE_INFO, or NACK UNSUPPORTED_VERSION if it does not speak the host's major version."
    )
    FIELDS = (
        Field("host_version", "u8", doc="host's protocol version, major × 16 + minor"),
        Field("host_nonce", "u32", doc="any value; lets a host tell its sessions apart in logs"),
    )
    host_version: int
    host_nonce: int = 0


@_register
@dataclass(frozen=True, slots=True)
class StartStream(Message):
    TYPE = MsgType.START_STREAM
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "ACK"
    DOC = "Starts sending frames in the current output mode at the current rate. Needs a session."


@_register
@dataclass(frozen=True, slots=True)
class StopStream(Message):
    TYPE = MsgType.STOP_STREAM
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "ACK"
    DOC = "Stops the stream. Allowed in any state (idempotent)."


@_register
@dataclass(frozen=True, slots=True)
class SetRate(Message):
    TYPE = MsgType.SET_RATE
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "ACK"
    DOC = (
        "Sets the sample rate. Not while streaming (WRONG_STATE); a rate the device does not "
        "list in DEVICE_INFO.rates_hz is BAD_PARAMETER."
    )
    FIELDS = (Field("rate_hz", "u16", "Hz", "sample rate", lo=1, hi=2000),)
    rate_hz: int


@_register
@dataclass(frozen=True, slots=True)
class SetRanges(Message):
    TYPE = MsgType.SET_RANGES
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "ACK"
    DOC = "Sets the full-scale ranges. Not while streaming; values must be among DEVICE_INFO's lists."
    FIELDS = (
        Field("acc_range_g", "u8", "g", "accelerometer full scale (±)", lo=1),
        Field("gyr_range_dps", "u16", "°/s", "gyroscope full scale (±)", lo=1),
        Field("mag_range_ut", "u16", "µT", "magnetometer full scale (±)", lo=1),
    )
    acc_range_g: int
    gyr_range_dps: int
    mag_range_ut: int


@_register
@dataclass(frozen=True, slots=True)
class SetOutputMode(Message):
    TYPE = MsgType.SET_OUTPUT_MODE
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "ACK"
    DOC = "Chooses raw samples, on-device orientation, or both. Not while streaming."
    FIELDS = (Field("mode", "u8", choices=OutputMode, doc="what the stream carries"),)
    mode: int


@_register
@dataclass(frozen=True, slots=True)
class Calibrate(Message):
    TYPE = MsgType.CALIBRATE
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "ACK, then CALIBRATION_RESULT"
    DOC = (
        "Starts an on-device calibration of the sensors in the mask; ACK when it starts, "
        "CALIBRATION_RESULT when it ends. BUSY while another calibration runs."
    )
    FIELDS = (
        Field("kind", "u8", choices=CalibrationKind, doc="which calibration"),
        Field("sensor_mask", "u32", doc="bit i selects sensor slot i", lo=1),
        Field("duration_ms", "u16", "ms", "how long to collect samples", lo=100),
    )
    kind: int
    sensor_mask: int
    duration_ms: int


@_register
@dataclass(frozen=True, slots=True)
class SetMagCalibration(Message):
    TYPE = MsgType.SET_MAG_CALIBRATION
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "ACK"
    DOC = (
        "Stores a magnetometer calibration on the device: m_cal = soft_iron · (m_raw − hard_iron). "
        "The identity matrix and a zero offset clear it."
    )
    FIELDS = (
        Field("sensor", "u8", doc="sensor slot", hi=MAX_SENSORS - 1),
        Field("hard_iron_ut", "f32", "µT", "offset, x y z", count=3, lo=-5000, hi=5000),
        Field("soft_iron", "f32", "1", "3×3 matrix, row-major", count=9, lo=-10, hi=10),
    )
    sensor: int
    hard_iron_ut: tuple[float, float, float]
    soft_iron: tuple[float, float, float, float, float, float, float, float, float]


@_register
@dataclass(frozen=True, slots=True)
class TimeSyncRequest(Message):
    TYPE = MsgType.TIME_SYNC_REQUEST
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "TIME_SYNC_RESPONSE"
    DOC = "Asks for the device clock; the host keeps its own send time t1 in the request."
    FIELDS = (Field("host_time_us", "u64", "µs", "host clock when sent (t1)"),)
    host_time_us: int


@_register
@dataclass(frozen=True, slots=True)
class Heartbeat(Message):
    TYPE = MsgType.HEARTBEAT
    DIRECTION = Direction.BOTH
    REPLY = "HEARTBEAT (from the host only)"
    DOC = (
        "Keeps the session alive. The device answers every host HEARTBEAT with a HEARTBEAT "
        "flagged RESPONSE. A device that hears nothing from the host for 5 s stops streaming."
    )


@_register
@dataclass(frozen=True, slots=True)
class GetStatus(Message):
    TYPE = MsgType.GET_STATUS
    DIRECTION = Direction.HOST_TO_DEVICE
    REPLY = "STATUS"
    DOC = "Asks for a STATUS message now (the device also sends one every second while streaming)."


# --------------------------------------------------------------------------------------------------
# Device -> host


@_register
@dataclass(frozen=True, slots=True)
class DeviceInfo(Message):
    TYPE = MsgType.DEVICE_INFO
    DIRECTION = Direction.DEVICE_TO_HOST
    DOC = (
        "What the router is and can do, and its current settings. Sent as the reply to HELLO. "
        "Physical value = count × lsb. len(placements) equals sensor_count."
    )
    FIELDS = (
        Field("fw_major", "u8", doc="firmware version"),
        Field("fw_minor", "u8"),
        Field("fw_patch", "u8"),
        Field("protocol_version", "u8", doc="major × 16 + minor"),
        Field("serial", "u32", doc="router serial number"),
        Field("sensor_count", "u8", doc="sensor slots", lo=1, hi=MAX_SENSORS),
        Field(
            "placements", "u8", doc="Placement id of each slot", prefixed=True, max_items=MAX_SENSORS
        ),
        Field("rates_hz", "u16", "Hz", "supported sample rates", prefixed=True, lo=1, hi=2000),
        Field("acc_ranges_g", "u8", "g", "supported accelerometer ranges", prefixed=True, lo=1),
        Field("gyr_ranges_dps", "u16", "°/s", "supported gyroscope ranges", prefixed=True, lo=1),
        Field("mag_ranges_ut", "u16", "µT", "supported magnetometer ranges", prefixed=True, lo=1),
        Field("rate_hz", "u16", "Hz", "current sample rate", lo=1, hi=2000),
        Field("acc_range_g", "u8", "g", "current accelerometer range", lo=1),
        Field("gyr_range_dps", "u16", "°/s", "current gyroscope range", lo=1),
        Field("mag_range_ut", "u16", "µT", "current magnetometer range", lo=1),
        Field("acc_lsb_g", "f32", "g", "accelerometer scale per count", lo=0),
        Field("gyr_lsb_dps", "f32", "°/s", "gyroscope scale per count", lo=0),
        Field("mag_lsb_ut", "f32", "µT", "magnetometer scale per count", lo=0),
        Field("output_mode", "u8", choices=OutputMode, doc="current output mode"),
        Field("streaming", "u8", doc="1 while streaming", hi=1),
    )
    fw_major: int
    fw_minor: int
    fw_patch: int
    protocol_version: int
    serial: int
    sensor_count: int
    placements: tuple[int, ...]
    rates_hz: tuple[int, ...]
    acc_ranges_g: tuple[int, ...]
    gyr_ranges_dps: tuple[int, ...]
    mag_ranges_ut: tuple[int, ...]
    rate_hz: int
    acc_range_g: int
    gyr_range_dps: int
    mag_range_ut: int
    acc_lsb_g: float
    gyr_lsb_dps: float
    mag_lsb_ut: float
    output_mode: int
    streaming: int


@_register
@dataclass(frozen=True, slots=True)
class Ack(Message):
    TYPE = MsgType.ACK
    DIRECTION = Direction.DEVICE_TO_HOST
    DOC = "The request whose seq is in the header's ref_seq was carried out."
    FIELDS = (Field("req_type", "u8", doc="type of the acknowledged request"),)
    req_type: int


@_register
@dataclass(frozen=True, slots=True)
class Nack(Message):
    TYPE = MsgType.NACK
    DIRECTION = Direction.DEVICE_TO_HOST
    DOC = "The request whose seq is in the header's ref_seq was refused; nothing changed."
    FIELDS = (
        Field("req_type", "u8", doc="type of the refused request"),
        Field("code", "u8", choices=NackCode, doc="why"),
        Field("field_index", "u8", doc="index of the offending field, 255 if none"),
    )
    req_type: int
    code: int
    field_index: int = 255


@_register
@dataclass(frozen=True, slots=True)
class TimeSyncResponse(Message):
    TYPE = MsgType.TIME_SYNC_RESPONSE
    DIRECTION = Direction.DEVICE_TO_HOST
    DOC = (
        "With the host's receive time t4: offset = ((t2 − t1) + (t3 − t4)) / 2, "
        "round trip = (t4 − t1) − (t3 − t2); device times are unwrapped first."
    )
    FIELDS = (
        Field("host_time_us", "u64", "µs", "t1, copied from the request"),
        Field("device_rx_us", "u32", "µs", "t2, device clock when the request arrived"),
        Field("device_tx_us", "u32", "µs", "t3, device clock when this reply left"),
    )
    host_time_us: int
    device_rx_us: int
    device_tx_us: int


@dataclass(frozen=True, slots=True)
class SensorStatus(Record):
    FIELDS = (
        Field("sensor", "u8", doc="sensor slot", hi=MAX_SENSORS - 1),
        Field("battery_pct", "u8", "%", "sensor battery, 255 = unknown"),
        Field("rssi_dbm", "i8", "dBm", "received signal strength at the router"),
        Field("temperature_cc", "i16", "0.01 °C", "sensor temperature"),
        Field("radio_lost", "u32", "packets", "radio packets lost since boot"),
    )
    sensor: int
    battery_pct: int
    rssi_dbm: int
    temperature_cc: int
    radio_lost: int


@_register
@dataclass(frozen=True, slots=True)
class Status(Message):
    TYPE = MsgType.STATUS
    DIRECTION = Direction.DEVICE_TO_HOST
    DOC = "Health of the router and every connected sensor; once a second while streaming."
    FIELDS = (
        Field("uptime_ms", "u32", "ms", "time since the router booted"),
        Field("tx_dropped", "u32", "frames", "frames the router could not send (queue full)"),
        Field(
            "sensors",
            "u8",
            doc="one record per connected sensor",
            prefixed=True,
            record=SensorStatus,
            max_items=MAX_SENSORS,
        ),
    )
    uptime_ms: int
    tx_dropped: int
    sensors: tuple[SensorStatus, ...]


@_register
@dataclass(frozen=True, slots=True)
class SensorEvent(Message):
    TYPE = MsgType.SENSOR_EVENT
    DIRECTION = Direction.DEVICE_TO_HOST
    DOC = "A sensor joined or left the radio network."
    FIELDS = (
        Field("sensor", "u8", doc="sensor slot", hi=MAX_SENSORS - 1),
        Field("event", "u8", choices=SensorEventKind, doc="what happened"),
    )
    sensor: int
    event: int


@_register
@dataclass(frozen=True, slots=True)
class Log(Message):
    TYPE = MsgType.LOG
    DIRECTION = Direction.DEVICE_TO_HOST
    DOC = "A line of text for the host's log."
    FIELDS = (
        Field("level", "u8", choices=LogLevel, doc="severity"),
        Field("text", "u8", doc="UTF-8 text", text=True, max_items=200),
    )
    level: int
    text: str


@_register
@dataclass(frozen=True, slots=True)
class CalibrationResult(Message):
    TYPE = MsgType.CALIBRATION_RESULT
    DIRECTION = Direction.DEVICE_TO_HOST
    DOC = "The end of a CALIBRATE; ref_seq names the CALIBRATE request."
    FIELDS = (
        Field("kind", "u8", choices=CalibrationKind, doc="which calibration"),
        Field("ok_mask", "u32", doc="sensors calibrated and stored"),
        Field("failed_mask", "u32", doc="sensors that moved (gyro) or covered too few directions"),
        Field("quality", "f32", "1", "worst residual over ok sensors: 0 = perfect", lo=0),
    )
    kind: int
    ok_mask: int
    failed_mask: int
    quality: float


# --------------------------------------------------------------------------------------------------
# The two stream frames. Their payload is a u32 presence mask, then one entry per set bit in
# ascending slot order; decoded straight into numpy structured arrays, never a Python object per
# sensor.

RAW_ENTRY = np.dtype(
    [("acc", "<i2", (3,)), ("gyr", "<i2", (3,)), ("mag", "<i2", (3,)), ("status", "u1")]
)
ORIENTATION_ENTRY = np.dtype([("quat", "<i4", (4,)), ("status", "u1")])
assert RAW_ENTRY.itemsize == 19 and ORIENTATION_ENTRY.itemsize == 17


def _mask_slots(mask: int) -> npt.NDArray[np.intp]:
    return np.flatnonzero(np.unpackbits(np.array([mask], "<u4").view(np.uint8), bitorder="little"))


class _StreamFrame(Message):
    ENTRY: ClassVar[np.dtype[Any]]
    mask: int
    entries: npt.NDArray[Any]

    @property
    def slots(self) -> npt.NDArray[np.intp]:
        """The slot index of each entry (the set bits of ``mask``, ascending)."""
        return _mask_slots(self.mask)

    @property
    def status(self) -> npt.NDArray[np.uint8]:
        """Per-entry status byte (see :class:`SensorStatusBits`)."""
        return self.entries["status"]

    def _slot_arrays(self, n: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.uint8],
                                            npt.NDArray[np.bool_]]:
        """(slots, per-slot status, per-slot presence) for n slots; the caller fills the data."""
        slots = self.slots
        if slots.size and slots[-1] >= n:
            raise ValueError(f"mask names slot {int(slots[-1])}, beyond the {n} slots asked for")
        status = np.zeros(n, np.uint8)
        present = np.zeros(n, bool)
        status[slots] = self.entries["status"]
        present[slots] = True
        return slots, status, present

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        assert isinstance(other, _StreamFrame)
        return self.mask == other.mask and self.entries.tobytes() == other.entries.tobytes()

    def __hash__(self) -> int:
        return hash((type(self), self.mask, self.entries.tobytes()))


@_register
@dataclass(frozen=True, slots=True, eq=False)
class RawFrame(_StreamFrame):
    """One sample of every present sensor, as int16 counts (physical = count × DEVICE_INFO lsb)."""

    TYPE = MsgType.RAW_FRAME
    DIRECTION = Direction.DEVICE_TO_HOST
    ENTRY = RAW_ENTRY
    DOC = (
        "One sample of every present sensor, in sensor axes. Entry per set mask bit, ascending: "
        "acc, gyr, mag as int16 x y z counts, then the status byte. Header time_us is the "
        "sample instant."
    )
    FIELDS = (
        Field("mask", "u32", doc="bit i set: slot i has an entry"),
        Field("acc", "i16", "count", "accelerometer x y z, per entry", count=3),
        Field("gyr", "i16", "count", "gyroscope x y z, per entry", count=3),
        Field("mag", "i16", "count", "magnetometer x y z, per entry", count=3),
        Field("status", "u8", doc="SensorStatusBits, per entry"),
    )
    mask: int
    entries: npt.NDArray[Any] = field(repr=False)

    @classmethod
    def from_slots(
        cls,
        samples: npt.ArrayLike,
        status: npt.ArrayLike | None = None,
        present: npt.ArrayLike | None = None,
    ) -> RawFrame:
        """Build a frame from (n, 9) int16 samples (acc, gyr, mag) of n slots."""
        s = np.asarray(samples, dtype=np.int16)
        if s.ndim != 2 or s.shape[1] != 9 or s.shape[0] > MAX_SENSORS:
            raise ValueError(f"samples must have shape (n ≤ {MAX_SENSORS}, 9), got {s.shape}")
        n = s.shape[0]
        p = np.ones(n, bool) if present is None else np.asarray(present, bool)
        st = np.zeros(n, np.uint8) if status is None else np.asarray(status, np.uint8)
        idx = np.flatnonzero(p)
        entries = np.zeros(idx.size, RAW_ENTRY)
        entries["acc"] = s[idx, 0:3]
        entries["gyr"] = s[idx, 3:6]
        entries["mag"] = s[idx, 6:9]
        entries["status"] = st[idx]
        return cls(mask=int(np.sum(1 << idx.astype(np.int64))), entries=entries)

    def to_slots(
        self, n: int = SENSOR_SLOTS
    ) -> tuple[npt.NDArray[np.int16], npt.NDArray[np.uint8], npt.NDArray[np.bool_]]:
        """(n, 9) int16 samples, (n,) status and (n,) present; absent slots are zero."""
        e = self.entries
        if self.mask == (1 << n) - 1 and e.flags.c_contiguous and len(e) == n:
            # every slot present (the stream's common case): an entry is 9 int16 then the
            # status byte, so the samples are the first 18 bytes of each 19
            raw = e.view(np.uint8).reshape(n, RAW_ENTRY.itemsize)
            return (raw[:, :18].copy().view("<i2").astype(np.int16), raw[:, 18].copy(),
                    np.ones(n, bool))
        slots, status, present = self._slot_arrays(n)
        samples = np.zeros((n, 9), np.int16)
        samples[slots, 0:3] = e["acc"]
        samples[slots, 3:6] = e["gyr"]
        samples[slots, 6:9] = e["mag"]
        return samples, status, present


@_register
@dataclass(frozen=True, slots=True, eq=False)
class OrientationFrame(_StreamFrame):
    """On-device orientation of every present sensor, as Q1.30 quaternions."""

    TYPE = MsgType.ORIENTATION_FRAME
    DIRECTION = Direction.DEVICE_TO_HOST
    ENTRY = ORIENTATION_ENTRY
    DOC = (
        "The router's own filter output. Entry per set mask bit, ascending: quaternion w x y z "
        "(sensor → ENU) as int32 Q1.30 (value = count / 2^30), then the status byte."
    )
    FIELDS = (
        Field("mask", "u32", doc="bit i set: slot i has an entry"),
        Field("quat", "i32", "Q1.30", "w x y z, per entry", count=4),
        Field("status", "u8", doc="SensorStatusBits, per entry"),
    )
    mask: int
    entries: npt.NDArray[Any] = field(repr=False)

    @classmethod
    def from_slots(
        cls,
        quat_q30: npt.ArrayLike,
        status: npt.ArrayLike | None = None,
        present: npt.ArrayLike | None = None,
    ) -> OrientationFrame:
        """Build a frame from (n, 4) int32 Q1.30 quaternions of n slots."""
        q = np.asarray(quat_q30, dtype=np.int32)
        if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] > MAX_SENSORS:
            raise ValueError(f"quaternions must have shape (n ≤ {MAX_SENSORS}, 4), got {q.shape}")
        n = q.shape[0]
        p = np.ones(n, bool) if present is None else np.asarray(present, bool)
        st = np.zeros(n, np.uint8) if status is None else np.asarray(status, np.uint8)
        idx = np.flatnonzero(p)
        entries = np.zeros(idx.size, ORIENTATION_ENTRY)
        entries["quat"] = q[idx]
        entries["status"] = st[idx]
        return cls(mask=int(np.sum(1 << idx.astype(np.int64))), entries=entries)

    def to_slots(
        self, n: int = SENSOR_SLOTS
    ) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.uint8], npt.NDArray[np.bool_]]:
        """(n, 4) int32 Q1.30 quaternions, (n,) status and (n,) present; absent slots are 0."""
        slots, status, present = self._slot_arrays(n)
        quat = np.zeros((n, 4), np.int32)
        quat[slots] = self.entries["quat"]
        return quat, status, present

    def quaternions(self) -> npt.NDArray[np.float64]:
        """(k, 4) float quaternions, w first, one row per entry."""
        return self.entries["quat"].astype(np.float64) / float(1 << 30)
