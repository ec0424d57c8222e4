"""The one interface every byte link has, host side and device side.

A :class:`Link` moves bytes and knows nothing about messages. ``read`` returns what has arrived
(possibly nothing) within ``timeout_s``; ``write`` queues everything or raises; a link that the
other end closed raises :class:`LinkClosed` from both. Links are context managers and ``close``
is idempotent.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

__all__ = ["Link", "LinkBase", "LinkClosed", "LinkError"]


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


class LinkBase:
    """What every link of this package shares, in one place: the closed check, the argument
    checks (``max_bytes`` ≥ 1; ``timeout_s`` None for "block" or a finite number ≥ 0), the
    mapping of the backend's "the other end is gone" errors (:attr:`GONE`) to
    :class:`LinkClosed`, an idempotent ``close`` and the context manager. A backend implements
    ``_read``, ``_write`` and ``_close``; anything it raises as :class:`LinkError` passes as is.
    """

    name: str = "link"
    closed: bool = False
    #: the backend's exceptions that mean the link is unusable now
    GONE: tuple[type[BaseException], ...] = (OSError,)

    def read(self, max_bytes: int = 65536, timeout_s: float | None = 0.0) -> bytes:
        if self.closed:
            raise LinkClosed(f"{self.name}: closed")
        if max_bytes < 1:
            raise ValueError(f"{self.name}: max_bytes must be at least 1, got {max_bytes}")
        if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise ValueError(f"{self.name}: timeout_s must be None or a finite number ≥ 0, "
                             f"got {timeout_s!r}")
        try:
            return self._read(max_bytes, timeout_s)
        except LinkError:
            raise
        except self.GONE as e:
            raise LinkClosed(f"{self.name}: {e}") from e

    def write(self, data: bytes) -> None:
        if self.closed:
            raise LinkClosed(f"{self.name}: closed")
        try:
            self._write(bytes(data))
        except LinkError:
            raise
        except self.GONE as e:
            raise LinkClosed(f"{self.name}: {e}") from e

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._close()

    def __enter__(self) -> LinkBase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what a backend provides -------------------------------------------------------------------

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        raise NotImplementedError

    def _write(self, data: bytes) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError
