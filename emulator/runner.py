"""The thin real-time loop around a :class:`~.router.Router`: the only place that reads a clock.

:func:`serve` moves bytes between the router and a device-side endpoint (a pty, a TCP port, one
end of a mem:// pair) at the router's pace until the duration is up or ``stop`` is set.
:func:`motion_source` turns the command line's ``--motion`` into what the router plays.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from .bvh import BvhError, JointMap, bvh_motion, parse_bvh
from .motion import MOVES, MotionClip, MotionError, build_script
from .router import Router

__all__ = ["Endpoint", "ServeReport", "motion_source", "serve"]


class Endpoint(Protocol):
    name: str

    def read(self, max_bytes: int = 65536, timeout_s: float | None = 0.0) -> bytes: ...

    def write(self, data: bytes) -> None: ...


class ServeReport:
    def __init__(self, seconds: float, iterations: int, bytes_in: int, bytes_out: int,
                 start: float = 0.0) -> None:
        self.start = start  #: the clock's reading when serving began: the router's boot
        self.seconds = seconds
        self.iterations = iterations
        self.bytes_in = bytes_in
        self.bytes_out = bytes_out


def serve(router: Router, endpoint: Endpoint, *, duration_s: float | None = None,
          stop: threading.Event | None = None,
          clock: Callable[[], float] = time.monotonic) -> ServeReport:
    """Serve until ``duration_s`` has passed or ``stop`` is set."""
    start = clock()
    iterations = bytes_in = bytes_out = 0
    now = 0.0
    while not (stop is not None and stop.is_set()):
        now = clock() - start
        if duration_s is not None and now >= duration_s:
            break
        period = 1.0 / router.session.info.rate_hz
        data = endpoint.read(65536, timeout_s=min(0.5 * period, 0.005))
        now = clock() - start
        bytes_in += len(data)
        router.receive(data, now)
        if data:  # the replies go out before the samples due are made, as a router answers
            # at once: a TIME_SYNC reply held behind the sampling would carry an early t3
            out = router.data_to_send(now)
            if out:
                endpoint.write(out)
                bytes_out += len(out)
        router.advance(now)
        out = router.data_to_send(now)
        if out:
            endpoint.write(out)
            bytes_out += len(out)
        iterations += 1
    return ServeReport(now, iterations, bytes_in, bytes_out, start)


def motion_source(spec: str, bvh_map: Path | None = None) -> Callable[[float], MotionClip]:
    """``walk``, ``npose:3,walk:20`` (a script), ``bvh:FILE``, or a script with recorded takes
    in it (``npose:3,magcal:20,npose:3,bvh:FILE``) → motion at any rate.

    Files are read and checked here, once, so a bad BVH fails before anything is served."""
    jmap = JointMap.load(bvh_map) if bvh_map else JointMap.cmu()
    takes: dict[str, MotionClip] = {}

    def load(path_text: str) -> MotionClip:
        if path_text not in takes:
            path = Path(path_text)
            try:
                text = path.read_text(encoding="utf-8", errors="strict")
            except (OSError, UnicodeDecodeError) as e:
                raise BvhError(f"{path}: cannot read ({e})") from None
            takes[path_text] = bvh_motion(parse_bvh(text, str(path)), jmap)  # checks the map
        return takes[path_text]

    items = [s.strip() for s in spec.split(",") if s.strip()]
    if len(items) == 1 and items[0].startswith("bvh:"):
        base = load(items[0][4:])

        def from_bvh(rate_hz: float) -> MotionClip:
            return base.resample(rate_hz)
        return from_bvh
    script = spec if (":" in spec or "," in spec) else f"{spec}:30"
    for item in script.split(","):
        name, _, rest = item.partition(":")
        name = name.strip()
        if name == "bvh":
            load(rest)
        elif name and name not in MOVES:
            raise MotionError(f"unknown motion {name!r}; choose from {', '.join(MOVES)}, a "
                              "script such as npose:3,walk:20, or bvh:FILE")

    def recorded(path_text: str, rate_hz: float) -> MotionClip:
        return load(path_text).resample(rate_hz)

    build_script(script, 60.0, recorded=recorded)  # fail now, not when the host sets a rate

    def from_script(rate_hz: float) -> MotionClip:
        return build_script(script, rate_hz, recorded=recorded)
    return from_script
