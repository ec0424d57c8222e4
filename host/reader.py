"""Readers: where the daemon's session events come from — a live link, or a capture file.

:class:`LinkReader` owns a link's whole lifecycle: it opens it by URL, runs one
:class:`~suitlink.protocol.host_session.HostSession` per connection (handshake, configuration,
streaming, heartbeats, time sync, reboot detection), closes it when it fails and reopens it with a
backoff (0.05 s doubling to 1 s), and keeps :class:`ReaderTotals`, counters that survive every
reconnect beside the session's own, which start again with each connection.

:class:`CaptureReader` reads a raw capture (:mod:`suitlink.formats.capture`) back through the same
HostSession class, in observer mode (it sends nothing and waits for no reply), so a replay sees
exactly the frames, the device times and the batches the live daemon saw: the same events, the
same poses.

Both give :meth:`poll` a time and return a list of events: the session's own (``StreamFrame``,
``Connected``, ``Configured``, ``Notice``, ...) and the reader's (:class:`LinkOpened`,
:class:`LinkDown`). Each poll's events are one *batch*: what arrived in one read.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from ..formats.capture import CONFIG, RESTART, ROUTER, CaptureWriter, read_capture
from ..protocol import DeviceInfo, ProtocolError, decode_frame, encode
from ..protocol.codec import DecoderStats
from ..protocol.host_session import (
    Configured,
    Connected,
    HostConfig,
    HostEvent,
    HostSession,
    LinkLost,
)
from ..transport import Link, LinkError, open_link

__all__ = ["CaptureReader", "LinkDown", "LinkOpened", "LinkReader", "ReaderTotals"]


@dataclass(frozen=True)
class LinkOpened(HostEvent):
    """A link was opened (the first time, or again after a loss); a handshake follows."""

    name: str


@dataclass(frozen=True)
class LinkDown(HostEvent):
    """The link failed (``opening`` False), or could not be opened (True); the reader retries
    at ``retry_at``."""

    reason: str
    retry_at: float
    opening: bool = False


@dataclass
class ReaderTotals:
    """The decoder's counters over the reader's whole life: every connection's added up.
    (Connections, losses and open failures are counted by whoever handles the reader's events.)"""

    decoder: dict[str, int] = field(default_factory=dict)  #: closed connections, summed

    def decoder_with(self, live: DecoderStats | None) -> dict[str, int]:
        """The closed connections' decoder counters plus the open one's."""
        out = dict(self.decoder)
        if live is not None:
            for k, v in live.as_dict().items():
                out[k] = out.get(k, 0) + v
        return out

    def fold(self, stats: DecoderStats) -> None:
        """A connection ended: add its decoder counters to the totals."""
        for k, v in stats.as_dict().items():
            self.decoder[k] = self.decoder.get(k, 0) + v


def _zero_decoder() -> dict[str, int]:
    return {f.name: 0 for f in fields(DecoderStats)}


class LinkReader:
    """A live link by URL, reopened whenever it fails."""

    def __init__(self, url: str, session_config: HostConfig, *,
                 link_factory: Callable[..., Link] = open_link,
                 link_options: dict[str, Any] | None = None,
                 backoff_min_s: float = 0.05, backoff_max_s: float = 1.0,
                 capture: CaptureWriter | None = None,
                 on_problem: Callable[[str], None] | None = None) -> None:
        self.url = url
        self.session_config = session_config
        self.link_factory = link_factory
        self.link_options = dict(link_options or {})
        self.backoff_min_s, self.backoff_max_s = backoff_min_s, backoff_max_s
        self.totals = ReaderTotals(decoder=_zero_decoder())
        self.session = HostSession(session_config)
        self.link: Link | None = None
        self.capture = capture
        self._on_problem = on_problem  #: told, in words, of what fails without stopping it
        self._retry_at = 0.0
        self._backoff = backoff_min_s

    # -- the one entry point ---------------------------------------------------------------------

    def poll(self, now: float, read_timeout_s: float = 0.005,
             clock: Callable[[], float] | None = None) -> list[HostEvent]:
        """(Re)connect if due, write what the session has to send, read, run the session.

        ``clock`` (on ``now``'s scale) reads the time again once the read returns: the bytes
        arrived then, not when the wait began, and TIME_SYNC's t4 must say so (an early t4
        shortens the round trip seen, and the best round trips, which the clock fit keeps, would
        be the most wrong)."""
        events: list[HostEvent] = []
        if self.link is None:
            if now < self._retry_at:
                return []
            events.append(self._open(now))
        link = self.link
        if link is None:
            return events
        try:
            self._send(link)
            data = link.read(65536, timeout_s=read_timeout_s)
        except LinkError as e:
            return [*events, self._lost(now, f"link error: {e}")]
        if clock is not None and data:
            now = clock()
        self.record(now, data, ROUTER)
        got = self.session.receive_data(data, now) + self.session.tick(now)
        for ev in got:
            if isinstance(ev, LinkLost):
                events.append(self._lost(now, f"session: {ev.reason}"))
                break
            if isinstance(ev, (Connected, Configured)):  # what a replay configures from
                self.record(now, encode(ev.info, seq=0, time_us=0), CONFIG)
            events.append(ev)
        if self.link is link:
            # what the session just made goes out now, not after the daemon's turn: a
            # TIME_SYNC request carries t1 = now, and every moment it waits here reads as a
            # slow request (the clock fit's band then sits high: stamps early)
            try:
                self._send(link)
            except LinkError as e:
                events.append(self._lost(now, f"link error: {e}"))
        return events

    def _send(self, link: Link) -> None:
        out = self.session.data_to_send()
        if out:
            link.write(out)

    # -- recording ---------------------------------------------------------------------------------

    def record(self, now: float, data: bytes, kind: int) -> None:
        """Append to the raw capture, if one is kept; a failing disk ends the capture only."""
        if self.capture is None:
            return
        try:
            self.capture.write(now, data, kind)
        except OSError as e:
            self.capture.close()
            self.capture = None
            self._report(f"{now:.2f}s capture stopped: {e}")

    def _report(self, problem: str) -> None:
        if self._on_problem is not None:
            self._on_problem(problem)

    # -- lifecycle ---------------------------------------------------------------------------------

    def _open(self, now: float) -> HostEvent:
        try:
            self.link = self.link_factory(self.url, **self.link_options)
        except LinkError as e:
            self._retry_at = now + self._backoff
            self._backoff = min(self._backoff * 2, self.backoff_max_s)
            return LinkDown(f"open failed: {e}", self._retry_at, opening=True)
        self._backoff = self.backoff_min_s
        self.totals.fold(self.session.decoder.stats)
        self.session = HostSession(self.session_config)
        self.session.connect(now)
        self.record(now, b"", RESTART)
        return LinkOpened(getattr(self.link, "name", self.url))

    def _lost(self, now: float, why: str) -> LinkDown:
        self.close_link(now)
        self._retry_at = now + self._backoff
        return LinkDown(why, self._retry_at)

    def close_link(self, now: float = 0.0) -> None:
        """Close the link if open; a close that fails is reported, the link dropped anyway."""
        link, self.link = self.link, None
        if link is None:
            return
        try:
            link.close()
        except OSError as e:
            self._report(f"{now:.2f}s closing {link.name} failed: {e}")

    @property
    def decoder_totals(self) -> dict[str, int]:
        return self.totals.decoder_with(self.session.decoder.stats)

    def close(self) -> None:
        self.close_link()
        if self.capture is not None:
            self.capture.close()
            self.capture = None


class CaptureReader:
    """A raw capture, replayed record by record through an observing HostSession.

    Each RESTART record starts a new connection (a new session, as the live reader did), each
    CONFIG record is the DEVICE_INFO the live pipeline took (reported as ``Configured``), each
    ROUTER record goes through the session's decoder and stream logic at the host time it arrived.
    ``poll`` returns one record's events; ``done`` tells when the file is exhausted.
    """

    def __init__(self, path: Path, session_config: HostConfig | None = None) -> None:
        cap = read_capture(path)
        self.path = path
        self.truncated = cap.truncated
        self._records = cap.chunks
        self._next = 0
        self.session_config = session_config or HostConfig()
        self.totals = ReaderTotals(decoder=_zero_decoder())
        self.session = HostSession(self.session_config)
        self.session.observe(0.0)

    @property
    def done(self) -> bool:
        return self._next >= len(self._records)

    @property
    def records(self) -> int:
        return len(self._records)

    def next_time(self) -> float | None:
        """Host time of the next record, or None at the end."""
        return self._records[self._next][0] if not self.done else None

    def poll(self, now: float | None = None, read_timeout_s: float = 0.0,
             clock: Callable[[], float] | None = None) -> list[HostEvent]:
        """The next record (``now`` and ``clock`` are the recording's own: unused)."""
        if self.done:
            return []
        t, kind, chunk = self._records[self._next]
        self._next += 1
        if kind == RESTART:
            self.totals.fold(self.session.decoder.stats)
            self.session = HostSession(self.session_config)
            self.session.observe(t)
            return [LinkOpened(str(self.path))]
        if kind == CONFIG:
            try:
                frame = decode_frame(chunk)
            except ProtocolError:
                return []
            if isinstance(frame.message, DeviceInfo):
                return [Configured(frame.message, ())]
            return []
        assert kind == ROUTER
        return self.session.receive_data(chunk, t)

    @property
    def decoder_totals(self) -> dict[str, int]:
        return self.totals.decoder_with(self.session.decoder.stats)

    def close(self) -> None:
        self._records = []
        self._next = 0
