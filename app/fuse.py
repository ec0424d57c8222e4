"""``suitlink fuse``: orientation from a single-IMU recording, offline.

Input, either

* ``.npz`` with ``imu_gyr`` (T, 3) rad/s, ``imu_acc`` (T, 3) m/s², optionally ``imu_mag`` (T, 3)
  µT, and ``sampling_rate`` (Hz) — the layout of the BROAD recordings; or
* ``.csv`` with a header row naming the columns ``gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z`` (same
  units), optionally ``mag_x,mag_y,mag_z`` and ``time_s``, in any order; lines starting with
  ``#`` are comments. The rate comes from ``--rate`` or else from the ``time_s`` column.

Output (by OUT's suffix): ``.npz`` with ``quat`` (T, 4, w first, sensor → ENU), ``euler_deg``
(T, 3: roll, pitch, yaw as in :mod:`suitlink.fusion.euler`), ``sampling_rate`` and ``filter``; or
``.csv`` with the columns ``qw,qx,qy,qz,roll_deg,pitch_deg,yaw_deg`` (and ``time_s`` when the
input had it).
"""

from __future__ import annotations

import csv
import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .fusion.euler import quat_to_euler
from .fusion.offline import FILTERS, FilterName, fuse

__all__ = ["ImuLog", "InputError", "read_imu", "run_fuse", "write_result"]

Array = npt.NDArray[np.float64]
CSV_AXES = {"gyr": ("gyr_x", "gyr_y", "gyr_z"), "acc": ("acc_x", "acc_y", "acc_z"),
            "mag": ("mag_x", "mag_y", "mag_z")}
OUT_COLUMNS = ("qw", "qx", "qy", "qz", "roll_deg", "pitch_deg", "yaw_deg")


class InputError(ValueError):
    """The input or output file is unusable; the message names the file and the problem."""


@dataclass(frozen=True)
class ImuLog:
    gyr_rad_s: Array
    acc_m_s2: Array
    mag_ut: Array | None
    rate_hz: float
    time_s: Array | None = None


def _rows_with_nan(name: str, a: Array, path: Path) -> None:
    bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
    if bad.size:
        shown = ", ".join(str(i) for i in bad[:5])
        more = f" and {bad.size - 5} more" if bad.size > 5 else ""
        raise InputError(f"{path}: {name} has NaN or infinite values in rows {shown}{more}")


def _check(log: ImuLog, path: Path) -> ImuLog:
    t = log.gyr_rad_s.shape[0]
    for name, a in (("gyroscope", log.gyr_rad_s), ("accelerometer", log.acc_m_s2),
                    ("magnetometer", log.mag_ut)):
        if a is None:
            continue
        if a.ndim != 2 or a.shape[1] != 3:
            raise InputError(f"{path}: {name} must have shape (T, 3), got {a.shape}")
        if a.shape[0] != t:
            raise InputError(f"{path}: {name} has {a.shape[0]} rows, gyroscope has {t}")
        _rows_with_nan(name, a, path)
    if t < 2:
        raise InputError(f"{path}: need at least 2 samples, got {t}")
    if not (np.isfinite(log.rate_hz) and 0 < log.rate_hz <= 100_000):
        raise InputError(f"{path}: sampling rate must be in (0, 100000] Hz, got {log.rate_hz}")
    return log


def _read_npz(path: Path) -> ImuLog:
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise InputError(f"{path}: not a readable .npz file ({e})") from None
    with z:
        missing = [k for k in ("imu_gyr", "imu_acc", "sampling_rate") if k not in z.files]
        if missing:
            raise InputError(f"{path}: missing key(s) {', '.join(missing)}; found "
                             f"{', '.join(z.files) or 'none'}")
        try:
            gyr = np.asarray(z["imu_gyr"], np.float64)
            acc = np.asarray(z["imu_acc"], np.float64)
            mag = np.asarray(z["imu_mag"], np.float64) if "imu_mag" in z.files else None
            rate = np.asarray(z["sampling_rate"], np.float64)
        except (TypeError, ValueError) as e:
            raise InputError(f"{path}: a key holds non-numeric data ({e})") from None
    if rate.size != 1:
        raise InputError(f"{path}: sampling_rate must be one number, got shape {rate.shape}")
    return _check(ImuLog(gyr, acc, mag, float(rate.reshape(()))), path)


def _read_csv(path: Path, rate_hz: float | None) -> ImuLog:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read ({e})") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{path}: empty CSV (no header row)")
    reader = csv.reader(io.StringIO("\n".join(lines)))
    header = [h.strip() for h in next(reader)]
    col = {h: i for i, h in enumerate(header)}
    need = [*CSV_AXES["gyr"], *CSV_AXES["acc"]]
    missing = [h for h in need if h not in col]
    if missing:
        raise InputError(f"{path}: header lacks column(s) {', '.join(missing)}; it has "
                         f"{', '.join(header)}")
    rows = []
    for n, row in enumerate(reader, start=1):
        if len(row) != len(header):
            raise InputError(f"{path}: data row {n} has {len(row)} fields, header has {len(header)}")
        try:
            rows.append([float(x) for x in row])
        except ValueError:
            raise InputError(f"{path}: data row {n} has a field that is not a number") from None
    data = np.array(rows, np.float64).reshape(-1, len(header))

    def cols(names: tuple[str, ...]) -> Array:
        return data[:, [col[h] for h in names]]

    has_mag = all(h in col for h in CSV_AXES["mag"])
    time_s = data[:, col["time_s"]] if "time_s" in col else None
    if rate_hz is None:
        if time_s is None or time_s.size < 2:
            raise InputError(f"{path}: no sampling rate: give --rate or a time_s column")
        dt = np.diff(time_s)
        if not np.all(dt > 0):
            raise InputError(f"{path}: time_s must increase on every row")
        rate_hz = 1.0 / float(np.median(dt))
    return _check(ImuLog(cols(CSV_AXES["gyr"]), cols(CSV_AXES["acc"]),
                         cols(CSV_AXES["mag"]) if has_mag else None, rate_hz, time_s), path)


def read_imu(path: Path, rate_hz: float | None = None) -> ImuLog:
    """Read and validate a recording; ``rate_hz`` overrides the file's rate."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        log = _read_npz(path)
        return log if rate_hz is None else _check(
            ImuLog(log.gyr_rad_s, log.acc_m_s2, log.mag_ut, rate_hz), path)
    if suffix == ".csv":
        return _read_csv(path, rate_hz)
    raise InputError(f"{path}: unknown input format {suffix!r}; use .npz or .csv")


def write_result(path: Path, quat: Array, log: ImuLog, filter: str) -> None:
    euler_deg = np.degrees(quat_to_euler(quat))
    suffix = path.suffix.lower()
    if suffix == ".npz":
        np.savez(path, quat=quat, euler_deg=euler_deg, sampling_rate=log.rate_hz,
                 filter=np.array(filter))
    elif suffix == ".csv":
        cols = np.column_stack([quat, euler_deg])
        header = list(OUT_COLUMNS)
        if log.time_s is not None:
            cols = np.column_stack([log.time_s, cols])
            header.insert(0, "time_s")
        with path.open("w", newline="", encoding="utf-8") as f:
            f.write(",".join(header) + "\n")
            np.savetxt(f, cols, delimiter=",", fmt="%.9g")
    else:
        raise InputError(f"{path}: unknown output format {suffix!r}; use .npz or .csv")


def run_fuse(src: Path, dst: Path, filter: FilterName = "ekf", rate_hz: float | None = None) -> str:
    """Fuse ``src`` into ``dst``; returns a one-line summary."""
    if filter not in FILTERS:
        raise InputError(f"unknown filter {filter!r}; choose one of {', '.join(FILTERS)}")
    if dst.suffix.lower() not in (".npz", ".csv"):
        raise InputError(f"{dst}: unknown output format {dst.suffix!r}; use .npz or .csv")
    log = read_imu(src, rate_hz)
    quat = fuse(log.gyr_rad_s, log.acc_m_s2, log.mag_ut, log.rate_hz, filter)
    write_result(dst, quat, log, filter)
    kind = "9-axis" if log.mag_ut is not None else "6-axis (no magnetometer)"
    return (f"{dst}: {quat.shape[0]} orientations at {log.rate_hz:.6g} Hz from {src} "
            f"({kind}, filter {filter})")
