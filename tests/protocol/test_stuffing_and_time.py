"""COBS (C and reference agree), time unwrapping, clock sync, and whole-capture decoding."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from suitlink.protocol import CobsError, RawFrame, SetRate, decode_capture, encode
from suitlink.protocol.sequence import TimeUnwrapper
from suitlink.protocol.stuffing import (
    decode,
    decode_reference,
    encode_reference,
    max_encoded_size,
)
from suitlink.protocol.stuffing import encode as cobs_encode
from suitlink.protocol.timesync import ClockSync


@given(st.binary(max_size=1200))
def test_cobs_c_and_reference_agree_and_round_trip(data) -> None:
    enc = cobs_encode(data)
    assert enc == encode_reference(data)
    assert 0 not in enc and len(enc) <= max_encoded_size(len(data))
    assert decode(enc) == decode_reference(enc) == data


@pytest.mark.parametrize(
    ("data", "wire"),
    [
        (b"", b"\x01"),
        (b"\x00", b"\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
    ],
)
def test_cobs_known_vectors(data, wire) -> None:
    assert cobs_encode(data) == encode_reference(data) == wire


@pytest.mark.parametrize("bad", [b"\x05ab", b"\x03a\x00b", b"\x00"])
def test_cobs_errors_are_named(bad) -> None:
    with pytest.raises(CobsError):
        decode(bad)
    with pytest.raises(CobsError):
        decode_reference(bad)


def test_time_unwraps_across_the_32_bit_wrap_and_tolerates_late_frames() -> None:
    u = TimeUnwrapper()
    start = 2**32 - 3000
    raw = [(start + 1000 * i) & 0xFFFFFFFF for i in range(10)]
    got = [u.unwrap(t) for t in raw]
    assert got == [start + 1000 * i for i in range(10)]
    assert u.unwrap(raw[8]) == start + 8000  # a late frame maps back, reference unmoved
    assert u.unwrap((start + 10_000) & 0xFFFFFFFF) == start + 10_000


def test_clock_sync_recovers_offset_and_drift_despite_queueing_delay() -> None:
    rng = np.random.default_rng(3)
    offset_us, drift = 12_345_678.0, 40e-6  # device 40 ppm fast
    sync = ClockSync(window=64)
    est = None
    for k in range(120):
        t1 = 1e6 * k
        up = 200 + rng.exponential(2000)  # µs, asymmetric queueing on a busy link
        down = 200 + rng.exponential(2000)
        t2 = offset_us + (t1 + up) * (1 + drift)
        t3 = t2 + 50
        t4 = t1 + up + down + 50 / (1 + drift)
        est = sync.add(t1, t2, t3, t4)
    assert est is not None
    assert est.drift == pytest.approx(drift, abs=10e-6)
    host_now = 120e6
    truth = offset_us + host_now * (1 + drift)
    assert est.host_to_device_us(host_now) == pytest.approx(truth, abs=300)


def _exchange(rng: np.random.Generator, t1: float, offset_us: float, drift: float,
              jitter_us: float) -> tuple[float, float, float, float]:
    up = 100 + rng.exponential(jitter_us)  # µs, each way its own queueing
    down = 100 + rng.exponential(jitter_us)
    t2 = offset_us + (t1 + up) * (1 + drift)
    return t1, t2, t2 + 50, t1 + up + down + 50 / (1 + drift)


def test_clock_sync_is_good_from_the_start_of_a_link() -> None:
    """The host's start-up burst (8 exchanges an eighth of a second apart, then one a second),
    on a busy link (each direction 100 µs + exponential queueing of mean 300 µs), a device 40
    ppm fast: from the fourth exchange on (0.4 s into the link), the device-to-host mapping of
    every instant until the next exchange is within 0.5 ms of the truth, over 100 seeds (the
    worst is 0.42 ms; the best-quarter regression this replaced: 3.3 ms, from slopes fitted
    over a second or two)."""
    offset_us, drift = 5_000_000.0, 40e-6
    worst = 0.0
    for seed in range(100):
        rng = np.random.default_rng(seed)
        sync = ClockSync()
        sends = [k * 125_000.0 for k in range(8)] + [1e6 + k * 1e6 for k in range(20)]
        for i, t1 in enumerate(sends):
            est = sync.add(*_exchange(rng, t1, offset_us, drift, 300.0))
            assert est is not None
            if i < 3:
                continue
            now = t1 + (0.9e6 if i >= 7 else 0.125e6)  # the last instant mapped with this one
            device_now = offset_us + now * (1 + drift)
            worst = max(worst, abs(est.device_to_host_us(device_now) - now))
    assert worst < 500, worst


def test_clock_sync_fits_no_drift_over_a_short_baseline() -> None:
    rng = np.random.default_rng(5)
    sync = ClockSync(min_drift_span_s=4.0)
    for k in range(4):  # 3 s of exchanges with a large delay asymmetry
        est = sync.add(*_exchange(rng, k * 1e6, 0.0, 0.0, 3000.0))
    assert est is not None and est.drift == 0.0
    for k in range(4, 40):
        est = sync.add(*_exchange(rng, k * 1e6, 0.0, 25e-6, 300.0))
    assert est is not None and est.drift != 0.0


def test_clock_sync_rejects_an_impossible_exchange() -> None:
    with pytest.raises(ValueError, match="inconsistent exchange"):
        ClockSync().add(10, 0, 100, 20)


def test_decode_capture_equals_streaming_decode() -> None:
    rng = np.random.default_rng(11)
    frames = []
    for _ in range(200):
        present = rng.random(17) > 0.05
        frames.append(RawFrame.from_slots(rng.integers(-32768, 32768, (17, 9)),
                                          rng.integers(0, 8, 17), present))
    stream = b"".join(encode(f, seq=i, time_us=1000 * i) for i, f in enumerate(frames))
    stream += encode(SetRate(100), seq=200)
    cap = decode_capture([stream[i:i + 1000] for i in range(0, len(stream), 1000)])
    assert cap.samples.shape == (200, 17, 9) and cap.samples.dtype == np.int16
    for i, f in enumerate(frames):
        s, st_, p = f.to_slots()
        assert np.array_equal(cap.samples[i], s) and np.array_equal(cap.present[i], p)
        assert np.array_equal(cap.status[i], st_)
    assert list(cap.seq) == list(range(200)) and len(cap.other) == 1
