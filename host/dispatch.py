"""The dispatcher: every pose to every listener, and a failing listener detached, not fatal.

A *listener* is anything with a ``name``, ``on_pose(pose, now_s, wall_us)`` and ``close()``
(and, optionally, ``on_error(error)``, told why it is being detached, and
``on_configure(rate_hz)``, told the device's sample rate whenever a DEVICE_INFO is taken).
UDP outputs, the BVH recorder, the Euler CSV writer, a callback: each is one listener.
``on_pose`` returns True when something left the daemon because of this pose (a datagram sent),
which is what the latency figure measures.

:meth:`Dispatcher.dispatch` is the one loop that calls them. A listener that raises is counted,
its error kept in words, told through ``on_error``, closed and detached; the others, and the
daemon, go on. Nothing a listener does can stop the reader or the pipeline.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from .pipeline import Pose

__all__ = ["Callback", "Detached", "Dispatcher", "Listener"]


@runtime_checkable
class Listener(Protocol):
    name: str

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool | None: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Detached:
    name: str
    at_s: float
    reason: str


class Callback:
    """A plain function as a listener (the demo's view, a test's probe)."""

    def __init__(self, name: str, fn: Callable[[Pose], object]) -> None:
        self.name = name
        self._fn = fn

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool | None:
        self._fn(pose)
        return None

    def close(self) -> None:
        return None


class Dispatcher:
    def __init__(self, listeners: Iterable[Listener] = ()) -> None:
        self.listeners: list[Listener] = list(listeners)
        self.detached: list[Detached] = []

    def add(self, listener: Listener) -> None:
        self.listeners.append(listener)

    def remove(self, listener: Listener) -> None:
        """Take a listener out and close it (an output replaced on SIGHUP)."""
        self.listeners.remove(listener)
        self._close(listener, 0.0)

    def configure(self, rate_hz: float, now_s: float) -> None:
        """The device's sample rate, to the listeners that want it."""
        def tell(listener: Listener) -> object:
            on_configure = getattr(listener, "on_configure", None)
            return None if on_configure is None else on_configure(rate_hz)

        self._each(tell, now_s)

    def device(self, serial: int, rate_hz: float, now_s: float) -> None:
        """The router's DEVICE_INFO (its serial), to the listeners that name it (LSL)."""
        def tell(listener: Listener) -> object:
            on_device = getattr(listener, "on_device", None)
            return None if on_device is None else on_device(serial, rate_hz)

        self._each(tell, now_s)

    def dispatch(self, pose: Pose, now_s: float, wall_us: int) -> bool:
        """Offer ``pose`` to every listener; True if any of them sent something."""
        return any(self._each(lambda x: x.on_pose(pose, now_s, wall_us), now_s))

    def _each(self, call: Callable[[Listener], object], now_s: float) -> list[object]:
        """``call`` on every listener, in order; the ones that raise are detached afterwards."""
        results: list[object] = []
        failed: list[tuple[Listener, Exception]] = []
        for listener in self.listeners:
            try:
                results.append(call(listener))
            except Exception as error:  # a listener's failure must not stop the others
                failed.append((listener, error))
        for listener, exc in failed:
            self._detach(listener, exc, now_s)
        return results

    def _detach(self, listener: Listener, error: Exception, now_s: float) -> None:
        reason = f"{type(error).__name__}: {error}"
        self.detached.append(Detached(listener.name, now_s, reason))
        on_error = getattr(listener, "on_error", None)
        if on_error is not None:
            try:
                on_error(error)
            except Exception as e:  # already detaching it: keep its words, go on
                self.detached.append(Detached(listener.name, now_s, f"on_error failed: {e}"))
        self.listeners.remove(listener)
        self._close(listener, now_s)

    def _close(self, listener: Listener, now_s: float) -> None:
        try:
            listener.close()
        except Exception as e:  # a close that fails is reported, not raised
            self.detached.append(Detached(listener.name, now_s, f"close failed: {e}"))

    def close(self) -> None:
        for listener in self.listeners:
            self._close(listener, 0.0)
        self.listeners = []
