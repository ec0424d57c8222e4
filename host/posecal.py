"""When the body is calibrated: stillness, the pose it should be in, and a guided calibration.

Sans-IO and on the device clock (µs), as the pipeline is. Three ways a sensor-to-segment
calibration starts, all of them only once every sensor has held still for ``hold_s``:

Still: every sensor's gyroscope reading under 0.1 rad/s (5.7°/s: a person holding a pose, with
the gyros' biases), or for the router's orientations none moving 2°.

* **automatically**, the first time: ``auto_calibrate_s`` into the stream, at the first still
  moment (a daemon that joins a take mid-walk waits for the subject to stand); after
  ``give_up_s`` more without one, on the moving body, with a warning that says so, refined
  (as a refresh) at the next still N-pose;
* **guided** (``calibrate npose|tpose [SECONDS]`` on the control socket): a countdown says what
  to do, then the pose is awaited (still, and looking like the pose asked for, when an earlier
  calibration lets the pose be judged), within ``timeout_s``; what went wrong is said in words;
* **refresh**: once a magnetometer calibration has been accepted, the heading part of the
  calibration, learned with the uncalibrated field, is wrong: the next still N-pose recalibrates,
  keeping the way the subject faces (from the calibration before) and where they stand, so the
  outputs do not jump to face north or back to the origin mid-take.

"Looks like an N-pose" needs an earlier calibration (sensors' mountings are unknown before
one): every sensed segment upright within ``npose_tilt_deg`` (arms hanging, legs straight),
judged on tilt alone, which a magnetometer error does not touch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from ..fusion.quaternion import angle_between, rotate
from ..fusion.skeleton import SENSOR_NAMES

__all__ = ["CalibrationPlan", "Stillness", "npose_tilts"]

Array = npt.NDArray[np.float64]
PoseName = Literal["npose", "tpose"]
INSTRUCTIONS = {
    "npose": "stand upright facing forward, arms straight down at your sides, and hold still",
    "tpose": "stand upright facing forward, arms straight out to the sides at shoulder height, "
             "and hold still",
}


class Stillness:
    """How long every present sensor has been still: no orientation moved more than
    ``tol_deg`` from where it was when the stillness began. For orientations computed
    elsewhere (the router's); with raw samples the pipeline times the gyroscopes' rates, and
    keeps this for the motion figure of a calibration."""

    def __init__(self, n: int, tol_deg: float = 2.0) -> None:
        self.tol_rad = np.radians(tol_deg)
        self._ref = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        self._since_us: int | None = None
        self.motion_deg = np.zeros(n)  #: each sensor's motion since the stillness began

    def update(self, q: Array, present: npt.NDArray[np.bool_], t_us: int) -> float:
        """Seconds still, after this sample."""
        moved = angle_between(q, self._ref)
        if self._since_us is None or (present & (moved > self.tol_rad)).any():
            self._ref = q.copy()
            self._since_us = t_us
            moved = np.zeros(len(q))
        self.motion_deg = np.degrees(moved)
        return (t_us - self._since_us) / 1e6


def npose_tilts(segments17: Array) -> Array:
    """Each sensed segment's tilt from upright (degrees): the angle of its up axis (z in the
    N-pose) from the vertical."""
    up = rotate(segments17, np.array([0.0, 0.0, 1.0]))
    return np.degrees(np.arccos(np.clip(up[:, 2], -1.0, 1.0)))


@dataclass
class _Request:
    pose: PoseName
    start_us: int  #: the countdown ends
    deadline_us: int  #: no still pose by then: refused
    guided: bool


class CalibrationPlan:
    """What the pipeline asks each sample: is a calibration due now, and in which pose."""

    def __init__(self, auto_calibrate_s: float = 1.5, hold_s: float = 1.0,
                 timeout_s: float = 20.0, npose_tilt_deg: float = 25.0,
                 give_up_s: float = 8.0, refresh_hold_s: float = 2.0) -> None:
        self.auto_calibrate_s = auto_calibrate_s
        #: a refresh is in no hurry: it waits until the filters have settled after the routine
        #: (their tilt follows the accelerometer with a 3 s time constant)
        self.refresh_hold_s = refresh_hold_s
        self.give_up_s = give_up_s
        self.hold_s = hold_s
        self.timeout_s = timeout_s
        self.npose_tilt_deg = npose_tilt_deg
        self.request: _Request | None = None
        self.refresh_pending = False  #: a magnetometer calibration since the last pose one
        self.refreshes = 0
        self.refused: str | None = None  #: why the latest guided calibration failed
        #: what the latest due calibration is: "auto" (the first), "asked" or "refresh"
        self.kind = "auto"
        self._first_us: int | None = None
        self._last_us = -1

    def ask(self, pose: PoseName, now_us: int, countdown_s: float = 0.0) -> str:
        """A calibration in ``pose`` after ``countdown_s``; returns what to tell the subject."""
        start = now_us + round(countdown_s * 1e6)
        self.request = _Request(pose, start, start + round(self.timeout_s * 1e6),
                                countdown_s > 0)
        self.refused = None
        when = f"in {countdown_s:g} s" if countdown_s > 0 else "now"
        return f"{pose}: {INSTRUCTIONS[pose]}; calibrating {when}, once you are still"

    def due(self, t_us: int, still_s: float, calibrated: bool,
            tilts_of: Callable[[], Array] | None) -> PoseName | None:
        """The pose to calibrate in at this sample, or None. ``tilts_of``: the segments' tilts
        with the current calibration, computed only when needed (None before the first)."""
        if self._first_us is None:
            self._first_us = t_us
        if t_us < self._last_us:  # the router's clock started again (a reboot)
            self._first_us = t_us
            if self.request is not None:
                self.request = None
                self.refused = "the router restarted during a guided calibration: ask again"
        self._last_us = t_us
        still = still_s >= self.hold_s
        r = self.request
        if r is not None:
            if t_us < r.start_us:
                return None
            if t_us > r.deadline_us:
                self.request = None
                self.refused = (f"{r.pose} refused: no still pose within {self.timeout_s:g} s "
                                "(hold still for a second)")
                return None
            if not still:
                return None
            if r.pose == "npose" and tilts_of is not None and r.guided:
                bad = self._not_upright(tilts_of())
                if bad:  # keep waiting, and say why
                    self.refused = f"waiting: not an N-pose yet ({bad})"
                    return None
            self.request = None
            self.refused = None
            self.kind = "asked"
            return r.pose
        if not calibrated:
            self.kind = "auto"
            waited = (t_us - self._first_us) / 1e6 - self.auto_calibrate_s
            if waited >= self.give_up_s:  # better a rough calibration than none at all
                self.kind = "auto, not still"
                self.refused = (f"calibrated on a moving body (no still moment in "
                                f"{self.give_up_s:g} s): the next still N-pose refines it")
                self.refresh_pending = True
                return "npose"
            return "npose" if still and waited >= 0 else None
        if self.refresh_pending and still_s >= self.refresh_hold_s and tilts_of is not None and \
                not self._not_upright(tilts_of()):
            self.refresh_pending = False
            self.refreshes += 1
            self.kind = "refresh"
            self.refused = None
            return "npose"
        return None

    def _not_upright(self, tilts: Array) -> str:
        bad = np.flatnonzero(tilts > self.npose_tilt_deg)
        return ", ".join(f"{SENSOR_NAMES[i]} tilted {tilts[i]:.0f}°" for i in bad[:4])

    def words(self, t_us: int | None) -> str:
        """The state in words, for the status line."""
        r = self.request
        if r is not None and t_us is not None:
            if t_us < r.start_us:
                return f"{r.pose} in {(r.start_us - t_us) / 1e6:.0f} s: {INSTRUCTIONS[r.pose]}"
            return self.refused or f"{r.pose}: waiting for stillness"
        if self.refused:
            return self.refused
        if self.refresh_pending:
            return "magnetometers calibrated: stand in an N-pose to refresh the calibration"
        return ""
