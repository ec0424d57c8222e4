"""suitlink.transport — byte links chosen by URL; nothing here knows about messages.

Host side, :func:`open_link`:

* any pyserial URL or device path (``/dev/ttyUSB0``, a pty path, ``socket://HOST:PORT``,
  ``rfc2217://``, ``spy://``, ``loop://``) → :class:`SerialLink`
* ``mem://`` → one end of :func:`mem_pair` (in-process, with fault hooks)

* ``usb://VID:PID`` → :class:`~.usb.UsbLink` through pyusb (``backend=`` an
  :class:`~.usb.EmulatedUsbBackend` for the emulator, else libusb)
* ``hid://VID:PID`` → :class:`~.hid.HidLink` through hidapi (``device_factory=`` an
  :class:`~.hid.EmulatedHidDevice` maker for the emulator)

Device side (what the emulator serves): :class:`PtyEndpoint`, :class:`TcpEndpoint`, and the
other end of :func:`mem_pair`. Backends are imported when first used.
"""

from __future__ import annotations

from .link import Link, LinkClosed, LinkError
from .mem import MemLink, mem_pair
from .pty import PtyEndpoint
from .tcp import TcpEndpoint

__all__ = ["Link", "LinkClosed", "LinkError", "MemLink", "PtyEndpoint", "TcpEndpoint",
           "mem_pair", "open_link"]


def open_link(url: str, **options: object) -> Link:
    """Open the host side of a link by URL; raises :class:`LinkError` naming the problem."""
    if url.startswith(("usb://", "hid://")):
        vid, _, pid = url[6:].partition(":")
        try:
            v, p = int(vid, 16), int(pid, 16)
        except ValueError:
            raise LinkError(f"{url}: expected {url[:6]}VID:PID in hex") from None
        if url.startswith("usb://"):
            from .usb import UsbLink

            return UsbLink.find(v, p, backend=options.get("backend"))
        from .hid import HidLink

        return HidLink(v, p, options.get("device_factory"))  # type: ignore[arg-type]
    if url.startswith("mem://"):
        raise LinkError(f"{url}: mem:// links exist only in-process: use mem_pair()")
    if "://" in url and url.split("://", 1)[0] not in ("socket", "rfc2217", "spy", "loop",
                                                        "hwgrep", "alt"):
        raise LinkError(f"{url}: unknown link scheme {url.split('://', 1)[0]!r}")
    from .serial_link import SerialLink

    return SerialLink(url, **options)  # type: ignore[arg-type]
