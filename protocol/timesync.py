"""Clock offset and drift between the router and the host, from TIME_SYNC exchanges.

Each exchange gives four instants: t1 (host send), t2 (device receipt), t3 (device reply), t4 (host
receipt). With symmetric link delay, the device clock read at host instant (t1 + t4) / 2 is
(t2 + t3) / 2, with an uncertainty of half the round trip (t4 − t1) − (t3 − t2). The estimator keeps
the exchanges of the lowest round trip among the recent ones and fits device = a + b · host by
weighted least squares, so queueing delay on a busy link does not bias the result.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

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

    def __init__(self, window: int = 64) -> None:
        if window < 2:
            raise ValueError("window must hold at least 2 exchanges")
        self._points: deque[tuple[float, float, float]] = deque(maxlen=window)

    def add(self, t1_us: float, t2_us: float, t3_us: float, t4_us: float) -> ClockEstimate | None:
        """Record one exchange; return the new estimate (None until there is one)."""
        rtt = (t4_us - t1_us) - (t3_us - t2_us)
        if rtt < 0 or t4_us < t1_us or t3_us < t2_us:
            raise ValueError(f"inconsistent exchange: t1={t1_us} t2={t2_us} t3={t3_us} t4={t4_us}")
        self._points.append(((t1_us + t4_us) / 2.0, (t2_us + t3_us) / 2.0, rtt))
        return self.estimate()

    def estimate(self) -> ClockEstimate | None:
        pts = list(self._points)
        if not pts:
            return None
        best = min(p[2] for p in pts)
        # Keep the best quarter by round trip (at least 2 when there are 2): their delays are
        # short in both directions, so their asymmetry is small too.
        pts.sort(key=lambda p: p[2])
        keep = pts[: max(min(2, len(pts)), (len(pts) + 3) // 4)]
        w = [1.0 / (1.0 + (p[2] - best) / 100.0) ** 2 for p in keep]
        sw = sum(w)
        hx = sum(wi * p[0] for wi, p in zip(w, keep, strict=True)) / sw
        dy = sum(wi * p[1] for wi, p in zip(w, keep, strict=True)) / sw
        sxx = sum(wi * (p[0] - hx) ** 2 for wi, p in zip(w, keep, strict=True))
        if len(keep) < 2 or sxx < 1e6:  # less than ~1 s of spread: no drift estimate yet
            drift = 0.0
        else:
            sxy = sum(wi * (p[0] - hx) * (p[1] - dy) for wi, p in zip(w, keep, strict=True))
            drift = sxy / sxx - 1.0
        return ClockEstimate(hx, dy, drift, best, len(pts))
