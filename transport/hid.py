"""HID: an object with hidapi's ``hid.device`` interface backed by the emulator, and the host's
HID link over any such object (the real ``hid.device`` included).

There is no kernel virtual HID here, so :class:`EmulatedHidDevice` stands in for
``hid.device()``: host code takes a device factory and is handed this one in tests. The reports:
64 bytes each way, report id 0 (which hidapi puts first on write), then byte 0 of the report is
the number of protocol bytes that follow (1..63), the rest zero padding.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from .link import Link, LinkBase, LinkClosed, LinkError

__all__ = ["REPORT", "EmulatedHidDevice", "HidLink"]

REPORT = 64
PAYLOAD = REPORT - 1
VENDOR_ID = 0x1209
PRODUCT_ID = 0x5118


class EmulatedHidDevice:
    """``hid.device`` over a byte link to the emulated router."""

    def __init__(self, link: Link) -> None:
        self._link = link
        self._open = False
        self._blocking = True
        self._pending = bytearray()
        self._error = ""

    # hidapi's interface ---------------------------------------------------------------------

    def open(self, vendor_id: int = VENDOR_ID, product_id: int = PRODUCT_ID,
             serial_number: str | None = None) -> None:
        if (vendor_id, product_id) != (VENDOR_ID, PRODUCT_ID):
            raise OSError("open failed")  # what hidapi raises for a device that is not there
        self._open = True

    def open_path(self, path: bytes) -> None:
        if path != b"suitlink-emulated-hid":
            raise OSError("open failed")
        self._open = True

    def close(self) -> None:
        self._open = False

    def set_nonblocking(self, v: int) -> int:
        self._blocking = not v
        return 0

    def get_manufacturer_string(self) -> str:
        return "suitlink"

    def get_product_string(self) -> str:
        return "suitlink emulated router (HID)"

    def get_serial_number_string(self) -> str:
        return "EMU-HID-0001"

    def error(self) -> str:
        return self._error

    def write(self, buff: Sequence[int] | bytes) -> int:
        self._need_open()
        data = bytes(buff)
        if not data or data[0] != 0:
            self._error = "report id must be 0"
            return -1
        report = data[1:]
        n = report[0] if report else 0
        if not 1 <= n <= PAYLOAD or n > len(report) - 1:
            self._error = f"report length byte {n} out of range"
            return -1
        try:
            self._link.write(report[1:1 + n])
        except LinkClosed as e:
            raise OSError(f"write error: {e}") from e
        return len(data)

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        self._need_open()
        if not self._pending:
            wait = None if (self._blocking and timeout_ms == 0) else timeout_ms / 1000
            try:
                self._pending += self._link.read(4096, timeout_s=wait if wait else 0.0)
            except LinkClosed as e:
                raise OSError(f"read error: {e}") from e
        if not self._pending:
            return []
        chunk = bytes(self._pending[:PAYLOAD])
        del self._pending[:PAYLOAD]
        report = bytes([len(chunk)]) + chunk + bytes(PAYLOAD - len(chunk))
        return list(report[:max_length])

    def get_feature_report(self, report_num: int, max_length: int) -> list[int]:
        raise OSError("feature reports are not supported")

    def send_feature_report(self, buff: Sequence[int]) -> int:
        raise OSError("feature reports are not supported")

    def _need_open(self) -> None:
        if not self._open:
            raise ValueError("not open")


class HidLink(LinkBase):
    """The host side over a ``hid.device``-like object (``device_factory`` makes one)."""

    def __init__(self, vendor: int = VENDOR_ID, product: int = PRODUCT_ID,
                 device_factory: Callable[[], Any] | None = None) -> None:
        self.name = f"hid://{vendor:04x}:{product:04x}"
        if device_factory is None:
            import hid

            device_factory = hid.device
        self._dev = device_factory()
        try:
            self._dev.open(vendor, product)
        except OSError as e:
            raise LinkError(f"{self.name}: cannot open: {e}") from e
        self._dev.set_nonblocking(1)

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        out = bytearray()
        first = True
        while len(out) < max_bytes:
            ms = int((timeout_s or 0) * 1000) if first else 0
            report = self._dev.read(REPORT, ms) if ms else self._dev.read(REPORT)
            first = False
            if not report:
                break
            n = report[0]
            out += bytes(report[1:1 + n])
        return bytes(out)

    def _write(self, data: bytes) -> None:
        for i in range(0, len(data), PAYLOAD):
            chunk = data[i:i + PAYLOAD]
            report = bytes([0, len(chunk)]) + chunk + bytes(PAYLOAD - len(chunk))
            n = self._dev.write(report)
            if n < 0:
                raise LinkError(f"{self.name}: write refused: {self._dev.error()}")

    def _close(self) -> None:
        self._dev.close()
