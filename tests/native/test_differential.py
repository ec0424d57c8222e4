"""The C core held to the pure-Python reference it was written from: the same streams give the
same frames and counters, the same messages the same bytes, the fixed-point filter the same
state words bit for bit, the float filter the same states to rounding. Hypothesis draws the
inputs (any split, junk, corruption, gaps, resets; any int16 sample, NaN and infinity)."""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from suitlink.fusion.ekf import Ekf, EkfState
from suitlink.fusion.ekf_fixed import EkfFixed
from suitlink.native import core
from suitlink.protocol import Decoder, encode
from suitlink.protocol.catalogue import Direction, Message, OrientationFrame, RawFrame, Status
from suitlink.protocol.codec import encode_raw
from suitlink.protocol.payload import Malformed, Unknown, encode_payload
from suitlink.protocol.stuffing import decode_reference, encode_reference
from support.strategies import messages

pytestmark = pytest.mark.skipif(core is None, reason="the C core is not built here (no compiler "
                                "at install time, or SUITLINK_PURE_PYTHON is set)")


# -- CRC and COBS -----------------------------------------------------------------------------


@given(data=st.binary(max_size=3000), split=st.integers(0, 3000))
def test_crc32_is_zlibs_whole_and_continued(data, split) -> None:
    assert core is not None
    assert core.crc32(data) == zlib.crc32(data)
    assert core.crc32(data[split:], core.crc32(data[:split])) == zlib.crc32(data)


@given(data=st.binary(max_size=1200) | st.lists(st.sampled_from([b"\x00", b"\x01" * 253,
                                                                  b"\x07" * 254, b"\x02"]),
                                                 max_size=6).map(b"".join))
def test_cobs_encoding_is_the_reference_one(data) -> None:
    assert core is not None
    enc = core.cobs_encode(data)
    assert enc == encode_reference(data)
    assert core.cobs_decode(enc) == data


@given(data=st.binary(max_size=600))
def test_cobs_decoding_accepts_and_refuses_what_the_reference_does(data) -> None:
    assert core is not None
    try:
        want: bytes | None = decode_reference(data)
    except ValueError:
        want = None
    try:
        got: bytes | None = core.cobs_decode(data)
    except ValueError:
        got = None
    assert got == want


# -- streams --------------------------------------------------------------------------------


@st.composite
def streams(draw: st.DrawFn) -> tuple[list[bytes], int]:
    """Frames of every kind in a stream with loss, duplicates, reordering, resets, corruption,
    junk, oversize runs and stray delimiters, cut into chunks anywhere."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    out = bytearray()
    seq = int(rng.integers(0, 0x10000))
    full = RawFrame.from_slots(rng.integers(-32768, 32768, (17, 9)))
    for _ in range(draw(st.integers(1, 40))):
        event = rng.choice(["raw"] * 8 + ["msg", "gap", "dup", "back", "reset", "flip", "junk",
                                          "long", "zero", "version", "partial"])
        flags = 0
        if event == "gap":
            seq = (seq + int(rng.integers(2, 3000))) & 0xFFFF
        elif event == "back":
            seq = (seq - int(rng.integers(1, 40))) & 0xFFFF
        elif event == "dup":
            seq = (seq - 1) & 0xFFFF
        elif event == "reset":
            seq, flags = 0, 2
        if event == "msg":
            wire = encode(draw(messages), seq=seq, time_us=int(rng.integers(0, 2**32)))
        elif event == "partial":
            present = rng.random(17) < 0.8
            wire = encode(RawFrame.from_slots(rng.integers(-32768, 32768, (17, 9)), None,
                                              present), seq=seq)
        elif event == "version":
            wire = encode_raw(encode_payload(full), 0x90, seq=seq,
                              version=int(rng.choice([0x11, 0x20, 0x00])))
        else:
            frame = full if rng.random() < 0.5 else \
                RawFrame.from_slots(rng.integers(-32768, 32768, (17, 9)))
            wire = encode(frame, seq=seq, time_us=int(rng.integers(0, 2**32)),
                          flags=flags | int(rng.choice([0, 0, 0, 1])),
                          ref_seq=int(rng.choice([0, 0, 0, 7])))
        if event == "flip":
            b = bytearray(wire)
            b[int(rng.integers(1, len(b) - 1))] ^= 1 << int(rng.integers(0, 8))
            wire = bytes(b)
        if event == "junk":
            out += rng.integers(0, 256, int(rng.integers(1, 80))).astype(np.uint8).tobytes()
        if event == "long":
            out += bytes(rng.integers(1, 256, int(rng.integers(516, 1400))).astype(np.uint8))
        if event == "zero":
            out += b"\x00" * int(rng.integers(1, 4))
        out += wire
        seq = (seq + 1) & 0xFFFF
    cuts = sorted(draw(st.lists(st.integers(0, len(out)), max_size=10)))
    chunks = [bytes(out[a:b]) for a, b in zip([0, *cuts], [*cuts, len(out)], strict=True)]
    return chunks, draw(st.sampled_from([17, 16, 1]))


def _tracker(d: Decoder) -> tuple[object, ...]:
    t = d.sequence
    return (t.lost, t.late, t.duplicates, t.resets, t.newest, t.gaps)


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
@given(case=streams(), keep=st.booleans(), track=st.booleans())
def test_native_decoder_gives_the_frames_and_counters_of_the_pure_one(case, keep, track) -> None:
    chunks, _ = case
    pure = Decoder(keep_unknown=keep, keep_invalid=keep, track_sequence=track, native=False)
    fast = Decoder(keep_unknown=keep, keep_invalid=keep, track_sequence=track, native=True)
    fast.native_min_pieces = 1  # every read through the C path, however few its frames
    assert fast.native and not pure.native
    for c in chunks:
        assert fast.feed(c) == pure.feed(c)
        assert fast.pending == pure.pending
    assert fast.stats == pure.stats
    assert _tracker(fast) == _tracker(pure)


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
@given(case=streams())
def test_native_batches_are_the_pure_ones(case) -> None:
    chunks, slots = case
    pure, fast = Decoder(native=False), Decoder(native=True)
    for c in chunks:
        a, b = pure.feed_batch(c, slots), fast.feed_batch(c, slots)
        assert a.entries.tobytes() == b.entries.tobytes() and a.entries.shape == b.entries.shape
        assert a.seq.tolist() == b.seq.tolist() and a.time_us.tolist() == b.time_us.tolist()
        assert a.flags.tolist() == b.flags.tolist()
        assert a.other == b.other
    assert fast.stats == pure.stats
    assert _tracker(fast) == _tracker(pure)


def _payload_of(frame_message: object) -> bytes:
    if isinstance(frame_message, (Unknown, Malformed)):
        return frame_message.payload
    assert isinstance(frame_message, Message)
    return encode_payload(frame_message)


@settings(max_examples=150, suppress_health_check=[HealthCheck.too_slow])
@given(case=streams())
def test_the_c_stream_decoder_is_the_pure_one_without_sequence_tracking(case) -> None:
    """native/src/frame.c alone (what a firmware links): every good frame, every counter."""
    assert core is not None
    chunks, _ = case
    pure = Decoder(keep_unknown=True, keep_invalid=True, track_sequence=False, native=False)
    want = [f for c in chunks for f in pure.feed(c)]
    frames, counters, pending = core.decode_stream(chunks)
    s = pure.stats
    assert counters == (s.frames, s.frame_bytes, s.crc_errors, s.crc_error_bytes, s.junk_bytes,
                        s.oversize, s.version_errors)
    assert pending == pure.pending
    # the C decoder hands over every frame with a good CRC and major version; Python decodes
    # the payload (unknown types and malformed payloads kept as such)
    assert [(v, t, fl, sq, ref, tu) for v, t, fl, sq, ref, tu, _ in frames] == \
        [(f.version, f.msg_type, f.flags, f.seq, f.ref_seq, f.time_us) for f in want]
    for (version, *_, payload), f in zip(frames, want, strict=True):
        if version & 15 == 0:  # a newer minor may append fields the decoded message drops
            assert payload == _payload_of(f.message)


# -- encoders -------------------------------------------------------------------------------


def _fields(m: Message) -> tuple[object, ...]:
    if isinstance(m, (RawFrame, OrientationFrame)):
        return (m.mask, m.entries.tobytes())
    if isinstance(m, Status):
        return (m.uptime_ms, m.tx_dropped,
                [dataclasses.astuple(r) for r in m.sensors])  # type: ignore[call-overload]
    return tuple(getattr(m, f.name) for f in m.FIELDS)


device_messages = messages.filter(lambda m: m.DIRECTION == Direction.DEVICE_TO_HOST)


@settings(max_examples=300)
@given(msg=device_messages)
def test_c_encoders_write_the_bytes_of_the_python_ones(msg) -> None:
    assert core is not None
    assert core.encode_payload(int(msg.TYPE), _fields(msg)) == encode_payload(msg)


@given(msg_type=st.integers(0, 255), payload=st.binary(max_size=496), seq=st.integers(0, 0xFFFF),
       time_us=st.integers(0, 2**32 - 1), flags=st.integers(0, 255), ref=st.integers(0, 0xFFFF),
       version=st.integers(0, 255))
def test_c_frame_encoder_writes_the_python_frame(msg_type, payload, seq, time_us, flags, ref,
                                                 version) -> None:
    assert core is not None
    assert core.encode_frame(msg_type, payload, seq, time_us, flags, ref, version) == \
        encode_raw(payload, msg_type, seq=seq, time_us=time_us, flags=flags, ref_seq=ref,
                   version=version)


def test_c_encoders_refuse_what_the_spec_forbids() -> None:
    assert core is not None
    for msg_type, fields in ((0x82, (1, 9, 255)), (0x85, (40, 1)), (0x86, (7, "x")),
                             (0x87, (1, 0, 0, float("nan"))), (0x86, (1, "é" * 101))):
        with pytest.raises(ValueError, match="outside the range"):
            core.encode_payload(msg_type, fields)
    with pytest.raises(ValueError, match="exceeds"):
        core.encode_frame(1, bytes(497), 0, 0, 0, 0, 16)


# -- the filters ------------------------------------------------------------------------------


@st.composite
def count_streams(draw: st.DrawFn) -> tuple[int, int, list[tuple[np.ndarray, ...]]]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(1, 5))
    dt_us = draw(st.sampled_from([1000, 4167, 10_000]) | st.integers(1, 999_999))
    steps = []
    kind = draw(st.sampled_from(["still", "moving", "extreme"]))
    for _ in range(draw(st.integers(1, 60))):
        if kind == "extreme":
            g, a, m = (rng.choice([-32768, -1, 0, 1, 32767], (n, 3)) for _ in range(3))
        else:
            spin = 30 if kind == "still" else 4000
            g = rng.normal(0, spin, (n, 3))
            a = rng.normal(0, 100 if kind == "moving" else 5, (n, 3)) + np.array([0, 0, 2048])
            m = rng.normal(0, 5, (n, 3)) + np.array([0, 150, -300])
        cast = [np.clip(np.round(x), -32768, 32767).astype(np.int16) for x in (g, a, m)]
        steps.append((*cast, rng.random() < 0.7))
    return n, dt_us, steps


@settings(max_examples=80, deadline=None)
@given(case=count_streams(), calibrated=st.lists(st.booleans(), min_size=5, max_size=5))
def test_native_fixed_filter_is_bit_exact_with_the_twin(case, calibrated) -> None:
    n, dt_us, steps = case
    pure, fast = EkfFixed(n, native=False), EkfFixed(n, native=True)
    assert fast.native and not pure.native
    pure.state.mag_calibrated[:] = fast.state.mag_calibrated[:] = calibrated[:n]
    for g, a, m, with_mag in steps:
        qa = pure.step(g, a, m if with_mag else None, dt_us)
        qb = fast.step(g, a, m if with_mag else None, dt_us)
        assert np.array_equal(qa, qb)
        for f in dataclasses.fields(pure.state):
            assert np.array_equal(getattr(pure.state, f.name), getattr(fast.state, f.name)), f.name


#: below these sizes a quantity is taken as that size when its difference is judged (a bias of
#: 1e-12 rad/s after one step is a cancellation; its difference is not a relative error of it)
FLOORS = {"q": 1.0, "bias": 1e-6, "p": 1e-12, "acc_lp_earth": 1e-3, "mag_norm_ref": 1e-3,
          "mag_dip_ref": 1e-3, "mag_disturbed_s": 1e-6, "rest_s": 1e-6}


def _agree(a: EkfState, b: EkfState, rel: float) -> None:
    """Every quantity of b within rel of a's, per sensor, relative to the quantity's largest
    component (or its floor); booleans and NaN patterns identical."""
    for f in dataclasses.fields(a):
        x = np.asarray(getattr(a, f.name), float).reshape(len(a.q), -1)
        y = np.asarray(getattr(b, f.name), float).reshape(len(a.q), -1)
        assert np.array_equal(np.isnan(x), np.isnan(y)), f.name
        scale = np.maximum(np.nanmax(np.abs(np.where(np.isinf(x), 0, x)), axis=1, keepdims=True),
                           FLOORS.get(f.name, 1.0))
        err = np.abs(np.nan_to_num(x - y, posinf=0.0, neginf=0.0)) / scale
        assert np.nanmax(err) <= rel, f"{f.name}: relative difference {np.nanmax(err):.2e}"


@st.composite
def float_streams(draw: st.DrawFn, longest_dt: float = 0.05) -> tuple[int, float,
                                                                      list[tuple[object, ...]]]:
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(1, 5))
    dt = draw(st.sampled_from([1e-3, 1 / 240, 0.01]) | st.floats(1e-5, longest_dt))
    steps = []
    for _ in range(draw(st.integers(1, 50))):
        g = rng.normal(0, draw(st.sampled_from([0.01, 3.0])), (n, 3))
        a = rng.normal(0, draw(st.sampled_from([0.05, 4.0])), (n, 3)) + np.array([0, 0, 9.81])
        m = rng.normal(0, 0.5, (n, 3)) + np.array([0, 20, -40])
        if rng.random() < 0.15:  # a bad device value
            arr = [g, a, m][int(rng.integers(0, 3))]
            arr[int(rng.integers(0, n)), int(rng.integers(0, 3))] = rng.choice([np.nan, np.inf])
        sat = rng.random(n) < 0.05 if rng.random() < 0.5 else None
        steps.append((g, a, m if rng.random() < 0.7 else None, sat))
    return n, dt, steps


@settings(max_examples=80, deadline=None)
@given(case=float_streams(), calibrated=st.booleans())
def test_native_float_filter_agrees_with_the_reference_step_by_step(case, calibrated) -> None:
    """From the same state, one step of each agrees to 1e-12 (of each quantity's size), at any
    period up to 50 ms (20 Hz)."""
    n, dt, steps = case
    pure, fast = Ekf(n, native=False), Ekf(n, native=True)
    pure.mag_calibrated[:] = fast.mag_calibrated[:] = calibrated
    for g, a, m, sat in steps:
        fast.restore(pure.snapshot())
        qa = pure.step(g, a, m, dt, saturated=sat)
        qb = fast.step(g, a, m, dt, saturated=sat)
        _agree(pure.state, fast.state, 1e-12)
        assert np.allclose(qa, qb, rtol=0, atol=1e-12, equal_nan=True)


@settings(max_examples=40, deadline=None)
@given(case=float_streams(longest_dt=0.5))
def test_native_float_filter_agrees_at_long_periods_to_1e10(case) -> None:
    """At sample periods of up to 0.5 s (a turn of several radians per sample) Φ P Φᵀ cancels
    heavily, and numpy's matrix product (BLAS, in its own order) and the C loop round apart by
    up to ~1e-11 of P's size in one step."""
    n, dt, steps = case
    pure, fast = Ekf(n, native=False), Ekf(n, native=True)
    for g, a, m, sat in steps:
        fast.restore(pure.snapshot())
        pure.step(g, a, m, dt, saturated=sat)
        fast.step(g, a, m, dt, saturated=sat)
        _agree(pure.state, fast.state, 1e-10)


def test_native_float_filter_stays_with_the_reference_over_a_long_take() -> None:
    """3000 steps of a moving suit with saturation and bad values: rounding differences do not
    grow beyond 1e-10 of each quantity (the filter is contractive)."""
    n, steps = 17, 3000
    rng = np.random.default_rng(3)
    t = np.arange(steps)[:, None, None] * 1e-3 + rng.random((1, n, 1))
    g = np.concatenate([np.sin(3 * t), np.cos(2 * t), 0.5 * np.sin(t)], axis=2) * 3
    g = g + rng.normal(0, 0.01, (steps, n, 3))
    a = rng.normal(0, 0.3, (steps, n, 3)) + np.array([0, 0, 9.81])
    m = rng.normal(0, 0.5, (steps, n, 3)) + np.array([0, 20, -40])
    sat = np.zeros((steps, n), bool)
    sat[500:520, 3] = True
    g[800, 5, 0] = np.nan
    a[900, 6, 2] = np.inf
    pure, fast = Ekf(n, native=False), Ekf(n, native=True)
    for k in range(steps):
        mk = m[k] if k % 3 == 0 else None
        pure.step(g[k], a[k], mk, 1e-3, saturated=sat[k])
        fast.step(g[k], a[k], mk, 1e-3, saturated=sat[k])
    _agree(pure.state, fast.state, 1e-10)


def test_a_filter_with_a_smoother_record_takes_the_python_step() -> None:
    from suitlink.fusion.smoother import EkfRecord

    ekf = Ekf(2, native=True)
    ekf.record = EkfRecord()
    ekf.step(np.zeros((2, 3)), np.tile([0, 0, 9.81], (2, 1)), None, 0.01)
    assert len(ekf.record) == 1


@pytest.mark.parametrize("fixed", [False, True], ids=["float", "fixed"])
def test_a_state_array_replaced_between_steps_is_what_the_c_step_reads(fixed) -> None:
    """The C core reads the state from two packed buffers whose views the state's arrays are;
    an array replaced by the caller (not written in place) is packed again, not ignored."""
    n = 3
    make = (lambda nat: EkfFixed(n, native=nat)) if fixed else (lambda nat: Ekf(n, native=nat))
    pure, fast = make(False), make(True)
    g = np.full((n, 3), 40, np.int16) if fixed else np.full((n, 3), 0.05)
    a = np.tile(np.array([0, 0, 2048], np.int16), (n, 1)) if fixed else np.tile([0, 0, 9.81], (n, 1))
    m = np.tile(np.array([20, 140, -270], np.int16), (n, 1)) if fixed else np.tile([0, 20, -40.0],
                                                                                   (n, 1))
    step = (lambda f: f.step(g, a, m, 1000)) if fixed else (lambda f: f.step(g, a, m, 1e-3))
    for f in (pure, fast):
        step(f)
        f.state.bias = f.state.bias + (7 if fixed else 1e-3)  # a new array, not a write
        f.state.q = f.state.q[::-1].copy()
    for _ in range(3):
        qa, qb = step(pure), step(fast)
        if fixed:
            assert np.array_equal(qa, qb)
        else:
            assert np.allclose(qa, qb, rtol=0, atol=1e-12)
    assert np.allclose(pure.state.bias, fast.state.bias, rtol=0, atol=1e-12)
