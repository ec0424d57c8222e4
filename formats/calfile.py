"""The calibration file: magnetometer, gyroscope and accelerometer calibrations per router
serial and sensor slot, so a studio calibrates once and every later run of the daemon starts
calibrated.

Default path: ``$XDG_STATE_HOME/suitlink/calibration.json`` (``~/.local/state/suitlink/...``
where the variable is unset); ``suitlink host --calibration FILE`` (or ``calibration`` in the
config file) chooses another, ``--calibration none`` uses none. JSON, written atomically (a
temporary file renamed over the old one), other routers' entries kept::

    {"format": "suitlink-calibration", "version": 1,
     "routers": {"0000beef": {"sensors": {"4": {
         "name": "RightUpperArm", "hard_iron_ut": [x, y, z], "soft_iron": [[...], [...], [...]],
         "field_ut": 49.8, "residual_pct": 0.6, "coverage": 0.8, "fitted": "2026-12-16T18:20:00Z",
         "gyro_matrix": [[...], [...], [...]], "gyro_sigma": 0.0045, "gyro_from": "field",
         "gyro_fitted": "2026-12-16T18:20:02Z",
         "acc_bias_m_s2": [x, y, z], "acc_matrix": [[...], [...], [...]],
         "acc_sigma_m_s2": 0.0016, "acc_residual_m_s2": 0.0008, "acc_poses": 18,
         "acc_fitted": "2026-12-16T17:55:10Z"}}}}}

``m_calibrated = soft_iron @ (m_raw − hard_iron_ut)``, in µT, the sensor's own axes;
``ω = gyro_matrix @ ω_raw`` (scale and misalignment, fitted from the field as the suit moves,
:mod:`suitlink.fusion.gyrocal`, or from the accelerometer routine's turns,
:mod:`suitlink.fusion.acccal`: ``gyro_from`` says which, "field" where it is missing; its fit's
largest posterior σ in ``gyro_sigma``, so that the next routine's fit replaces it when it knows
at least as much), present once a gyroscope was fitted (files without it are read as before);
``a = acc_matrix @ (a_raw − acc_bias_m_s2)`` (m/s², :mod:`suitlink.fusion.acccal`: the
routine off the body, each sensor still on every side; its bias's posterior σ in
``acc_sigma_m_s2``), present once an accelerometer was calibrated, with or without the
magnetometer's entries (an entry without ``hard_iron_ut`` has no magnetometer calibration).
A file that cannot be read as this format is never overwritten (its problem is reported
instead).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..fusion.acccal import AccCalibration
from ..fusion.calibration import MagCalibration

__all__ = ["GYRO_SOURCES", "CalibrationFileError", "Stored", "default_path",
           "load_acc_calibrations", "load_calibrations", "load_gyro_calibrations", "load_stored",
           "save_calibrations"]

FORMAT = "suitlink-calibration"
VERSION = 1
#: what a gyroscope matrix was fitted from: the calibrated field as the suit moved
#: (fusion/gyrocal.py), or the turns between the accelerometer routine's still poses
#: (fusion/acccal.py)
GYRO_SOURCES = ("field", "turns")
Gyro = tuple[npt.NDArray[np.float64], float]  #: a gyroscope matrix and its fit's largest σ


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; names the file and the problem."""


def default_path() -> Path:
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "suitlink" / "calibration.json"


def _read(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {"format": FORMAT, "version": VERSION, "routers": {}}
    except OSError as e:
        raise CalibrationFileError(f"{path}: cannot read ({e})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise CalibrationFileError(f"{path}: not JSON ({e})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or \
            not isinstance(data.get("routers"), dict):
        raise CalibrationFileError(f"{path}: not a suitlink calibration file")
    if data.get("version") != VERSION:
        raise CalibrationFileError(f"{path}: version {data.get('version')!r}, this suitlink "
                                   f"reads {VERSION}")
    return data


def _magnetometer(path: Path, where: str, e: Any) -> MagCalibration:
    try:
        hard = np.asarray(e["hard_iron_ut"], np.float64).reshape(3)
        soft = np.asarray(e["soft_iron"], np.float64).reshape(3, 3)
        cal = MagCalibration(hard, soft, float(e["field_ut"]), float(e["residual_pct"]),
                             float(e["coverage"]))
    except (KeyError, TypeError, ValueError) as err:
        raise CalibrationFileError(f"{path}: {where}: {err}") from None
    if not (np.isfinite(hard).all() and np.isfinite(soft).all() and cal.field_ut > 0):
        raise CalibrationFileError(f"{path}: {where}: values are not finite")
    return cal


def _gyroscope(path: Path, where: str, e: Any) -> tuple[Gyro, str]:
    """The matrix with its fit's largest σ, and what it was fitted from."""
    try:
        g = np.asarray(e["gyro_matrix"], np.float64).reshape(3, 3)
        sigma = float(e["gyro_sigma"])
    except (KeyError, TypeError, ValueError) as err:
        raise CalibrationFileError(f"{path}: {where}: gyro_matrix or gyro_sigma: {err}") \
            from None
    # a gyroscope's scale and axes are off by percent, not tens of percent
    if not np.isfinite(g).all() or np.abs(g - np.eye(3)).max() > 0.2:
        raise CalibrationFileError(f"{path}: {where}: gyro_matrix is not a calibration "
                                   "(entries more than 0.2 from the identity)")
    if not 0 < sigma <= 0.2:
        raise CalibrationFileError(f"{path}: {where}: gyro_sigma {sigma} is not a fit's")
    source = e.get("gyro_from", "field")  # (files written before the key: the field's)
    if source not in GYRO_SOURCES:
        raise CalibrationFileError(f"{path}: {where}: gyro_from {source!r} is not one of "
                                   f"{', '.join(GYRO_SOURCES)}")
    return (g, sigma), source


def _accelerometer(path: Path, where: str, e: Any) -> AccCalibration:
    try:
        cal = AccCalibration(np.asarray(e["acc_bias_m_s2"], np.float64).reshape(3),
                             np.asarray(e["acc_matrix"], np.float64).reshape(3, 3),
                             float(e["acc_residual_m_s2"]), float(e["acc_sigma_m_s2"]),
                             int(e["acc_poses"]))
    except (KeyError, TypeError, ValueError) as err:
        raise CalibrationFileError(f"{path}: {where}: acc_*: {err}") from None
    # a part's bias is milli-g, its scale and axes off by percent
    if not (np.isfinite(cal.bias_m_s2).all() and np.isfinite(cal.matrix).all()) or \
            np.linalg.norm(cal.bias_m_s2) > 2.0 or np.abs(cal.matrix - np.eye(3)).max() > 0.2:
        raise CalibrationFileError(f"{path}: {where}: acc_bias_m_s2 or acc_matrix is not a "
                                   "calibration (bias over 2 m/s², or entries more than 0.2 "
                                   "from the identity)")
    if not 0 < cal.sigma_m_s2 <= 0.1:
        raise CalibrationFileError(f"{path}: {where}: acc_sigma_m_s2 {cal.sigma_m_s2} is not "
                                   "a fit's")
    return cal


def _sensors(path: Path, serial: int) -> dict[int, Any]:
    routers = _read(path)["routers"]
    entry = routers.get(f"{serial:08x}", {})
    sensors = entry.get("sensors", {}) if isinstance(entry, dict) else {}
    out = {}
    for slot, e in sensors.items():
        if not (slot.isdigit() and int(slot) < 64):
            raise CalibrationFileError(f"{path}: router {serial:08x}: sensor slot {slot!r}")
        out[int(slot)] = e
    return out


@dataclass(frozen=True)
class Stored:
    """Everything stored for one router, by sensor slot: each kind for the sensors that have
    one."""

    mag: dict[int, MagCalibration]
    gyro: dict[int, Gyro]  #: the matrix and its fit's largest σ
    gyro_from: dict[int, str]  #: one of :data:`GYRO_SOURCES`
    acc: dict[int, AccCalibration]


def load_stored(path: Path, serial: int) -> Stored:
    """Every calibration stored for the router ``serial`` (the file read once); raises
    :class:`CalibrationFileError` naming the file, the sensor and what is wrong."""
    out = Stored({}, {}, {}, {})
    for slot, e in _sensors(path, serial).items():
        where = f"router {serial:08x} sensor {slot}"
        if not isinstance(e, dict) or "hard_iron_ut" in e:
            out.mag[slot] = _magnetometer(path, where, e)
        if isinstance(e, dict) and "gyro_matrix" in e:
            out.gyro[slot], out.gyro_from[slot] = _gyroscope(path, where, e)
        if isinstance(e, dict) and "acc_bias_m_s2" in e:
            out.acc[slot] = _accelerometer(path, where, e)
    return out


def load_calibrations(path: Path, serial: int) -> dict[int, MagCalibration]:
    """The magnetometer calibrations stored for the router ``serial``, by sensor slot (empty
    if none)."""
    return load_stored(path, serial).mag


def load_gyro_calibrations(path: Path, serial: int) -> dict[int, Gyro]:
    """The gyroscope matrices stored for the router ``serial``, with their fits' largest σ, by
    sensor slot: those sensors that have one."""
    return load_stored(path, serial).gyro


def load_acc_calibrations(path: Path, serial: int) -> dict[int, AccCalibration]:
    """The accelerometer calibrations stored for the router ``serial``, by sensor slot: those
    sensors that have one."""
    return load_stored(path, serial).acc


def save_calibrations(path: Path, serial: int, cals: dict[int, MagCalibration],
                      names: tuple[str, ...] = (),
                      gyro: dict[int, Gyro] | None = None,
                      acc: dict[int, AccCalibration] | None = None,
                      gyro_from: dict[int, str] | None = None) -> None:
    """Store these sensors' calibrations for the router (magnetometers ``cals``, gyroscope
    matrices with their fits' largest σ ``gyro`` and, in ``gyro_from``, what each was fitted
    from, accelerometers ``acc``), keeping everything else in the file."""
    data = _read(path)
    router = data["routers"].setdefault(f"{serial:08x}", {})
    sensors = router.setdefault("sensors", {})
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    for slot, c in sorted(cals.items()):
        sensors.setdefault(str(slot), {}).update({
            "name": names[slot] if slot < len(names) else "",
            "hard_iron_ut": np.round(c.hard_iron_ut, 4).tolist(),
            "soft_iron": np.round(c.soft_iron, 6).tolist(),
            "field_ut": round(c.field_ut, 3), "residual_pct": round(c.residual_pct, 3),
            "coverage": round(c.coverage, 3), "fitted": stamp})
    for slot, a in sorted((acc or {}).items()):
        entry = sensors.setdefault(str(slot), {})
        entry.setdefault("name", names[slot] if slot < len(names) else "")
        entry.update({"acc_bias_m_s2": np.round(a.bias_m_s2, 6).tolist(),
                      "acc_matrix": np.round(a.matrix, 7).tolist(),
                      "acc_sigma_m_s2": round(a.sigma_m_s2, 7),
                      "acc_residual_m_s2": round(a.residual_m_s2, 6), "acc_poses": a.poses,
                      "acc_fitted": stamp})
    for slot, (g, sigma) in sorted((gyro or {}).items()):
        source = (gyro_from or {}).get(slot, "field")
        if source not in GYRO_SOURCES:
            raise ValueError(f"sensor {slot}: a gyroscope fitted from {source!r}, not one of "
                             f"{', '.join(GYRO_SOURCES)}")
        entry = sensors.get(str(slot))
        if source == "field" and (entry is None or "hard_iron_ut" not in entry):
            # fitted from a calibrated field: never without that field's calibration
            raise ValueError(f"sensor {slot}: a gyroscope matrix fitted from the field, "
                             "without its magnetometer")
        entry = sensors.setdefault(str(slot), {})
        entry.setdefault("name", names[slot] if slot < len(names) else "")
        entry.update({"gyro_matrix": np.round(g, 7).tolist(), "gyro_sigma": round(sigma, 7),
                      "gyro_from": source, "gyro_fitted": stamp})
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as e:
        raise CalibrationFileError(f"{path}: cannot write ({e})") from None
