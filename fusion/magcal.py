"""Magnetometer hard- and soft-iron calibration while the suit is worn, for every sensor at once.

Each sensor's raw field samples are kept one per direction cell: the sphere of field directions
(in the sensor's frame) cut into :data:`CELLS` cells of equal area (8 bands of equal height ×
16 sectors), the newest sample in each. Whenever a sensor has filled enough cells — a user's
calibration routine (``magcal``: turning every limb through every direction) fills them in
seconds; ordinary motion fills them slowly — its cells are fitted with an ellipsoid
(:func:`~.calibration.fit_magnetometer`, one point per cell, so a direction held for minutes
weighs no more than one swept past), or, where the directions do not cover enough of the sphere
for one (a thigh, the pelvis: a body does not turn them upside down), with a sphere for the
hard iron alone (:func:`~.calibration.fit_hard_iron`). A fit is accepted only if the field it
implies is the earth's, undisturbed (a fit is tried when a few more cells have filled, or, to follow a
changed environment, after ``refit_every`` samples; the thresholds are :class:`MagCalParams`):

* the samples lie on the ellipsoid within ``max_residual_pct`` (a disturbance, iron moved near
  the sensor during the sweep, bends them off it);
* the field strength is within ``field_range_ut`` (the geomagnetic field is 22–67 µT
  everywhere), and the hard iron within ``max_hard_iron_ut``;
* the directions cover the sphere (``min_coverage``: three times the smallest eigenvalue of
  the spread of the cells' directions about the fitted centre, 1 for a whole sphere, 0 for a
  circle; ``min_sphere_coverage`` for the hard-iron fit);
* the fit has settled: its hard iron within ``settle_ut`` of the previous attempt's (a few cells
  in a band leave the centre along the band's axis loose, and a second look with more cells
  shows it);
* and for a sensor already calibrated, the new fit must explain the cells better than the one
  in use does (judged on the same cells, so a calibration from an earlier room loses to one
  from this room).

A cell's sample is replaced by the newest in its direction, so a changed environment reaches
the fit within the time it takes to sweep the sensor again. Sans-IO and clockless: the caller
feeds samples and asks for :meth:`OnlineMagCal.update`; vectorised over the sensors.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import numpy.typing as npt

from .calibration import (
    CalibrationError,
    MagCalibration,
    fit_hard_iron,
    fit_hard_iron_aided,
    fit_magnetometer,
)

__all__ = ["BANDS", "CELLS", "SECTORS", "MagCalParams", "MagCalState", "OnlineMagCal",
           "cell_of"]

Array = npt.NDArray[np.float64]
BANDS, SECTORS = 8, 16
CELLS = BANDS * SECTORS
_AXES = ("+x", "−x", "+y", "−y", "+z", "−z")
_AXIS_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])


def cell_of(directions: npt.ArrayLike) -> npt.NDArray[np.intp]:
    """Cell index (…) of unit vectors (…, 3): equal-height bands of z (equal area, as on any
    sphere) times equal sectors of the azimuth."""
    d = np.asarray(directions, np.float64)
    band = np.clip(((d[..., 2] + 1.0) * 0.5 * BANDS).astype(np.intp), 0, BANDS - 1)
    az = np.arctan2(d[..., 1], d[..., 0])
    sector = np.clip(((az + np.pi) / (2 * np.pi) * SECTORS).astype(np.intp), 0, SECTORS - 1)
    return band * SECTORS + sector


_CENTRES = np.array([[np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z]
                     for b in range(BANDS) for s in range(SECTORS)
                     for z, a in [(-1 + (2 * b + 1) / BANDS,
                                   -np.pi + (2 * s + 1) * np.pi / SECTORS)]])
#: for each of the six axis directions, the cells within 45° of it
_AXIS_CELLS = (np.cos(np.radians(45.0)) < _CENTRES @ _AXIS_DIRS.T).T


@dataclass
class MagCalState:
    """One sensor's calibration, for the status view."""

    calibration: MagCalibration | None = None
    #: while calibrated: "fit" (this run), "aided" (this run, hard iron from the field the
    #: other sensors agree on) or "file" (loaded)
    source: str = ""
    fits: int = 0  #: accepted fits this run
    refused: str = ""  #: why the latest fit attempt was refused (empty: none refused)
    cells: int = 0  #: direction cells holding a sample
    missing: list[str] = field(default_factory=list)  #: axes the field has not been along yet


@dataclass(frozen=True)
class MagCalParams:
    """When a fit is tried and what it must pass to be accepted (the module docstring)."""

    min_cells: int = 32  #: cells holding a sample before an ellipsoid or sphere fit is tried
    min_coverage: float = 0.6  #: direction spread an ellipsoid fit needs (1: a whole sphere)
    min_sphere_coverage: float = 0.05  #: ... and the hard-iron sphere fit
    max_residual_pct: float = 2.0  #: samples this far off the fitted surface: disturbed
    field_range_ut: tuple[float, float] = (15.0, 90.0)  #: the earth's field, anywhere
    max_hard_iron_ut: float = 200.0
    settle_ut: float = 1.0  #: the hard iron within this of the previous attempt's
    new_cells: int = 3  #: fit once this many cells have filled since the last try
    refit_every: int = 500  #: ... or this many samples have come (fresher cells)
    #: a sensor that neither fit can calibrate, from the field the others agree on: once
    #: this many cells hold a sample with its up direction ...
    aided_min_cells: int = 16
    aided_min_ring: float = 0.5  #: ... spread this far round the up axis (1: a full circle)
    aided_min_sensors: int = 3  #: ... and this many other sensors are calibrated from a fit
    aided_max_vertical_pct: float = 3.0  #: the field along up within this of the others'


class OnlineMagCal:
    """Per sensor: direction cells, and the calibration in use."""

    def __init__(self, n: int, params: MagCalParams | None = None) -> None:
        self.n = n
        self.params = params or MagCalParams()
        self._last_fit = np.full((n, 3), np.nan)  #: the previous attempt's hard iron
        self.cells = np.full((n, CELLS, 3), np.nan)
        self.up_cells = np.full((n, CELLS, 3), np.nan)  #: up in sensor axes, per cell sample
        self.filled = np.zeros((n, CELLS), bool)
        self.state = [MagCalState() for _ in range(n)]
        self._since_fit = np.zeros(n, np.int64)  #: samples since the last attempt
        self._new = np.zeros(n, np.int64)  #: cells filled since the last attempt
        self._hard = np.zeros((n, 3))
        self._soft = np.tile(np.eye(3), (n, 1, 1))
        self.calibrated = np.zeros(n, bool)

    def restart(self, which: npt.ArrayLike | None = None) -> None:
        """Empty the cells (all sensors, or a mask): a routine starting from scratch. The
        calibration in use stays until a better one is fitted."""
        w = slice(None) if which is None else np.asarray(which, bool)
        self.cells[w] = np.nan
        self.up_cells[w] = np.nan
        self.filled[w] = False
        self._since_fit[w] = 0
        self._new[w] = 0

    def load(self, sensor: int, cal: MagCalibration) -> None:
        """Use a calibration from elsewhere (the calibration file) until a better one is fitted."""
        self._use(sensor, cal, "file")

    def apply(self, mag_ut: npt.ArrayLike) -> Array:
        """Calibrated field (n, 3) from raw samples (n, 3); uncalibrated sensors pass through."""
        m = np.asarray(mag_ut, np.float64)
        if not self.calibrated.any():
            return m
        fixed: Array = np.einsum("nij,nj->ni", self._soft, m - self._hard)
        return np.where(self.calibrated[:, None], fixed, m)

    def feed(self, mag_ut: npt.ArrayLike, usable: npt.ArrayLike,
             up: npt.ArrayLike | None = None) -> None:
        """Raw samples (n, 3) of this step; ``usable`` (n,) those to keep (present, finite,
        not saturated); ``up`` (n, 3), where known, the up direction in each sensor's axes
        then (from the filter's inclination; NaN where not known), for the field-aided fit."""
        m = np.asarray(mag_ut, np.float64)
        if m.shape != (self.n, 3):
            raise ValueError(f"expected ({self.n}, 3) field samples, got {m.shape}")
        ok = np.asarray(usable, bool) & np.all(np.isfinite(m), axis=1)
        if not ok.any():
            return
        # the direction about the current hard-iron estimate (zero until the first fit): a few
        # µT against a field of 50 only nudge a sample between neighbouring cells
        v = m[ok] - self._hard[ok]
        norm = np.linalg.norm(v, axis=1)
        good = norm > 1e-6
        idx = np.flatnonzero(ok)[good]
        c = cell_of(v[good] / norm[good, None])
        self._new[idx] += ~self.filled[idx, c]
        self.cells[idx, c] = m[idx]
        self.up_cells[idx, c] = np.nan if up is None else np.asarray(up, np.float64)[idx]
        self.filled[idx, c] = True
        self._since_fit[idx] += 1

    def update(self) -> list[int]:
        """Fit the sensors that are due; returns those whose new calibration was accepted."""
        due = np.flatnonzero((self._new >= self.params.new_cells) |
                             (self._since_fit >= self.params.refit_every))
        accepted = []
        for s in due:
            self._since_fit[s] = 0
            self._new[s] = 0
            st = self.state[s]
            st.cells = int(self.filled[s].sum())
            st.missing = [a for a, cells in zip(_AXES, _AXIS_CELLS, strict=True)
                          if not self.filled[s, cells].any()]
            cells = self.cells[s, self.filled[s]]
            fits: list[tuple[Callable[[Array], MagCalibration], float, str]] = []
            if st.cells >= self.params.min_cells:
                p = self.params
                fits = [(partial(fit_magnetometer, min_samples=p.min_cells), p.min_coverage,
                         "fit"),
                        (partial(fit_hard_iron, min_samples=p.min_cells),
                         p.min_sphere_coverage, "fit")]
            if not self.calibrated[s] or st.source == "aided":
                aided = self._aided(int(s))
                if aided is not None:
                    fits.append((aided, 0.0, "aided"))
            if not fits:
                continue
            why, source = "", ""
            for fit, coverage, kind in fits:
                try:
                    cal = fit(cells)
                except CalibrationError as e:
                    why = str(e)
                    continue
                why = self._refuse(cal, st.calibration, cells, coverage)
                if not why:
                    source = kind
                    moved = float(np.linalg.norm(cal.hard_iron_ut - self._last_fit[s]))
                    self._last_fit[s] = cal.hard_iron_ut
                    if np.isnan(moved):
                        why = "first fit: waiting for a second, with more cells, to agree"
                    elif moved > self.params.settle_ut:
                        why = (f"not settled: the hard iron moved {moved:.1f} µT since the last "
                               "fit")
                    break
            if why:
                st.refused = why
                continue
            st.refused = ""
            self._use(int(s), cal, source)
            accepted.append(int(s))
        return accepted

    def _aided(self, s: int) -> Callable[[Array], MagCalibration] | None:
        """The field-aided hard-iron fit for sensor ``s``, or None while it cannot be tried:
        too few of its cells have an up direction, or too few other sensors are calibrated
        (from a fit or the file) to say what the field is (its strength, and its component
        along up, each the median over them)."""
        p = self.params
        has_up = self.filled[s] & np.all(np.isfinite(self.up_cells[s]), axis=1)
        others = [i for i in range(self.n)
                  if i != s and self.state[i].source in ("fit", "file")]
        if has_up.sum() < p.aided_min_cells or len(others) < p.aided_min_sensors:
            return None
        strength, vertical = [], []
        for i in others:
            cal = self.state[i].calibration
            ok = self.filled[i] & np.all(np.isfinite(self.up_cells[i]), axis=1)
            if cal is None or not ok.any():
                continue
            strength.append(cal.field_ut)
            up = self.up_cells[i, ok]
            vertical.append(float(np.median(np.sum(cal.apply(self.cells[i, ok]) * up, axis=1) /
                                            np.linalg.norm(up, axis=1))))
        if len(strength) < p.aided_min_sensors:
            return None
        field_ut, vertical_ut = float(np.median(strength)), float(np.median(vertical))
        up = self.up_cells[s, has_up]
        mag = self.cells[s, has_up]

        def fit(_cells: Array) -> MagCalibration:
            cal = fit_hard_iron_aided(mag, up, field_ut, vertical_ut, p.aided_min_cells)
            if cal.coverage < p.aided_min_ring:
                raise CalibrationError(
                    f"directions go {cal.coverage:.2f} of the way round the vertical (at least "
                    f"{p.aided_min_ring}): turn round on the spot")
            along = np.sum(cal.apply(mag) * up, axis=1) / np.linalg.norm(up, axis=1)
            off = float(np.sqrt(np.mean((along - vertical_ut) ** 2))) / field_ut * 100
            if off > p.aided_max_vertical_pct:
                raise CalibrationError(
                    f"the field along up is {off:.1f} % of the field off the other sensors' "
                    f"(at most {p.aided_max_vertical_pct} %): a disturbed field, or a tilt "
                    "the filter has wrong")
            return cal
        return fit

    def _refuse(self, cal: MagCalibration, current: MagCalibration | None, cells: Array,
                min_coverage: float) -> str:
        lo, hi = self.params.field_range_ut
        if cal.residual_pct > self.params.max_residual_pct:
            return (f"samples {cal.residual_pct:.1f} % off the ellipsoid (at most "
                    f"{self.params.max_residual_pct} %): a disturbed field during the sweep")
        if not lo <= cal.field_ut <= hi:
            return f"field of {cal.field_ut:.1f} µT is not the earth's ({lo}–{hi} µT)"
        if float(np.linalg.norm(cal.hard_iron_ut)) > self.params.max_hard_iron_ut:
            return f"hard iron of {np.linalg.norm(cal.hard_iron_ut):.0f} µT is implausible"
        # the spread of the samples' own directions about the centre (a fitted ellipsoid can
        # stretch a thin band of directions into a sphere: judge the data, not the fit)
        d = cells - cal.hard_iron_ut
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        spread = float(np.clip(3 * np.linalg.eigvalsh(d.T @ d / len(d)).min(), 0, 1))
        if spread < min_coverage:
            return (f"directions cover {spread:.2f} of the sphere (at least "
                    f"{min_coverage}): turn the sensor further")
        if current is not None:
            # the calibration in use, judged on the same cells (the environment may have changed
            # since it was fitted): keep it unless the new fit explains them better
            r = np.linalg.norm(current.apply(cells), axis=1) / current.field_ut - 1.0
            in_use = float(np.sqrt(np.mean(r * r)) * 100)
            if cal.residual_pct >= in_use - 0.05:
                return (f"no better than the calibration in use ({cal.residual_pct:.2f} % "
                        f"against {in_use:.2f} %)")
        return ""

    def _use(self, sensor: int, cal: MagCalibration, source: str) -> None:
        self._hard[sensor] = cal.hard_iron_ut
        self._soft[sensor] = cal.soft_iron
        self.calibrated[sensor] = True
        st = self.state[sensor]
        st.calibration = cal
        st.source = source
        st.fits += source == "fit"
