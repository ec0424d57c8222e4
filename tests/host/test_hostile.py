"""The daemon against a hostile router (in memory, simulated time): whatever the device sends,
no NaN leaves the daemon, the daemon keeps running, and its status counts exactly what the device
did."""

from __future__ import annotations

import dataclasses
import socket
import struct

import numpy as np
import pytest

from suitlink.emulator.router import default_device_info
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.protocol import MsgType, OrientationFrame, RawFrame, encode
from suitlink.protocol.catalogue import OutputMode
from suitlink.protocol.codec import encode_raw
from suitlink.protocol.sequence import SequenceTracker
from support.hostile import REST, HostileRouter, run


class Udp:
    """A real loopback UDP socket; every datagram's floats read with struct, from the layout
    in docs/outputs.md (header, then 23 × 4 float32 rotations)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()
        self.floats: list[np.ndarray] = []

    def drain(self) -> int:
        while True:
            try:
                d = self.sock.recv(65536)
            except BlockingIOError:
                return len(self.floats)
            body = d[4 + 1 + 1 + 2 + 4 + 8 + 8:-4]  # after the header, before the CRC
            self.floats.append(np.array(struct.unpack(f"<{len(body) // 4}f", body)))

    def close(self) -> None:
        self.sock.close()


def rig(router: HostileRouter, mode: OutputMode = OutputMode.RAW, **cfg: object):  # type: ignore[no-untyped-def]
    udp = Udp()
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://hostile", udp=(udp.address,), udp_rate_hz=1000,
                                 output_mode=mode, **cfg),  # type: ignore[arg-type]
                    clock=lambda: clock[0], wall_us=lambda: round(clock[0] * 1e6),
                    link_factory=router.factory)
    return daemon, udp, clock


def all_finite(udp: Udp) -> bool:
    udp.drain()
    return all(np.isfinite(f).all() for f in udp.floats)


def test_an_absurd_device_scale_is_refused_and_nothing_is_sent() -> None:
    info = dataclasses.replace(default_device_info(100), acc_lsb_g=3e38)
    router = HostileRouter(info=info)
    daemon, udp, clock = rig(router)
    run(daemon, router, clock, 3.0, each=udp.drain)
    st = daemon.status()
    assert st["state"] == "streaming" and router.counts.stream_frames > 250
    assert udp.drain() == 0 and st["poses"] == 0
    assert "acc scale 3e+38" in st["device_info_refused"] and st["device_info_refused_total"] >= 1
    assert st["frames_unconfigured"] == st["frames"] and st["calibration_state"] == \
        "no usable device info"
    # the device comes back sane (a reboot with a good DEVICE_INFO): poses flow, all finite
    router.session.info = default_device_info(100)
    router.reboot()
    run(daemon, router, clock, 3.0, each=udp.drain)
    st = daemon.status()
    assert st["device_info_refused"] is None and st["poses"] > 200 and st["calibrated"]
    assert udp.drain() > 150 and all_finite(udp)
    daemon.close()
    udp.close()


@pytest.mark.parametrize("bad", ["zero", "huge", "half"])
def test_a_non_unit_quaternion_is_held_and_counted(bad: str) -> None:
    one = np.tile([1 << 30, 0, 0, 0], (17, 1)).astype(np.int64)
    wrong = {"zero": [0, 0, 0, 0], "huge": [2**31 - 1] * 4, "half": [1 << 29, 0, 0, 0]}[bad]
    hits = set(range(50, 400, 7))

    def frame(k: int):  # type: ignore[no-untyped-def]
        q = one.copy()
        if k in hits:
            q[k % 17] = wrong
        return OrientationFrame.from_slots(q)

    router = HostileRouter(make_frame=frame)
    daemon, udp, clock = rig(router, OutputMode.ORIENTATION)
    run(daemon, router, clock, 5.0, each=udp.drain)
    st = daemon.status()
    assert router.k > 400 and st["calibrated"]
    assert st["invalid_samples_total"] == len(hits) and st["nonfinite_poses"] == 0
    assert udp.drain() > 300 and all_finite(udp)
    daemon.close()
    udp.close()


def test_extreme_raw_values_never_give_a_nan() -> None:
    # full-scale counts, all-zero accelerometer and magnetometer, alternating signs
    rng = np.random.default_rng(3)

    def frame(k: int):  # type: ignore[no-untyped-def]
        s = REST.copy()
        if 100 <= k < 300:
            s = rng.choice(np.array([-32768, 0, 32767], np.int16), size=(17, 9))
        elif 300 <= k < 320:
            s[:] = 0
        return RawFrame.from_slots(s)

    router = HostileRouter(make_frame=frame)
    daemon, udp, clock = rig(router)
    run(daemon, router, clock, 5.0, each=udp.drain)
    st = daemon.status()
    assert st["poses"] > 400 and st["nonfinite_poses"] == 0
    assert udp.drain() > 400 and all_finite(udp)
    daemon.close()
    udp.close()


def _malformed(router: HostileRouter) -> dict[str, bytes]:
    """One of each kind of bad input from the spec's vectors, by what the decoder counts. Those
    whose CRC and version are good take the device's next sequence number, as a real device's
    would (a frame out of sequence would be counted as such first)."""
    from cobs import cobs

    def seq() -> int:
        n = router.session._seq
        router.session._seq = (n + 1) & 0xFFFF
        return n

    good = encode(RawFrame.from_slots(REST), seq=1, time_us=5)
    body = bytearray(cobs.decode(good[1:-1]))
    body[-1] ^= 1
    return {
        "crc_errors": b"\x00" + cobs.encode(bytes(body)) + b"\x00",
        "junk_bytes": b"\x00\x20\x10\x04\x00",
        "oversize": b"\x00" + b"\x41" * 600 + b"\x00",
        "version_errors": encode(RawFrame.from_slots(REST), version=0x20),
        "unknown_types": encode_raw(b"\x01\x02\x03", 0x7C, seq=seq()),
        "malformed": encode_raw(b"\x03\x00\x00\x00" + bytes(19), MsgType.RAW_FRAME, seq=seq()),
    }


def test_every_malformed_message_is_counted_across_reconnects() -> None:
    router = HostileRouter()
    daemon, udp, clock = rig(router)
    run(daemon, router, clock, 2.0, each=udp.drain)
    sent = dict.fromkeys(_malformed(router), 0)
    for rnd in range(6):
        for kind, wire in _malformed(router).items():
            router.inject(wire)
            sent[kind] += 1
        run(daemon, router, clock, 0.2, each=udp.drain)
        if rnd % 2 == 1:  # a link drop between rounds: the counters must survive it
            router.device.close()  # type: ignore[union-attr]
            run(daemon, router, clock, 0.5, each=udp.drain)
    run(daemon, router, clock, 1.0, each=udp.drain)
    st = daemon.status()
    dec = st["decoder"]
    assert st["connects"] == 4 and st["state"] == "streaming"
    for kind, n in sent.items():
        if kind != "junk_bytes":  # also counts the partial frames cut by the link drops
            assert dec[kind] == n, (kind, dec)
    assert dec["junk_bytes"] >= sent["junk_bytes"] * 3 + sent["oversize"] * 600
    assert all_finite(udp) and st["poses"] > 500
    daemon.close()
    udp.close()


def test_seq_lost_survives_a_reconnect() -> None:
    # frames go missing, then the link drops: the loss is still in the status afterwards
    skip = set(range(100, 352))
    router = HostileRouter(seq_script=lambda k: k + sum(1 for s in skip if s <= k))
    # the script jumps 252 numbers at frame 100; a reply sent between frames 99 and 100 takes
    # the first of them, so what is lost is exactly the numbers the wire never carried
    router.seq_script = lambda k: k + (252 if k >= 100 else 0)
    daemon, udp, clock = rig(router)
    run(daemon, router, clock, 3.0, each=udp.drain)
    never_sent = max(router.sent_seqs) + 1 - len(set(router.sent_seqs))
    assert never_sent in (251, 252)
    assert daemon.status()["decoder"]["seq_lost"] == never_sent
    router.device.close()  # type: ignore[union-attr]
    run(daemon, router, clock, 2.0, each=udp.drain)
    st = daemon.status()
    assert st["connects"] == 2 and st["decoder"]["seq_lost"] == never_sent
    assert st["decoder_this_link"]["seq_lost"] == 0
    # the same when the session gives the link up itself (silence), not the cable
    jump_at = router.k + 50
    router.seq_script = lambda k: k + 252 + (100 if k >= jump_at else 0)
    run(daemon, router, clock, 2.0, each=udp.drain)
    before = daemon.status()["decoder"]["seq_lost"]
    assert before in (never_sent + 99, never_sent + 100)  # the second jump, less any reply
    router.silent = True
    run(daemon, router, clock, 2.5, each=udp.drain)
    router.silent = False
    run(daemon, router, clock, 2.0, each=udp.drain)
    st = daemon.status()
    assert st["connects"] >= 3 and st["decoder"]["seq_lost"] >= before, st["decoder"]
    daemon.close()
    udp.close()


def test_late_frames_across_the_wrap_are_delivered() -> None:
    t = SequenceTracker()
    got = [s for s in [65533, 65534, 1, 65535, 0] if t.accept(s)]
    assert got == [65533, 65534, 1, 65535, 0] and t.lost == 0 and t.late == 2
    assert t.duplicates == 0 and not t.accept(0) and t.duplicates == 1


def test_sequence_jumps_cost_bounded_work_and_count_exactly() -> None:
    # every frame jumps 2000 numbers: each jump is one loss of 1999, the open-gap set stays
    # within the window, and nothing is delivered twice
    router = HostileRouter(seq_script=lambda k: k * 2000)
    daemon, udp, clock = rig(router)
    run(daemon, router, clock, 3.0, each=udp.drain)
    st = daemon.status()
    tracker = daemon.session.decoder.sequence
    assert tracker.gaps.bit_length() <= tracker.window + 1
    assert st["decoder"]["seq_lost"] > 250 * 1999 - 2000
    assert st["poses"] > 250 and all_finite(udp)
    daemon.close()
    udp.close()


def test_frames_naming_slots_beyond_17_are_refused_and_reported() -> None:
    wide = np.zeros((24, 9), np.int16)
    wide[:17] = REST
    present = np.zeros(24, bool)
    present[:17] = True
    present[20] = True

    def frame(k: int):  # type: ignore[no-untyped-def]
        return RawFrame.from_slots(wide, present=present) if k % 10 == 5 else \
            RawFrame.from_slots(REST)

    router = HostileRouter(make_frame=frame)
    daemon, udp, clock = rig(router)
    run(daemon, router, clock, 3.0, each=udp.drain)
    daemon.check_health(clock[0])
    st = daemon.status()
    refused = sum(1 for k in range(router.k) if k % 10 == 5)
    assert st["frames_refused"] == refused > 25
    from suitlink.host.status import status_line

    assert f"{refused} frames name slots beyond 17" in status_line(clock[0], st)
    daemon.close()
    udp.close()


def test_silence_and_a_flood_of_junk() -> None:
    router = HostileRouter()
    daemon, udp, clock = rig(router)
    run(daemon, router, clock, 2.0, each=udp.drain)
    router.silent = True
    run(daemon, router, clock, 2.0, each=udp.drain)
    st = daemon.status()
    assert st["link_losses"] >= 1
    assert any("no reply after" in e or "no frame from the device" in e
               for e in st["recent_errors"]), st["recent_errors"]
    router.silent = False
    run(daemon, router, clock, 1.5, each=udp.drain)
    router.inject(bytes(range(1, 256)) * 4096)  # 1 MiB without a delimiter
    run(daemon, router, clock, 1.5, each=udp.drain)
    st = daemon.status()
    assert st["state"] == "streaming" and st["decoder"]["junk_bytes"] >= 255 * 4096
    assert st["poses"] > 300 and all_finite(udp)
    daemon.close()
    udp.close()


def test_a_failing_listener_is_detached_and_the_rest_go_on() -> None:
    router = HostileRouter()
    daemon, udp, clock = rig(router)
    seen: list[int] = []

    def boom(pose) -> None:  # type: ignore[no-untyped-def]
        seen.append(pose.seq)
        if len(seen) == 50:
            raise RuntimeError("consumer broke")

    daemon.on_pose = boom
    run(daemon, router, clock, 3.0, each=udp.drain)
    st = daemon.status()
    assert len(seen) == 50 and st["detached"][0]["reason"] == "RuntimeError: consumer broke"
    assert udp.drain() > 250 and st["poses"] > 250
    daemon.close()
    udp.close()


def test_a_daemon_that_falls_behind_says_so() -> None:
    # a loop that turns every 0.15 s at 17 × 1000 Hz: backlogs, a slow output, stalls
    from suitlink.host.status import status_line

    # (orientation frames: the router's own filter, so the test pays for no EKF)
    unit = OrientationFrame.from_slots(np.tile([1 << 30, 0, 0, 0], (17, 1)).astype(np.int64))
    router = HostileRouter(info=default_device_info(1000), make_frame=lambda k: unit)
    daemon, udp, clock = rig(router, OutputMode.ORIENTATION, rate_hz=1000)
    run(daemon, router, clock, 1.0, each=udp.drain)  # connect and stream in step
    daemon.check_health(clock[0])
    run(daemon, router, clock, 1.5, dt=0.15, each=udp.drain)
    health = daemon.check_health(clock[0])
    st = daemon.status()
    line = status_line(clock[0], st)
    assert health["behind"] and "falling behind" in line and "loop stalled for 0.15 s" in line
    assert 'suitlink_behind{actor="suit"} 1' in daemon.metrics()
    # and a loop that keeps up says nothing
    run(daemon, router, clock, 1.0, dt=0.002, each=udp.drain)
    daemon.check_health(clock[0])
    run(daemon, router, clock, 1.0, dt=0.002, each=udp.drain)
    health = daemon.check_health(clock[0])
    assert health["warnings"] == [], health
    assert 'suitlink_behind{actor="suit"} 0' in daemon.metrics() and " | " not in status_line(clock[0],
                                                                             daemon.status())
    daemon.close()
    udp.close()
