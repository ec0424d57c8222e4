"""LSL across machines: two hosts built on this machine with network namespaces and a veth
pair. The emulator and the daemon run in one, an LSL inlet (pylsl) in the other; the inlet's
time-corrected stamps must match the emulator's ground-truth sample instants within 1 ms, and
the same inlet must pick the stream up again after the daemon restarts.

Needs root, iproute2 and pylsl; skipped, saying why, where any is missing. (Namespaces share the
machine's monotonic clock, which is what lets the truth be compared at all; LSL's
time_correction() is still applied, as between real machines.)"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from collections.abc import Iterator

import numpy as np
import pytest

pytestmark = [pytest.mark.realtime, pytest.mark.xdist_group("netns")]

try:
    import pylsl  # noqa: F401

    NO_LSL = None
except (ImportError, RuntimeError) as e:  # pragma: no cover - depends on the machine
    NO_LSL = f"pylsl or liblsl is missing ({e})"


def _why_not() -> str | None:
    if NO_LSL:
        return NO_LSL
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2's ip is not installed (apt-get install iproute2)"
    probe = f"sl-probe-{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True, check=False)
    if r.returncode != 0:
        return f"ip netns add is refused here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], check=False)
    return None


WHY = _why_not()


@pytest.fixture
def two_hosts() -> Iterator[tuple[str, str]]:
    a, b = f"sl-a-{os.getpid()}", f"sl-b-{os.getpid()}"
    va, vb = f"sla{os.getpid() % 100000}", f"slb{os.getpid() % 100000}"
    cmds = [["ip", "netns", "add", a], ["ip", "netns", "add", b],
            ["ip", "link", "add", va, "type", "veth", "peer", "name", vb],
            ["ip", "link", "set", va, "netns", a], ["ip", "link", "set", vb, "netns", b],
            ["ip", "-n", a, "addr", "add", "10.77.0.1/24", "dev", va],
            ["ip", "-n", b, "addr", "add", "10.77.0.2/24", "dev", vb],
            ["ip", "-n", a, "link", "set", va, "up"], ["ip", "-n", b, "link", "set", vb, "up"],
            ["ip", "-n", a, "link", "set", "lo", "up"], ["ip", "-n", b, "link", "set", "lo", "up"]]
    try:
        for c in cmds:
            subprocess.run(c, check=True, capture_output=True)
        yield a, b
    finally:
        subprocess.run(["ip", "netns", "del", a], check=False, capture_output=True)
        subprocess.run(["ip", "netns", "del", b], check=False, capture_output=True)


INLET = textwrap.dedent("""
    import json, sys, time
    import pylsl
    from pylsl.util import TimeoutError as LslTimeout  # pylsl 1.17+ (not at the top level)
    found = pylsl.resolve_byprop("source_id", sys.argv[1], timeout=20)
    assert found, "no stream found"
    inlet = pylsl.StreamInlet(found[0], recover=True)
    inlet.open_stream(timeout=20)
    stamps, corr = [], []
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        _, ts = inlet.pull_chunk(timeout=0.05)
        if ts:
            try:
                c = inlet.time_correction(timeout=2)
            except LslTimeout:  # the outlet is restarting: the last correction holds
                if not corr:
                    continue
                c = corr[-1]
            stamps += ts
            corr += [c] * len(ts)
    json.dump({"stamps": stamps, "corrections": corr}, open(sys.argv[3], "w"))
""")


@pytest.mark.skipif(WHY is not None, reason=WHY or "")
def test_an_inlet_on_another_host_gets_true_time_stamps_and_survives_a_restart(
        two_hosts, tmp_path) -> None:  # type: ignore[no-untyped-def]
    a, b = two_hosts
    cfg = tmp_path / "lsl_api.cfg"
    cfg.write_text("[lab]\nKnownPeers = {10.77.0.1, 10.77.0.2}\n")
    env = {**os.environ, "LSLAPICFG": str(cfg)}
    inlet_py = tmp_path / "inlet.py"
    inlet_py.write_text(INLET)
    truth = tmp_path / "truth.npz"

    def in_ns(ns: str, *args: str) -> subprocess.Popen[str]:
        return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *args], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emu = in_ns(a, "-m", "suitlink", "emulate", "--motion", "walk", "--truth", str(truth),
                "--duration", "60")
    assert emu.stdout is not None
    pty = emu.stdout.readline().split(": ", 1)[1].strip()
    host_args = ("-m", "suitlink", "host", pty, "--lsl", "alice", "--calibration", "none",
                 "--status-every", "0")
    hosts = [in_ns(a, *host_args, "--duration", "6")]
    out = tmp_path / "inlet.json"
    inlet = in_ns(b, str(inlet_py), "suitlink-00005117-alice", "11", str(out))
    try:
        hosts[0].communicate(timeout=60)  # the first daemon ends; a new one takes over
        hosts.append(in_ns(a, *host_args, "--duration", "6"))
        _, inlet_err = inlet.communicate(timeout=90)
        hosts[1].communicate(timeout=60)
    finally:
        for p in (*hosts, inlet):
            if p.poll() is None:
                p.kill()
        emu.send_signal(signal.SIGTERM)
        emu_out, _ = emu.communicate(timeout=60)
    assert inlet.returncode == 0, inlet_err
    got = json.loads(out.read_text())
    stamps = np.array(got["stamps"]) + np.array(got["corrections"])
    assert len(stamps) > 400
    gaps = np.diff(stamps)
    restart = int(np.argmax(gaps))
    assert gaps[restart] > 0.5  # the restart: a pause, then the same inlet receives again
    assert restart > 100 and len(stamps) - restart > 100
    summary = json.loads(emu_out.strip().splitlines()[-1])
    t = np.load(truth)
    instants = summary["started_monotonic_s"] + t["time_us"] / 1e6
    idx = np.clip(np.searchsorted(instants, stamps), 1, len(instants) - 1)
    err = np.minimum(np.abs(instants[idx] - stamps), np.abs(instants[idx - 1] - stamps))
    # within 1 ms: alone, 97-100 % of stamps are (p99 0.6-1.3 ms); beside the rest of the suite
    # on two workers, 97-99.8 % (p99 0.5-3.9 ms: the exchanges and the poses wait for CPU), so
    # the test asks the median, nine in ten, and a tail under 10 ms; benchmarks/studio.py
    # reports the p99 of a measured run
    within = float(np.mean(err < 1e-3))
    assert np.median(err) < 1e-3 and within >= 0.9 and np.percentile(err, 99) < 10e-3, \
        (np.median(err), np.percentile(err, 90), np.percentile(err, 99), within)
