"""Raw capture: every chunk of bytes the router sent, with the host time it arrived,
append-only. (Replay is :class:`suitlink.host.reader.CaptureReader`: the live path, read back.)

File layout (little-endian): an 8-byte header ``b"SLCAP\\x00\\x01\\x00"`` (magic, version 1),
then records of ``u64 host time µs (since the daemon started) | u8 kind | u32 length | bytes``:
kind 0 is bytes as they came from the router (one record per read, so a replay sees the same
batches); kind 1 a DEVICE_INFO frame, the configuration the daemon's pipeline took at that
moment; kind 2 (empty) a new connection (a router reboot needs no record: the router's frames
say so themselves).
Replay applies them in order, so it reproduces the live run exactly. Each record is flushed as
it is written, so a capture cut short by a crash loses at most its last, partial record, which
the reader reports and skips.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

__all__ = ["CONFIG", "MAGIC", "RESTART", "ROUTER", "CaptureError", "CaptureRead", "CaptureWriter",
           "read_capture"]

MAGIC = b"SLCAP\x00\x01\x00"
_REC = struct.Struct("<QBI")
ROUTER, CONFIG, RESTART = 0, 1, 2


class CaptureError(ValueError):
    """Not a capture, or an unreadable one; names the file and the problem."""


class CaptureWriter:
    def __init__(self, path: Path) -> None:
        try:
            self._f = path.open("wb")
        except OSError as e:
            raise CaptureError(f"{path}: cannot write a capture there ({e})") from None
        self.path = path
        self.records = 0
        self.bytes = 0
        self._f.write(MAGIC)
        self._f.flush()

    def write(self, host_time_s: float, data: bytes, kind: int = ROUTER) -> None:
        if not data and kind == ROUTER:
            return
        self._f.write(_REC.pack(max(0, round(host_time_s * 1e6)), kind, len(data)) + data)
        self._f.flush()
        self.records += 1
        self.bytes += len(data)

    def close(self) -> None:
        self._f.close()


@dataclass
class CaptureRead:
    chunks: list[tuple[float, int, bytes]]  #: (host time s, kind, bytes)
    truncated: bool


def read_capture(path: Path) -> CaptureRead:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CaptureError(f"{path}: cannot read ({e})") from None
    if not data.startswith(MAGIC[:6]):
        raise CaptureError(f"{path}: not a suitlink capture (no SLCAP header)")
    if data[6:8] != MAGIC[6:8]:
        raise CaptureError(f"{path}: capture version {data[6]}.{data[7]} is not understood")
    chunks = []
    pos = len(MAGIC)
    truncated = False
    while pos < len(data):
        if pos + _REC.size > len(data):
            truncated = True
            break
        t_us, kind, n = _REC.unpack_from(data, pos)
        pos += _REC.size
        if pos + n > len(data):
            truncated = True
            break
        if kind > RESTART:
            raise CaptureError(f"{path}: record of unknown kind {kind} at byte {pos - _REC.size}")
        chunks.append((t_us / 1e6, kind, data[pos:pos + n]))
        pos += n
    return CaptureRead(chunks, truncated)
