"""Root translation end to end: a walk and a squat through the emulated suit (realistic sensors)
and the daemon, the take file read with numpy alone and scored against the emulator's truth,
and the same root position in the native datagram (struct, from docs/outputs.md), MXTP (struct)
and the BVH file (the independent ``bvh`` library)."""

from __future__ import annotations

import socket
import struct
from pathlib import Path

import numpy as np
import pytest
from bvh import Bvh

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.sim import SimulatedCable
from suitlink.formats.take import load_take, recover
from suitlink.host.daemon import Daemon, DaemonConfig
from support.hosting import run_simulated

pytestmark = pytest.mark.xdist_group("translation-take")
SCRIPT = "npose:2.5,walk:5.5,squat:3.5"  # the walk from 2.5 s to 8 s, the squat to 11.5 s
RATE = 50


def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(s: socket.socket, into: list[bytes]) -> None:
    while True:
        try:
            into.append(s.recv(65536))
        except BlockingIOError:
            return


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0, 1)))


@pytest.fixture(scope="module")
def take(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    d = tmp_path_factory.mktemp("take")
    router = Router(lambda r: build_script(SCRIPT, r),
                    RouterConfig(rate_hz=RATE, seed=5, record_truth=True))
    cable = SimulatedCable(router)
    clock = [0.0]
    native, mxtp = _sink(), _sink()
    daemon = Daemon(DaemonConfig("mem://suit", rate_hz=RATE, udp=(native.getsockname(),),
                                 mxtp=(mxtp.getsockname(),), udp_rate_hz=RATE,
                                 poses=d / "take.npz", record_bvh=d / "take.bvh"),
                    clock=lambda: clock[0], wall_us=lambda: round(clock[0] * 1e6),
                    link_factory=cable.factory)
    got_native: list[bytes] = []
    got_mxtp: list[bytes] = []
    t = 0.0
    for _ in range(46):  # 11.5 s
        t = run_simulated(daemon, cable, clock, 0.2, start=t)
        _drain(native, got_native)
        _drain(mxtp, got_mxtp)
    part = d / "take.npz.part"
    assert part.exists() and not (d / "take.npz").exists()  # written as it goes
    alive = load_take(part)  # what a killed daemon would leave
    daemon.close()
    native.close()
    mxtp.close()
    assert not part.exists()
    with np.load(d / "take.npz") as z:  # numpy alone
        arrays = {k: z[k] for k in z.files}
    truth = {k: np.asarray(v) for k, v in router.truth.items()}
    return {"take": arrays, "alive": alive, "truth": truth, "native": got_native,
            "mxtp": got_mxtp, "bvh": d / "take.bvh"}


def _joined(take: dict[str, object]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    tk = take["take"]
    tr = take["truth"]
    assert isinstance(tk, dict) and isinstance(tr, dict)
    row = {int(s): i for i, s in enumerate(tr["seq"])}
    keep = np.flatnonzero(tk["calibrated"])
    idx = np.array([row[int(s)] for s in tk["seq"][keep]])
    return ({k: v[keep] for k, v in tk.items() if getattr(v, "ndim", 0) and len(v) == len(tk["seq"])},
            {k: tr[k][idx] for k in ("q_segment", "root_m", "time_us")})


def test_the_take_file_is_in_the_truths_convention(take: dict[str, object]) -> None:
    est, true = _joined(take)
    assert len(est["seq"]) > 350
    np.testing.assert_array_equal(est["time_us"], true["time_us"])  # the same samples
    err = _angle_deg(est["q_segment"].astype(np.float64), true["q_segment"])
    assert np.median(err) < 5.0 and np.percentile(err, 95) < 15.0
    alive = take["alive"]
    assert isinstance(alive, dict)
    n = len(alive["seq"])
    np.testing.assert_array_equal(take["take"]["seq"][:n], alive["seq"])  # type: ignore[index]


def test_the_root_walks_with_the_truth_and_squats_to_its_height(
        take: dict[str, object]) -> None:
    est, true = _joined(take)
    t = (true["time_us"] - take["truth"]["time_us"][0]) / 1e6  # type: ignore[index]
    d_est = est["root_m"] - est["root_m"][0]
    d_true = true["root_m"] - true["root_m"][0]
    walk = (t >= 2.5) & (t < 8.0)
    walked = np.linalg.norm(d_true[walk][-1, :2] - d_true[walk][0, :2])
    assert walked > 4.5  # a walk, not a shuffle
    drift = np.linalg.norm(d_est[walk][-1, :2] - d_true[walk][-1, :2])
    assert drift < 0.12 * walked  # heading error of the legs, a few degrees, is all that moves it
    squat = t >= 8.0
    assert np.ptp(d_true[squat, 2]) > 0.3  # the pelvis goes down and up again
    assert np.abs(d_est[squat, 2] - d_true[squat, 2]).max() < 0.03


def test_every_output_carries_the_same_root(take: dict[str, object]) -> None:
    tk = take["take"]
    assert isinstance(tk, dict)
    by_time = {int(t): i for i, t in enumerate(tk["time_us"])}

    def output_root(i: int) -> np.ndarray:  # ENU, the output frame: the take's yaw redone
        w = tk["world"][i].astype(np.float64)
        v = tk["root_m"][i].astype(np.float64)
        # rotate v by the yaw w (w, 0, 0, z): about up by 2·atan2(z, w)
        a = 2 * np.arctan2(w[3], w[0])
        c, s = np.cos(a), np.sin(a)
        return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])

    # native: root position at bytes 28..40, Unity (x, y, z) = ENU (x, z, y)
    head = struct.Struct("<4sBBHIQQ3f")
    checked = 0
    for dg in take["native"][-50:]:  # type: ignore[index]
        _, _, flags, _, _, dev_us, _, x, y, z = head.unpack_from(dg)
        i = by_time.get(dev_us)
        if i is not None and flags & 1:
            np.testing.assert_allclose([x, z, y], output_root(i), atol=1e-5)
            checked += 1
    assert checked > 40
    # MXTP: the pelvis (segment 1) position in cm, ENU, its time code in ms
    checked = 0
    for dg in take["mxtp"][-50:]:  # type: ignore[index]
        time_ms = struct.unpack_from(">I", dg, 12)[0]
        sid, px, py, pz = struct.unpack_from(">i3f", dg, 24)
        assert sid == 1
        rows = [i for t, i in by_time.items() if t // 1000 == time_ms]
        if rows:
            np.testing.assert_allclose(np.array([px, py, pz]) / 100, output_root(rows[-1]),
                                       atol=1e-4)
            checked += 1
    assert checked > 40
    # BVH: the root's position channels of the last frame, cm, x = west, y = up, z = north
    mocap = Bvh(Path(take["bvh"]).read_text())  # type: ignore[arg-type]
    root = mocap.get_joints_names()[0]
    last = [float(mocap.frame_joint_channel(mocap.nframes - 1, root, c))
            for c in ("Xposition", "Yposition", "Zposition")]
    p = output_root(len(tk["seq"]) - 1)
    np.testing.assert_allclose(last, [-100 * p[0], 100 * p[2], 100 * p[1]], atol=0.01)


def test_a_part_file_left_by_a_killed_daemon_is_recovered(tmp_path: Path) -> None:
    from suitlink.formats.take import RECORD, TakeError, TakeWriter

    w = TakeWriter(tmp_path / "t.npz", 1.8)
    for k in range(5):
        w.write(k, 1000 * k, True, np.tile([1.0, 0, 0, 0], (23, 1)), [0, 0, 0.9],
                np.tile([1.0, 0, 0, 0], (23, 1)), [1.0, 0, 0, 0], np.ones(17, bool),
                np.zeros(17, np.uint8))
    w._f.write(b"\x01" * (RECORD.itemsize // 2))  # type: ignore[union-attr]  # cut mid-record
    w._f.close()  # type: ignore[union-attr]  # the daemon is gone
    out = recover(tmp_path / "t.npz.part")  # as after a kill: the part file is all there is
    with np.load(out) as z:
        assert list(z["seq"]) == [0, 1, 2, 3, 4] and float(z["height_m"]) == pytest.approx(1.8)
    (tmp_path / "junk.part").write_bytes(b"not a take")
    with pytest.raises(TakeError, match="not a suitlink take"):
        load_take(tmp_path / "junk.part")
