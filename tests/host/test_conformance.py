"""The conformance suite passes against the emulator, and fails the right check by name against
each deliberate misbehaviour — every check shown able to fail."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from suitlink.host.conformance import Report, run_conformance
from suitlink.transport import open_link


def against(misbehave: str = "", *extra: str) -> Report:
    args = (["--misbehave", misbehave] if misbehave else []) + list(extra)
    emu = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--pty", *args],
                           stdout=subprocess.PIPE, text=True)
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    try:
        with open_link(path) as link:
            report = run_conformance(link, stream_s=2.0)
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
    return report


def test_the_emulator_conforms() -> None:
    report = against()
    assert report.failed() == [] and len(report.checks) >= 14


def test_the_clock_wrap_is_seen_and_passes() -> None:
    # the device clock starts 1.5 s before 2^32 µs: the stream wraps during the check
    report = against("", "--clock-start", str((1 << 32) - 1_500_000))
    assert report.failed() == []
    ts = next(c for c in report.checks if c.name == "timestamps")
    assert "the clock wrapped and the intervals held" in ts.evidence


@pytest.mark.parametrize(("misbehave", "check"), [
    ("bad_crc", "crc_framing"),
    ("skip_seq", "sequence"),
    ("wrong_nack", "nack_bad_parameter"),
    ("late_reply", "reply_latency"),
    ("rate_off", "stream_rate"),
])
def test_each_misbehaviour_fails_its_check(misbehave: str, check: str) -> None:
    failed = against(misbehave).failed()
    assert check in failed, failed


def test_the_command_exits_by_the_verdict(tmp_path) -> None:  # type: ignore[no-untyped-def]
    emu = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--pty", "--misbehave",
                            "wrong_nack"], stdout=subprocess.PIPE, text=True)
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    try:
        r = subprocess.run([sys.executable, "-m", "suitlink", "conformance", path, "--json",
                            str(tmp_path / "r.json"), "--stream-seconds", "1"],
                           capture_output=True, text=True, timeout=60, check=False)
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
    assert r.returncode == 1 and "FAIL  nack_bad_parameter" in r.stdout
    assert '"passed": false' in (tmp_path / "r.json").read_text()
    r = subprocess.run([sys.executable, "-m", "suitlink", "emulate", "--misbehave", "evil"],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and "unknown misbehaviour 'evil'" in r.stderr
