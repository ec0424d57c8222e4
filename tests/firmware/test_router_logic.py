"""The router firmware's C logic (firmware/src), built for this machine and driven with a
simulated clock: the same answers as protocol/device_session.py for any bytes a host may send,
and the streaming, calibrations, faults and recoveries a router owes its host — all checked by
our own decoder only where the spec defines what it must read.

The same C runs on the Cortex-M3 under QEMU in test_qemu.py; here it runs natively, so
hypothesis can try thousands of inputs in seconds."""

from __future__ import annotations

import dataclasses
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from suitlink.emulator.motion import build_script
from suitlink.emulator.router import default_device_info
from suitlink.emulator.sensors import Suit
from suitlink.fusion.ekf_fixed import EkfFixed
from suitlink.fusion.vectors import load_vectors
from suitlink.native import core
from suitlink.protocol import Decoder, encode
from suitlink.protocol.catalogue import (
    MESSAGES,
    Calibrate,
    CalibrationResult,
    Direction,
    GetStatus,
    Heartbeat,
    Hello,
    Log,
    OrientationFrame,
    RawFrame,
    SensorEvent,
    SensorStatus,
    SetMagCalibration,
    SetOutputMode,
    SetRate,
    StartStream,
    Status,
)
from suitlink.protocol.codec import encode_raw
from suitlink.protocol.device_session import DeviceSession, StatusRequested
from support.vectors import calibrated_magnetometers

if shutil.which("cc") is None and shutil.which("gcc") is None:
    pytest.skip("no C compiler to build the router logic for this machine",
                allow_module_level=True)

from suitlink.firmware.host import HostRouter, build_host_library

N = 17
LIB = build_host_library()
SAMPLES = struct.Struct("<BBBBII")
ENTRY = np.dtype([("link", "u1"), ("status", "u1"), ("counts", "<i2", (9,))])


def router(**kw: int) -> HostRouter:
    return HostRouter(library=LIB, **kw)


def firmware_info():  # type: ignore[no-untyped-def]
    return dataclasses.replace(default_device_info(100), fw_major=1, fw_minor=0, fw_patch=0)


def frames(data: bytes) -> list:  # type: ignore[type-arg]
    return Decoder(keep_unknown=True, keep_invalid=True).feed(data)


def epoch_of(r: HostRouter) -> int:
    cfg = [p for p in r.radio_output() if p[0] == 0x81]
    assert cfg, "the router reported no configuration"
    return cfg[-1][1]


def samples(epoch: int, index: int, counts: np.ndarray, link: np.ndarray | None = None,
            status: np.ndarray | None = None, dt_us: int = 0, no_mag: bool = False) -> bytes:
    e = np.zeros(N, ENTRY)
    e["link"] = 0 if link is None else link
    e["status"] = 0 if status is None else status
    e["counts"] = counts
    return SAMPLES.pack(1, epoch, 1 if no_mag else 0, N, index, dt_us) + e.tobytes()


class Bench:
    """A host and a radio around one HostRouter, on a clock in µs."""

    def __init__(self, r: HostRouter, rate: int = 100) -> None:
        self.r, self.t, self.rate = r, 0, rate
        self.epoch = epoch_of(r)
        self.seq = 0
        # no sequence tracking: a held-back reply must be seen, not dropped as a duplicate
        self.decoder = Decoder(keep_unknown=True, keep_invalid=True, track_sequence=False)
        self.index = 0
        self.last_heartbeat = 0
        self.taken: list[bytes] = []

    def ask(self, msg: object) -> list:  # type: ignore[type-arg]
        self.r.receive(encode(msg, seq=self.seq), self.t)  # type: ignore[arg-type]
        self.seq += 1
        return self.pump()

    def pump(self) -> list:  # type: ignore[type-arg]
        out = self.r.output(self.t)
        for p in self.r.radio_output():
            if p[0] == 0x81:
                self.epoch = p[1]
            elif p[0] == 0x82:
                self.taken.append(p)
        return self.decoder.feed(out)

    def run(self, periods: int, make, step_us: int = 1000, dt_us: int = 0,  # type: ignore[no-untyped-def]
            no_mag: bool = False) -> list:  # type: ignore[type-arg]
        """Feed ``make(index)`` -> (counts, link, status) ahead of the scheduler for about
        ``periods`` periods, advancing the clock by ``step_us``; ``dt_us`` and ``no_mag`` go in
        every SAMPLES packet (the sensors' own period, no magnetometer reading)."""
        got = []
        end = self.t + periods * 1_000_000 // self.rate
        while self.t < end:
            while self.index - len(self.taken) < 4:
                counts, link, status = make(self.index)
                self.r.radio(samples(self.epoch, self.index, counts, link, status, dt_us,
                                     no_mag), self.t)
                self.index += 1
            if self.t - self.last_heartbeat >= 500_000:  # a host keeps the session alive
                self.last_heartbeat = self.t
                got += self.ask(Heartbeat())
            self.r.advance(self.t)
            got += self.pump()
            self.t += step_us
        return got


def streaming_bench(rate: int = 100, mode: int = 1) -> Bench:
    b = Bench(router(rate_hz=rate, output_mode=mode), rate)
    b.ask(Hello(0x10))
    b.ask(StartStream())
    return b


# -- the session: the same answers as protocol/device_session.py ------------------------------

def _payloads() -> st.SearchStrategy[tuple[int, bytes]]:
    def for_type(t: int) -> st.SearchStrategy[tuple[int, bytes]]:
        if t in MESSAGES and MESSAGES[t].DIRECTION is not Direction.DEVICE_TO_HOST:
            cls = MESSAGES[t]
            from suitlink.protocol.payload import fixed_size
            size = fixed_size(cls) or 0
            return st.tuples(st.just(t), st.one_of(
                st.binary(min_size=size, max_size=size),
                st.binary(max_size=size + 3)))
        return st.tuples(st.just(t), st.binary(max_size=24))
    common = [m.TYPE for m in MESSAGES.values() if m.DIRECTION is not Direction.DEVICE_TO_HOST]
    return st.one_of(st.sampled_from([int(t) for t in common]).flatmap(for_type),
                     st.integers(0, 255).flatmap(for_type))


def _good(t: int, a: int, b: int, c: int) -> bytes:
    """A request of type t whose fields are each picked (by a, b, c) among valid values and
    values just out of range, independently."""
    def pick(options: tuple, i: int):  # type: ignore[no-untyped-def,type-arg]
        return options[i % len(options)]
    mag = (0.0, 6000.0, float("nan"), -4999.0)
    soft = (1.0, 11.0, -0.5)
    return {0x01: struct.pack("<BI", pick((0x10, 0x11, 0x20, 0x00), a), b),
            0x04: struct.pack("<H", pick((60, 100, 240, 7, 0, 2001, 1000), a)),
            0x05: struct.pack("<BHH", pick((16, 4, 3, 0), a), pick((2000, 250, 300, 0), b),
                              pick((4900, 1000, 0), c)),
            0x06: bytes([pick((0, 1, 2, 3, 4), a)]),
            0x07: struct.pack("<BIH", pick((0, 1, 2, 3), a),
                              pick((1, 0, 1 << 17, 1 << 20, (1 << 17) - 1), b),
                              pick((1000, 99, 100, 65535), c)),
            0x08: struct.pack("<B12f", pick((0, 16, 31, 40), a), *([pick(mag, b)] * 3),
                              *([1.0, 0, 0, 0, 1.0, 0, 0, 0, pick(soft, c)])),
            0x09: struct.pack("<Q", a * 1_000_003 + b)}.get(t, b"")


host_frame = st.one_of(
    st.tuples(_payloads(), st.integers(0, 255), st.sampled_from([0, 1, 2, 3]),
              st.sampled_from([0x10, 0x10, 0x11, 0x20])).map(
        lambda a: ("frame", a[0][0], a[0][1], a[1], a[2], a[3])),
    st.tuples(st.sampled_from([1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]), st.integers(0, 11),
              st.integers(0, 11), st.integers(0, 11)).map(
        lambda a: ("frame", a[0], _good(*a), 1, 0, 0x10)),
    st.binary(min_size=1, max_size=40).map(lambda b: ("junk", b)),
)


def _python_status(now_us: int) -> Status:
    return Status(now_us // 1000 & 0xFFFFFFFF, 0,
                  tuple(SensorStatus(i, 255, 0, 0, 0) for i in range(N)))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(host_frame, max_size=40), st.integers(0, 65535))
def test_every_request_is_answered_as_the_python_session_answers(items, seq0) -> None:  # type: ignore[no-untyped-def]
    fw = router()
    py = DeviceSession(firmware_info())
    now = 1000
    seq = seq0
    for item in items:
        now += 997
        if item[0] == "junk":
            data = b"\x00" + item[1].replace(b"\x00", b"\x01") + b"\x00"
        else:
            _, t, payload, seq_step, flags, version = item
            seq = (seq + seq_step % 3) & 0xFFFF  # repeats (duplicates) and gaps
            data = encode_raw(payload, t, seq=seq, time_us=now, flags=flags, version=version)
        fw.receive(data, now)
        for ev in py.receive_data(data, now):
            if isinstance(ev, StatusRequested):
                py.send(_python_status(now), now, ref_seq=ev.ref_seq)
    want = [(f.msg_type, f.flags, f.seq, f.ref_seq, f.time_us, encode(f.message, seq=0))
            for f in frames(py.data_to_send())]
    got = [(f.msg_type, f.flags, f.seq, f.ref_seq, f.time_us, encode(f.message, seq=0))
           for f in frames(fw.output(now))]
    assert got == want


def test_a_device_to_host_type_sent_to_the_device_is_unknown_however_long() -> None:
    # the spec's rule for any such type, also with a payload that would not decode
    for payload in (b"", b"\x01", b"\x01\x02\x03"):
        fw = router()
        fw.receive(encode_raw(payload, 0x81, seq=5), 10)
        (f,) = frames(fw.output(10))
        assert (f.message.req_type, f.message.code, f.ref_seq) == (0x81, 1, 5)


# -- streaming -------------------------------------------------------------------------------

def _still(index: int) -> tuple[np.ndarray, None, None]:
    c = np.zeros((N, 9), np.int16)
    c[:, 2] = 2048  # 1 g on z at ±16 g
    c[:, 3:6] = index % 7
    c[:, 6:9] = (100, 0, -200)
    return c, None, None


def test_raw_frames_carry_the_radio_samples_at_the_periods() -> None:
    b = streaming_bench(rate=240)
    got = b.run(240 * 2, _still)
    raw = [f for f in got if isinstance(f.message, RawFrame)]
    assert len(raw) >= 470
    t = np.array([f.time_us for f in raw], np.int64)
    # period k starts at t0 + floor(k * 1e6 / 240): intervals of 4166 or 4167 µs, never drifting
    assert set(np.diff(t).tolist()) <= {4166, 4167}
    assert abs((t[-1] - t[0]) - (len(t) - 1) * 1e6 / 240) < 1
    first = raw[0].message.to_slots()
    assert first[0].shape[0] == N
    seqs = [f.seq for f in got]
    assert np.all(np.diff(seqs) == 1)  # one counter over every frame sent
    # every sample taken is reported to the radio with the frame's time and sequence number
    taken = [struct.unpack("<BBBBIIH", p) for p in b.taken]
    sent = [(t_us, s) for _, _, flags, _, _, t_us, s in taken if flags & 1]
    assert sent[:len(raw)] == [(f.time_us, f.seq) for f in raw]
    assert any(isinstance(f.message, Status) for f in got)


def test_a_period_without_a_sample_repeats_the_last_one_marked_stale() -> None:
    b = streaming_bench()
    b.run(20, _still)
    queued = b.index - len(b.taken)
    got = []
    for _ in range(100):  # the radio goes quiet for ten periods
        b.r.advance(b.t)
        got += [f.message for f in b.pump() if isinstance(f.message, RawFrame)]
        b.t += 1000
    stale = [bool(np.all(m.entries["status"] & 0x02)) for m in got]
    assert len(got) >= 10 and stale == [False] * queued + [True] * (len(got) - queued)
    last = got[queued - 1].to_slots()[0]
    for m in got[queued:]:
        np.testing.assert_array_equal(m.to_slots()[0], last)  # the last sample, repeated
    assert b.r.counters()["stale_periods"] == len(got) - queued


def test_a_dropout_is_reported_as_sensor_events_and_loss_counts_in_status() -> None:
    b = streaming_bench()

    def make(i: int):  # type: ignore[no-untyped-def]
        c, _, _ = _still(i)
        link = np.zeros(N, np.uint8)
        if 30 <= i < 60:
            link[5] = 2  # sensor 5 left the radio network
        if i % 10 == 0:
            link[9] = 1  # sensor 9 lost one packet in ten
        return c, link, None
    got = b.run(150, make)
    events = [(f.message.sensor, f.message.event) for f in got
              if isinstance(f.message, SensorEvent)]
    assert events == [(5, 2), (5, 1)]
    raw = [f.message for f in got if isinstance(f.message, RawFrame)]
    assert not any(m.mask >> 5 & 1 for m in raw[31:59])
    assert not raw[10].mask >> 9 & 1 and raw[11].mask >> 9 & 1
    status = [f.message for f in got if isinstance(f.message, Status)][-1]
    lost9 = next(s.radio_lost for s in status.sensors if s.sensor == 9)
    assert lost9 >= 9


def test_a_router_that_fell_behind_skips_the_periods_and_says_so() -> None:
    b = streaming_bench()
    b.run(20, _still)
    b.t += 30_000  # 3 periods late: it catches up, period by period
    b.r.advance(b.t)
    assert 3 <= sum(isinstance(f.message, RawFrame) for f in b.pump()) <= 4
    b.t += 500_000  # 50 periods late: no burst of stale frames; skipped, counted, said
    b.r.advance(b.t)
    got = b.pump()
    assert sum(isinstance(f.message, RawFrame) for f in got) <= 1
    assert any(isinstance(f.message, Log) and "fell behind" in f.message.text for f in got)
    assert b.r.counters()["overruns"] >= 49
    got = b.run(30, _still)
    t = [f.time_us for f in got if isinstance(f.message, RawFrame)]
    assert len(t) >= 28 and set(np.diff(t).tolist()) == {10_000}  # on the period grid again


def test_a_silent_host_stops_the_stream_after_five_seconds() -> None:
    b = streaming_bench()
    b.last_heartbeat = 1 << 60  # this host says nothing more
    got = b.run(100 * 6, _still, step_us=5000)
    raw_t = [f.time_us for f in got if isinstance(f.message, RawFrame)]
    assert 4.9e6 < raw_t[-1] - raw_t[0] < 5.1e6


# -- the on-device filter, bit for bit -------------------------------------------------------

def _suit_counts(n: int) -> np.ndarray:
    suit = Suit(build_script("walk:10", 100.0), seed=4)
    return np.stack([suit.sample(k).counts for k in range(n)])


@pytest.mark.parametrize("native", [False, True])
def test_orientation_frames_are_the_fixed_filter_bit_for_bit(native: bool) -> None:
    if native and core is None:
        pytest.skip("the C core is not built here")
    counts = _suit_counts(300)
    b = streaming_bench(mode=3)  # RAW then ORIENTATION each period
    got = b.run(300, lambda i: (counts[i], None, None) if i < len(counts) else _still(i))
    raw = [f.message for f in got if isinstance(f.message, RawFrame)]
    ori = [f.message for f in got if isinstance(f.message, OrientationFrame)]
    assert len(raw) == len(ori) >= 290
    twin = EkfFixed(N, native=native)
    for k, (rm, om) in enumerate(zip(raw, ori, strict=True)):
        assert rm.mask == om.mask == (1 << N) - 1
        c = rm.to_slots()[0].astype(np.int16)
        np.testing.assert_array_equal(c, counts[k])
        q = twin.step(c[:, 3:6], c[:, 0:3], c[:, 6:9], 10_000)
        np.testing.assert_array_equal(om.entries["quat"], q, err_msg=f"period {k}")


def test_a_magnetometer_calibration_mid_stream_starts_that_filters_heading_again() -> None:
    """SET_MAG_CALIBRATION while streaming orientations: the firmware's filter forgets that
    sensor's field reference and opens its heading (sl_fixed_relearn), bit for bit as the
    Python twin's relearn_field does, and the orientation frames stay the twin's; without the
    relearn the two part (the twin is run both ways)."""
    counts = _suit_counts(320)
    b = streaming_bench(mode=3)
    make = lambda i: (counts[i], None, None) if i < len(counts) else _still(i)  # noqa: E731
    first = b.run(150, make)
    b.ask(SetMagCalibration(2, (3.0, -2.0, 1.0), (1, 0, 0, 0, 1, 0, 0, 0, 1)))
    second = b.run(150, make)
    assert b.r.mag_calibrated()[2]

    def frames(got: list) -> list:  # type: ignore[type-arg]
        raw = [f.message for f in got if isinstance(f.message, RawFrame)]
        ori = [f.message for f in got if isinstance(f.message, OrientationFrame)]
        assert len(raw) == len(ori) >= 140
        return list(zip(raw, ori, strict=True))

    before, after = frames(first), frames(second)
    parted = []
    for relearn in (True, False):
        twin = EkfFixed(N, native=False)
        differs = 0
        for k, (rm, om) in enumerate(before + after):
            if k == len(before):
                twin.state.mag_calibrated[2] = True
                if relearn:
                    twin.relearn_field([2])
            c = rm.to_slots()[0].astype(np.int16)
            q = twin.step(c[:, 3:6], c[:, 0:3], c[:, 6:9], 10_000)
            differs += not np.array_equal(om.entries["quat"], q)
        parted.append(differs)
    assert parted[0] == 0 and parted[1] > 0, parted


def test_the_shipped_filter_vectors_through_the_router() -> None:
    vectors = load_vectors()
    for sc in vectors["scenarios"]:
        n = sc["sensors"]
        b = streaming_bench(mode=2)
        steps = sc["steps"]
        present = np.zeros(N, np.uint8)
        present[n:] = 1  # slots the scenario does not use: lost, zero counts
        stores, shift = calibrated_magnetometers(sc)
        for msg in stores:
            b.ask(msg)

        def make(i: int, steps=steps, n=n, present=present, shift=shift):  # type: ignore[no-untyped-def]
            c = np.zeros((N, 9), np.int16)
            if i < len(steps):
                s = steps[i]["in"]
                c[:n, 0:3] = s["acc"]
                c[:n, 3:6] = s["gyr"]
                if s["mag"] is not None:
                    c[:n, 6:9] = np.asarray(s["mag"]) + shift
            return c, present, None
        mags = [s["in"]["mag"] is not None for s in steps]
        assert len(set(mags)) == 1
        # the scenario's period and magnetometer presence travel in the SAMPLES packet
        got = b.run(len(steps) + 10, make, dt_us=sc["dt_us"], no_mag=not mags[0])
        ori = [f.message for f in got if isinstance(f.message, OrientationFrame)]
        assert len(ori) >= len(steps), sc["name"]
        for k, step in enumerate(steps):
            np.testing.assert_array_equal(ori[k].entries["quat"][:n],
                                          np.reshape(step["out"]["q"], (n, 4)),
                                          err_msg=f"{sc['name']} step {k}")


# -- calibrations ----------------------------------------------------------------------------

def _calibrate(b: Bench, kind: int, make, seconds: float = 2.0) -> CalibrationResult:  # type: ignore[no-untyped-def]
    got = b.ask(Calibrate(kind, (1 << N) - 1, int(seconds * 1000)))
    got += b.run(int(seconds * 100) + 20, make)
    (res,) = [f.message for f in got if isinstance(f.message, CalibrationResult)]
    return res


def test_gyro_bias_is_learned_at_rest_and_refused_in_motion() -> None:
    b = streaming_bench()
    rng = np.random.default_rng(1)
    offset = rng.integers(-200, 200, (N, 3))

    def still(i: int):  # type: ignore[no-untyped-def]
        c, _, _ = _still(i)
        c[:, 3:6] = offset + rng.integers(-3, 4, (N, 3))
        if i >= 150:  # sensor 3 starts turning half way: its data no longer says rest
            c[3, 3] += 40 * (i - 150)
        return c, None, None
    res = _calibrate(b, 1, still)
    assert res.failed_mask == 1 << 3 and res.ok_mask == ((1 << N) - 1) & ~(1 << 3)
    raw = [f.message for f in b.run(50, still) if isinstance(f.message, RawFrame)]
    g = np.stack([m.to_slots()[0][:, 3:6] for m in raw]).astype(float).mean(axis=0)
    ok = [i for i in range(N) if i != 3]
    assert np.abs(g[ok]).max() < 1.0  # the bias is gone from what streams


def _sphere(i: int, centre: np.ndarray, radius: float, spread: bool = True):  # type: ignore[no-untyped-def]
    c, _, _ = _still(i)
    a = i * 0.137
    z = np.cos(i * 0.011) if spread else 0.95 + 0.05 * np.cos(i * 0.011)
    d = np.array([np.sqrt(1 - z * z) * np.cos(a), np.sqrt(1 - z * z) * np.sin(a), z])
    c[:, 6:9] = np.round(centre + radius * d)
    return c, None, None


def test_the_magnetometer_routine_finds_the_hard_iron_and_refuses_too_few_directions() -> None:
    centre = np.array([40.0, -25.0, 13.0]) / (4900 / 32768)  # µT as counts
    radius = 49.0 / (4900 / 32768)
    b = streaming_bench()
    res = _calibrate(b, 2, lambda i: _sphere(i, centre, radius), seconds=6.0)
    assert res.ok_mask == (1 << N) - 1 and res.quality < 0.01
    raw = [f.message for f in b.run(100, lambda i: _sphere(i, centre, radius))
           if isinstance(f.message, RawFrame)]
    m = np.stack([x.to_slots()[0][:, 6:9] for x in raw]).astype(float)
    r = np.linalg.norm(m, axis=2)
    assert np.abs(r - radius).max() < 3  # centred: every reading now lies on the sphere
    b = streaming_bench()
    res = _calibrate(b, 2, lambda i: _sphere(i, centre, radius, spread=False), seconds=6.0)
    assert res.failed_mask == (1 << N) - 1 and res.ok_mask == 0


def test_a_stored_magnetometer_calibration_applies_to_the_stream() -> None:
    b = Bench(router())
    b.ask(Hello(0x10))
    b.ask(SetMagCalibration(2, (14.95361328125, 0.0, 0.0), (1, 0, 0, 0, 2, 0, 0, 0, 1)))
    b.ask(StartStream())
    raw = [f.message for f in b.run(20, _still) if isinstance(f.message, RawFrame)]
    m = raw[-1].to_slots()[0][:, 6:9]
    assert m[2].tolist() == [0, 0, -200] and m[1].tolist() == [100, 0, -200]
    assert b.r.mag_calibrated()[2] and not b.r.mag_calibrated()[1]
    b.ask(SetMagCalibration(2, (0.0, 0.0, 0.0), (1, 0, 0, 0, 1, 0, 0, 0, 1)))  # cleared
    assert not b.r.mag_calibrated()[2]


# -- faults the router must survive ----------------------------------------------------------

def test_a_host_that_stops_reading_costs_frames_not_the_router() -> None:
    b = streaming_bench()
    got = b.run(30, _still)
    # the host stops reading: the ring fills, frames are dropped and counted; after a second
    # without a byte leaving, the router resets the UART and says why
    t_end = b.t + 2_000_000
    while b.t < t_end:
        while b.index - len(b.taken) < 4:
            b.r.radio(samples(b.epoch, b.index, *_still(b.index)), b.t)
            b.index += 1
        b.r.advance(b.t)
        for p in b.r.radio_output():
            if p[0] == 0x82:
                b.taken.append(p)
        b.t += 1000
    assert b.r.take_link_reset() and not b.r.take_link_reset()
    c = b.r.counters()
    assert c["link_resets"] == 1 and c["tx_dropped"] > 0
    got = b.pump() + b.run(150, _still)
    logs = [f.message for f in got if isinstance(f.message, Log)]
    assert any("stalled" in x.text for x in logs)
    status = [f.message for f in got if isinstance(f.message, Status)]
    assert status and status[-1].tx_dropped == c["tx_dropped"]
    assert sum(isinstance(f.message, RawFrame) for f in got) > 100  # streaming again


def _control(bits: int, rate: int = 100, mode: int = 1, clock: int = 0) -> bytes:
    return struct.pack("<BBIIHB", 3, bits, 0x7777, clock, rate, mode)


@pytest.mark.parametrize(("bits", "what"), [(0x01, "bad_crc"), (0x02, "skip_seq"),
                                             (0x08, "late_reply"), (0x10, "rate_off")])
def test_each_misbehaviour_does_what_it_says(bits: int, what: str) -> None:
    r = router()
    r.radio(_control(bits), 0)
    b = Bench(r)
    decoder = b.decoder
    hello = b.ask(Hello(0x10))
    got = hello + b.ask(StartStream()) + b.run(200, _still)
    raw = [f for f in got if isinstance(f.message, RawFrame)]
    if what == "bad_crc":
        bad = decoder.stats.crc_errors  # every 25th stream frame
        assert bad >= 7 and bad == (len(raw) + bad) // 25
    elif what == "skip_seq":
        gaps = np.diff([f.seq for f in got]) != 1  # every 50th stream frame skips a number
        assert gaps.sum() == len(raw) // 50 >= 3
    elif what == "late_reply":
        assert not hello  # held back ...
        assert any(f.msg_type == 0x80 for f in got)  # ... and sent 300 ms later
    else:
        d = np.diff([f.time_us for f in raw])
        assert abs(np.median(d) - 10_500) <= 1
    assert r.counters()["radio_bad"] == 0


def test_bad_radio_packets_are_counted_and_change_nothing() -> None:
    b = streaming_bench()
    for pkt in (b"", b"\x01", b"\x01" + bytes(20), b"\x02\x11", b"\x03\x00", b"\x55" * 400):
        b.r.radio(pkt, b.t)
    got = b.run(20, _still)
    assert sum(isinstance(f.message, RawFrame) for f in got) >= 19
    assert b.r.counters()["radio_bad"] == 5  # the empty one is no packet at all


def test_the_power_up_settings_come_from_the_bench_only_before_a_session() -> None:
    r = router()
    r.radio(_control(0, rate=240, mode=3, clock=4_000_000), 0)
    b = Bench(r)
    (info,) = [f.message for f in b.ask(Hello(0x10))]
    assert (info.rate_hz, info.output_mode, info.serial) == (240, 3, 0x7777)
    r.radio(_control(0, rate=60, mode=1), b.t)
    b.ask(GetStatus())
    (info,) = [f.message for f in b.ask(Hello(0x10))]
    assert info.rate_hz == 240  # a session is open: the bench no longer decides
    b.ask(SetRate(60))
    b.ask(SetOutputMode(1))
    (info,) = [f.message for f in b.ask(Hello(0x10))]
    assert (info.rate_hz, info.output_mode) == (60, 1)


# -- under the sanitizers ------------------------------------------------------------------

FUZZ = Path(__file__).resolve().parents[2] / "firmware" / "tests" / "fuzz_router.c"


# -O0: a third of -O1's build time, and nothing optimised out of the sanitizers' sight
_SANITIZE = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O0", "-g",
             "-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-DSL_FIXED_STATE_INT32"]


def _compile(cc: str, source: Path, out: Path) -> Path:
    """One source to an object under the sanitizers (skips where the compiler has no runtime
    for them)."""
    from suitlink.firmware import NATIVE_DIR, SOURCE_DIR

    cmd = [cc, *_SANITIZE, f"-I{SOURCE_DIR / 'include'}", f"-I{SOURCE_DIR / 'src'}",
           f"-I{NATIVE_DIR / 'include'}", f"-I{NATIVE_DIR / 'src'}", "-c", str(source),
           "-o", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    if run.returncode != 0 and ("asan" in run.stderr.lower() or "ubsan" in run.stderr.lower()):
        pytest.skip(f"this compiler has no sanitizer runtime: {run.stderr.strip()[:200]}")
    assert run.returncode == 0, run.stderr
    return out


@pytest.fixture(scope="module")
def sanitized_objects(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The router harness's sources compiled once for the module's tests: the harness, the
    request handler and the native core, and the router itself."""
    from suitlink.firmware import NATIVE_DIR, SOURCE_DIR
    from suitlink.firmware.host import CORE

    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None
    out = tmp_path_factory.mktemp("sanitized")
    sources = [FUZZ, SOURCE_DIR / "src" / "router.c", SOURCE_DIR / "src" / "requests.c",
               *[NATIVE_DIR / "src" / f"{m}.c" for m in CORE]]
    return {src.name: _compile(cc, src, out / f"{src.stem}.o") for src in sources}


def _fuzz_build(objects: dict[str, Path], tmp_path: Path, router_c: Path | None = None) -> Path:
    """The harness linked under the sanitizers, with ``router_c`` in place of the router."""
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc is not None
    parts = dict(objects)
    if router_c is not None:
        parts["router.c"] = _compile(cc, router_c, tmp_path / "router.o")
    exe = tmp_path / "fuzz_router"
    run = subprocess.run([cc, "-fsanitize=address,undefined", *map(str, parts.values()), "-o",
                          str(exe)], capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 0, run.stderr
    return exe


@pytest.mark.xdist_group("sanitized-router")  # one build of the objects, on one worker
def test_the_router_is_clean_under_the_sanitizers_whatever_it_is_fed(  # type: ignore[no-untyped-def]
        sanitized_objects, tmp_path) -> None:
    exe = _fuzz_build(sanitized_objects, tmp_path)
    env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=1", "UBSAN_OPTIONS": "print_stacktrace=1"}
    for seed in (1, 2):
        run = subprocess.run([str(exe), "150", str(seed)], capture_output=True, text=True,
                             timeout=300, env=env, check=False)
        assert run.returncode == 0 and "runtime error" not in run.stderr, run.stderr[-3000:]
        assert run.stdout.strip() == "150 scripts"


@pytest.mark.xdist_group("sanitized-router")  # one build of the objects, on one worker
def test_the_router_harness_catches_an_overfull_queue(  # type: ignore[no-untyped-def]
        sanitized_objects, tmp_path) -> None:
    """The harness can fail: a queue of held replies that takes one more than it holds is
    caught."""
    from suitlink.firmware import SOURCE_DIR

    text = (SOURCE_DIR / "src" / "router.c").read_text(encoding="utf-8")
    bad = "if (r->held_n == FW_HELD ||"
    assert bad in text
    broken = tmp_path / "router.c"
    broken.write_text(text.replace(bad, "if (r->held_n == FW_HELD + 1u ||"), encoding="utf-8")
    exe = _fuzz_build(sanitized_objects, tmp_path, broken)
    run = subprocess.run([str(exe), "150", "1"], capture_output=True, text=True, timeout=300,
                         check=False)
    assert run.returncode != 0 and ("check failed" in run.stderr or "runtime error" in run.stderr)
