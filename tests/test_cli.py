"""The suitlink command, run as a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys

from suitlink import __version__
from suitlink.protocol import MESSAGES, MsgType


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "suitlink", *args], capture_output=True,
                          text=True, timeout=120, check=False)


def test_version() -> None:
    r = run("--version")
    assert r.returncode == 0 and r.stdout.startswith(f"suitlink {__version__} (core: ")


def test_spec_prints_every_message() -> None:
    r = run("spec")
    assert r.returncode == 0
    for t in MESSAGES:
        assert f"0x{t:02X}  {MsgType(t).name}" in r.stdout


def test_loopback_counts_exactly_what_the_link_dropped() -> None:
    r = run("loopback", "--seconds", "2", "--rate", "240", "--loss", "0.05", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["host_state"] == "streaming"
    assert report["frames_received"] > 400
    # every frame the device sent was either received or counted lost (the final ones may be
    # dropped unseen: a gap is only visible once a later frame arrives)
    assert report["host_counted_lost"] <= report["frames_dropped_by_link"]
    assert report["host_counted_lost"] >= report["frames_dropped_by_link"] - 3


def test_bad_arguments_get_a_clear_error() -> None:
    r = run("loopback", "--rate", "fast")
    assert r.returncode == 2 and "'fast' is not a whole number of Hz" in r.stderr
    r = run("loopback", "--loss", "1.5")
    assert r.returncode == 2 and "must be in [0, 1)" in r.stderr
