"""``mem://NAME``: an in-process pair of links with fault hooks, for tests and fast replay.

:func:`mem_pair` returns ``(a, b)``: what one writes, the other reads. Nothing blocks: a
``read`` with a timeout returns at once if nothing is there (in-process peers run in simulated
time, so there is nothing to wait for). A hook on a direction sees every chunk written and
returns what the other side receives, so a test can drop, flip or delay bytes.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from .link import LinkClosed

__all__ = ["MemLink", "mem_pair"]

Hook = Callable[[bytes], bytes]


class MemLink:
    def __init__(self, name: str, inbox: deque[bytes], outbox: deque[bytes],
                 limit: int) -> None:
        self.name = name
        self._inbox = inbox
        self._outbox = outbox
        self._limit = limit
        self.peer: MemLink | None = None
        self.hook: Hook | None = None  #: applied to what this end writes
        self.closed = False
        self.bytes_written = 0
        self.bytes_read = 0

    def read(self, max_bytes: int = 65536, timeout_s: float | None = 0.0) -> bytes:
        if self.closed:
            raise LinkClosed(f"{self.name}: closed")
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

    def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkClosed(f"{self.name}: closed")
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

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> MemLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def mem_pair(name: str = "mem", limit: int = 64 << 20) -> tuple[MemLink, MemLink]:
    """Two connected ends; each direction holds at most ``limit`` unread bytes."""
    ab: deque[bytes] = deque()
    ba: deque[bytes] = deque()
    a = MemLink(f"mem://{name} (a)", ba, ab, limit)
    b = MemLink(f"mem://{name} (b)", ab, ba, limit)
    a.peer, b.peer = b, a
    return a, b
