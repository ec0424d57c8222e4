"""Replay a raw capture through the daemon as it ran live: same reader logic, same pipeline,
same batching, same listeners — so the poses are the live ones, bit for bit."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from .daemon import Daemon, DaemonConfig
from .dispatch import Callback, Listener
from .pipeline import Pose
from .reader import CaptureReader

__all__ = ["ReplayReport", "replay"]


@dataclass(frozen=True)
class ReplayReport:
    chunks: int
    frames: int
    poses: int
    truncated: bool
    decoder: dict[str, int]
    rate_hz: int | None  #: the device's rate in the capture's last configuration
    detached: tuple[str, ...]  #: listeners that failed during the replay, with the reason


def replay(path: Path, on_pose: Callable[[Pose], object] | None = None, *,
           listeners: Iterable[Listener] = (), max_backlog: int = 4,
           height_m: float = 1.75, calibration_file: Path | None = None,
           prepare: Callable[[Daemon], object] | None = None) -> ReplayReport:
    """Read ``path`` to its end; ``on_pose`` and ``listeners`` get every pose the live daemon
    made (started from ``calibration_file``, read only, if the live one was). Raises
    :class:`~suitlink.formats.capture.CaptureError` for a file that is no capture."""
    reader = CaptureReader(path)
    clock = [0.0]
    daemon = Daemon(DaemonConfig(str(path), max_backlog=max_backlog, height_m=height_m,
                                 calibration_file=calibration_file,
                                 calibration_readonly=True),
                    reader=reader,
                    clock=lambda: clock[0], wall_us=lambda: round(clock[0] * 1e6))
    if prepare is not None:  # before the first byte: taps on the pipeline, say
        prepare(daemon)
    for listener in listeners:
        daemon.add_listener(listener)
    if on_pose is not None:
        daemon.add_listener(Callback("on_pose", on_pose))
    try:
        while (t := reader.next_time()) is not None:
            clock[0] = t
            daemon.step(t)
        info = daemon.pipeline.info
        return ReplayReport(reader.records, daemon.stats.frames, daemon.stats.poses,
                            reader.truncated, reader.decoder_totals,
                            info.rate_hz if info is not None else None,
                            tuple(f"{d.name}: {d.reason}" for d in daemon.dispatcher.detached))
    finally:
        daemon.close()
