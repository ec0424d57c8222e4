"""The Lab Streaming Layer output, read by a real LSL inlet (pylsl, the field's library): the
stream's type, channels and metadata, its source_id from the router's serial, time stamps that
are the synchronised sample times on LSL's clock, and the same inlet picking the stream up
again after the daemon restarts. Skipped, saying why, where pylsl or liblsl is missing."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from suitlink.emulator.router import Router, RouterConfig
from suitlink.emulator.runner import motion_source, serve
from suitlink.host.daemon import Daemon, DaemonConfig
from suitlink.host.lsl import CHANNELS, LslUnavailable, channel_labels, source_id
from suitlink.transport import PtyEndpoint

try:
    import pylsl

    WHY = None
except (ImportError, RuntimeError) as e:  # pragma: no cover - depends on the machine
    WHY = f"pylsl or liblsl is missing ({e}): pip install 'suitlink[lsl]'"

needs_lsl = pytest.mark.skipif(WHY is not None, reason=WHY or "")


def test_the_channels_follow_the_xdf_mocap_conventions() -> None:
    labels = channel_labels()
    assert len(labels) == CHANNELS == 95
    assert labels[0] == ("Pelvis_qw", "Pelvis", "OrientationA", "normalized")
    assert [t for _, _, t, _ in labels[4:8]] == ["OrientationA", "OrientationB",
                                                  "OrientationC", "OrientationD"]
    assert labels[-3:] == [("Pelvis_px", "Pelvis", "PositionX", "meters"),
                           ("Pelvis_py", "Pelvis", "PositionY", "meters"),
                           ("Pelvis_pz", "Pelvis", "PositionZ", "meters")]
    assert source_id(0x5117, "alice") == "suitlink-00005117-alice"


def test_a_missing_pylsl_is_named_with_the_fix(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import builtins

    real = builtins.__import__

    def no_pylsl(name, *a, **kw):  # type: ignore[no-untyped-def]
        if name == "pylsl":
            raise ImportError("No module named 'pylsl'")
        return real(name, *a, **kw)
    monkeypatch.setattr(builtins, "__import__", no_pylsl)
    from suitlink.host.lsl import LslOutlet

    with pytest.raises(LslUnavailable, match=r"pip install 'suitlink\[lsl\]'"):
        LslOutlet("alice", clock=time.monotonic)


class _Suit:
    """The emulator on a pty and a daemon with an LSL outlet, stepped on this thread."""

    def __init__(self, endpoint: PtyEndpoint, actor: str) -> None:
        self.daemon = Daemon(DaemonConfig(endpoint.path, lsl_actor=actor, calibration_file=None))
        self.poses: list[tuple[int, float | None]] = []
        self.daemon.on_pose = lambda p: self.poses.append((p.seq, p.host_time_s))
        self.t0 = time.monotonic()

    def run(self, seconds: float, also=None) -> None:  # type: ignore[no-untyped-def]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.daemon.step(time.monotonic() - self.t0, read_timeout_s=0.002)
            if also is not None:
                also()


@needs_lsl
@pytest.mark.realtime
def test_an_inlet_gets_the_poses_at_their_sample_times_and_again_after_a_restart() -> None:
    endpoint = PtyEndpoint()
    stop = threading.Event()
    router = Router(motion_source("npose:3,walk:30"), RouterConfig(serial=0x5117))
    emu = threading.Thread(target=serve, args=(router, endpoint), kwargs={"stop": stop},
                           daemon=True)
    emu.start()
    suit = _Suit(endpoint, "alice")
    try:
        suit.run(1.5)
        found = pylsl.resolve_byprop("source_id", "suitlink-00005117-alice", timeout=5)
        assert len(found) == 1
        info = found[0]
        assert (info.type(), info.channel_count(), info.nominal_srate()) == ("MoCap", 95, 100)
        inlet = pylsl.StreamInlet(info)
        full = inlet.info(timeout=5)
        ch = full.desc().child("channels").child("channel")
        assert (ch.child_value("label"), ch.child_value("type"), ch.child_value("unit")) == \
            ("Pelvis_qw", "OrientationA", "normalized")
        assert full.desc().child("acquisition").child_value("manufacturer") == "suitlink"
        inlet.open_stream(timeout=5)
        got: list[float] = []
        rows: list[list[float]] = []
        ages: list[float] = []  #: LSL's clock when a sample was pulled, minus its stamp

        def pull() -> None:
            chunk, stamps = inlet.pull_chunk(timeout=0.0)
            now = pylsl.local_clock()
            rows.extend(chunk)
            got.extend(stamps)
            ages.extend(now - t for t in stamps)
        suit.run(2.5, pull)
        assert len(got) > 150
        stamps = np.array(got)
        d = np.diff(stamps)
        # 100 Hz, paced by the device clock; a sample time steps back only where the clock fit
        # corrected itself by more than a period (rare, under load)
        assert (d <= 0).sum() <= 2 and abs(np.median(d) - 0.01) < 1e-4
        # every stamp is the daemon's synchronised sample time plus one constant offset
        synced = np.array([t for _, t in suit.poses if t is not None])
        diff = stamps[:, None] - synced[None, :]  # every stamp against every sample time
        candidates = stamps[-1] - synced
        matches = [(np.abs(diff - c) < 1e-4).any(axis=1).sum() for c in candidates]
        # one offset maps every stamp onto its sample time, to 0.1 ms (the target is 1 ms)
        assert max(matches) == len(stamps)
        # and the sample instants are in the past of LSL's clock by the pipeline's latency (a
        # stamp may be ahead by the clock fit's error, a few ms at most on a busy machine)
        assert min(ages) > -0.005 and np.median(ages) < 0.05
        q = np.array(rows)[:, :92].reshape(-1, 23, 4)
        np.testing.assert_allclose(np.linalg.norm(q, axis=2), 1, atol=1e-5)

        # the daemon restarts: the same inlet goes on, with the new daemon's samples
        suit.daemon.close()
        n_before = len(got)
        suit = _Suit(endpoint, "alice")
        suit.run(6.0, lambda: pull() if len(got) < n_before + 100 else None)
        assert len(got) >= n_before + 100  # LSL's inlet recovers by the source_id
    finally:
        suit.daemon.close()
        stop.set()
        emu.join(timeout=5)
        endpoint.close()
