"""Host and device sessions: every reply the spec asks for, and a stateful test over a bad link."""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import pytest
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from suitlink.protocol import (
    Ack,
    Calibrate,
    CalibrationKind,
    CalibrationResult,
    Decoder,
    DeviceInfo,
    Frame,
    Heartbeat,
    Hello,
    Nack,
    NackCode,
    RawFrame,
    SetOutputMode,
    SetRanges,
    SetRate,
    StartStream,
    TimeSyncRequest,
    TimeSyncResponse,
    encode,
)
from suitlink.protocol.codec import encode_raw
from suitlink.protocol.device_session import HOST_SILENCE_US, DeviceSession, StreamingChanged
from suitlink.protocol.host_session import (
    Configured,
    DeviceRebooted,
    HostConfig,
    HostSession,
    HostState,
    LinkLost,
    RequestFailed,
    StreamFrame,
)

INFO = DeviceInfo(1, 4, 2, 0x10, 0xC0FFEE, 17, tuple(range(17)), (60, 100, 240, 1000),
                  (2, 4, 8, 16), (250, 500, 1000, 2000), (4900,), 100, 16, 2000, 4900,
                  16 / 32768, 2000 / 32768, 4900 / 32768, 1, 0)


def ask(dev: DeviceSession, *requests: bytes, now_us: int = 1000) -> list[Frame]:
    dev.receive_data(b"".join(requests), now_us)
    return Decoder().feed(dev.data_to_send())


def test_device_answers_hello_with_its_info() -> None:
    dev = DeviceSession(INFO)
    (reply,) = ask(dev, encode(Hello(0x10, 7), seq=41))
    assert reply.message == INFO and reply.is_response and reply.ref_seq == 41


@pytest.mark.parametrize(
    ("request_bytes", "code", "field"),
    [
        (encode(StartStream(), seq=1), NackCode.WRONG_STATE, 255),  # before HELLO
        (encode(Hello(0x20, 0), seq=1), NackCode.UNSUPPORTED_VERSION, 0),
        (encode_raw(b"", 0x6F, seq=1), NackCode.UNKNOWN_MESSAGE, 255),
        (encode(Ack(1), seq=1), NackCode.UNKNOWN_MESSAGE, 255),  # a device-to-host type
        (encode_raw(b"\x01\x00\x00", 0x04, seq=1), NackCode.BAD_LENGTH, 255),
        (encode_raw(b"\x09", 0x06, seq=1), NackCode.BAD_PARAMETER, 0),  # mode 9
    ],
)
def test_device_nacks_what_it_must(request_bytes, code, field) -> None:
    dev = DeviceSession(INFO)
    (reply,) = ask(dev, request_bytes)
    assert isinstance(reply.message, Nack)
    assert (reply.message.code, reply.message.field_index, reply.ref_seq) == (code, field, 1)


def test_device_refuses_settings_it_does_not_support_and_changes_while_streaming() -> None:
    dev = DeviceSession(INFO)
    ask(dev, encode(Hello(0x10), seq=0))
    (r,) = ask(dev, encode(SetRate(123), seq=1))
    assert r.message == Nack(0x04, NackCode.BAD_PARAMETER, 0)
    (r,) = ask(dev, encode(SetRanges(16, 300, 4900), seq=2))
    assert r.message == Nack(0x05, NackCode.BAD_PARAMETER, 1)
    (r,) = ask(dev, encode(Calibrate(1, 1 << 20, 1000), seq=3))
    assert r.message == Nack(0x07, NackCode.BAD_PARAMETER, 1)
    (r,) = ask(dev, encode(SetRate(240), seq=4))
    assert r.message == Ack(0x04) and dev.info.rate_hz == 240
    (r,) = ask(dev, encode(StartStream(), seq=5))
    assert r.message == Ack(0x02) and dev.streaming
    (r,) = ask(dev, encode(SetOutputMode(2), seq=6))
    assert r.message == Nack(0x06, NackCode.WRONG_STATE, 255)
    (r,) = ask(dev, encode(Calibrate(CalibrationKind.GYRO_BIAS, 3, 1000), seq=7))
    assert r.message == Ack(0x07)
    (r,) = ask(dev, encode(Calibrate(CalibrationKind.GYRO_BIAS, 3, 1000), seq=8))
    assert r.message == Nack(0x07, NackCode.BUSY, 255)
    dev.finish_calibration(CalibrationResult(1, 3, 0, 0.01), 5000)
    (r,) = Decoder().feed(dev.data_to_send())
    assert r.ref_seq == 7 and isinstance(r.message, CalibrationResult)


def test_device_answers_heartbeat_and_time_sync_and_stops_when_host_goes_silent() -> None:
    dev = DeviceSession(INFO)
    ask(dev, encode(Hello(0x10), seq=0), encode(StartStream(), seq=1))
    (hb,) = ask(dev, encode(Heartbeat(), seq=2), now_us=10)
    assert hb.message == Heartbeat() and hb.ref_seq == 2
    (ts,) = ask(dev, encode(TimeSyncRequest(123456789), seq=3), now_us=777)
    assert ts.message == TimeSyncResponse(123456789, 777, 777)
    assert dev.tick(777 + HOST_SILENCE_US) == []
    events = dev.tick(778 + HOST_SILENCE_US)
    assert events == [StreamingChanged(False, "host silent")] and not dev.streaming


def test_device_never_raises_on_garbage() -> None:
    rng = random.Random(5)
    dev = DeviceSession(INFO)
    for _ in range(300):
        blob = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
        dev.receive_data(blob + b"\x00", rng.randrange(1 << 32))
    ask(dev, encode(Hello(0x10), seq=9))  # still answers


def _pump(host: HostSession, dev: DeviceSession, t: float, steps: int, dt: float = 0.01):
    events = []
    for _ in range(steps):
        t += dt
        dev.receive_data(host.data_to_send(), int(t * 1e6))
        dev.tick(int(t * 1e6))
        if dev.streaming:
            dev.send(RawFrame.from_slots([[1] * 9] * 17), int(t * 1e6))
        events += host.receive_data(dev.data_to_send(), t)
        events += host.tick(t)
    return t, events


def test_host_handshakes_configures_streams_and_syncs_time() -> None:
    host = HostSession(HostConfig(rate_hz=240, ranges=(8, 1000, 4900), stream_on_connect=True))
    dev = DeviceSession(INFO)
    host.connect(0.0)
    _, events = _pump(host, dev, 0.0, 300)
    assert host.state is HostState.STREAMING and dev.streaming
    assert dev.info.rate_hz == 240 and dev.info.acc_range_g == 8
    configured = [e for e in events if isinstance(e, Configured)]
    assert len(configured) == 1 and configured[0].refused == ()
    frames = [e for e in events if isinstance(e, StreamFrame)]
    assert len(frames) > 250 and host.estimate is not None
    # the device clock is µs since its own start; our fake one equals the host clock
    assert frames[-1].host_time_s == pytest.approx(frames[-1].device_time_us / 1e6, abs=0.02)


def test_host_reports_refused_settings() -> None:
    host = HostSession(HostConfig(rate_hz=333))
    dev = DeviceSession(INFO)
    host.connect(0.0)
    _, events = _pump(host, dev, 0.0, 10)
    (configured,) = [e for e in events if isinstance(e, Configured)]
    assert configured.refused == (("SET_RATE", NackCode.BAD_PARAMETER),)


def test_host_detects_silence_and_reboot() -> None:
    host = HostSession(HostConfig(stream_on_connect=True))
    dev = DeviceSession(INFO)
    host.connect(0.0)
    t, _ = _pump(host, dev, 0.0, 20)
    assert host.streaming
    dev.reboot()
    t, events = _pump(host, dev, t, 100)
    assert any(isinstance(e, DeviceRebooted) for e in events)
    assert host.streaming and dev.streaming  # handshake replayed, stream resumed
    # now the device goes silent
    host.data_to_send()
    events = host.tick(t + 2.0)
    assert [type(e) for e in events].count(LinkLost) == 1
    assert host.state is HostState.DISCONNECTED


def test_request_without_reply_fails_after_retries() -> None:
    host = HostSession(HostConfig(timeout_s=0.1, retries=2, link_timeout_s=100))
    host.connect(0.0)
    sent = Decoder().feed(host.data_to_send())
    assert [type(f.message) for f in sent] == [Hello]
    events = []
    wire = b""
    for i in range(1, 6):
        events += host.tick(0.1 * i)
        wire += host.data_to_send()
    resent = Decoder(track_sequence=False).feed(wire)
    assert sum(isinstance(f.message, Hello) for f in resent) == 2
    assert any(isinstance(e, RequestFailed) and e.reason == "timeout" for e in events)
    assert host.state is HostState.DISCONNECTED


# -- the stateful test --------------------------------------------------------------------------


@dataclass
class LossyLink:
    """One direction of a link that drops, duplicates and reorders whole frames, and keeps a log
    of every frame's fate by sequence number (the oracle)."""

    rng: random.Random
    drop: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    queue: list[bytes] = field(default_factory=list)
    dropped: set[int] = field(default_factory=set)

    def put(self, data: bytes) -> None:
        for piece in data.split(b"\x00"):
            if not piece:
                continue
            frame = b"\x00" + piece + b"\x00"
            if self.rng.random() < self.drop:
                self.dropped.add(_seq_of(frame))
                continue
            self.queue.append(frame)
            if self.rng.random() < self.dup:
                self.queue.append(frame)
            if len(self.queue) > 1 and self.rng.random() < self.reorder:
                i = self.rng.randrange(len(self.queue))
                self.queue[i], self.queue[-1] = self.queue[-1], self.queue[i]

    def take(self) -> list[bytes]:
        frames, self.queue = self.queue, []
        return frames


def _seq_of(frame: bytes) -> int:
    from cobs import cobs

    body = cobs.decode(frame.strip(b"\x00"))
    return body[4] | body[5] << 8


class SessionsOverABadLink(RuleBasedStateMachine):
    """Host and device over a link that drops, duplicates and reorders frames both ways.

    The device's counter never wraps in a run, so sequence numbers identify frames uniquely and
    the link's log is an exact oracle for what the host's decoder must count as lost.
    """

    def __init__(self) -> None:
        super().__init__()
        self.rng = random.Random(0)
        self.host = HostSession(HostConfig(rate_hz=240, timeout_s=0.05, retries=4,
                                           link_timeout_s=1.0, heartbeat_s=0.2))
        self.dev = DeviceSession(INFO)
        self.up = LossyLink(self.rng)
        self.down = LossyLink(self.rng)
        self.t = 0.0
        self.host.connect(self.t)
        self._tracker = self.host.decoder.sequence
        self._delivered: set[int] = set()

    @rule(seed=st.integers(0, 2**32 - 1), drop=st.floats(0, 0.3), dup=st.floats(0, 0.3),
          reorder=st.floats(0, 0.3))
    def weather(self, seed, drop, dup, reorder) -> None:
        self.rng.seed(seed)
        for link in (self.up, self.down):
            link.drop, link.dup, link.reorder = drop, dup, reorder

    @rule(steps=st.integers(1, 20))
    def run(self, steps) -> None:
        for _ in range(steps):
            self._step()

    @precondition(lambda self: self.host.state is HostState.CONFIGURED)
    @rule()
    def start(self) -> None:
        self.host.start_streaming(self.t)

    @precondition(lambda self: self.host.state is HostState.STREAMING)
    @rule()
    def stop(self) -> None:
        self.host.stop_streaming(self.t)

    @precondition(lambda self: self.host.state is HostState.DISCONNECTED)
    @rule()
    def reconnect(self) -> None:
        self.host.connect(self.t)
        self._check_reset()

    def _check_reset(self) -> None:
        if self.host.decoder.sequence is not self._tracker:  # the host reset its decoder
            self._tracker = self.host.decoder.sequence
            self._delivered = set()

    def _step(self, dt: float = 0.01) -> None:
        self.t += dt
        now_us = int(self.t * 1e6)
        self.up.put(self.host.data_to_send())
        self.dev.receive_data(b"".join(self.up.take()), now_us)
        self.dev.tick(now_us)
        if self.dev.streaming:
            self.dev.send(RawFrame.from_slots([[2] * 9] * 17), now_us)
        self.down.put(self.dev.data_to_send())
        frames = self.down.take()
        self._delivered |= {_seq_of(f) for f in frames}
        self.host.receive_data(b"".join(frames), self.t)
        self.host.tick(self.t)
        self._check_reset()

    def _expected_lost(self) -> int:
        if not self._delivered:
            return 0
        first, newest = min(self._delivered), max(self._delivered)
        return sum(1 for s in self.down.dropped
                   if first < s < newest and s not in self._delivered)

    @invariant()
    def loss_accounting_matches_the_link(self) -> None:
        assert self.host.decoder.sequence.lost == self._expected_lost()

    def teardown(self) -> None:
        # Calm weather: let every retry, reconnect and handshake run to its end.
        for link in (self.up, self.down):
            link.drop = link.dup = link.reorder = 0.0
        for _ in range(400):
            if self.host.state is HostState.DISCONNECTED:
                self.host.connect(self.t)
                self._check_reset()
            self._step()
            if self.host.state in (HostState.CONFIGURED, HostState.STREAMING) and \
                    not self.host.pending_requests:
                break
        assert self.host.state in (HostState.CONFIGURED, HostState.STREAMING)
        assert self.host.streaming == self.dev.streaming
        assert self.host.info is not None and self.host.info.rate_hz == self.dev.info.rate_hz == 240
        assert self.host.decoder.sequence.lost == self._expected_lost()


SessionsOverABadLink.TestCase.settings = settings(max_examples=60, stateful_step_count=25,
                                                  deadline=None)
test_sessions_over_a_bad_link = SessionsOverABadLink.TestCase
