"""What the real-time daemon benchmarks share: an emulator process on a pty, and a UDP sink."""

from __future__ import annotations

import socket
import subprocess
import sys


def emulator_on_pty(rate: int, motion: str) -> tuple[subprocess.Popen[str], str]:
    """``suitlink emulate --pty`` as its own process; returns it and the pty's path."""
    emu = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--pty", "--rate",
                            str(rate), "--motion", motion], stdout=subprocess.PIPE, text=True)
    assert emu.stdout is not None
    return emu, emu.stdout.readline().split(": ", 1)[1].strip()


def udp_sink() -> socket.socket:
    """A non-blocking UDP socket on a free loopback port."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    return sink
