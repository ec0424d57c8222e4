"""Host side: any pyserial URL or device path as a :class:`~.link.Link` — ``/dev/ttyACM0``, a
pty path, ``socket://127.0.0.1:PORT``, ``rfc2217://...``, ``spy://...``, ``loop://``."""

from __future__ import annotations

from typing import Any

from .link import LinkClosed, LinkError

__all__ = ["SerialLink"]


class SerialLink:
    def __init__(self, url: str, baudrate: int = 921_600) -> None:
        import serial

        self.name = url
        try:
            self._port: Any = serial.serial_for_url(url, baudrate=baudrate, timeout=0,
                                                    write_timeout=2.0)
        except (serial.SerialException, ValueError, OSError) as e:
            raise LinkError(f"cannot open {url}: {e}") from e
        self._serial = serial

    def read(self, max_bytes: int = 65536, timeout_s: float | None = 0.0) -> bytes:
        try:
            self._port.timeout = timeout_s
            first = self._port.read(1)
            if not first:
                return b""
            self._port.timeout = 0
            return bytes(first + self._port.read(max_bytes - 1))
        except self._serial.SerialException as e:
            raise LinkClosed(f"{self.name}: {e}") from e

    def write(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except self._serial.SerialTimeoutException as e:
            raise LinkError(f"{self.name}: write timed out: {e}") from e
        except self._serial.SerialException as e:
            raise LinkClosed(f"{self.name}: {e}") from e

    def close(self) -> None:
        self._port.close()

    def __enter__(self) -> SerialLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
