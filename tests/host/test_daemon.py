"""The daemon against the emulated router over mem:// in simulated time: poses, accuracy,
reconnects, reboots, and outputs that fail."""

from __future__ import annotations

import socket

import numpy as np

from suitlink.emulator.faults import FaultPlan
from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.fusion import quaternion as qt
from suitlink.host import native
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.protocol.catalogue import OutputMode
from support.hosting import run_simulated


def rig(faults: str = "", udp: tuple[tuple[str, int], ...] = (), mode: OutputMode = OutputMode.RAW,
        truth: bool = False):  # type: ignore[no-untyped-def]
    router = Router(lambda r: build_script("npose:3,walk:10,turn:4", r),
                    RouterConfig(rate_hz=100, seed=4, record_truth=truth), FaultPlan.parse(faults))
    cable = SimulatedCable(router)
    clock = [0.0]
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=100, udp=udp, output_mode=mode),
                    clock=lambda: clock[0], wall_us=lambda: int(clock[0] * 1e6),
                    link_factory=cable.factory)
    return daemon, cable, clock


def test_poses_flow_and_the_body_is_calibrated() -> None:
    daemon, cable, clock = rig(truth=True)
    run_simulated(daemon, cable, clock, 8.0)
    assert daemon.session.state.value == "streaming"
    assert daemon.stats.poses > 700 and daemon.pipeline.s2s is not None
    pose = daemon.last_pose
    assert pose is not None and pose.calibrated
    # accuracy against the emulator's truth, relative to the pelvis (the global heading is
    # the calibration's choice): every sensed segment within a few degrees while walking
    truth = cable.router.truth
    idx = truth["seq"].index(pose.seq)
    q_true = np.asarray(truth["q_segment"][idx])
    rel_true = qt.mul(qt.conj(q_true[0]), q_true)
    rel_ours = qt.mul(qt.conj(pose.q_global[0]), pose.q_global)
    err = np.degrees(qt.angle_between(rel_true, rel_ours))
    assert np.median(err) < 5.0 and err.max() < 15.0


def test_unplug_and_return_reconnects_without_a_restart() -> None:
    daemon, cable, clock = rig()
    t = run_simulated(daemon, cable, clock, 3.0)
    before = daemon.stats.poses
    cable.unplug()
    t = run_simulated(daemon, cable, clock, 2.0, start=t)
    assert daemon.stats.link_losses >= 1 and daemon.stats.open_failures >= 1
    cable.plug()
    t = run_simulated(daemon, cable, clock, 3.0, start=t)
    assert daemon.session.state.value == "streaming" and daemon.stats.poses > before + 150
    # reconnected by itself (test_back_within_a_second_of_the_links_return times it)
    assert cable.opens >= 2 and daemon.stats.connects == cable.opens
    assert cable.opens == 2  # one reconnect: no link churn once the cable is back


def test_router_reboot_is_ridden_out() -> None:
    daemon, cable, clock = rig("reboot@3")
    run_simulated(daemon, cable, clock, 6.0)
    assert daemon.stats.reboots_seen == 1
    assert daemon.session.state.value == "streaming"


def test_orientation_mode_uses_the_routers_filter() -> None:
    daemon, cable, clock = rig(mode=OutputMode.ORIENTATION)
    run_simulated(daemon, cable, clock, 3.0)
    assert daemon.last_pose is not None and daemon.last_pose.from_device
    assert daemon.stats.poses > 250


def test_udp_goes_out_at_its_rate_and_dead_destinations_cost_nothing() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)  # read only at the end
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    closed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    closed.bind(("127.0.0.1", 0))
    dead_port = closed.getsockname()[1]
    closed.close()  # nothing listens there: ICMP port unreachable
    dests = (rx.getsockname(), ("127.0.0.1", dead_port), ("192.0.2.1", 9))  # TEST-NET too
    daemon, cable, clock = rig(udp=dests)
    run_simulated(daemon, cable, clock, 4.0)
    got = []
    while True:
        try:
            got.append(native.decode(rx.recv(2048)))
        except BlockingIOError:
            break
    assert 200 <= len(got) <= 245  # about 60 Hz over 4 s, minus the handshake
    assert [g.seq for g in got] == list(range(got[0].seq, got[0].seq + len(got)))
    assert got[-1].flags & native.FLAG_CALIBRATED
    np.testing.assert_allclose(np.linalg.norm(got[-1].rotations_xyzw, axis=1), 1, atol=1e-5)
    assert daemon.session.state.value == "streaming"
    rx.close()


def test_injected_damage_equals_what_the_daemon_counts() -> None:
    daemon, cable, clock = rig("bitflip=2e-4,drop=1e-4,junk=3,stall=0.4@2")
    run_simulated(daemon, cable, clock, 6.0)
    # one last clean frame, so a damaged final frame shows as a gap too
    cable.router.session.send(cable.router.session.info, cable.router.device_us(clock[0]))
    daemon.session.receive_data(cable.router.session.data_to_send(), clock[0])
    c = cable.router.counters
    st = daemon.status()
    assert c.frames_damaged > 5 and c.junk_bursts > 5 and c.stalls == 1
    assert st["decoder"]["seq_lost"] == c.frames_damaged + c.frames_lost_link
    assert st["sensor_health"]["6"]["battery_pct"] <= 100
    assert st["state"] == "streaming"


def test_every_missing_sensor_sample_is_counted() -> None:
    daemon, cable, clock = rig("dropout=6:3-4,loss=0.01")
    run_simulated(daemon, cable, clock, 6.0)
    c = cable.router.counters
    # every sensor sample the router left out is one the pipeline found missing
    assert daemon.pipeline.stats.missing_samples == sum(c.per_sensor_missing) > 100
    assert daemon.status()["sensors"] == ["ok"] * 17  # all back after the dropout


def test_back_within_a_second_of_the_links_return() -> None:
    daemon, cable, clock = rig()
    t = run_simulated(daemon, cable, clock, 3.0)
    cable.unplug()
    t = run_simulated(daemon, cable, clock, 4.0, start=t)  # long enough for the backoff to cap
    cable.plug()
    back = t
    while not (daemon.stats.connects == 2 and daemon.session.state.value == "streaming"):
        t = run_simulated(daemon, cable, clock, 0.005, start=t)
        assert t - back < 1.0 + 0.3, "not streaming again within a second (plus a handshake)"
    poses = daemon.stats.poses
    run_simulated(daemon, cable, clock, 0.5, start=t)
    assert daemon.stats.poses > poses + 40


def test_a_backlog_is_fused_but_only_its_newest_frame_is_posed() -> None:
    daemon, cable, clock = rig()
    run_simulated(daemon, cable, clock, 2.0)
    frames0, poses0 = daemon.pipeline.stats.frames, daemon.stats.poses
    # the daemon stalls for half a second while the router keeps sampling
    t = clock[0]
    for _ in range(100):
        t += 0.005
        clock[0] = t
        cable.advance(t)
    daemon.step(t)  # one read brings the whole backlog
    fused = daemon.pipeline.stats.frames - frames0
    assert fused >= 45  # every sample went through the filter...
    assert daemon.stats.poses - poses0 == 1  # ...but one pose, the newest, went out
    assert daemon.pipeline.stats.poses_skipped == fused - 1
    assert daemon.status()["poses_skipped"] == fused - 1


def test_a_frame_naming_an_unknown_slot_is_refused_not_fatal() -> None:
    from suitlink.emulator.router import default_device_info
    from suitlink.host.pipeline import Pipeline
    from suitlink.protocol import OrientationFrame, RawFrame

    pipe = Pipeline()
    pipe.configure(default_device_info(100))
    wide = RawFrame.from_slots(np.zeros((20, 9)))  # slots 17..19 do not exist on this suit
    assert pipe.push(wide, 1, 0, None, 0.0) is None
    assert pipe.push(OrientationFrame.from_slots(np.zeros((20, 4))), 2, 10_000, None, 0.0) is None
    assert pipe.stats.frames_refused == 2 and pipe.stats.frames == 0
    ok = RawFrame.from_slots(np.tile([0, 0, 2048, 0, 0, 0, 0, 150, -300], (17, 1)))
    assert pipe.push(ok, 3, 20_000, None, 0.0) is not None
