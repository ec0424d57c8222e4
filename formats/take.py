"""The pose take file (`suitlink host --poses FILE.npz`): every pose, lossless, in the convention
of the emulator's ground truth (`suitlink emulate --truth`), so a take is scored against the
truth, or analysed by a researcher, with numpy alone.

While the daemon runs, poses go to ``FILE.npz.part``, fixed-size records appended and flushed
one by one, so a killed daemon loses at most the record it was writing; closing turns the part
file into ``FILE.npz`` (and removes it). :func:`recover` does the same for a part file a killed
daemon left, :func:`load_take` reads either.

Arrays of the .npz (T poses):

=================  ============  =====================================================================
``seq``            (T,) int64    the stream frame's sequence number (u16 on the wire, as in the truth)
``time_us``        (T,) int64    device time of the sample, µs, unwrapped
``calibrated``     (T,) bool     after the first calibration
``q_segment``      (T, 23, 4)    segment → ENU, w first, referenced to the magnetic field like the
                                 truth's (the output frame's heading reset undone)
``root_m``         (T, 3)        pelvis, ENU metres, in the same frame; horizontal from where it
                                 stood at calibration, height above the floor
``q_local``        (T, 23, 4)    parent-relative rotations (the root's: its ``q_segment``)
``world``          (T, 4)        the yaw from that frame to the output frame (``q_global`` of the
                                 outputs = world ⊗ q_segment)
``present``        (T, 17) bool  the sensor was in the frame
``status``         (T, 17) uint8 SensorStatusBits of each sensor
``segments``       (23,) str     segment names, in order; ``sensors`` (17,) the sensor slots
``height_m``       ()            the body model's height
=================  ============  =====================================================================

Rotations are stored as float32 (7 significant digits, about 1e-5°).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

import numpy as np
import numpy.typing as npt

from ..fusion.skeleton import SEGMENTS, SENSOR_NAMES

__all__ = ["RECORD", "TakeError", "TakeWriter", "load_take", "recover"]

N_SEG = len(SEGMENTS)
N_SENSORS = len(SENSOR_NAMES)
MAGIC = b"SLTAKE\x00\x01"
#: one pose in the part file (little-endian, packed)
RECORD = np.dtype([
    ("seq", "<i8"), ("time_us", "<i8"), ("calibrated", "u1"),
    ("q_segment", "<f4", (N_SEG, 4)), ("root_m", "<f4", (3,)), ("q_local", "<f4", (N_SEG, 4)),
    ("world", "<f4", (4,)), ("present", "u1", (N_SENSORS,)), ("status", "u1", (N_SENSORS,)),
])
_HEADER_SIZE = len(MAGIC) + 8  #: magic, u32 record size, f32 body height


class TakeError(ValueError):
    """A file that is not a take, or a damaged one; says which and why."""


def _header(height_m: float) -> bytes:
    return MAGIC + np.array([RECORD.itemsize], "<u4").tobytes() + \
        np.array([height_m], "<f4").tobytes()


class TakeWriter:
    """Appends poses to ``PATH.part``; :meth:`close` writes ``PATH`` (.npz) from it."""

    def __init__(self, path: Path, height_m: float) -> None:
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + ".part")
        self.height_m = float(height_m)
        self._f: BinaryIO | None = open(self.part, "wb")  # noqa: SIM115 - kept open until close
        self._f.write(_header(self.height_m))
        self._f.flush()
        self._rec = np.zeros(1, RECORD)
        self.poses = 0

    def write(self, seq: int, time_us: int, calibrated: bool, q_segment: npt.ArrayLike,
              root_m: npt.ArrayLike, q_local: npt.ArrayLike, world: npt.ArrayLike,
              present: npt.ArrayLike, status: npt.ArrayLike) -> None:
        if self._f is None:
            raise ValueError(f"{self.path}: the take is closed")
        r = self._rec[0]
        r["seq"], r["time_us"], r["calibrated"] = seq, time_us, calibrated
        r["q_segment"], r["root_m"], r["q_local"] = q_segment, root_m, q_local
        r["world"], r["present"], r["status"] = world, present, status
        self._f.write(self._rec.tobytes())
        self._f.flush()
        self.poses += 1

    def close(self) -> None:
        """Turn the part file into the .npz; idempotent."""
        if self._f is None:
            return
        self._f.close()
        self._f = None
        recover(self.part, self.path)


def _read_part(part: Path) -> tuple[npt.NDArray[np.void], float]:
    try:
        data = Path(part).read_bytes()
    except OSError as e:
        raise TakeError(f"{part}: cannot read ({e})") from None
    if len(data) < _HEADER_SIZE or data[:len(MAGIC)] != MAGIC:
        raise TakeError(f"{part}: not a suitlink take part file (no {MAGIC!r} header)")
    size = int(np.frombuffer(data, "<u4", 1, len(MAGIC))[0])
    if size != RECORD.itemsize:
        raise TakeError(f"{part}: records of {size} bytes, this version writes "
                        f"{RECORD.itemsize}")
    height = float(np.frombuffer(data, "<f4", 1, len(MAGIC) + 4)[0])
    body = data[_HEADER_SIZE:]
    whole = len(body) // size  # a record cut by a crash is dropped
    return np.frombuffer(body, RECORD, whole), height


def _arrays(rec: npt.NDArray[np.void], height: float) -> dict[str, npt.NDArray[np.generic]]:
    out: dict[str, npt.NDArray[np.generic]] = {k: rec[k] for k in RECORD.names or ()}
    for k in ("calibrated", "present"):
        out[k] = rec[k].astype(bool)
    out["segments"], out["sensors"] = np.array(SEGMENTS), np.array(SENSOR_NAMES)
    out["height_m"] = np.array(height)
    return out


def recover(part: Path, out: Path | None = None) -> Path:
    """Write the .npz of a part file (by default beside it, without ``.part``) and remove the
    part file; the poses of a killed daemon's take, up to its last whole record."""
    part = Path(part)
    out = Path(out) if out is not None else part.with_name(part.name.removesuffix(".part"))
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez(tmp, **_arrays(*_read_part(part)))  # type: ignore[arg-type]
    os.replace(tmp, out)
    part.unlink()
    return out


def load_take(path: Path) -> dict[str, npt.NDArray[np.generic]]:
    """The arrays of a take (.npz), or of a part file left by a killed daemon (not removed)."""
    path = Path(path)
    if path.name.endswith(".part"):
        return _arrays(*_read_part(path))
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise TakeError(f"{path}: not a take (.npz) ({e})") from None
