"""Host side: any pyserial URL or device path as a :class:`~.link.Link` — ``/dev/ttyACM0``, a
pty path, ``socket://127.0.0.1:PORT``, ``rfc2217://...``, ``spy://...``, ``loop://``."""

from __future__ import annotations

from typing import Any

from .link import LinkBase, LinkError

__all__ = ["SerialLink"]


class SerialLink(LinkBase):
    def __init__(self, url: str, baudrate: int = 921_600) -> None:
        import serial

        self.name = url
        try:
            self._port: Any = serial.serial_for_url(url, baudrate=baudrate, timeout=0,
                                                    write_timeout=2.0)
        except (serial.SerialException, ValueError, OSError) as e:
            raise LinkError(f"cannot open {url}: {e}") from e
        self._serial = serial
        self.GONE = (serial.SerialException,)

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        self._port.timeout = timeout_s
        first = self._port.read(1)
        if not first:
            return b""
        self._port.timeout = 0
        return bytes(first + self._port.read(max_bytes - 1))

    def _write(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except self._serial.SerialTimeoutException as e:
            raise LinkError(f"{self.name}: write timed out: {e}") from e

    def _close(self) -> None:
        self._port.close()

