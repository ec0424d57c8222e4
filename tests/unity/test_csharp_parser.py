"""The Unity receiver's datagram parser (plain C#), compiled with Mono's mcs and run against
datagrams made by the Python daemon's encoder: it must decode the same values and refuse the
same broken datagrams. Skipped, with the reason, where no C# compiler can be found."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from suitlink.host import native

ROOT = Path(__file__).resolve().parents[2]
PARSER = ROOT / "unity" / "SuitlinkReceiver" / "Runtime" / "NativeDatagram.cs"
HARNESS = Path(__file__).with_name("DatagramCheck.cs")

pytestmark = [pytest.mark.skipif(
    shutil.which("mcs") is None or shutil.which("mono") is None,
    reason="Mono's C# compiler (mcs) and runtime (mono) are not installed "
           "(Debian: apt-get install mono-mcs); .ci/run installs them when it can"),
    pytest.mark.xdist_group("unity")]  # the compiled checker is built once, on one worker


@pytest.fixture(scope="module")
def checker(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("cs") / "check.exe"
    r = subprocess.run(["mcs", "-langversion:7", "-out:" + str(exe), str(PARSER), str(HARNESS)],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    return exe


def run(exe: Path, files: list[Path]) -> list[str]:
    r = subprocess.run(["mono", str(exe), *map(str, files)], capture_output=True, text=True,
                       timeout=60, check=True)
    return r.stdout.strip().splitlines()


def test_decodes_what_the_daemon_encodes(checker: Path, tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    files, expect = [], []
    for k in range(20):
        q = rng.standard_normal((23, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        root = rng.uniform(-3, 3, 3)
        seq, dev, host, flags = int(rng.integers(0, 2**32)), int(rng.integers(0, 2**50)), \
            int(rng.integers(0, 2**62)), int(rng.integers(0, 8))
        actor = int(rng.integers(0, 256)) if k % 2 else 0  # version 2 and version 1
        data = native.encode(seq, dev, host, flags, root, q, actor)
        assert data[4] == (2 if actor else 1)
        f = tmp_path / f"d{k}.bin"
        f.write_bytes(data)
        files.append(f)
        d = native.decode(data)
        assert d.actor == actor
        expect.append((d.seq, d.device_time_us, d.host_time_us, d.flags, d.root, d.rotations_xyzw,
                       actor))
    lines = run(checker, files)
    assert len(lines) == len(expect)
    for line, (seq, dev, host, flags, root, rot, actor) in zip(lines, expect, strict=True):
        v = line.split()
        assert (int(v[0]), int(v[1]), int(v[2]), int(v[3])) == (seq, dev, host, flags)
        np.testing.assert_array_equal(np.array(v[4:7], np.float32), root)
        np.testing.assert_array_equal(np.array(v[7:99], np.float32).reshape(23, 4), rot)
        assert int(v[99]) == actor


def test_refuses_what_the_daemon_would_refuse(checker: Path, tmp_path: Path) -> None:
    good = native.encode(1, 2, 3, 0, np.zeros(3), np.tile([1.0, 0, 0, 0], (23, 1)))
    bad = {"short": good[:-1], "magic": b"XLK1" + good[4:],
           "crc": good[:100] + bytes([good[100] ^ 1]) + good[101:]}
    files = []
    for name, data in bad.items():
        f = tmp_path / f"{name}.bin"
        f.write_bytes(data)
        files.append(f)
    lines = run(checker, files)
    assert lines[0].startswith("ERROR datagram of 411 bytes")
    assert lines[1] == "ERROR bad magic"
    assert lines[2] == "ERROR CRC mismatch"
