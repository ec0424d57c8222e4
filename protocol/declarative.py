"""The protocol written declaratively with ``construct``: the readable form of docs/protocol.md.

These definitions are written by hand, independently of the catalogue; tests check that they
parse and build exactly the bytes the fast codec does, and that their field names and types match
the catalogue and the spec. They are slow (construct parses a few thousand frames a second) and are
meant for reading, for tools and for cross-checking — the daemon uses :mod:`.codec`.
"""

from __future__ import annotations

from typing import Any

from construct import (
    Array,
    Byte,
    Bytes,
    Checksum,
    Construct,
    Float32l,
    GreedyBytes,
    Int8sl,
    Int8ul,
    Int16sl,
    Int16ul,
    Int32sl,
    Int32ul,
    Int64ul,
    PascalString,
    PrefixedArray,
    RawCopy,
    Struct,
    this,
)

from .catalogue import MsgType

__all__ = ["FRAME_BODY", "HEADER", "PAYLOADS", "frame_body"]

HEADER = Struct(
    "version" / Int8ul,  # major << 4 | minor
    "msg_type" / Int8ul,
    "flags" / Int8ul,  # bit 0 RESPONSE, bit 1 SEQ_RESET
    "reserved" / Int8ul,
    "seq" / Int16ul,
    "ref_seq" / Int16ul,
    "time_us" / Int32ul,
)

EMPTY = Struct()

SENSOR_STATUS = Struct(
    "sensor" / Int8ul,
    "battery_pct" / Int8ul,
    "rssi_dbm" / Int8sl,
    "temperature_cc" / Int16sl,
    "radio_lost" / Int32ul,
)

RAW_ENTRY = Struct(
    "acc" / Array(3, Int16sl),
    "gyr" / Array(3, Int16sl),
    "mag" / Array(3, Int16sl),
    "status" / Int8ul,
)

ORIENTATION_ENTRY = Struct(
    "quat" / Array(4, Int32sl),
    "status" / Int8ul,
)


def _popcount(ctx: Any) -> int:
    return int(ctx.mask).bit_count()


PAYLOADS: dict[int, Construct] = {
    MsgType.HELLO: Struct("host_version" / Int8ul, "host_nonce" / Int32ul),
    MsgType.START_STREAM: EMPTY,
    MsgType.STOP_STREAM: EMPTY,
    MsgType.SET_RATE: Struct("rate_hz" / Int16ul),
    MsgType.SET_RANGES: Struct(
        "acc_range_g" / Int8ul, "gyr_range_dps" / Int16ul, "mag_range_ut" / Int16ul
    ),
    MsgType.SET_OUTPUT_MODE: Struct("mode" / Int8ul),
    MsgType.CALIBRATE: Struct("kind" / Int8ul, "sensor_mask" / Int32ul, "duration_ms" / Int16ul),
    MsgType.SET_MAG_CALIBRATION: Struct(
        "sensor" / Int8ul,
        "hard_iron_ut" / Array(3, Float32l),
        "soft_iron" / Array(9, Float32l),
    ),
    MsgType.TIME_SYNC_REQUEST: Struct("host_time_us" / Int64ul),
    MsgType.HEARTBEAT: EMPTY,
    MsgType.GET_STATUS: EMPTY,
    MsgType.DEVICE_INFO: Struct(
        "fw_major" / Int8ul,
        "fw_minor" / Int8ul,
        "fw_patch" / Int8ul,
        "protocol_version" / Int8ul,
        "serial" / Int32ul,
        "sensor_count" / Int8ul,
        "placements" / PrefixedArray(Int8ul, Int8ul),
        "rates_hz" / PrefixedArray(Int8ul, Int16ul),
        "acc_ranges_g" / PrefixedArray(Int8ul, Int8ul),
        "gyr_ranges_dps" / PrefixedArray(Int8ul, Int16ul),
        "mag_ranges_ut" / PrefixedArray(Int8ul, Int16ul),
        "rate_hz" / Int16ul,
        "acc_range_g" / Int8ul,
        "gyr_range_dps" / Int16ul,
        "mag_range_ut" / Int16ul,
        "acc_lsb_g" / Float32l,
        "gyr_lsb_dps" / Float32l,
        "mag_lsb_ut" / Float32l,
        "output_mode" / Int8ul,
        "streaming" / Int8ul,
    ),
    MsgType.ACK: Struct("req_type" / Int8ul),
    MsgType.NACK: Struct("req_type" / Int8ul, "code" / Int8ul, "field_index" / Int8ul),
    MsgType.TIME_SYNC_RESPONSE: Struct(
        "host_time_us" / Int64ul, "device_rx_us" / Int32ul, "device_tx_us" / Int32ul
    ),
    MsgType.STATUS: Struct(
        "uptime_ms" / Int32ul,
        "tx_dropped" / Int32ul,
        "sensors" / PrefixedArray(Int8ul, SENSOR_STATUS),
    ),
    MsgType.SENSOR_EVENT: Struct("sensor" / Int8ul, "event" / Int8ul),
    MsgType.LOG: Struct("level" / Int8ul, "text" / PascalString(Int8ul, "utf8")),
    MsgType.CALIBRATION_RESULT: Struct(
        "kind" / Int8ul, "ok_mask" / Int32ul, "failed_mask" / Int32ul, "quality" / Float32l
    ),
    MsgType.RAW_FRAME: Struct(
        "mask" / Int32ul,
        "entries" / Array(_popcount, RAW_ENTRY),
    ),
    MsgType.ORIENTATION_FRAME: Struct(
        "mask" / Int32ul,
        "entries" / Array(_popcount, ORIENTATION_ENTRY),
    ),
}


def _crc32(data: bytes) -> int:
    import zlib

    return zlib.crc32(data)


#: A whole decoded frame (after COBS): header, payload, CRC-32 of both.
FRAME_BODY = Struct(
    "signed"
    / RawCopy(
        Struct(
            "header" / HEADER,
            "payload" / Bytes(lambda ctx: len(ctx._._.raw_body) - 16),
        )
    ),
    "crc" / Checksum(Int32ul, _crc32, this.signed.data),
)


def frame_body(raw: bytes) -> Any:
    """Parse a decoded frame body (header + payload + CRC) with construct; CRC checked."""
    return FRAME_BODY.parse(raw, raw_body=raw)


# Byte and GreedyBytes are re-exported for tools that extend these definitions.
_ = (Byte, GreedyBytes)
