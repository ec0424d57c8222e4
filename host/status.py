"""What the daemon tells its operator: health checks, the status line, Prometheus metrics.

:class:`Health` compares what the daemon did over the last interval with what it should have
done, and says in words when it falls behind: frames posed less often than they arrive (a backlog
under CPU load), an output rate below the one configured, a latency p99 beyond its budget, a loop
that stalled. The status line and the metrics carry the same verdict, so a headless machine that
degrades says so instead of going quietly slow.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["Health", "HealthReport", "prometheus", "status_line"]


@dataclass(frozen=True)
class HealthReport:
    window_s: float
    frame_rate_hz: float
    pose_rate_hz: float
    output_rates_hz: dict[str, float]
    max_loop_gap_s: float
    warnings: tuple[str, ...]

    @property
    def behind(self) -> bool:
        return bool(self.warnings)

    def as_dict(self) -> dict[str, Any]:
        return {"window_s": round(self.window_s, 3), "frame_rate_hz": round(self.frame_rate_hz, 1),
                "pose_rate_hz": round(self.pose_rate_hz, 1),
                "output_rates_hz": {k: round(v, 1) for k, v in self.output_rates_hz.items()},
                "max_loop_gap_s": round(self.max_loop_gap_s, 4), "behind": self.behind,
                "warnings": list(self.warnings)}


@dataclass
class Health:
    """Falling-behind detection over successive windows (each :meth:`report` closes one)."""

    latency_budget_us: float = 20_000.0  #: p99 above this is reported
    stall_s: float = 0.1  #: a loop turn slower than this is reported
    _t0: float | None = None
    _frames0: int = 0
    _poses0: int = 0
    _skipped0: int = 0
    _lost0: int = 0
    _sent0: dict[str, int] = field(default_factory=dict)
    _last_step: float | None = None
    _max_gap: float = 0.0
    last: HealthReport | None = None

    def step(self, now_s: float) -> None:
        """Called every loop turn: the longest gap between turns is a stall."""
        if self._last_step is not None:
            self._max_gap = max(self._max_gap, now_s - self._last_step)
        self._last_step = now_s

    def report(self, now_s: float, frames: int, poses: int, skipped: int,
               outputs: list[tuple[str, int, float]], p99_us: float | None,
               streaming: bool, lost: int = 0) -> HealthReport:
        """``outputs``: (name, datagrams sent so far, configured rate Hz); ``lost``: frames
        missing by sequence number so far."""
        if self._t0 is None:
            self._mark(now_s, frames, poses, skipped, lost, outputs)
        assert self._t0 is not None
        dt = max(now_s - self._t0, 1e-9)
        f_rate = (frames - self._frames0) / dt
        p_rate = (poses - self._poses0) / dt
        skipped_now = skipped - self._skipped0
        rates = {n: (s - self._sent0.get(n, 0)) / dt for n, s, _ in outputs}
        warnings = []
        if streaming and dt >= 0.5:
            if frames - self._frames0 > 0 and skipped_now > 0:
                share = skipped_now / (frames - self._frames0)
                warnings.append(f"falling behind: {skipped_now} of {frames - self._frames0} "
                                f"frames fused without a pose ({share:.0%} backlog)")
            for name, _, want in outputs:
                # the pose rate bounds an output's rate; below 80 % of what both allow is slow
                expect = min(want, f_rate)
                if expect > 1 and rates[name] < 0.8 * expect:
                    warnings.append(f"{name} at {rates[name]:.0f}/s, configured {want:g}/s")
            if p99_us is not None and p99_us > self.latency_budget_us:
                warnings.append(f"latency p99 {p99_us / 1000:.1f} ms over "
                                f"{self.latency_budget_us / 1000:g} ms")
            if self._max_gap > self.stall_s:
                warnings.append(f"loop stalled for {self._max_gap:.2f} s")
            if lost > self._lost0:
                warnings.append(f"{lost - self._lost0} frames lost on the link")
        rep = HealthReport(dt, f_rate, p_rate, rates, self._max_gap, tuple(warnings))
        self._mark(now_s, frames, poses, skipped, lost, outputs)
        self._max_gap = 0.0
        self.last = rep
        return rep

    def _mark(self, now_s: float, frames: int, poses: int, skipped: int, lost: int,
              outputs: list[tuple[str, int, float]]) -> None:
        """Where the next window starts."""
        self._t0, self._frames0, self._poses0, self._skipped0 = now_s, frames, poses, skipped
        self._lost0 = lost
        self._sent0 = {n: s for n, s, _ in outputs}


def status_line(now_s: float, st: dict[str, Any]) -> str:
    """One line for a terminal or a journal: state, counts, and every warning in words."""
    dec = st["decoder"]
    parts = [f"{now_s:7.1f}s {st['state']:<11}",
             f"frames {st['frames']} poses {st['poses']}",
             f"lost {dec['seq_lost']} crc {dec['crc_errors']}",
             f"reconnects {max(st['connects'] - 1, 0)}"]
    if st.get("reboots_seen"):
        parts.append(f"router reboots {st['reboots_seen']}")
    lat = st.get("latency") or {}
    if "p99_us" in lat:
        parts.append(f"p99 {lat['p99_us'] / 1000:.2f} ms")
    if st.get("calibration_state"):
        parts.append(st["calibration_state"])
    words = []
    if st.get("link_error") and st["state"] == "disconnected":
        words.append(f"link: {st['link_error']}")
    if st.get("calibration_error"):
        words.append(f"calibration: {st['calibration_error']}")
    if st.get("device_info_refused"):
        words.append(f"device refused: {st['device_info_refused']}")
    invalid = st.get("invalid_samples_total", 0)
    if invalid:
        words.append(f"{invalid} invalid sensor samples held")
    if st.get("frames_refused"):
        words.append(f"{st['frames_refused']} frames name slots beyond 17")
    words += [f"{d['name']} detached ({d['reason']})" for d in st.get("detached", [])]
    health = st.get("health") or {}
    words += health.get("warnings", [])
    line = " ".join(parts)
    return line + (" | " + "; ".join(words) if words else "")


def prometheus(st: dict[str, Any]) -> str:
    """Counters and gauges in the Prometheus text format (cumulative across reconnects); every
    series labelled with the actor when the daemon has one (a studio scrapes them all)."""
    dec = st["decoder"]
    health = st.get("health") or {}
    actor = st.get("actor")

    def series(name: str, value: object, **labels: str) -> str:
        pairs = ({"actor": actor} if actor else {}) | labels
        inside = ",".join(f'{k}="{v}"' for k, v in pairs.items())
        return f"suitlink_{name}{{{inside}}} {value}" if inside else f"suitlink_{name} {value}"

    lines = [series("streaming", int(st["state"] == "streaming")),
             series("frames_total", st["frames"]), series("poses_total", st["poses"]),
             series("poses_skipped_total", st["poses_skipped"]),
             series("connects_total", st["connects"]),
             series("link_losses_total", st["link_losses"]),
             series("open_failures_total", st["open_failures"]),
             series("frames_lost_total", dec["seq_lost"]),
             series("crc_errors_total", dec["crc_errors"]),
             series("malformed_total", dec["malformed"]),
             series("missing_samples_total", st["missing_samples"]),
             series("invalid_samples_total", st["invalid_samples_total"]),
             series("frames_refused_total", st["frames_refused"]),
             series("device_info_refused_total", st["device_info_refused_total"]),
             series("listeners_detached_total", len(st["detached"])),
             series("behind", int(bool(health.get("behind"))))]
    if health:
        lines.append(series("pose_rate_hz", health["pose_rate_hz"]))
        lines.append(series("frame_rate_hz", health["frame_rate_hz"]))
    for o in st["outputs"]:
        lines.append(series("datagrams_sent_total", o["sent"], format=o["format"]))
        lines.append(series("send_errors_total", o["send_errors"], format=o["format"]))
    for k, v in st["latency"].items():
        lines.append(series("latency_us", f"{v:.1f}", quantile=k))
    return "\n".join(lines)
