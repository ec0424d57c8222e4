"""Clock offset and drift between the router and the host, from TIME_SYNC exchanges.

Each exchange gives four instants: t1 (host send), t2 (device receipt), t3 (device reply), t4 (host
receipt). Whatever the delays, the device's offset from the host (device − host) was, around the
exchange, at most t2 − t1 (the request took no time) and at least t3 − t4 (the reply took none).
Over a group of exchanges the offset lies in the band between the tightest upper and the tightest
lower bound: the quickest request and the quickest reply pin it, each on its own, so queueing on
a busy link widens the band without biasing its middle (a single exchange's midpoint is off by
half its delays' difference, and the one with the shortest round trip is not the one with both
delays short).

* The **offset** is the band's middle over the newest ``recent`` exchanges (8), referred to their
  mean instant: the instants mapped next are close to those, and a link's delays change (a
  stream starts, the machine gets busy), so old exchanges would only bring old delays.
* The **drift** comes from the offset's change between the oldest and the newest group of the
  window (64 exchanges), once they are ``min_drift_span_s`` apart (6 s): over a shorter span a
  few hundred µs of band is a slope of many tens of ppm, worse than assuming none. Each group's
  band is taken along the drift found, twice over, so a large true drift does not skew the
  bands it is found from.
* Bounds that no line satisfies (a device clock that jumped, or bent inside the window) fall back
  to a weighted fit of the exchanges with the shortest round trips.

The host sends a burst of exchanges when a link starts (:class:`~.host_session.HostConfig`), so
the first offset comes from several within a second.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["ClockEstimate", "ClockSync"]


@dataclass(frozen=True)
class ClockEstimate:
    """device_us ≈ offset_us + (1 + drift) · host_us, fitted around ``host_ref_us``."""

    host_ref_us: float
    device_ref_us: float
    drift: float  #: device rate minus one (1e-6 = 1 ppm fast)
    round_trip_us: float  #: best round trip seen in the fit window
    samples: int

    def device_to_host_us(self, device_us: float) -> float:
        """Host time at which the (unwrapped) device clock read ``device_us``."""
        return self.host_ref_us + (device_us - self.device_ref_us) / (1.0 + self.drift)

    def host_to_device_us(self, host_us: float) -> float:
        return self.device_ref_us + (host_us - self.host_ref_us) * (1.0 + self.drift)


class ClockSync:
    """Online estimator; feed it exchanges with unwrapped device times."""

    MAX_DRIFT = 2000e-6  #: ±0.2 %: far beyond any crystal; a larger fitted slope is not believed

    def __init__(self, window: int = 64, min_drift_span_s: float = 6.0,
                 recent: int = 8) -> None:
        if window < 2:
            raise ValueError("window must hold at least 2 exchanges")
        #: (host midpoint, device midpoint, round trip, lower bound, upper bound) per exchange
        self._points: deque[tuple[float, float, float, float, float]] = deque(maxlen=window)
        self.min_drift_span_us = min_drift_span_s * 1e6
        self.recent = max(2, min(recent, window))  #: exchanges the offset is taken from

    def add(self, t1_us: float, t2_us: float, t3_us: float, t4_us: float) -> ClockEstimate | None:
        """Record one exchange; return the new estimate (None until there is one)."""
        rtt = (t4_us - t1_us) - (t3_us - t2_us)
        if rtt < 0 or t4_us < t1_us or t3_us < t2_us:
            raise ValueError(f"inconsistent exchange: t1={t1_us} t2={t2_us} t3={t3_us} t4={t4_us}")
        self._points.append(((t1_us + t4_us) / 2.0, (t2_us + t3_us) / 2.0, rtt,
                             t3_us - t4_us, t2_us - t1_us))
        return self.estimate()

    @staticmethod
    def _band(group: np.ndarray, drift: float) -> tuple[float, float, float]:
        """The group's mean instant and its band's (lower, upper) offset there, along ``drift``."""
        ref = float(group[:, 0].mean())
        dx = group[:, 0] - ref
        return ref, float(np.max(group[:, 3] - drift * dx)), float(np.min(group[:, 4] - drift * dx))

    def estimate(self) -> ClockEstimate | None:
        pts = list(self._points)
        if not pts:
            return None
        a = np.array(pts)
        best = float(a[:, 2].min())
        drift = 0.0
        old, new = a[: self.recent], a[-self.recent:]
        if len(a) > self.recent and new[:, 0].mean() - old[:, 0].mean() >= \
                self.min_drift_span_us:
            for _ in range(3):
                x0, lo0, hi0 = self._band(old, drift)
                x1, lo1, hi1 = self._band(new, drift)
                if lo0 > hi0 or lo1 > hi1:
                    return self._regression(pts, best)
                drift = ((lo1 + hi1) - (lo0 + hi0)) / 2 / (x1 - x0)
                if abs(drift) > self.MAX_DRIFT:
                    return self._regression(pts, best)
        ref, lo, hi = self._band(new, drift)
        if lo > hi:  # no line satisfies every exchange: the clock jumped or bent
            return self._regression(pts, best)
        return ClockEstimate(ref, ref + (lo + hi) / 2, drift, best, len(pts))

    def _regression(self, pts: list[tuple[float, float, float, float, float]],
                    best: float) -> ClockEstimate:
        """Weighted least squares over the best quarter by round trip (at least 2 when there are
        2): their delays are short in both directions, so their asymmetry is small too."""
        pts = sorted(pts, key=lambda p: p[2])
        keep = pts[: max(min(2, len(pts)), (len(pts) + 3) // 4)]
        w = [1.0 / (1.0 + (p[2] - best) / 100.0) ** 2 for p in keep]
        sw = sum(w)
        hx = sum(wi * p[0] for wi, p in zip(w, keep, strict=True)) / sw
        dy = sum(wi * p[1] for wi, p in zip(w, keep, strict=True)) / sw
        sxx = sum(wi * (p[0] - hx) ** 2 for wi, p in zip(w, keep, strict=True))
        span = max(p[0] for p in keep) - min(p[0] for p in keep)
        drift = 0.0
        if len(keep) >= 2 and span >= self.min_drift_span_us and sxx > 0:
            sxy = sum(wi * (p[0] - hx) * (p[1] - dy) for wi, p in zip(w, keep, strict=True))
            drift = sxy / sxx - 1.0
        return ClockEstimate(hx, dy, drift, best, len(pts))
