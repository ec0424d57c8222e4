"""``mem://NAME``: an in-process pair of links with fault hooks, for tests and fast replay.

:func:`mem_pair` returns ``(a, b)``: what one writes, the other reads. Nothing blocks: a
``read`` with a timeout returns at once if nothing is there (in-process peers run in simulated
time, so there is nothing to wait for). A hook on a direction sees every chunk written and
returns what the other side receives, so a test can drop, flip or delay bytes.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from .link import LinkBase, LinkClosed, LinkError

__all__ = ["MemLink", "MemRegistry", "mem_pair", "mem_registry"]

Hook = Callable[[bytes], bytes]


class MemLink(LinkBase):
    def __init__(self, name: str, inbox: deque[bytes], outbox: deque[bytes],
                 limit: int) -> None:
        self.name = name
        self._inbox = inbox
        self._outbox = outbox
        self._limit = limit
        self.peer: MemLink | None = None
        self.hook: Hook | None = None  #: applied to what this end writes
        self.bytes_written = 0
        self.bytes_read = 0

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        out = bytearray()
        while self._inbox and len(out) < max_bytes:
            chunk = self._inbox.popleft()
            take = max_bytes - len(out)
            out += chunk[:take]
            if len(chunk) > take:
                self._inbox.appendleft(chunk[take:])
        if not out and self.peer is not None and self.peer.closed:
            raise LinkClosed(f"{self.name}: the other end closed")
        self.bytes_read += len(out)
        return bytes(out)

    def _write(self, data: bytes) -> None:
        if self.peer is not None and self.peer.closed:
            raise LinkClosed(f"{self.name}: the other end closed")
        if self.hook is not None:
            data = self.hook(bytes(data))
        if data:
            if sum(map(len, self._outbox)) + len(data) > self._limit:
                raise LinkClosed(f"{self.name}: the reader stopped reading "
                                 f"({self._limit} bytes queued)")
            self._outbox.append(bytes(data))
        self.bytes_written += len(data)

    def pending(self) -> int:
        """Bytes waiting to be read at this end."""
        return sum(map(len, self._inbox))

    def _close(self) -> None:
        return None


def mem_pair(name: str = "mem", limit: int = 64 << 20) -> tuple[MemLink, MemLink]:
    """Two connected ends; each direction holds at most ``limit`` unread bytes."""
    ab: deque[bytes] = deque()
    ba: deque[bytes] = deque()
    a = MemLink(f"mem://{name} (a)", ba, ab, limit)
    b = MemLink(f"mem://{name} (b)", ab, ba, limit)
    a.peer, b.peer = b, a
    return a, b


class MemRegistry:
    """Named in-process endpoints, so ``open_link("mem://NAME")`` works like any other URL.

    The device side calls :meth:`listen` with a name and a callback; every ``connect(NAME)`` (what
    ``open_link`` does) makes a fresh pair, hands the device end to the callback and returns the
    host end, as a USB cable plugged in again would.
    """

    def __init__(self) -> None:
        self._listeners: dict[str, Callable[[MemLink], None]] = {}

    def listen(self, name: str, on_connect: Callable[[MemLink], None]) -> None:
        if not name:
            raise ValueError("a mem:// endpoint needs a name")
        self._listeners[name] = on_connect

    def unlisten(self, name: str) -> None:
        self._listeners.pop(name, None)

    def connect(self, name: str) -> MemLink:
        on_connect = self._listeners.get(name)
        if on_connect is None:
            known = ", ".join(sorted(self._listeners)) or "none"
            raise LinkError(f"mem://{name}: nothing listens on that name in this process "
                            f"(listening: {known})")
        host, device = mem_pair(name)
        on_connect(device)
        return host


#: the process's registry (tests and in-process demos)
mem_registry = MemRegistry()
