"""The one interface every byte link has, host side and device side.

A :class:`Link` moves bytes and knows nothing about messages. ``read`` returns what has arrived
(possibly nothing) within ``timeout_s``; ``write`` queues everything or raises; a link that the
other end closed raises :class:`LinkClosed` from both. Links are context managers and ``close``
is idempotent.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

__all__ = ["Link", "LinkClosed", "LinkError"]


class LinkError(OSError):
    """A link could not be opened or used; the message names the link and the cause."""


class LinkClosed(LinkError):
    """The other end went away (unplugged, closed, killed)."""


@runtime_checkable
class Link(Protocol):
    name: str

    def read(self, max_bytes: int = 65536, timeout_s: float | None = 0.0) -> bytes: ...

    def write(self, data: bytes) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> Link: ...

    def __exit__(self, *exc: object) -> None: ...
