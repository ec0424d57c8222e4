"""The calibration file: magnetometer calibrations per router serial and sensor slot, so a
studio calibrates once and every later run of the daemon starts calibrated.

Default path: ``$XDG_STATE_HOME/suitlink/calibration.json`` (``~/.local/state/suitlink/...``
where the variable is unset); ``suitlink host --calibration FILE`` (or ``calibration`` in the
config file) chooses another, ``--calibration none`` uses none. JSON, written atomically (a
temporary file renamed over the old one), other routers' entries kept::

    {"format": "suitlink-calibration", "version": 1,
     "routers": {"0000beef": {"sensors": {"4": {
         "name": "RightUpperArm", "hard_iron_ut": [x, y, z], "soft_iron": [[...], [...], [...]],
         "field_ut": 49.8, "residual_pct": 0.6, "coverage": 0.8, "fitted": "2026-12-16T18:20:00Z"}}}}}

``m_calibrated = soft_iron @ (m_raw − hard_iron_ut)``, in µT, the sensor's own axes. A file
that cannot be read as this format is never overwritten (its problem is reported instead).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..fusion.calibration import MagCalibration

__all__ = ["CalibrationFileError", "default_path", "load_calibrations", "save_calibrations"]

FORMAT = "suitlink-calibration"
VERSION = 1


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


def _calibration(path: Path, where: str, e: Any) -> MagCalibration:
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


def load_calibrations(path: Path, serial: int) -> dict[int, MagCalibration]:
    """The calibrations stored for the router ``serial``, by sensor slot (empty if none)."""
    routers = _read(path)["routers"]
    entry = routers.get(f"{serial:08x}", {})
    sensors = entry.get("sensors", {}) if isinstance(entry, dict) else {}
    out = {}
    for slot, e in sensors.items():
        if not (slot.isdigit() and int(slot) < 64):
            raise CalibrationFileError(f"{path}: router {serial:08x}: sensor slot {slot!r}")
        out[int(slot)] = _calibration(path, f"router {serial:08x} sensor {slot}", e)
    return out


def save_calibrations(path: Path, serial: int, cals: dict[int, MagCalibration],
                      names: tuple[str, ...] = ()) -> None:
    """Store these sensors' calibrations for the router, keeping everything else in the file."""
    data = _read(path)
    router = data["routers"].setdefault(f"{serial:08x}", {})
    sensors = router.setdefault("sensors", {})
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    for slot, c in sorted(cals.items()):
        sensors[str(slot)] = {
            "name": names[slot] if slot < len(names) else "",
            "hard_iron_ut": np.round(c.hard_iron_ut, 4).tolist(),
            "soft_iron": np.round(c.soft_iron, 6).tolist(),
            "field_ut": round(c.field_ut, 3), "residual_pct": round(c.residual_pct, 3),
            "coverage": round(c.coverage, 3), "fitted": stamp}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as e:
        raise CalibrationFileError(f"{path}: cannot write ({e})") from None
