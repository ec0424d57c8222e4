"""Lab Streaming Layer output: every pose as one sample of an LSL stream of type ``MoCap``.

One outlet per actor (the suit's wearer). A sample holds the 23 segments' global rotations
(w, x, y, z; ENU, in the daemon's output frame) and the pelvis position (m), 95 float32
channels, labelled and typed in the stream's metadata after the XDF conventions for motion
capture (``desc/channels/channel`` with ``label``, ``object``, ``type`` OrientationA–D or
PositionX–Z, ``unit``; ``acquisition`` with the manufacturer and model). The stream's
``source_id`` comes from the router's serial and the actor, so a recorder (LabRecorder, an
inlet) picks the stream up again after the daemon restarts.

Time stamps are the sample instants on LSL's clock: the daemon's time-synchronised sample time
(:attr:`Pose.host_time_s`, from the router's device clock through TIME_SYNC), moved onto
``pylsl.local_clock()`` by the offset between the daemon's clock and LSL's, not the time the
sample is sent. The offset is read with the two clocks side by side (LSL's, the daemon's, LSL's
again: the read with the least time between LSL's two readings wins), once a pose during the
first ``SETTLE`` poses; until then, and until the router's clock is synchronised, no sample is
pushed (counted).

pylsl is optional (``pip install 'suitlink[lsl]'``); without it, or without its library,
:class:`LslOutlet` raises :class:`LslUnavailable` saying which and how to get it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..fusion.skeleton import SEGMENTS
from .pipeline import Pose

__all__ = ["CHANNELS", "LslOutlet", "LslUnavailable", "channel_labels", "source_id"]

CHANNELS = 23 * 4 + 3
#: poses over which the offset between the daemon's clock and LSL's is read before the first
#: sample goes out (the read with the least uncertainty wins: a few take it to microseconds)
SETTLE = 20


class LslUnavailable(RuntimeError):
    """pylsl or liblsl is missing: the message says which and how to install it."""


def _pylsl() -> Any:
    try:
        import pylsl  # type: ignore[import-untyped]
    except ImportError as e:
        raise LslUnavailable("the LSL output needs pylsl: pip install 'suitlink[lsl]' "
                             f"(pylsl 1.17+ ships its own liblsl) ({e})") from None
    except RuntimeError as e:  # pylsl found no liblsl: its own message names the file
        raise LslUnavailable(f"pylsl is installed but its library is not: {e}; install a pylsl "
                             "wheel that ships liblsl (1.17+) or set PYLSL_LIB") from None
    return pylsl


def channel_labels() -> list[tuple[str, str, str, str]]:
    """(label, object, type, unit) of every channel, in sample order."""
    out = []
    for seg in SEGMENTS:
        for part, kind in zip("wxyz", ("OrientationA", "OrientationB", "OrientationC",
                                       "OrientationD"), strict=True):
            out.append((f"{seg}_q{part}", seg, kind, "normalized"))
    out += [(f"{SEGMENTS[0]}_p{axis.lower()}", SEGMENTS[0], f"Position{axis}", "meters")
            for axis in "XYZ"]
    return out


def source_id(serial: int, actor: str) -> str:
    return f"suitlink-{serial:08x}-{actor}"


class LslOutlet:
    """A daemon listener: poses to an LSL outlet created when the router is known."""

    def __init__(self, actor: str = "suit", *, clock: Callable[[], float],
                 serial: int | None = None, rate_hz: float = 0.0) -> None:
        self._pylsl = _pylsl()
        self.actor = actor
        self.name = f"lsl {actor}"
        self._rate_hz = rate_hz
        self._serial = serial
        self._outlet: Any = None
        self._clock = clock  #: the daemon's clock now, on its poses' scale
        self._offset_s: float | None = None  #: LSL clock minus the daemon's
        self._offset_width = float("inf")  #: the time between LSL's two readings of that read
        self._offset_reads = 0
        self.pushed = 0
        self.unsynced = 0  #: poses before the router's clock was synchronised
        self.settling = 0  #: poses while the clock offset was still being read

    @property
    def source_id(self) -> str | None:
        return None if self._serial is None else source_id(self._serial, self.actor)

    def on_configure(self, rate_hz: float) -> None:
        self._rate_hz = float(rate_hz)

    def on_device(self, serial: int, rate_hz: float) -> None:
        """The router's DEVICE_INFO: the stream is made for its serial (a new router: anew)."""
        if self._serial != serial:
            self._outlet = None
        self._serial, self._rate_hz = serial, float(rate_hz)

    def _make(self) -> Any:
        lsl = self._pylsl
        info = lsl.StreamInfo(f"suitlink {self.actor}", "MoCap", CHANNELS, self._rate_hz,
                              lsl.cf_float32, self.source_id)
        desc = info.desc()
        channels = desc.append_child("channels")
        for label, obj, kind, unit in channel_labels():
            ch = channels.append_child("channel")
            ch.append_child_value("label", label)
            ch.append_child_value("object", obj)
            ch.append_child_value("type", kind)
            ch.append_child_value("unit", unit)
        acq = desc.append_child("acquisition")
        acq.append_child_value("manufacturer", "suitlink")
        acq.append_child_value("model", "17-sensor inertial motion-capture suit")
        acq.append_child_value("serial_number", f"{self._serial:08x}")
        acq.append_child_value("compensated_lag", "0")
        setup = desc.append_child("setup")
        setup.append_child_value("actor", self.actor)
        setup.append_child_value("frame", "ENU, pelvis position in metres; rotations segment to "
                                          "world, w first")
        return lsl.StreamOutlet(info, chunk_size=1, max_buffered=360)

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool | None:
        # the daemon's clock and LSL's are both monotonic: their difference is a constant
        if self._offset_reads < SETTLE:
            self._read_offset()
        self._offset_reads += 1
        if self._offset_reads < SETTLE:
            self.settling += 1
            return None
        if pose.host_time_s is None:
            self.unsynced += 1
            return None
        if self._serial is None:
            return None  # no DEVICE_INFO yet: no stream to belong to
        if self._outlet is None:
            self._outlet = self._make()
        sample = np.concatenate([np.asarray(pose.q_global, np.float32).ravel(),
                                 np.asarray(pose.root_m, np.float32)])
        assert self._offset_s is not None
        self._outlet.push_sample(sample.tolist(), pose.host_time_s + self._offset_s)
        self.pushed += 1
        return True

    def _read_offset(self) -> None:
        local = self._pylsl.local_clock
        for _ in range(3):
            before = local()
            daemon = self._clock()
            after = local()
            if after - before < self._offset_width:
                self._offset_width = after - before
                self._offset_s = (before + after) / 2 - daemon

    def close(self) -> None:
        self._outlet = None
