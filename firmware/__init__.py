"""The reference router firmware (C99, for a Cortex-M3 without FPU): where its sources are, how
to build the image, how big it is.

The C sources live beside this module (``src/``, ``include/fw/``, ``board/mps2_an385/``) and use
the native core's (``suitlink/native/src``); ``make`` builds them with Debian's
``gcc-arm-none-eabi``. :func:`build` does so into a cache folder keyed by the sources' digest, so
``suitlink emulate --firmware`` builds once per change and then finds the image. Nothing here
imports the rest of the project: :mod:`suitlink.emulator.firmware` runs the image under QEMU.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

__all__ = ["NATIVE_DIR", "SOURCE_DIR", "FirmwareError", "ImageSize", "build", "cache_dir",
           "cross_compiler", "image_size", "missing_tools", "qemu"]

SOURCE_DIR = Path(__file__).resolve().parent
NATIVE_DIR = SOURCE_DIR.parent / "native"
CROSS = "arm-none-eabi-"
QEMU = "qemu-system-arm"


class FirmwareError(Exception):
    """The image cannot be built or run here; the message says what is missing and how to get
    it."""


def cross_compiler() -> str | None:
    return shutil.which(CROSS + "gcc")


def qemu() -> str | None:
    return shutil.which(QEMU)


def missing_tools(*, run: bool = True) -> str | None:
    """Why the firmware cannot be built (and, with ``run``, run) on this machine, or None."""
    missing = []
    if cross_compiler() is None:
        missing.append(f"{CROSS}gcc (Debian: apt-get install gcc-arm-none-eabi)")
    if shutil.which("make") is None:
        missing.append("make")
    if run and qemu() is None:
        missing.append(f"{QEMU} (Debian: apt-get install qemu-system-arm)")
    return "; ".join(missing) + " not found" if missing else None


def _sources() -> list[Path]:
    roots = [SOURCE_DIR / "src", SOURCE_DIR / "include", SOURCE_DIR / "board",
             NATIVE_DIR / "src", NATIVE_DIR / "include"]
    files = [SOURCE_DIR / "Makefile"]
    for root in roots:
        files += [p for p in root.rglob("*") if p.suffix in (".c", ".h", ".ld")]
    return sorted(files)


def _digest(extra_cflags: str) -> str:
    h = hashlib.sha256(extra_cflags.encode())
    for p in _sources():
        h.update(str(p.relative_to(SOURCE_DIR.parent)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "suitlink" / "firmware"


def build(out_dir: Path | None = None, *, extra_cflags: str = "") -> Path:
    """Build ``router.elf`` (into ``out_dir``, else the cache) and return its path; an image
    already built from the same sources and flags is returned as it is."""
    why = missing_tools(run=False)
    if why:
        raise FirmwareError(f"cannot build the firmware: {why}")
    out = out_dir or cache_dir() / _digest(extra_cflags)
    elf = out / "router.elf"
    if out_dir is None and elf.exists():
        return elf
    out.mkdir(parents=True, exist_ok=True)
    cmd = ["make", "-s", "-C", str(SOURCE_DIR), f"BUILD={out}", f"NATIVE={NATIVE_DIR}",
           f"EXTRA_CFLAGS={extra_cflags}", str(elf)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise FirmwareError(f"the firmware build failed ({' '.join(cmd)}):\n"
                            f"{done.stdout}{done.stderr}")
    return elf


@dataclass(frozen=True)
class ImageSize:
    text: int  #: code and constants (flash)
    data: int  #: initialised data (flash and RAM)
    bss: int   #: zeroed RAM, the stack included

    @property
    def flash(self) -> int:
        return self.text + self.data

    @property
    def ram(self) -> int:
        return self.data + self.bss


def image_size(elf: Path) -> ImageSize:
    """What ``arm-none-eabi-size`` says of the image."""
    tool = shutil.which(CROSS + "size")
    if tool is None:
        raise FirmwareError(f"{CROSS}size not found (Debian: apt-get install gcc-arm-none-eabi)")
    out = subprocess.run([tool, str(elf)], capture_output=True, text=True, check=True).stdout
    fields = out.splitlines()[1].split()
    return ImageSize(int(fields[0]), int(fields[1]), int(fields[2]))
