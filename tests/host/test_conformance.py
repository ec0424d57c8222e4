"""The conformance suite passes against the emulator, and fails the right check by name against
each deliberate misbehaviour — every check shown able to fail.

The suite runs against the emulated router on a mem:// cable in simulated time (the probe's
clock and the router's are one simulated clock, advanced by each read's timeout), so its
verdicts cannot depend on the machine's load; one test runs the real command against a real
``suitlink emulate --pty`` process."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.host.conformance import Report, run_conformance
from suitlink.transport import LinkBase, MemLink


class SimulatedLink(LinkBase):
    """The host end of a SimulatedCable whose reads let simulated time pass: a read with a
    timeout advances the clock by it (at least a millisecond) and the router with it."""

    def __init__(self, cable: SimulatedCable, clock: list[float]) -> None:
        self._cable, self._clock = cable, clock
        self._host: MemLink = cable.factory("mem://conformance")
        self.name = "simulated router"

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        data = self._host.read(max_bytes)
        if data:
            return data
        self._clock[0] += max(timeout_s or 0.0, 0.001)
        self._cable.advance(self._clock[0])
        return self._host.read(max_bytes)

    def _write(self, data: bytes) -> None:
        self._host.write(data)
        self._cable.advance(self._clock[0])

    def _close(self) -> None:
        self._host.close()


def against(misbehave: str = "", clock_start_us: int = 0) -> Report:
    router = Router(lambda r: build_script("idle:60", r),
                    RouterConfig(rate_hz=100, misbehave=misbehave, clock_start_us=clock_start_us))
    clock = [0.0]
    link = SimulatedLink(SimulatedCable(router), clock)
    with link:
        return run_conformance(link, clock=lambda: clock[0], stream_s=2.0)


def test_the_emulator_conforms() -> None:
    report = against()
    assert report.failed() == [] and len(report.checks) >= 14


def test_the_clock_wrap_is_seen_and_passes() -> None:
    # the device clock starts 1.5 s before 2^32 µs: the stream wraps during the check
    report = against("", clock_start_us=(1 << 32) - 1_500_000)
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


@pytest.mark.realtime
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
