"""``suitlink conformance URL``: the protocol's checks against any device on any transport.

A probe speaks to the device directly (no session state machine in between, so every reply
is seen as sent) and runs, in order: handshake and device info; every command and its reply;
NACKs for a bad parameter, an unknown type, a bad length and an out-of-state request; reply
latency; recovery after junk on the link; then a stream of a few seconds for rate accuracy,
sequence continuity, timestamp monotonicity and CRC/framing; heartbeat while streaming; and the
conformance vectors of docs/protocol.md through this package's decoder. Each check has a name,
a verdict and its evidence; the suite passes only if every check does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..protocol import Decoder, DeviceInfo, RawFrame, encode
from ..protocol.catalogue import (
    Ack,
    GetStatus,
    Heartbeat,
    Hello,
    Nack,
    NackCode,
    OutputMode,
    SetMagCalibration,
    SetOutputMode,
    SetRanges,
    SetRate,
    StartStream,
    Status,
    StopStream,
    TimeSyncRequest,
    TimeSyncResponse,
)
from ..protocol.codec import PROTOCOL_VERSION, Frame, encode_raw
from ..protocol.vectors import check_vector, load_vectors
from ..transport import Link

__all__ = ["Check", "Report", "run_conformance"]

REPLY_LIMIT_S = 0.1  #: a reply later than this fails reply_latency


@dataclass
class Check:
    name: str
    passed: bool
    evidence: str


@dataclass
class Report:
    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c.passed for c in self.checks)

    def failed(self) -> list[str]:
        return [c.name for c in self.checks if not c.passed]

    def as_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "failed": self.failed(),
                "checks": [asdict(c) for c in self.checks]}

    def text(self) -> str:
        lines = [f"{'PASS' if c.passed else 'FAIL'}  {c.name:<22} {c.evidence}"
                 for c in self.checks]
        lines.append(f"{'all passed' if self.passed else 'FAILED: ' + ', '.join(self.failed())}")
        return "\n".join(lines)


class _Probe:
    def __init__(self, link: Link, clock: Callable[[], float]) -> None:
        self.link = link
        self.clock = clock
        self.decoder = Decoder(keep_unknown=True, keep_invalid=True)
        self.seq = 0
        self.frames: list[tuple[float, Frame]] = []  #: everything received, with arrival time

    def send_raw(self, data: bytes) -> None:
        self.link.write(data)

    def take_seq(self) -> int:
        seq = self.seq
        self.seq = (self.seq + 1) & 0xFFFF
        return seq

    def send(self, message: Any) -> int:
        seq = self.take_seq()
        self.link.write(encode(message, seq=seq, time_us=int(self.clock() * 1e6) & 0xFFFFFFFF))
        return seq

    def pump(self, seconds: float) -> None:
        end = self.clock() + seconds
        while self.clock() < end:
            self._read(min(0.01, max(end - self.clock(), 0.0)))

    def _read(self, timeout: float) -> list[Frame]:
        data = self.link.read(65536, timeout_s=timeout)
        now = self.clock()
        got = self.decoder.feed(data) if data else []
        self.frames += [(now, f) for f in got]
        return got

    def reply(self, seq: int, timeout: float = 1.0) -> tuple[Frame | None, float]:
        """The response to request ``seq`` and how long it took."""
        t0 = self.clock()
        for t, f in self.frames:
            if f.is_response and f.ref_seq == seq and t >= t0 - 1e-3:
                return f, t - t0
        while self.clock() - t0 < timeout:
            for f in self._read(0.01):
                if f.is_response and f.ref_seq == seq:
                    return f, self.clock() - t0
        return None, timeout

    def ask(self, message: Any, timeout: float = 1.0) -> tuple[Frame | None, float]:
        return self.reply(self.send(message), timeout)


def _name(f: Frame | None) -> str:
    return "nothing" if f is None else type(f.message).__name__


def run_conformance(link: Link, *, clock: Callable[[], float] = time.monotonic,
                    stream_s: float = 3.0) -> Report:
    """Run every check against the device on ``link``; never raises for a device's fault."""
    p = _Probe(link, clock)
    rep = Report()
    add = rep.checks.append
    latencies: list[tuple[str, float]] = []

    # -- handshake ----------------------------------------------------------------------------
    p.send(StopStream())  # a device may be streaming from an earlier session
    p.pump(0.2)
    hello, dt = p.ask(Hello(PROTOCOL_VERSION))
    info = hello.message if hello is not None and isinstance(hello.message, DeviceInfo) else None
    if info is None:
        add(Check("handshake", False, f"HELLO answered with {_name(hello)}"))
        return rep
    latencies.append(("HELLO", dt))
    ok = 1 <= info.sensor_count <= 32 and info.rate_hz in info.rates_hz and \
        len(info.placements) == info.sensor_count
    add(Check("handshake", ok, f"DEVICE_INFO: {info.sensor_count} sensors, rate {info.rate_hz} "
                               f"Hz of {list(info.rates_hz)}, protocol 0x{info.protocol_version:02x}"))

    # -- every command --------------------------------------------------------------------------
    rate = info.rate_hz
    asks: list[tuple[str, Any, type]] = [
        ("SET_RATE", SetRate(rate), Ack),
        ("SET_RANGES", SetRanges(info.acc_range_g, info.gyr_range_dps, info.mag_range_ut), Ack),
        ("SET_OUTPUT_MODE", SetOutputMode(int(OutputMode.RAW)), Ack),
        ("SET_MAG_CALIBRATION", SetMagCalibration(0, (0.0, 0.0, 0.0),
                                                  (1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0)), Ack),
        ("GET_STATUS", GetStatus(), Status),
        ("HEARTBEAT", Heartbeat(), Heartbeat),
        ("TIME_SYNC_REQUEST", TimeSyncRequest(123456), TimeSyncResponse),
        ("STOP_STREAM", StopStream(), Ack),
    ]
    bad = []
    for name, msg, want in asks:
        f, dt = p.ask(msg)
        latencies.append((name, dt))
        if f is None or not isinstance(f.message, want):
            bad.append(f"{name} → {_name(f)}")
        elif isinstance(f.message, TimeSyncResponse) and f.message.host_time_us != 123456:
            bad.append("TIME_SYNC_RESPONSE does not echo host_time_us")
    add(Check("commands", not bad, "; ".join(bad) or f"{len(asks)} requests answered as specified"))

    # -- NACKs --------------------------------------------------------------------------------
    def nack(name: str, f: Frame | None, code: NackCode) -> None:
        got = f.message if f is not None else None
        ok = isinstance(got, Nack) and got.code == code
        shown = f"NACK {NackCode(got.code).name}" if isinstance(got, Nack) and \
            got.code in NackCode._value2member_map_ else _name(f)
        add(Check(name, ok, f"expected NACK {code.name}, got {shown}"))

    bad_rate = next(r for r in range(7, 100000) if r not in info.rates_hz)
    nack("nack_bad_parameter", p.ask(SetRate(bad_rate))[0], NackCode.BAD_PARAMETER)
    seq = p.take_seq()
    p.send_raw(encode_raw(b"", 0x7E, seq=seq))  # a message type no version defines
    nack("nack_unknown_type", p.reply(seq)[0], NackCode.UNKNOWN_MESSAGE)
    seq = p.take_seq()
    p.send_raw(encode_raw(b"\x01", int(SetRate.TYPE), seq=seq))  # a u16 cut short
    nack("nack_bad_length", p.reply(seq)[0], NackCode.BAD_LENGTH)

    # -- junk ---------------------------------------------------------------------------------
    p.send_raw(b"\x00" + bytes(range(1, 200)) + b"\x00\x13\x37\x00")
    f, dt = p.ask(Heartbeat())
    add(Check("junk_recovery", f is not None and isinstance(f.message, Heartbeat),
              f"after 203 bytes of junk a HEARTBEAT got {_name(f)} in {dt * 1000:.0f} ms"))

    # -- streaming ----------------------------------------------------------------------------
    start_seen = len(p.frames)
    _, dt = p.ask(StartStream())
    latencies.append(("START_STREAM", dt))
    nack("nack_wrong_state", p.ask(SetRate(rate))[0], NackCode.WRONG_STATE)
    hb, hb_dt = p.ask(Heartbeat())
    p.pump(stream_s)
    p.ask(StopStream())
    add(Check("heartbeat", hb is not None and isinstance(hb.message, Heartbeat),
              f"HEARTBEAT while streaming answered by {_name(hb)} in {hb_dt * 1000:.0f} ms"))
    stream = [(t, fr) for t, fr in p.frames[start_seen:] if isinstance(fr.message, RawFrame)]
    if len(stream) < 10:
        for n in ("stream_rate", "sequence", "timestamps"):
            add(Check(n, False, f"only {len(stream)} RAW_FRAMEs in {stream_s:.1f} s"))
    else:
        dev = np.array([fr.time_us for _, fr in stream], np.int64)
        d = np.diff(dev) % (1 << 32)
        measured = 1e6 / float(np.median(d))
        host_span = stream[-1][0] - stream[0][0]
        paced = (len(stream) - 1) / host_span if host_span > 0 else 0.0
        ok = abs(measured / rate - 1) < 0.01 and abs(paced / rate - 1) < 0.03
        add(Check("stream_rate", ok, f"asked {rate} Hz: timestamps say {measured:.2f} Hz, "
                                     f"arrivals {paced:.1f} Hz"))
        # one counter for every frame the device sends (stream frames and replies alike)
        seqs = np.array([fr.seq for _, fr in p.frames[start_seen:]], np.int64)
        gaps = int(np.sum((np.diff(seqs) % 65536) != 1))
        add(Check("sequence", gaps == 0, f"{gaps} gaps in {len(seqs)} sequence numbers while "
                                         "streaming"))
        period = 1e6 / rate
        off = int(np.sum(np.abs(d - period) > 0.2 * period))
        wraps = int(np.sum(np.diff(dev) < 0))
        add(Check("timestamps", off == 0 and bool(np.all(d < 1 << 31)),
                  f"{off} of {len(d)} sample intervals off the period by > 20 %; monotonic "
                  f"modulo 2^32 (the wrap rule of docs/protocol.md); "
                  f"{'the clock wrapped and the intervals held' if wraps else 'no wrap seen'}"))
    st = p.decoder.stats
    add(Check("crc_framing", st.crc_errors == 0 and st.version_errors == 0,
              f"{st.frames} frames, {st.crc_errors} CRC errors, {st.version_errors} version "
              "errors"))

    # -- reply latency ------------------------------------------------------------------------
    slow = [(n, dt) for n, dt in latencies if dt > REPLY_LIMIT_S]
    add(Check("reply_latency", not slow,
              ", ".join(f"{n} {dt * 1000:.0f} ms" for n, dt in slow) or
              f"{len(latencies)} replies, slowest "
              f"{max(dt for _, dt in latencies) * 1000:.1f} ms (limit {REPLY_LIMIT_S * 1000:.0f} ms)"))

    # -- vectors ------------------------------------------------------------------------------
    vectors = load_vectors()["vectors"]
    failing = [v["name"] for v in vectors if check_vector(v)]
    add(Check("vectors", not failing, f"{len(vectors) - len(failing)} of {len(vectors)} "
                                      f"conformance vectors decoded as specified"
                                      + (f"; failing: {failing}" if failing else "")))
    return rep
