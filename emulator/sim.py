"""The emulated router on a mem:// cable, in simulated time: for tests and offline benchmarks.

:class:`SimulatedCable` plays the part of the USB cable between a host and a :class:`Router`:
``factory`` opens the host's end (as :func:`suitlink.transport.open_link` would), ``unplug`` and
``plug`` pull it out and put it back, and ``advance(t)`` moves the router and the bytes on the
cable to simulated time ``t``. Nothing waits for a real clock, so it runs as fast as the CPU.
"""

from __future__ import annotations

from ..transport import LinkError, MemLink, mem_pair
from .router import Router

__all__ = ["SimulatedCable"]


class SimulatedCable:
    def __init__(self, router: Router) -> None:
        self.router = router
        self.device: MemLink | None = None
        self.plugged = True
        self.opens = 0

    def factory(self, url: str, **_: object) -> MemLink:
        if not self.plugged:
            raise LinkError(f"{url}: no such device")
        host, self.device = mem_pair("cable")
        self.opens += 1
        return host

    def unplug(self) -> None:
        self.plugged = False
        if self.device is not None:
            self.device.close()
            self.device = None

    def plug(self) -> None:
        self.plugged = True

    def advance(self, t_s: float) -> None:
        dev = self.device
        live = dev is not None and not dev.closed
        if live and dev is not None:
            self.router.receive(dev.read(), t_s)
        self.router.advance(t_s)
        out = self.router.data_to_send(t_s)
        if live and dev is not None and out:
            dev.write(out)
