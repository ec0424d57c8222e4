"""The router firmware's logic built for this computer and driven from Python (ctypes).

The same C (``src/router.c``, ``src/requests.c`` and the native core) that runs on the board,
compiled with the host's C compiler into a shared library, with the board left out: the caller
is the board and the clock. Tests hold it to protocol/device_session.py and to the fixed-point
filter's Python twin at thousands of frames a second, where QEMU would take minutes; a porter can
step the router through a bring-up problem in a debugger without a board.
"""

from __future__ import annotations

import ctypes
import hashlib
import shutil
import subprocess
from pathlib import Path

from . import NATIVE_DIR, SOURCE_DIR, FirmwareError, cache_dir

__all__ = ["HostRouter", "build_host_library"]

CORE = ("crc32", "cobs", "frame", "messages", "ekf_fixed")
FLAGS = ["-shared", "-fPIC", "-O1", "-g", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror",
         "-Wshadow", "-Wconversion", "-DSL_FIXED_STATE_INT32"]


def _sources() -> list[Path]:
    return [SOURCE_DIR / "src" / "router.c", SOURCE_DIR / "src" / "requests.c",
            SOURCE_DIR / "tests" / "host_shim.c"] + [NATIVE_DIR / "src" / f"{m}.c" for m in CORE]


def build_host_library(extra: tuple[str, ...] = ()) -> Path:
    """Compile the router logic for this machine (once per change of its sources) and return the
    library's path."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise FirmwareError("no C compiler (cc or gcc) to build the router logic for the host")
    headers = sorted((SOURCE_DIR / "include").rglob("*.h")) + sorted(
        (SOURCE_DIR / "src").glob("*.h")) + sorted((NATIVE_DIR / "include").rglob("*.h")) + \
        sorted((NATIVE_DIR / "src").glob("*.h"))
    h = hashlib.sha256(" ".join(FLAGS + list(extra)).encode())
    for p in _sources() + headers:
        h.update(p.read_bytes())
    out = cache_dir() / f"host-{h.hexdigest()[:16]}" / "librouter.so"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, *FLAGS, *extra, f"-I{SOURCE_DIR / 'include'}", f"-I{SOURCE_DIR / 'src'}",
           f"-I{NATIVE_DIR / 'include'}", f"-I{NATIVE_DIR / 'src'}",
           *map(str, _sources()), "-o", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise FirmwareError(f"building the router logic failed:\n{done.stderr}")
    return out


class _Config(ctypes.Structure):
    _fields_ = [("serial", ctypes.c_uint32), ("rate_hz", ctypes.c_uint16),
                ("output_mode", ctypes.c_uint8), ("tick_hz", ctypes.c_uint32)]


class _Counters(ctypes.Structure):
    _fields_ = [(name, ctypes.c_uint32) for name in
                ("tx_dropped", "link_resets", "stale_periods", "radio_bad", "overruns", "steps",
                 "fuse_ticks", "encode_ticks", "frames", "stack_used")]


class HostRouter:
    """One router (fw/router.h) on this machine; time is whatever the caller says."""

    def __init__(self, *, serial: int = 0x5117, rate_hz: int = 100, output_mode: int = 1,
                 library: Path | None = None) -> None:
        lib = ctypes.CDLL(str(library or build_host_library()))
        lib.fw_router_size.restype = ctypes.c_size_t
        lib.fw_router_counters.restype = ctypes.POINTER(_Counters)
        lib.fw_router_counters.argtypes = [ctypes.c_void_p]
        lib.fw_router_mag_calibrated.restype = ctypes.POINTER(ctypes.c_uint8)
        lib.fw_router_mag_calibrated.argtypes = [ctypes.c_void_p]
        lib.sl_router_init.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Config), ctypes.c_void_p]
        for name in ("sl_router_receive", "sl_router_radio"):
            getattr(lib, name).argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t,
                                           ctypes.c_uint64]
        lib.sl_router_advance.argtypes = [ctypes.c_void_p, ctypes.c_uint64]
        lib.sl_router_advance.restype = ctypes.c_uint64
        for name in ("sl_router_tx_peek", "sl_router_radio_peek"):
            getattr(lib, name).argtypes = [ctypes.c_void_p,
                                           ctypes.POINTER(ctypes.POINTER(ctypes.c_uint8))]
            getattr(lib, name).restype = ctypes.c_size_t
        lib.sl_router_tx_consume.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint64]
        lib.sl_router_radio_pop.argtypes = [ctypes.c_void_p]
        lib.sl_router_take_link_reset.argtypes = [ctypes.c_void_p]
        self._lib = lib
        self._mem = ctypes.create_string_buffer(lib.fw_router_size())
        self._ptr = ctypes.cast(self._mem, ctypes.c_void_p)
        self.config = _Config(serial, rate_hz, output_mode, 0)
        self.reboot()

    def reboot(self) -> None:
        """Power-up state (what the board's reset does)."""
        self._lib.sl_router_init(self._ptr, ctypes.byref(self.config), None)

    def receive(self, data: bytes, now_us: int) -> None:
        self._lib.sl_router_receive(self._ptr, data, len(data), now_us)

    def radio(self, packet: bytes, now_us: int) -> None:
        self._lib.sl_router_radio(self._ptr, packet, len(packet), now_us)

    def advance(self, now_us: int) -> int:
        """Let time pass; returns when the router next needs the CPU."""
        return int(self._lib.sl_router_advance(self._ptr, now_us))

    def output(self, now_us: int, max_bytes: int | None = None) -> bytes:
        """Take what the router has for the host link (at most ``max_bytes``: a slow UART)."""
        out = bytearray()
        p = ctypes.POINTER(ctypes.c_uint8)()
        while max_bytes is None or len(out) < max_bytes:
            n = self._lib.sl_router_tx_peek(self._ptr, ctypes.byref(p))
            if n == 0:
                break
            if max_bytes is not None:
                n = min(n, max_bytes - len(out))
            out += ctypes.string_at(p, n)
            self._lib.sl_router_tx_consume(self._ptr, n, now_us)
        return bytes(out)

    def radio_output(self) -> list[bytes]:
        """The packets the router has for the radio."""
        out = []
        p = ctypes.POINTER(ctypes.c_uint8)()
        while (n := self._lib.sl_router_radio_peek(self._ptr, ctypes.byref(p))) > 0:
            out.append(ctypes.string_at(p, n))
            self._lib.sl_router_radio_pop(self._ptr)
        return out

    def take_link_reset(self) -> bool:
        return bool(self._lib.sl_router_take_link_reset(self._ptr))

    def mag_calibrated(self) -> list[bool]:
        """Per slot: the router holds a magnetometer calibration (its filter trusts it more)."""
        p = self._lib.fw_router_mag_calibrated(self._ptr)
        return [bool(p[i]) for i in range(17)]

    def counters(self) -> dict[str, int]:
        c = self._lib.fw_router_counters(self._ptr).contents
        return {f[0]: int(getattr(c, f[0])) for f in _Counters._fields_}
