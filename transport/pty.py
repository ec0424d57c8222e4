"""The device side of a pseudo-terminal: what a USB-serial router looks like to a host.

:class:`PtyEndpoint` opens a pty pair, puts the slave in raw mode at once (no echo, no line
discipline, 8 bits clean) and keeps a slave descriptor open itself, so a host may open the
slave path with pyserial, close it and reopen it at will without the master seeing a hang-up.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import tty

from .link import LinkBase, LinkError

__all__ = ["PtyEndpoint"]


class PtyEndpoint(LinkBase):
    def __init__(self) -> None:
        try:
            self._master, self._slave = os.openpty()
        except OSError as e:
            raise LinkError(f"cannot open a pseudo-terminal: {e}") from e
        tty.setraw(self._slave, termios.TCSANOW)
        attrs = termios.tcgetattr(self._slave)
        attrs[3] &= ~termios.ECHO
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.name = f"pty {self.path}"

    def fileno(self) -> int:
        return self._master

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        if timeout_s is None or timeout_s > 0:
            ready, _, _ = select.select([self._master], [], [], timeout_s)
            if not ready:
                return b""
        try:
            return os.read(self._master, max_bytes)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:  # no slave open at the moment: nothing to read
                return b""
            raise LinkError(f"{self.name}: read failed: {e}") from e

    def _write(self, data: bytes) -> None:
        """Write everything; what a host does not read piles up in the pty's buffer, and when
        that is full the bytes are discarded (a serial line does not wait for its reader)."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                self.discarded = getattr(self, "discarded", 0) + len(view)
                return
            except OSError as e:
                raise LinkError(f"{self.name}: write failed: {e}") from e
            view = view[n:]

    def _close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:  # already gone with the process's other end: nothing to release
                continue

