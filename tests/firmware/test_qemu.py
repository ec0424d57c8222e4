"""The router firmware on its target: built for the Cortex-M3 with every warning an error, run
under QEMU (mps2-an385), and talked to by what talks to the Python router — `suitlink
conformance`, `suitlink host`, our decoder — with the Python sensor model on its radio.

Skipped, saying why, where Debian's gcc-arm-none-eabi or qemu-system-arm is missing
(`.ci/run` installs both)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from suitlink.emulator.bvh import JointMap, bvh_motion, parse_bvh
from suitlink.emulator.firmware import FirmwareRouter, LinkProbe, ReplayRadio, SensorRadio
from suitlink.emulator.motion import build_script
from suitlink.emulator.router import RouterConfig
from suitlink.emulator.sensors import Suit
from suitlink.firmware import FirmwareError, build, image_size, missing_tools
from suitlink.fusion.ekf_fixed import EkfFixed
from suitlink.fusion.vectors import load_vectors
from suitlink.native import core
from suitlink.protocol.catalogue import Hello, OrientationFrame, RawFrame
from support.vectors import calibrated_magnetometers

_WHY = missing_tools()
pytestmark = [pytest.mark.realtime,
              pytest.mark.skipif(_WHY is not None, reason=f"the firmware cannot run: {_WHY}"),
              pytest.mark.xdist_group("qemu-and-browser")]  # one at a time: real-time verdicts

N = 17
BVH = Path(__file__).resolve().parents[1] / "data" / "cmu_131_01_walk.bvh"


@pytest.fixture(scope="module")
def image() -> Path:
    return build()


def test_the_image_builds_with_every_warning_an_error_and_fits_a_small_mcu(tmp_path) -> None:  # type: ignore[no-untyped-def]
    elf = build(tmp_path)
    size = image_size(elf)
    # docs/firmware.md: under 64 KiB of flash and 48 KiB of RAM (the stack's 8 KiB included)
    assert 16_000 < size.flash < 64 * 1024 and 20_000 < size.ram < 48 * 1024, size
    # a warning is an error: the same sources with one unused variable do not build
    extra = tmp_path / "unused.h"
    extra.write_text("static int fw_unused_for_the_test;\n")
    with pytest.raises(FirmwareError, match="fw_unused_for_the_test"):
        build(tmp_path / "broken", extra_cflags=f"-include {extra}")


def _stream(fr: FirmwareRouter, mode: int, until, before=()) -> LinkProbe:  # type: ignore[no-untyped-def]
    probe = LinkProbe(fr)
    probe.stream(mode, until, before=before)
    return probe


def _walk_counts(n: int) -> np.ndarray:
    clip = bvh_motion(parse_bvh(BVH.read_text(), str(BVH)), JointMap.cmu()).resample(100.0)
    suit = Suit(clip, seed=2)
    return np.stack([suit.sample(k).counts for k in range(n)])


def _by_sample(probe: LinkProbe, radio: ReplayRadio, kind: type) -> dict[int, object]:
    """The stream frames of one kind by the index of the radio sample they carry, from the
    firmware's TAKEN reports (a period before the first sample arrived is STALE and carries
    none: a stream may start before the radio has caught up with a new configuration)."""
    seq_of = {s: i for i, _, s, flags in radio.log if flags & 1 and not flags & 2}
    offset = 1 if kind is OrientationFrame and any(
        isinstance(f.message, RawFrame) for f in probe.frames) else 0  # RAW first in BOTH
    return {seq_of[(f.seq - offset) & 0xFFFF]: f for f in probe.frames
            if isinstance(f.message, kind) and (f.seq - offset) & 0xFFFF in seq_of}


def test_the_firmwares_quaternions_are_the_fixed_twins_bit_for_bit_on_a_bvh_take(image) -> None:  # type: ignore[no-untyped-def]
    n = 300
    counts = _walk_counts(n)
    radio = ReplayRadio(RouterConfig(), counts)
    with FirmwareRouter(image, lambda r: build_script("idle:1", r), radio=radio) as fr:
        h = _stream(fr, 3, lambda h: radio.taken_index >= n - 1 and
                    len(_by_sample(h, radio, OrientationFrame)) >= n)
    raw, ori = _by_sample(h, radio, RawFrame), _by_sample(h, radio, OrientationFrame)
    assert sorted(raw) == sorted(ori) == list(range(n))
    twins = [EkfFixed(N, native=False)] + ([EkfFixed(N, native=True)] if core else [])
    for k in range(n):
        c = raw[k].message.to_slots()[0].astype(np.int16)  # type: ignore[attr-defined]
        np.testing.assert_array_equal(c, counts[k])  # the samples went through unchanged
        for twin in twins:
            q = twin.step(c[:, 3:6], c[:, 0:3], c[:, 6:9], 10_000)
            np.testing.assert_array_equal(ori[k].message.entries["quat"], q,  # type: ignore[attr-defined]
                                          err_msg=f"sample {k}")
    # the firmware reported each sample at its frame's time
    times = {i: t for i, t, _, flags in radio.log if flags & 1 and not flags & 2}
    assert all(raw[k].time_us == times[k] & 0xFFFFFFFF for k in range(n))  # type: ignore[attr-defined]


@pytest.mark.parametrize("with_mag", [True, False])
def test_the_shipped_filter_vectors_on_the_target(image, with_mag: bool) -> None:  # type: ignore[no-untyped-def]
    scenarios = [s for s in load_vectors()["scenarios"]
                 if (s["steps"][0]["in"]["mag"] is not None) == with_mag]
    steps = len(scenarios[0]["steps"])
    counts = np.zeros((steps, N, 9), np.int16)
    present = np.zeros((steps, N), bool)
    slot = 0
    slots = []
    stores = []  # the scenarios' calibrated magnetometers, stored before the stream
    for sc in scenarios:  # the scenarios side by side, each in slots of its own
        n = sc["sensors"]
        more, shift = calibrated_magnetometers(sc, slot)
        stores += more
        for k, st in enumerate(sc["steps"]):
            counts[k, slot:slot + n, 0:3] = st["in"]["acc"]
            counts[k, slot:slot + n, 3:6] = st["in"]["gyr"]
            if with_mag:
                counts[k, slot:slot + n, 6:9] = np.asarray(st["in"]["mag"]) + shift
            present[k, slot:slot + n] = True
        slots.append((sc, slot, n))
        slot += n
    radio = ReplayRadio(RouterConfig(), counts, present, dt_us=scenarios[0]["dt_us"],
                        mag=with_mag)
    with FirmwareRouter(image, lambda r: build_script("idle:1", r), radio=radio) as fr:
        h = _stream(fr, 2, lambda h: radio.taken_index >= steps - 1, tuple(stores))
        h.run(1.0, lambda h: len(_by_sample(h, radio, OrientationFrame)) >= steps)
    ori = _by_sample(h, radio, OrientationFrame)
    assert sorted(ori) == list(range(steps))
    for sc, first, n in slots:
        for k, st in enumerate(sc["steps"]):
            q = ori[k].message.to_slots()[0][first:first + n]  # type: ignore[attr-defined]
            np.testing.assert_array_equal(q, np.reshape(st["out"]["q"], (n, 4)),
                                          err_msg=f"{sc['name']} step {k}")


def _suitlink(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "suitlink", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _conformance(image: Path, misbehave: str) -> dict:  # type: ignore[type-arg]
    emu = _suitlink("emulate", "--firmware", str(image), "--misbehave", misbehave)
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    try:
        r = subprocess.run([sys.executable, "-m", "suitlink", "conformance", path,
                            "--stream-seconds", "1.5"], capture_output=True, text=True,
                           timeout=90, check=False)
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
    failed = [line.split()[1] for line in r.stdout.splitlines() if line.startswith("FAIL")]
    return {"rc": r.returncode, "failed": failed, "out": r.stdout + r.stderr}


def test_conformance_passes_and_each_misbehaviour_fails_its_check_by_name(image) -> None:  # type: ignore[no-untyped-def]
    cases = {"": None, "bad_crc": "crc_framing", "skip_seq": "sequence",
             "wrong_nack": "nack_bad_parameter", "late_reply": "reply_latency",
             "rate_off": "stream_rate"}
    with ThreadPoolExecutor(2) as pool:
        results = dict(zip(cases, pool.map(lambda m: _conformance(image, m), cases),
                           strict=True))
    clean = results[""]
    assert clean["rc"] == 0 and clean["failed"] == [], clean["out"]
    assert "PASS  vectors" in clean["out"] and "PASS  stream_rate" in clean["out"]
    for kind, check in cases.items():
        if check is not None:
            assert results[kind]["rc"] == 1 and check in results[kind]["failed"], \
                (kind, results[kind]["out"])


def test_the_daemon_streams_from_the_firmware_without_losing_a_frame(image) -> None:  # type: ignore[no-untyped-def]
    # 17 x 100 Hz here; benchmarks/firmware.py runs 100 and 240 Hz for minutes on a quiet
    # machine (0 lost). At 240 Hz the firmware's 8 KiB output ring holds 70 ms of frames, and
    # the rest of the suite beside this test can hold the emulator's relay up longer than that
    # (3 of 6 full runs lost 15-25 frames there); at 100 Hz it holds 160 ms. The link is TCP: a
    # pty's few kilobytes of buffer lose bytes whenever the daemon is held up for 50 ms
    rate = 100
    emu = _suitlink("emulate", "--firmware", str(image), "--motion", "walk", "--tcp",
                    "127.0.0.1:0")
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    seconds = 7.0
    try:
        host = subprocess.run([sys.executable, "-m", "suitlink", "host", path, "--rate",
                               str(rate), "--duration", str(seconds), "--status-every", "0"],
                              capture_output=True, text=True, timeout=90, check=False)
    finally:
        emu.send_signal(signal.SIGTERM)
        emu_out, _ = emu.communicate(timeout=30)
    assert host.returncode == 0, host.stderr
    status = json.loads(host.stdout.strip().splitlines()[-1])
    fw = json.loads(emu_out.strip().splitlines()[-1])["firmware"]
    d = status["decoder"]
    assert status["rate_hz"] == rate and status["state"] == "streaming"
    assert d["seq_lost"] == 0 and d["crc_errors"] == 0 and status["missing_samples"] == 0
    # the radio kept up: every period had its sample, but perhaps the first few after the
    # daemon's SET_RATE (the sensors resample for the new rate while the stream starts)
    assert fw["stale_periods"] <= 3, fw
    assert status["frames"] > rate * (seconds - 3)  # the first seconds are the handshake


def test_the_daemon_survives_a_qemu_restart_and_the_truth_follows(image, tmp_path) -> None:  # type: ignore[no-untyped-def]
    truth = tmp_path / "truth.npz"
    emu = _suitlink("emulate", "--firmware", str(image), "--motion", "walk", "--faults",
                    "reboot@3.5", "--truth", str(truth))
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    try:
        host = subprocess.run([sys.executable, "-m", "suitlink", "host", path, "--duration",
                               "8", "--status-every", "0"], capture_output=True, text=True,
                              timeout=90, check=False)
    finally:
        emu.send_signal(signal.SIGTERM)
        emu_out, _ = emu.communicate(timeout=30)
    assert host.returncode == 0, host.stderr
    status = json.loads(host.stdout.strip().splitlines()[-1])
    summary = json.loads(emu_out.strip().splitlines()[-1])
    assert summary["faults"]["reboots"] == 1 and summary["firmware"]["boots"] == 2
    assert status["reboots_seen"] >= 1 and status["state"] == "streaming"
    assert status["decoder_this_link"]["frames"] > 0
    # the ground truth of every sample sent, with the firmware's own times and numbers: one
    # stream before the reboot, one after (the clock and the counter start again)
    t = np.load(truth)
    n = summary["truth_samples"]
    assert n > 300 and t["q_segment"].shape == (n, 23, 4) and t["present"].all()
    steps = np.diff(t["time_us"])
    assert (steps < 0).sum() == 1  # the reboot
    ahead = steps[steps > 0]
    assert (ahead % 10_000 == 0).all()  # 100 Hz, on the period grid
    # a period the firmware could not serve is skipped, not made up (QEMU starved of CPU by
    # the tests beside this one: seen once in CI, two periods); rare, or something is wrong
    assert (ahead > 10_000).sum() <= len(ahead) // 50, np.unique(ahead, return_counts=True)
    seq = np.diff(t["seq"])
    assert (seq[steps > 0] >= 1).all()


class _HangOnce(SensorRadio):
    """The bench tells the firmware to hang its main loop at the first boot only."""

    def control_packet(self) -> bytes:
        pkt = bytearray(super().control_packet())
        if self.boots == 1:
            pkt[1] |= 0x80
        return bytes(pkt)


def test_the_watchdog_resets_a_stuck_firmware(image) -> None:  # type: ignore[no-untyped-def]
    cfg = RouterConfig()
    fr = FirmwareRouter(image, lambda r: build_script("idle:5", r), cfg)
    fr.radio = _HangOnce(lambda r: build_script("idle:5", r), cfg, fr.faults, fr.counters)
    with fr:
        h = LinkProbe(fr)
        fr.start(h.now())
        h.run(6.0, lambda h: fr.radio.boots >= 2 and fr.radio.epoch >= 1)
        booted = h.now()
        h.send(Hello(0x10))
        h.run(2.0, lambda h: any(f.msg_type == 0x80 for f in h.frames))
    assert fr.radio.boots == 2 and booted < 5.0  # the 1 s interrupt, then the reset at 2 s
    assert any(f.msg_type == 0x80 for f in h.frames)  # and it answers again
    assert fr.boots == 1  # the same QEMU: the board reset itself


def test_the_emulate_command_says_what_is_missing(tmp_path) -> None:  # type: ignore[no-untyped-def]
    r = subprocess.run([sys.executable, "-m", "suitlink", "emulate", "--firmware",
                        str(tmp_path / "none.elf"), "--duration", "1"],
                       capture_output=True, text=True, timeout=60, check=False)
    assert r.returncode == 2 and "none.elf: no such firmware image" in r.stderr
