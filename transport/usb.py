"""USB: the router as a USB device behind a pyusb backend, and the host's pyusb link.

:class:`EmulatedUsbBackend` is a pyusb backend (``usb.backend.IBackend``) that enumerates one
device — vendor 0x1209, product 0x5117, a CDC-style data interface with bulk OUT 0x01 and bulk
IN 0x81 (512-byte packets) — whose bulk pipes carry the protocol's bytes to and from a byte link:
one end of a :func:`~.mem.mem_pair` in process, or the TCP port of ``suitlink emulate --usb``
across processes. Host code written for pyusb talks to it unchanged::

    backend = EmulatedUsbBackend.connect("127.0.0.1:7001")
    dev = usb.core.find(idVendor=0x1209, idProduct=0x5117, backend=backend)
    dev.set_configuration()
    dev.write(0x01, frame_bytes)
    data = dev.read(0x81, 4096, timeout=100)

:class:`UsbLink` is the host side as a :class:`~.link.Link` over any pyusb device.
String descriptors (manufacturer, product, serial) and the CDC class requests SET_LINE_CODING
and SET_CONTROL_LINE_STATE are answered; any other control request stalls (``USBError``).
"""

from __future__ import annotations

import errno
import socket
from dataclasses import dataclass, field
from typing import Any

from .link import Link, LinkBase, LinkClosed, LinkError

__all__ = ["EP_IN", "EP_OUT", "PRODUCT_ID", "VENDOR_ID", "EmulatedUsbBackend", "SocketLink",
           "UsbLink"]

VENDOR_ID = 0x1209  # pid.codes, the open-source vendor id
PRODUCT_ID = 0x5117
EP_OUT = 0x01
EP_IN = 0x81
PACKET = 512
STRINGS = {1: "suitlink", 2: "suitlink emulated router", 3: "EMU-0001"}


class SocketLink(LinkBase):
    """The host end of a TCP byte pipe (what ``suitlink emulate --usb`` serves)."""

    def __init__(self, address: str) -> None:
        host, _, port = address.rpartition(":")
        self.name = f"tcp {address}"
        try:
            self._sock = socket.create_connection((host or "127.0.0.1", int(port)), timeout=5)
        except (OSError, ValueError) as e:
            raise LinkError(f"cannot connect to {address}: {e}") from e
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        self._sock.settimeout(timeout_s if timeout_s else 1e-6)
        try:
            data = self._sock.recv(max_bytes)
        except (TimeoutError, BlockingIOError):
            return b""
        if not data:
            raise LinkClosed(f"{self.name}: the emulator closed the connection")
        return data

    def _write(self, data: bytes) -> None:
        self._sock.sendall(data)

    def _close(self) -> None:
        self._sock.close()



@dataclass
class _Descriptor:
    """A bag of descriptor fields, as pyusb reads them from a backend."""

    fields: dict[str, Any]
    extra_descriptors: list[int] = field(default_factory=list)

    def __getattr__(self, name: str) -> Any:
        try:
            return self.__dict__["fields"][name]
        except KeyError:
            raise AttributeError(name) from None


class _Device:
    bus = 1
    address = 7
    port_number = 1
    port_numbers = (1,)
    speed = 3  # high speed


def _usb_error(message: str, code: int = errno.EPIPE) -> Exception:
    import usb.core

    err: Exception = usb.core.USBError(message, code, code)
    return err


def _timeout(message: str) -> Exception:
    import usb.core

    err: Exception = usb.core.USBTimeoutError(message, errno.ETIMEDOUT, -7)
    return err


def _backend_base() -> type:
    import usb.backend

    return usb.backend.IBackend  # type: ignore[no-any-return]


class EmulatedUsbBackend(_backend_base()):  # type: ignore[misc]
    """A pyusb backend with one emulated router on its bus."""

    def __init__(self, link: Link) -> None:
        self.link = link
        self.device = _Device()
        self.configuration = 0
        self.claimed: set[int] = set()
        self.open_handles = 0

    @classmethod
    def connect(cls, address: str) -> EmulatedUsbBackend:
        """The backend for an emulator in another process (``suitlink emulate --usb``)."""
        return cls(SocketLink(address))

    # -- descriptors ----------------------------------------------------------------------------

    def enumerate_devices(self) -> Any:
        yield self.device

    def get_device_descriptor(self, dev: Any) -> Any:
        d = _Descriptor(dict(bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0x02,
                             bDeviceSubClass=0, bDeviceProtocol=0, bMaxPacketSize0=64,
                             idVendor=VENDOR_ID, idProduct=PRODUCT_ID, bcdDevice=0x0010,
                             iManufacturer=1, iProduct=2, iSerialNumber=3,
                             bNumConfigurations=1, address=dev.address, bus=dev.bus,
                             port_number=dev.port_number, port_numbers=dev.port_numbers,
                             speed=dev.speed))
        return d

    def get_configuration_descriptor(self, dev: Any, config: int) -> Any:
        if config != 0:
            raise IndexError(f"configuration index {config} out of range")
        return _Descriptor(dict(bLength=9, bDescriptorType=2, wTotalLength=32, bNumInterfaces=1,
                                bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80,
                                bMaxPower=50))

    def get_interface_descriptor(self, dev: Any, intf: int, alt: int, config: int) -> Any:
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError(f"interface {intf}, alternate {alt} out of range")
        return _Descriptor(dict(bLength=9, bDescriptorType=4, bInterfaceNumber=0,
                                bAlternateSetting=0, bNumEndpoints=2, bInterfaceClass=0x0A,
                                bInterfaceSubClass=0, bInterfaceProtocol=0, iInterface=0))

    def get_endpoint_descriptor(self, dev: Any, ep: int, intf: int, alt: int, config: int) -> Any:
        if (intf, alt, config) != (0, 0, 0) or ep not in (0, 1):
            raise IndexError(f"endpoint {ep} out of range")
        return _Descriptor(dict(bLength=7, bDescriptorType=5,
                                bEndpointAddress=(EP_OUT, EP_IN)[ep], bmAttributes=0x02,
                                wMaxPacketSize=PACKET, bInterval=0, bRefresh=0, bSynchAddress=0))

    # -- device handle ----------------------------------------------------------------------

    def open_device(self, dev: Any) -> Any:
        self.open_handles += 1
        return dev

    def close_device(self, dev_handle: Any) -> None:
        self.open_handles = max(0, self.open_handles - 1)

    def set_configuration(self, dev_handle: Any, config_value: int) -> None:
        if config_value not in (0, 1):
            raise _usb_error(f"no configuration {config_value}")
        self.configuration = config_value

    def get_configuration(self, dev_handle: Any) -> int:
        return self.configuration

    def set_interface_altsetting(self, dev_handle: Any, intf: int, altsetting: int) -> None:
        if (intf, altsetting) != (0, 0):
            raise _usb_error(f"no interface {intf} alternate {altsetting}")

    def claim_interface(self, dev_handle: Any, intf: int) -> None:
        self.claimed.add(intf)

    def release_interface(self, dev_handle: Any, intf: int) -> None:
        self.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle: Any, intf: int) -> bool:
        return False

    def clear_halt(self, dev_handle: Any, ep: int) -> None:
        return None

    def reset_device(self, dev_handle: Any) -> None:
        return None

    # -- transfers --------------------------------------------------------------------------

    def bulk_write(self, dev_handle: Any, ep: int, intf: int, data: Any, timeout: int) -> int:
        if ep != EP_OUT:
            raise _usb_error(f"endpoint 0x{ep:02x} is not a bulk OUT endpoint")
        payload = bytes(data)
        try:
            self.link.write(payload)
        except LinkClosed as e:
            raise _usb_error(f"device gone: {e}", errno.ENODEV) from e
        return len(payload)

    def bulk_read(self, dev_handle: Any, ep: int, intf: int, buff: Any, timeout: int) -> int:
        if ep != EP_IN:
            raise _usb_error(f"endpoint 0x{ep:02x} is not a bulk IN endpoint")
        try:
            data = self.link.read(len(buff), timeout_s=max(timeout, 1) / 1000)
        except LinkClosed as e:
            raise _usb_error(f"device gone: {e}", errno.ENODEV) from e
        if not data:
            raise _timeout(f"no data on 0x{ep:02x} within {timeout} ms")
        memoryview(buff).cast("B")[: len(data)] = data
        return len(data)

    def ctrl_transfer(self, dev_handle: Any, bmRequestType: int, bRequest: int, wValue: int,
                      wIndex: int, data: Any, timeout: int) -> Any:
        if bmRequestType == 0x80 and bRequest == 6 and wValue >> 8 == 3:  # GET_DESCRIPTOR string
            index = wValue & 0xFF
            if index == 0:
                raw = bytes([4, 3, 0x09, 0x04])  # language: en-US
            elif index in STRINGS:
                text = STRINGS[index].encode("utf-16-le")
                raw = bytes([2 + len(text), 3]) + text
            else:
                raise _usb_error(f"no string descriptor {index}")
            raw = raw[: len(data)]
            memoryview(data).cast("B")[: len(raw)] = raw  # pyusb hands us the IN buffer
            return len(raw)
        if bmRequestType == 0x21 and bRequest in (0x20, 0x22):  # CDC line coding, line state
            return len(data) if data is not None else 0
        raise _usb_error(f"control request 0x{bmRequestType:02x}/0x{bRequest:02x} not supported")


class UsbLink(LinkBase):
    """The host side over a pyusb device (real or emulated): bulk OUT to send, bulk IN to read."""

    def __init__(self, device: Any, name: str = "usb") -> None:
        import usb.core

        self.name = name
        self._dev = device
        self._usb = usb.core
        self.GONE = (usb.core.USBError,)
        try:
            device.set_configuration()
        except usb.core.USBError as e:
            raise LinkError(f"{name}: cannot configure the device: {e}") from e

    @classmethod
    def find(cls, vendor: int = VENDOR_ID, product: int = PRODUCT_ID,
             backend: Any = None) -> UsbLink:
        import usb.core

        dev = usb.core.find(idVendor=vendor, idProduct=product, backend=backend)
        if dev is None:
            raise LinkError(f"usb://{vendor:04x}:{product:04x}: no such device")
        return cls(dev, f"usb://{vendor:04x}:{product:04x}")

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        ms = 1 if not timeout_s else max(1, int(timeout_s * 1000))
        try:
            return bytes(self._dev.read(EP_IN, max_bytes, timeout=ms))
        except self._usb.USBTimeoutError:
            return b""

    def _write(self, data: bytes) -> None:
        self._dev.write(EP_OUT, data, timeout=1000)

    def _close(self) -> None:
        import usb.util

        usb.util.dispose_resources(self._dev)

