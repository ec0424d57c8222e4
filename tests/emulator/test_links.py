"""`suitlink emulate` as a real subprocess, reached over a real pty and a real TCP socket."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suitlink.protocol.host_session import HostSession, StreamFrame
from suitlink.transport import open_link
from support.hosting import stream

pytestmark = pytest.mark.realtime  # real processes and real time: `-m 'not realtime'` skips


def start(*args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    first = proc.stdout.readline().strip()
    if not first:
        proc.kill()
        err = proc.stderr.read() if proc.stderr else ""
        raise AssertionError(f"emulator printed nothing: {err}")
    return proc, first


def stream_for(url: str, frames: int, rate: int = 100) -> tuple[list[StreamFrame], HostSession]:
    with open_link(url) as link:
        return stream(link, frames, rate)


def stop(proc: subprocess.Popen[str]) -> str:
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return out


def test_pty_stream_decodes_and_truth_is_saved_on_sigterm(tmp_path: Path) -> None:
    truth = tmp_path / "truth.npz"
    proc, first = start("--pty", "--motion", "walk", "--truth", str(truth), "--seed", "3")
    try:
        assert first.startswith("pty: /dev/")
        frames, host = stream_for(first[5:], 150)
        samples, _, present = frames[-1].frame.message.to_slots()
        assert present.all() and np.abs(samples).max() > 0
        assert host.decoder.stats.crc_errors == 0 and host.decoder.stats.seq_lost == 0
        # the host closes the port and opens it again: the emulator keeps serving
        again, _ = stream_for(first[5:], 50)
        assert again
    finally:
        out = stop(proc)
    assert '"truth_samples"' in out
    with np.load(truth) as z:
        assert z["q_sensor"].shape[1:] == (17, 4) and z["q_sensor"].shape[0] >= 200


def test_tcp_stream_through_pyserial_socket_url() -> None:
    proc, first = start("--tcp", "127.0.0.1:0", "--motion", "npose:2,walk:5", "--rate", "100")
    try:
        assert first.startswith("tcp: socket://127.0.0.1:")
        frames, _ = stream_for(first[5:], 100, rate=200)
        t = np.array([f.device_time_us for f in frames])
        assert np.median(np.diff(t)) == pytest.approx(5000, abs=2)  # the host set 200 Hz
    finally:
        stop(proc)


@pytest.mark.parametrize(("args", "message"), [
    (["--motion", "dance"], "unknown motion 'dance'"),
    (["--faults", "bitflip=7"], "probability"),
    (["--tcp", "nowhere"], "expected HOST:PORT"),
    (["--rate", "150"], "the router offers 60, 100"),
    (["--site", "49"], "expected FIELD_UT,DIP_DEG"),
])
def test_bad_arguments_are_named(args: list[str], message: str) -> None:
    r = subprocess.run([sys.executable, "-m", "suitlink", "emulate", *args], capture_output=True,
                       text=True, timeout=60, check=False)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr


def test_truncated_bvh_names_its_line(tmp_path: Path) -> None:
    bad = tmp_path / "cut.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Zrotation Xrotation "
                   "Yrotation\n}\nMOTION\nFrames: 3\nFrame Time: 0.01\n1 2 3\n4 5\n")
    r = subprocess.run([sys.executable, "-m", "suitlink", "emulate", "--motion", f"bvh:{bad}"],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and f"{bad}:11: frame 2 needs 3 numbers" in r.stderr
