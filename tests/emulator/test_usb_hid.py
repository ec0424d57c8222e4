"""The USB path through pyusb and the HID path through the ``hid.device`` interface, with the
emulated router in process (simulated time) and in another process (real time)."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest
import usb.core
import usb.util

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.protocol import RawFrame
from suitlink.protocol.host_session import HostConfig, HostSession, StreamFrame
from suitlink.transport import Link, LinkError, mem_pair, open_link
from suitlink.transport.hid import EmulatedHidDevice, HidLink
from suitlink.transport.usb import EmulatedUsbBackend, SocketLink, UsbLink
from support.hosting import stream


def drive_in_process(host_link: Link, device_end: Link, seconds: float = 2.0) -> list[StreamFrame]:
    """Host session over ``host_link``; the router on ``device_end``; one simulated clock."""
    router = Router(lambda r: build_script("npose:2,walk:5", r), RouterConfig(rate_hz=100))
    host = HostSession(HostConfig(rate_hz=100, stream_on_connect=True))
    host.connect(0.0)
    got: list[StreamFrame] = []
    t = 0.0
    for _ in range(round(seconds / 0.005)):
        t += 0.005
        out = host.data_to_send()
        if out:
            host_link.write(out)
        router.receive(device_end.read(), t)
        router.advance(t)
        wire = router.data_to_send(t)
        if wire:
            device_end.write(wire)
        data = b""
        while chunk := host_link.read(65536, timeout_s=0.001):
            data += chunk
        got += [e for e in host.receive_data(data, t) + host.tick(t)
                if isinstance(e, StreamFrame) and isinstance(e.frame.message, RawFrame)]
    assert host.decoder.stats.crc_errors == 0
    return got


def test_pyusb_finds_the_emulated_router_and_streams() -> None:
    a, b = mem_pair("usb")
    backend = EmulatedUsbBackend(a)
    dev = usb.core.find(idVendor=0x1209, idProduct=0x5117, backend=backend)
    assert dev is not None
    assert usb.util.get_string(dev, dev.iManufacturer) == "suitlink"
    assert dev.product == "suitlink emulated router"
    assert backend.configuration == 0
    link = UsbLink(dev, "usb-emulated")
    assert backend.configuration == 1  # the link configured the device, as with real hardware
    frames = drive_in_process(link, b)
    assert len(frames) > 150
    with pytest.raises(usb.core.USBError, match="not supported"):
        dev.ctrl_transfer(0xC0, 0x55, 0, 0, 8)
    via_url = open_link("usb://1209:5117", backend=EmulatedUsbBackend(mem_pair("x")[0]))
    assert isinstance(via_url, UsbLink)
    with pytest.raises(LinkError, match="no such device"):
        open_link("usb://1209:9999", backend=EmulatedUsbBackend(a))


def test_hid_device_interface_streams() -> None:
    a, b = mem_pair("hid")
    link = HidLink(device_factory=lambda: EmulatedHidDevice(a))
    frames = drive_in_process(link, b)
    assert len(frames) > 150
    dev = EmulatedHidDevice(a)
    with pytest.raises(OSError, match="open failed"):
        dev.open(0x1234, 0x5678)
    dev.open()
    assert dev.write([1, 3, 0, 0]) == -1 and "report id" in dev.error()
    assert dev.write([0, 99] + [0] * 63) == -1
    assert dev.get_product_string().startswith("suitlink")


def start(*args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    first = proc.stdout.readline().strip()
    assert first.startswith("usb: "), first
    return proc, first[5:]


@pytest.mark.parametrize("kind", ["usb", "hid"])
def test_across_processes(kind: str) -> None:
    proc, address = start("--usb", "127.0.0.1:0", "--motion", "walk")
    try:
        if kind == "usb":
            backend = EmulatedUsbBackend.connect(address)
            dev = usb.core.find(idVendor=0x1209, idProduct=0x5117, backend=backend)
            link: Link = UsbLink(dev, "usb")
        else:
            sock = SocketLink(address)
            link = HidLink(device_factory=lambda: EmulatedHidDevice(sock))
        assert len(stream(link, 100)[0]) >= 100
        link.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)
    assert proc.returncode == 0
