"""Properties of the codec: round trip, chunking, junk, corruption, byte latency, bounds."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from suitlink.protocol import (
    MESSAGES,
    CrcError,
    Decoder,
    DeviceInfo,
    EncodeError,
    Flags,
    FrameSizeError,
    Log,
    MsgType,
    PayloadError,
    ProtocolError,
    RawFrame,
    SetRate,
    UnknownMessageError,
    VersionError,
    decode_frame,
    encode,
)
from suitlink.protocol.codec import CRC_RESIDUE, MAX_WIRE, encode_raw
from suitlink.protocol.payload import Malformed, Unknown, encode_payload
from support.strategies import framed, message_strategy, messages


def _stream(items: list) -> tuple[bytes, list]:
    wires = [encode(m, seq=s, time_us=t) for m, s, t in items]
    return b"".join(wires), wires


def _key(frame) -> tuple:
    return (frame.msg_type, frame.seq, frame.time_us, frame.message)


@pytest.mark.parametrize("cls", list(MESSAGES.values()), ids=lambda c: c.__name__)
@given(data=st.data())
def test_round_trip_every_message_type(cls, data) -> None:
    msg = data.draw(message_strategy(cls))
    seq = data.draw(st.integers(0, 0xFFFF))
    t = data.draw(st.integers(0, 0xFFFFFFFF))
    flags = data.draw(st.sampled_from([0, 1, 2, 3]))
    wire = encode(msg, seq=seq, time_us=t, flags=flags, ref_seq=seq ^ 0x5A5A)
    assert wire[0] == 0 and wire[-1] == 0 and 0 not in wire[1:-1]
    assert len(wire) <= MAX_WIRE + 2
    frame = decode_frame(wire)
    assert frame.message == msg
    assert (frame.seq, frame.time_us, frame.flags, frame.ref_seq) == (seq, t, flags, seq ^ 0x5A5A)
    # the streaming decoder agrees with the strict one
    (streamed,) = Decoder().feed(wire)
    assert streamed == frame


@given(items=framed(), cuts=st.lists(st.integers(0, 10_000), max_size=30))
def test_any_split_gives_the_same_frames(items, cuts) -> None:
    stream, _ = _stream(items)
    whole = [_key(f) for f in Decoder().feed(stream)]
    assert whole == [(int(m.TYPE), s, t, m) for m, s, t in items]
    bytewise_decoder = Decoder()
    bytewise = [_key(f) for i in range(len(stream)) for f in bytewise_decoder.feed(stream[i:i + 1])]
    assert bytewise == whole
    points = sorted({c % (len(stream) + 1) for c in cuts})
    chunks = [stream[a:b] for a, b in zip([0, *points], [*points, len(stream)], strict=True)]
    split_decoder = Decoder()
    split = [_key(f) for c in chunks for f in split_decoder.feed(c)]
    assert split == whole


@given(items=framed(), junk=st.lists(st.binary(max_size=700), max_size=12))
def test_junk_between_frames_never_costs_a_frame(items, junk) -> None:
    _, wires = _stream(items)
    out = bytearray()
    for i, w in enumerate(wires):
        if i < len(junk):
            out += junk[i]
        out += w
    dec = Decoder(track_sequence=False)
    got = [_key(f) for f in dec.feed(bytes(out))]
    expected = [(int(m.TYPE), s, t, m) for m, s, t in items]
    # Every frame has its own leading and trailing delimiter, so junk is always fenced off.
    assert got == expected


@st.composite
def corrupted(draw):
    items = draw(framed(max_frames=10))
    wires = [bytearray(encode(m, seq=s, time_us=t)) for m, s, t in items]
    hit = draw(st.sets(st.integers(0, len(wires) - 1), max_size=len(wires)))
    for i in hit:
        w = wires[i]
        kind = draw(st.sampled_from(["flip", "drop", "insert"]))
        pos = draw(st.integers(1, len(w) - 2))  # inside the frame, not its delimiters
        if kind == "flip":
            w[pos] ^= 1 << draw(st.integers(0, 7))
        elif kind == "drop":
            del w[pos]
        else:
            w.insert(pos, draw(st.integers(0, 255)))
    return items, [bytes(w) for w in wires], hit


@given(case=corrupted())
def test_corruption_loses_only_the_frames_hit_and_never_accepts_one(case) -> None:
    items, wires, hit = case
    dec = Decoder(track_sequence=False)
    got = dec.feed(b"".join(wires))
    survivors = [(int(m.TYPE), s, t, m) for i, (m, s, t) in enumerate(items) if i not in hit]
    got_keys = [_key(f) for f in got]
    # every frame not hit arrives, in order
    it = iter(got_keys)
    assert all(any(g == e for g in it) for e in survivors)
    # nothing arrives that was not sent: a corrupted frame is never accepted
    sent = [(int(m.TYPE), s, t, m) for m, s, t in items]
    assert all(k in sent for k in got_keys)
    assert dec.pending <= MAX_WIRE


@given(chunks=st.lists(st.binary(max_size=2000), max_size=40))
def test_garbage_never_raises_and_memory_stays_bounded(chunks) -> None:
    dec = Decoder(keep_unknown=True, keep_invalid=True)
    for c in chunks:
        dec.feed(c)
        assert dec.pending <= MAX_WIRE
    s = dec.stats
    total = sum(len(c) for c in chunks)
    counted = s.frame_bytes + s.junk_bytes + s.crc_error_bytes + dec.pending
    assert counted <= total


@given(chunks=st.lists(st.binary(max_size=600), max_size=10))
def test_strict_decoder_raises_only_its_error_family(chunks) -> None:
    for c in chunks:
        try:
            decode_frame(c)
        except ProtocolError:
            pass  # the documented family; anything else fails the test
        else:
            assert zlib.crc32(__import__("cobs.cobs").cobs.decode(c.strip(b"\0"))) == CRC_RESIDUE


@given(prefix=st.binary(max_size=800), items=framed(max_frames=4))
def test_every_frame_comes_out_of_the_feed_that_closes_it(prefix, items) -> None:
    """Byte latency: whatever came before, a frame is returned by the call with its last byte."""
    dec = Decoder(track_sequence=False)
    dec.feed(prefix)
    for m, s, t in items:
        wire = encode(m, seq=s, time_us=t)
        if len(wire) > 2:
            dec.feed(wire[:-1])
        got = dec.feed(wire[-1:])
        assert [_key(f) for f in got][-1:] == [(int(m.TYPE), s, t, m)]


def test_a_corrupted_length_cannot_stall_the_decoder() -> None:
    """COBS has no length field: a frame right after a damaged one arrives at its delimiter."""
    good = encode(SetRate(100), seq=2)
    bad = bytearray(encode(SetRate(100), seq=1))
    bad[1] = 0xFE  # the first code byte now claims 253 bytes
    dec = Decoder(track_sequence=False)
    assert dec.feed(bytes(bad)) == []
    (frame,) = dec.feed(good)
    assert frame.seq == 2


def test_oversize_runs_are_discarded_and_the_next_frame_recovered() -> None:
    dec = Decoder()
    for _ in range(10):
        dec.feed(b"\x55" * 300)
        assert dec.pending <= MAX_WIRE
    (frame,) = dec.feed(encode(SetRate(60)))
    assert frame.message == SetRate(60)
    assert dec.stats.oversize >= 1 and dec.stats.junk_bytes >= 3000 - MAX_WIRE


def test_strict_errors_name_the_problem() -> None:
    wire = bytearray(encode(SetRate(100)))
    with pytest.raises(FrameSizeError, match="shorter than the minimum"):
        decode_frame(b"\x00\x01\x02\x00")
    body = bytearray(__import__("cobs.cobs").cobs.decode(bytes(wire[1:-1])))
    body[5] ^= 0x10
    from suitlink.protocol.stuffing import encode as stuff

    with pytest.raises(CrcError, match="CRC-32 is 0x"):
        decode_frame(stuff(bytes(body)))
    with pytest.raises(UnknownMessageError, match="0x7E"):
        decode_frame(encode_raw(b"", 0x7E))
    with pytest.raises(PayloadError, match="SetRate: payload is 3 bytes, the message takes 2"):
        decode_frame(encode_raw(b"\x64\x00\x00", MsgType.SET_RATE))
    with pytest.raises(PayloadError, match=r"rate_hz=0 is outside 1\.\.2000"):
        decode_frame(encode_raw(b"\x00\x00", MsgType.SET_RATE))
    with pytest.raises(VersionError, match=r"protocol 2\.0"):
        decode_frame(encode(SetRate(100), version=0x20))


def test_encoder_errors_name_the_field() -> None:
    with pytest.raises(EncodeError, match="rate_hz=5000"):
        encode(SetRate(5000))
    with pytest.raises(EncodeError, match="text is 201 bytes"):
        encode(Log(1, "x" * 201))
    with pytest.raises(EncodeError, match="level=9 is not one of"):
        encode(Log(9, "x"))
    with pytest.raises(EncodeError, match="seq="):
        encode(SetRate(100), seq=70000)
    bad = RawFrame(mask=0b11, entries=np.zeros(1, RawFrame.ENTRY))
    with pytest.raises(EncodeError, match="2 bits set"):
        encode(bad)


def test_newer_minor_may_append_fields_and_other_majors_are_skipped() -> None:
    appended = encode_raw(b"\x64\x00" + b"\xAA\xBB", MsgType.SET_RATE, version=0x13, seq=0)
    same_minor = encode_raw(b"\x64\x00" + b"\xAA\xBB", MsgType.SET_RATE, version=0x10, seq=1)
    other_major = encode(SetRate(100), version=0x20, seq=2)
    dec = Decoder()
    got = dec.feed(appended + same_minor + other_major)
    assert [f.message for f in got] == [SetRate(100)]
    assert got[0].version == 0x13
    assert dec.stats.malformed == 1 and dec.stats.version_errors == 1


def test_unknown_types_are_skipped_and_counted_or_kept_on_request() -> None:
    stream = encode_raw(b"abc", 0x70, seq=0) + encode(SetRate(100), seq=1)
    dec = Decoder()
    assert [f.message for f in dec.feed(stream)] == [SetRate(100)]
    assert dec.stats.unknown_types == 1
    keep = Decoder(keep_unknown=True)
    first, second = keep.feed(stream)
    assert first.message == Unknown(0x70, b"abc") and second.message == SetRate(100)


def test_malformed_payloads_are_kept_for_a_device_that_must_nack() -> None:
    keep = Decoder(keep_invalid=True)
    (frame,) = keep.feed(encode_raw(b"\x01", MsgType.SET_RATE))
    assert isinstance(frame.message, Malformed)
    assert frame.message.error.bad_length and frame.msg_type == MsgType.SET_RATE


def test_sequence_gaps_are_counted_across_the_wrap() -> None:
    dec = Decoder()
    seqs = [65533, 65534, 1, 2, 5]  # 65535, 0, 3, 4 missing
    dec.feed(b"".join(encode(SetRate(100), seq=s) for s in seqs))
    assert dec.stats.seq_lost == 4
    dec.feed(encode(SetRate(100), seq=3))  # a late one fills a gap
    assert (dec.stats.seq_lost, dec.stats.seq_late) == (3, 1)
    dec.feed(encode(SetRate(100), seq=3))  # its duplicate is dropped
    assert dec.stats.seq_duplicates == 1
    got = dec.feed(encode(SetRate(100), seq=0, flags=Flags.SEQ_RESET))
    assert len(got) == 1 and dec.stats.seq_resets == 1


def test_raw_frame_arrays_are_numpy_views_and_slots_scatter() -> None:
    rng = np.random.default_rng(7)
    samples = rng.integers(-32768, 32768, (17, 9)).astype(np.int16)
    present = np.ones(17, bool)
    present[[3, 9]] = False
    frame = RawFrame.from_slots(samples, np.arange(17), present)
    (got,) = Decoder().feed(encode(frame))
    msg = got.message
    assert isinstance(msg, RawFrame)
    assert isinstance(msg.entries, np.ndarray) and msg.entries.shape == (15,)
    s, status, pres = msg.to_slots()
    assert np.array_equal(pres, present)
    assert np.array_equal(s[present], samples[present]) and not s[~present].any()
    assert np.array_equal(status[present], np.arange(17)[present])


def test_device_info_checks_its_invariant() -> None:
    info = DeviceInfo(1, 0, 0, 0x10, 1, 2, (0,), (100,), (16,), (2000,), (4900,), 100, 16, 2000,
                      4900, 0.5, 0.5, 0.5, 1, 0)
    with pytest.raises(EncodeError, match="sensor_count=2 but 1 placements"):
        encode(info)
    import dataclasses

    bad = bytearray(encode_payload(dataclasses.replace(info, sensor_count=1)))
    bad[8] = 3  # sensor_count byte
    with pytest.raises(PayloadError, match="sensor_count=3 but 1 placements"):
        decode_frame(encode_raw(bytes(bad), MsgType.DEVICE_INFO))


@given(msg=messages)
def test_payload_never_exceeds_the_frame_limit(msg) -> None:
    from suitlink.protocol.codec import MAX_PAYLOAD

    assert len(encode_payload(msg)) <= MAX_PAYLOAD


def test_crc_is_zlib_crc32_little_endian() -> None:
    wire = encode(SetRate(100), seq=0x1234, time_us=0xDEADBEEF)
    body = __import__("cobs.cobs").cobs.decode(wire[1:-1])
    assert struct.unpack("<I", body[-4:])[0] == zlib.crc32(body[:-4])
    assert body[:12] == bytes([0x10, 0x04, 0, 0, 0x34, 0x12, 0, 0, 0xEF, 0xBE, 0xAD, 0xDE])


@st.composite
def raw_streams(draw):
    """Mostly complete in-order RAW_FRAMEs, sometimes with a gap, a partial mask, another
    message, a corrupted byte or junk in between."""
    n = draw(st.integers(1, 40))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    out = bytearray()
    seq = draw(st.integers(0, 0xFFFF))
    for _ in range(n):
        event = draw(st.sampled_from(["raw"] * 6 + ["gap", "partial", "other", "flip", "junk"]))
        present = np.ones(17, bool)
        if event == "partial":
            present[rng.integers(0, 17)] = False
        if event == "gap":
            seq = (seq + 2) & 0xFFFF
        if event == "other":
            wire = encode(SetRate(100), seq=seq)
        else:
            wire = encode(RawFrame.from_slots(rng.integers(-32768, 32768, (17, 9)), None, present),
                          seq=seq, time_us=int(rng.integers(0, 2**32)))
        if event == "flip":
            b = bytearray(wire)
            b[int(rng.integers(1, len(b) - 1))] ^= 0x20
            wire = bytes(b)
        if event == "junk":
            out += rng.integers(0, 256, 50).astype(np.uint8).tobytes()
        out += wire
        seq = (seq + 1) & 0xFFFF
    cuts = sorted(draw(st.lists(st.integers(0, len(out)), max_size=8)))
    return bytes(out), cuts


@given(case=raw_streams())
def test_feed_batch_gives_what_feed_gives(case) -> None:
    stream, cuts = case
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    plain = Decoder()
    frames = [f for c in chunks for f in plain.feed(c)]
    batched = Decoder()
    batches = [batched.feed_batch(c) for c in chunks]
    full = [f for f in frames if isinstance(f.message, RawFrame) and f.message.mask == (1 << 17) - 1]
    rest = [f for f in frames if f not in full]
    assert [int(s) for b in batches for s in b.seq] == [f.seq for f in full]
    assert [int(t) for b in batches for t in b.time_us] == [f.time_us for f in full]
    got = np.concatenate([b.samples() for b in batches]) if batches else np.zeros((0, 17, 9))
    want = np.array([f.message.to_slots()[0] for f in full]).reshape(-1, 17, 9)
    assert np.array_equal(got, want)
    assert [f for b in batches for f in b.other] == rest
    assert batched.stats == plain.stats


def test_orientation_frame_slots_round_trip() -> None:
    from suitlink.protocol import OrientationFrame

    rng = np.random.default_rng(3)
    q = rng.integers(-(2**30), 2**30, (17, 4)).astype(np.int32)
    present = rng.random(17) < 0.7
    status = rng.integers(0, 8, 17).astype(np.uint8)
    frame = OrientationFrame.from_slots(q, status, present)
    got_q, got_status, got_present = frame.to_slots(17)
    np.testing.assert_array_equal(got_present, present)
    np.testing.assert_array_equal(got_q[present], q[present])
    assert not got_q[~present].any()
    np.testing.assert_array_equal(got_status[present], status[present])
    late = OrientationFrame.from_slots(q[:11], present=np.arange(11) == 10)
    with pytest.raises(ValueError, match="slot 10, beyond the 4 slots"):
        late.to_slots(4)
