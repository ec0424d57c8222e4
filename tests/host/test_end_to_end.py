"""Real processes, real links: emulator on a pty → `suitlink host` → UDP → listener; and the
demo; and the daemon's answers to bad command-line values."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from suitlink.host.listen import Listener

pytestmark = pytest.mark.realtime  # real processes and real time: `-m 'not realtime'` skips


def suitlink(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "suitlink", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_pty_to_host_to_udp_with_a_link_drop_and_a_reboot() -> None:
    listener = Listener("127.0.0.1", 0)
    # an N-pose long enough to be calibrated in however late the daemon starts (the first
    # calibration waits for a still moment), then a walk
    emu = suitlink("emulate", "--pty", "--motion", "npose:4,walk:20",
                   "--faults", "linkdrop=1.5@3,reboot@5.5,bitflip=5e-5")
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    host = suitlink("host", path, "--udp", f"127.0.0.1:{listener.address[1]}", "--duration", "7.5",
                    "--status-every", "0")
    try:
        deadline = time.monotonic() + 40
        while host.poll() is None and time.monotonic() < deadline:
            listener.poll(0.05)
        out, err = host.communicate(timeout=30)
        listener.poll(0.2)
    finally:
        emu.send_signal(signal.SIGTERM)
        emu_out, _ = emu.communicate(timeout=30)
    assert host.returncode == 0, err
    status = json.loads(out.strip().splitlines()[-1])
    injected = json.loads(emu_out.strip().splitlines()[-1])["faults"]
    assert injected["link_drops"] == 1 and injected["reboots"] == 1
    assert status["state"] == "streaming"  # it came back both times
    assert status["reboots_seen"] >= 1
    s = listener.stats.summary()
    assert s["invalid"] == 0 and s["received"] > 100  # up to 60 Hz for most of 7.5 s
    assert s["calibrated"] > 0
    q = listener.last.rotations_xyzw if listener.last is not None else np.zeros((23, 4))
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-5)
    listener.close()


def test_demo_runs_with_no_arguments_but_a_duration() -> None:
    demo = suitlink("demo", "--duration", "4")
    out, err = demo.communicate(timeout=60)
    assert demo.returncode == 0, err
    lines = out.strip().splitlines()
    assert lines[0].startswith("emulated router on /dev/")
    final = json.loads(lines[-1])
    # how many depends on the machine (emulator and daemon share one process here): the rates
    # are benchmarks/ figures; what must hold is that poses flowed, all valid, none lost
    assert final["daemon"]["poses"] > 50 and final["udp"]["received"] > 20
    assert final["udp"]["lost"] == 0 and final["udp"]["invalid"] == 0


def test_a_missing_device_does_not_stop_the_daemon_and_is_named() -> None:
    r = subprocess.run([sys.executable, "-m", "suitlink", "host", "/dev/no-such-router",
                        "--duration", "1.5", "--status-every", "0.5"],
                       capture_output=True, text=True, timeout=60, check=False)
    # it kept retrying for the whole run, said why on every status line, and exits non-zero
    assert r.returncode == 1, r.stderr
    assert "link: open failed" in r.stderr and "no-such-router" in r.stderr
    assert "never opened" in r.stderr.splitlines()[-1] and "Traceback" not in r.stderr
    status = json.loads(r.stdout.strip().splitlines()[-1])
    assert status["open_failures"] >= 2 and status["connects"] == 0
    assert "no-such-router" in status["recent_errors"][-1]
