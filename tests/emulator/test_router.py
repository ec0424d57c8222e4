"""The emulated router against the protocol's own host session, in simulated time."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from suitlink.emulator.faults import FaultError, FaultPlan
from suitlink.emulator.motion import build_script
from suitlink.emulator.router import Router, RouterConfig
from suitlink.fusion.ekf_fixed import EkfFixed, SensorScales
from suitlink.protocol import Decoder, encode
from suitlink.protocol.catalogue import (
    Calibrate,
    CalibrationKind,
    CalibrationResult,
    GetStatus,
    Heartbeat,
    NackCode,
    OrientationFrame,
    OutputMode,
    RawFrame,
    SensorEvent,
    SensorEventKind,
    SensorStatusBits,
    SetMagCalibration,
    SetOutputMode,
    SetRanges,
    SetRate,
    Status,
    StopStream,
    TimeSyncRequest,
)
from suitlink.protocol.host_session import (
    DeviceRebooted,
    HostConfig,
    HostSession,
    ReplyReceived,
    RequestFailed,
    StreamFrame,
    TimeSynced,
)


def motion(rate: float):  # type: ignore[no-untyped-def]
    return build_script("npose:3,walk:10", rate)


class Rig:
    """A host session and a router on one simulated clock."""

    def __init__(self, faults: str = "", mode: OutputMode = OutputMode.RAW, rate: int = 100,
                 stream: bool = True, seed: int = 0, truth: bool = False) -> None:
        self.router = Router(motion, RouterConfig(rate_hz=rate, seed=seed, record_truth=truth),
                             FaultPlan.parse(faults))
        self.host = HostSession(HostConfig(rate_hz=rate, output_mode=mode,
                                           stream_on_connect=stream))
        self.t = 0.0
        self.events: list[object] = []
        self.wire = bytearray()
        self.host.connect(0.0)

    def run(self, seconds: float, dt: float = 0.005) -> list[object]:
        new: list[object] = []
        for _ in range(round(seconds / dt)):
            self.t += dt
            self.router.receive(self.host.data_to_send(), self.t)
            self.router.advance(self.t)
            out = self.router.data_to_send(self.t)
            self.wire += out
            new += self.host.receive_data(out, self.t) + self.host.tick(self.t)
        self.events += new
        return new

    def frames(self, kind: type) -> list[StreamFrame]:
        return [e for e in self.events if isinstance(e, StreamFrame)
                and isinstance(e.frame.message, kind)]

    def sent(self, kind: type) -> list[object]:
        """Every message of ``kind`` the router put on the wire that survived the faults."""
        return [f.message for f in Decoder().feed(bytes(self.wire))
                if isinstance(f.message, kind)]

    def flush_clean(self) -> None:
        """One last frame around the faults, so the host can see a gap at the very end."""
        self.router.session.send(Heartbeat(), self.router.device_us(self.t))
        self.host.receive_data(self.router.session.data_to_send(), self.t)

    def replies(self) -> list[ReplyReceived]:
        return [e for e in self.events if isinstance(e, ReplyReceived)]


def test_streams_raw_frames_at_the_rate() -> None:
    rig = Rig()
    rig.run(3.0)
    raw = rig.frames(RawFrame)
    assert rig.host.state.value == "streaming"
    assert 280 <= len(raw) <= 300  # 100 Hz, minus the handshake
    samples, _, present = raw[-1].frame.message.to_slots()
    assert present.all() and samples.dtype == np.int16
    t = np.array([f.device_time_us for f in raw])
    np.testing.assert_allclose(np.diff(t), 10_000, atol=1)
    assert rig.host.decoder.stats.seq_lost == 0


def test_every_request_is_answered_as_the_spec_says() -> None:
    rig = Rig(stream=False)
    rig.run(0.5)
    h = rig.host
    asks = [SetRate(200), SetRanges(8, 1000, 4900), SetOutputMode(int(OutputMode.BOTH)),
            SetMagCalibration(3, (1.0, 2.0, 3.0), (1, 0, 0, 0, 1, 0, 0, 0, 1)),
            TimeSyncRequest(123), Heartbeat(), GetStatus(),
            Calibrate(int(CalibrationKind.GYRO_BIAS), 0x1FFFF, 500), StopStream()]
    for m in asks:
        h.request(m, rig.t)
        rig.run(0.1)
    rig.run(1.0)
    answered = {type(r.request).__name__: type(r.reply.message).__name__ for r in rig.replies()}
    assert answered["SetRate"] == "Ack" and answered["SetRanges"] == "Ack"
    assert answered["GetStatus"] == "Status"
    assert rig.sent(Heartbeat)  # answered (the host session keeps heartbeats to itself)
    assert answered["Calibrate"] == "Ack" and answered["StopStream"] == "Ack"
    assert answered["SetMagCalibration"] == "Ack" and answered["SetOutputMode"] == "Ack"
    from suitlink.protocol.catalogue import TimeSyncResponse

    assert any(m.host_time_us == 123 for m in rig.sent(TimeSyncResponse))  # type: ignore[attr-defined]
    assert rig.router.session.info.rate_hz == 200 and rig.router.suit.clip.rate_hz == 200
    results = rig.sent(CalibrationResult)
    assert results and results[0].ok_mask == 0x1FFFF  # type: ignore[attr-defined]


def test_bad_requests_get_the_right_nack() -> None:
    rig = Rig(stream=True)
    rig.run(1.0)
    h = rig.host
    for m in (SetRate(123), SetRate(200), Calibrate(1, 1 << 20, 500)):
        h.request(m, rig.t)
        rig.run(0.2)
    fails = [e for e in rig.events if isinstance(e, RequestFailed)]
    codes = [(type(f.request).__name__, f.nack_code) for f in fails]
    assert ("SetRate", int(NackCode.WRONG_STATE)) in codes  # no rate change while streaming
    assert ("Calibrate", int(NackCode.BAD_PARAMETER)) in codes
    # garbage, an unknown type and a truncated payload: NACKs, and streaming goes on
    before = len(rig.frames(RawFrame))
    rig.router.receive(b"\x00\x13\x37garbage\x00" + encode(Heartbeat(), seq=900, time_us=0)[:-3] +
                       b"\x00", rig.t)
    rig.router.receive(bytes(encode(SetRate(100), seq=901, time_us=0)).replace(b"\x02", b"\x7e"),
                       rig.t)
    rig.run(0.5)
    assert len(rig.frames(RawFrame)) > before + 40


def test_same_seed_same_bytes() -> None:
    a, b, c = Rig(seed=5), Rig(seed=5), Rig(seed=6)
    for r in (a, b, c):
        r.run(1.5)
    assert bytes(a.wire) == bytes(b.wire)
    assert bytes(a.wire) != bytes(c.wire)


def test_bit_flips_and_drops_cost_exactly_the_damaged_frames() -> None:
    rig = Rig("bitflip=3e-4,drop=2e-4")
    rig.run(4.0)
    rig.flush_clean()
    c = rig.router.counters
    assert c.frames_damaged > 20
    # some damaged frames may be replies the host retries; stream frames are never resent
    assert rig.host.decoder.stats.seq_lost == c.frames_damaged


def test_junk_bursts_cost_nothing() -> None:
    rig = Rig("junk=5")
    rig.run(3.0)
    assert rig.router.counters.junk_bursts > 5
    assert rig.host.decoder.stats.seq_lost == 0


def test_link_drop_loses_what_was_sent_meanwhile_and_the_host_reconnects() -> None:
    rig = Rig("linkdrop=0.5@2")
    rig.run(4.0)
    c = rig.router.counters
    assert c.link_drops == 1 and c.frames_lost_link >= 45
    assert rig.host.state.value == "streaming"


def test_stall_delays_but_loses_nothing() -> None:
    rig = Rig("stall=0.3@2")
    rig.run(3.0)
    assert rig.router.counters.stalls == 1 and rig.host.decoder.stats.seq_lost == 0


def test_reboot_is_seen_by_the_host_which_restarts_the_stream() -> None:
    rig = Rig("reboot@2")
    rig.run(4.0)
    assert rig.router.counters.reboots == 1
    assert any(isinstance(e, DeviceRebooted) for e in rig.events)
    assert rig.host.state.value == "streaming"
    assert rig.frames(RawFrame)[-1].frame.time_us < 2_100_000  # the device clock restarted


def test_dropout_announces_and_empties_the_slot() -> None:
    rig = Rig("dropout=5:1.5-2.5")
    rig.run(3.5)
    ev = [(m.sensor, m.event) for m in rig.sent(SensorEvent)]  # type: ignore[attr-defined]
    assert ev == [(5, SensorEventKind.LOST), (5, SensorEventKind.CONNECTED)]
    missing = sum(1 for f in rig.frames(RawFrame) if not f.frame.message.to_slots()[2][5])
    assert missing == rig.router.counters.dropout_samples == 100


def test_radio_loss_is_counted_per_sensor() -> None:
    rig = Rig("loss=0.05")
    rig.run(3.0)
    missing = np.zeros(17, int)
    for f in rig.frames(RawFrame):
        missing += ~f.frame.message.to_slots()[2]
    np.testing.assert_array_equal(missing, rig.router.counters.per_sensor_missing)
    assert 0.03 < missing.sum() / (17 * len(rig.frames(RawFrame))) < 0.07
    statuses = rig.sent(Status)
    assert statuses and sum(s.radio_lost for s in statuses[-1].sensors) > 0  # type: ignore[attr-defined]


def test_magnet_flags_and_bends_the_field() -> None:
    rig = Rig("magnet=2:1.5-2.5")
    rig.run(3.0)
    flagged = [f for f in rig.frames(RawFrame)
               if f.frame.message.to_slots()[1][2] & SensorStatusBits.MAG_DISTURBED]
    assert len(flagged) == rig.router.counters.magnet_samples == 100
    calm = Rig()
    calm.run(3.0)
    lsb = rig.router.session.info.mag_lsb_ut
    with_magnet = flagged[50].frame
    without = next(f.frame for f in calm.frames(RawFrame) if f.frame.seq == with_magnet.seq)
    d = (with_magnet.message.to_slots()[0][2, 6:9].astype(float) -
         without.message.to_slots()[0][2, 6:9]) * lsb
    assert 70 < np.linalg.norm(d) < 100  # the magnet's ~85 µT, seen from the sensor


def test_drift_shows_in_the_device_clock() -> None:
    rig = Rig("drift=500")
    rig.run(12.0)  # the host fits a drift once its oldest and newest exchanges are 6 s apart
    raw = rig.frames(RawFrame)
    span_dev = raw[-1].device_time_us - raw[0].device_time_us
    assert len(raw) - 1 == pytest.approx(span_dev / 10_000, abs=1)
    synced = [e for e in rig.events if isinstance(e, TimeSynced)]
    assert synced and abs(synced[-1].estimate.drift * 1e6 - 500) < 20


def test_on_device_fusion_matches_the_fixed_twin_bit_for_bit() -> None:
    rig = Rig(mode=OutputMode.BOTH)
    rig.run(2.0)
    raws = rig.frames(RawFrame)
    oris = rig.frames(OrientationFrame)
    assert len(raws) == len(oris) > 150
    info = rig.router.session.info
    twin = EkfFixed(17, scales=SensorScales(info.acc_lsb_g, info.gyr_lsb_dps, info.mag_lsb_ut))
    for r, o in zip(raws, oris, strict=True):
        s, _, present = r.frame.message.to_slots()
        c = np.where(present[:, None], s, 0).astype(np.int64)
        q = twin.step(c[:, 3:6], c[:, 0:3], c[:, 6:9], 10_000)
        np.testing.assert_array_equal(o.frame.message.entries["quat"], q)


def test_a_magnetometer_calibration_mid_stream_starts_that_filters_heading_again() -> None:
    """SET_MAG_CALIBRATION while the router fuses: its filter forgets that sensor's field
    reference and opens its heading (EkfFixed.relearn_field), as the firmware does; the
    orientation frames are the twin's with the relearn at the sample the calibration took
    effect, and no twin without it gives them."""
    rig = Rig(mode=OutputMode.BOTH)
    rig.run(1.0)
    asked = len(rig.frames(RawFrame))
    rig.host.request(SetMagCalibration(3, (1.0, 2.0, 3.0), (1, 0, 0, 0, 1, 0, 0, 0, 1)), rig.t)
    rig.run(1.0)
    raws, oris = rig.frames(RawFrame), rig.frames(OrientationFrame)
    assert len(raws) == len(oris) > asked + 90
    info = rig.router.session.info

    def replay(at: int, relearn: bool) -> bool:
        twin = EkfFixed(17, scales=SensorScales(info.acc_lsb_g, info.gyr_lsb_dps,
                                                info.mag_lsb_ut))
        for k, (r, o) in enumerate(zip(raws, oris, strict=True)):
            if k == at:
                twin.state.mag_calibrated[3] = True
                if relearn:
                    twin.relearn_field([3])
            s, _, present = r.frame.message.to_slots()
            c = np.where(present[:, None], s, 0).astype(np.int64)
            if not np.array_equal(o.frame.message.entries["quat"],
                                  twin.step(c[:, 3:6], c[:, 0:3], c[:, 6:9], 10_000)):
                return False
        return True

    candidates = range(asked, asked + 20)  # the request's round trip: a few samples
    assert [at for at in candidates if replay(at, True)]
    assert not [at for at in candidates if replay(at, False)]


def test_truth_is_recorded_for_every_sample(tmp_path) -> None:  # type: ignore[no-untyped-def]
    rig = Rig(truth=True)
    rig.run(2.0)
    n = rig.router.save_truth(tmp_path / "truth.npz")
    with np.load(tmp_path / "truth.npz") as z:
        assert z["q_sensor"].shape == (n, 17, 4) and z["q_segment"].shape == (n, 23, 4)
        assert z["root_m"].shape == (n, 3) and z["saturated"].shape == (n, 17)
        seqs = set(z["seq"].tolist())
        # the root is the clip's: ground truth the host's root translation can be scored on
        clip = rig.router.suit.clip
        k = np.arange(n)
        np.testing.assert_allclose(z["root_m"], [clip.frame(int(i))[1] for i in k])
    got = {f.frame.seq for f in rig.frames(RawFrame)}
    assert got <= seqs and len(got) == n


@pytest.mark.parametrize(("spec", "message"), [("bitflip=2", "probability"),
                                               ("stall=3", "SECONDS@TIME"),
                                               ("dropout=40:1-2", "sensor must be 0..16"),
                                               ("magnet=1:5-2", "ends before it starts"),
                                               ("wobble=1", "unknown fault 'wobble'"),
                                               ("junk=-1", "must not be negative")])
def test_bad_fault_specs(spec: str, message: str) -> None:
    with pytest.raises(FaultError, match=message):
        FaultPlan.parse(spec)


def test_nacks_are_counted_by_code() -> None:
    rig = Rig(stream=False)
    rig.run(0.3)
    rig.host.request(SetRate(7), rig.t)
    rig.run(0.3)
    assert Counter(rig.router.session.nacks_sent)[int(NackCode.BAD_PARAMETER)] == 1
    assert any(isinstance(e, RequestFailed) and isinstance(e.request, SetRate)
               for e in rig.events)
    # a NACK ends the request as a failure, never as a reply
    assert not any(isinstance(e, ReplyReceived) and isinstance(e.request, SetRate)
                   for e in rig.events)


def test_jitter_wanders_the_sample_instants() -> None:
    rig = Rig("jitter=300")
    rig.run(3.0)
    d = np.diff([f.frame.time_us for f in rig.frames(RawFrame)])
    assert 250 < np.std(d) < 600  # the difference of two instants: √2 × 300 µs
    assert abs(np.mean(d) - 10_000) < 50


def test_a_scenario_file_reads_like_the_flags(tmp_path) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "scenario.txt"
    f.write_text("# a bad day at the studio\nbitflip=1e-4\nlinkdrop=1@3  # someone trips\n"
                 "reboot@6\ndropout=4:1-2\n")
    plan = FaultPlan.parse(f"@{f}")
    assert plan == FaultPlan.parse("bitflip=1e-4,linkdrop=1@3,reboot@6,dropout=4:1-2")
    assert plan.link_drops[0].end_s == 4.0 and plan.reboots == (6.0,)
    with pytest.raises(FaultError, match="cannot read the scenario file"):
        FaultPlan.parse(f"@{tmp_path / 'missing.txt'}")


def test_site_sets_the_field() -> None:
    from suitlink.emulator.sensors import SensorErrors, Site

    router = Router(motion, RouterConfig(site=Site(30.0, -40.0), errors=SensorErrors.ideal()))
    s = router.suit.sample(0)
    mag = s.counts[:, 6:9] * router.session.info.mag_lsb_ut
    np.testing.assert_allclose(np.linalg.norm(mag, axis=1), 30.0, atol=0.2)
