"""suitlink.transport — byte links chosen by URL; nothing here knows about messages.

Host side, :func:`open_link`:

* any pyserial URL or device path (``/dev/ttyUSB0``, a pty path, ``socket://HOST:PORT``,
  ``rfc2217://``, ``spy://``, ``loop://``) → :class:`SerialLink`
* ``mem://NAME`` → the host end of a pair a device side made with
  ``mem_registry.listen(NAME)`` in the same process (in-process, with fault hooks)

* ``usb://VID:PID`` → :class:`~.usb.UsbLink` through pyusb (``backend=`` an
  :class:`~.usb.EmulatedUsbBackend` for the emulator, else libusb)
* ``hid://VID:PID`` → :class:`~.hid.HidLink` through hidapi (``device_factory=`` an
  :class:`~.hid.EmulatedHidDevice` maker for the emulator)

Device side (what the emulator serves): :class:`PtyEndpoint`, :class:`TcpEndpoint`, and the
other end of :func:`mem_pair`. Backends are imported when first used.
"""

from __future__ import annotations

from .link import Link, LinkBase, LinkClosed, LinkError
from .mem import MemLink, MemRegistry, mem_pair, mem_registry
from .pty import PtyEndpoint
from .tcp import TcpEndpoint

__all__ = ["SCHEMES", "Link", "LinkBase", "LinkClosed", "LinkError", "MemLink", "MemRegistry",
           "PtyEndpoint", "TcpEndpoint", "mem_pair", "mem_registry", "open_link"]


#: scheme → (module, opener name). Opened lazily: pyusb, hidapi and pyserial are imported only
#: when a URL of theirs is opened. Anything without ``scheme://`` is a device path for pyserial.
SCHEMES: dict[str, str] = {
    "usb": "usb", "hid": "hid", "mem": "mem",
    **{s: "serial" for s in ("socket", "rfc2217", "spy", "loop", "hwgrep", "alt")},
}


def _vid_pid(url: str, rest: str) -> tuple[int, int]:
    vid, _, pid = rest.partition(":")
    try:
        return int(vid, 16), int(pid, 16)
    except ValueError:
        raise LinkError(f"{url}: expected {url.split('://')[0]}://VID:PID in hex") from None


def open_link(url: str, **options: object) -> Link:
    """Open the host side of a link by URL; raises :class:`LinkError` naming the problem."""
    scheme, sep, rest = url.partition("://")
    kind = SCHEMES.get(scheme) if sep else "serial"
    if kind is None:
        raise LinkError(f"{url}: unknown link scheme {scheme!r}; known: "
                        f"{', '.join(sorted(SCHEMES))}, or a device path")
    if kind == "usb":
        from .usb import UsbLink

        return UsbLink.find(*_vid_pid(url, rest), backend=options.get("backend"))
    if kind == "hid":
        from .hid import HidLink

        return HidLink(*_vid_pid(url, rest), options.get("device_factory"))  # type: ignore[arg-type]
    if kind == "mem":
        return mem_registry.connect(rest)
    from .serial_link import SerialLink

    return SerialLink(url, **options)  # type: ignore[arg-type]
