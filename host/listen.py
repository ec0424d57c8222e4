"""``suitlink listen``: receive what the daemon sends, check it, and count rate, loss, latency.

The tool to see that Unity will get what it should: every native datagram is decoded and
verified (size, magic, CRC, version); sequence gaps are losses (per actor, when several suits
send to one port); latency is the receive time
minus the send time stamped in the datagram (both on this machine's clock).
"""

from __future__ import annotations

import socket
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from . import mxtp, native, vmc

__all__ = ["ListenStats", "Listener"]


@dataclass
class ListenStats:
    received: int = 0
    invalid: int = 0
    lost: int = 0
    reordered: int = 0
    calibrated: int = 0
    first_s: float | None = None
    last_s: float | None = None
    latency_us: deque[float] = field(default_factory=lambda: deque(maxlen=10000))
    last_error: str = ""

    def summary(self) -> dict[str, object]:
        span = (self.last_s - self.first_s) if self.first_s is not None and self.last_s else 0.0
        lat = np.array(self.latency_us) if self.latency_us else np.zeros(0)
        return {
            "received": self.received, "invalid": self.invalid, "lost": self.lost,
            "reordered": self.reordered, "calibrated": self.calibrated,
            "rate_hz": round((self.received - 1) / span, 2) if span > 0 else 0.0,
            "latency_p50_us": float(np.percentile(lat, 50)) if lat.size else None,
            "latency_p99_us": float(np.percentile(lat, 99)) if lat.size else None,
            "last_error": self.last_error,
        }


class Listener:
    """Receives one format: ``native`` (sequence, CRC, latency), ``vmc`` (bundles with every
    bone), ``mxtp`` (sample counter, 23 segments)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 9750, fmt: str = "native") -> None:
        if fmt not in ("native", "vmc", "mxtp"):
            raise ValueError(f"unknown format {fmt!r}")
        self.format = fmt
        self.bones: dict[str, list[float]] = {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind((host, port))
        self.address = self.sock.getsockname()
        self.stats = ListenStats()
        self.last: native.NativeDatagram | None = None
        self._next_seq: dict[int, int] = {}  #: per actor (native, MXTP): each counts its own
        self.actors: set[int] = set()

    def poll(self, timeout_s: float = 0.0) -> int:
        """Take every datagram waiting (after up to ``timeout_s`` for the first)."""
        self.sock.settimeout(timeout_s if timeout_s > 0 else 0.0)  # 0.0: non-blocking
        n = 0
        while True:
            try:
                data = self.sock.recv(4096)
            except (BlockingIOError, TimeoutError):
                return n
            self.sock.settimeout(0.0)
            self.feed(data, time.monotonic(), time.time_ns() // 1000)
            n += 1

    def feed(self, data: bytes, now_s: float, wall_us: int) -> None:
        st = self.stats
        try:
            seq, flags, sent_us, actor = self._decode(data)
        except ValueError as e:  # NativeError is a ValueError too
            st.invalid += 1
            st.last_error = str(e)
            return
        st.received += 1
        st.first_s = now_s if st.first_s is None else st.first_s
        st.last_s = now_s
        self.actors.add(actor)
        if seq is not None:
            expected = self._next_seq.get(actor)
            if expected is not None:
                gap = (seq - expected) & 0xFFFFFFFF
                if gap < 0x80000000:
                    st.lost += gap
                else:
                    st.reordered += 1
            self._next_seq[actor] = (seq + 1) & 0xFFFFFFFF
        st.calibrated += bool(flags & native.FLAG_CALIBRATED)
        if sent_us is not None:
            st.latency_us.append(wall_us - sent_us)

    def _decode(self, data: bytes) -> tuple[int | None, int, int | None, int]:
        """(sequence or None, flags, send time µs or None, actor); ValueError if invalid."""
        if self.format == "native":
            d = native.decode(data)
            self.last = d
            return d.seq, d.flags, d.host_time_us, d.actor
        if self.format == "mxtp":
            head, _, quat = mxtp.decode(data)
            if not np.allclose(np.linalg.norm(quat, axis=1), 1, atol=1e-4):
                raise ValueError("MXTP quaternion not of unit length")
            return int(head["sample"]), native.FLAG_CALIBRATED, None, int(head["character"])
        msgs = vmc.parse_bundle(data)
        names = [m[1][0] for m in msgs if m[0] == "/VMC/Ext/Bone/Pos"]
        if len(names) != len(vmc.BONES) or msgs[0][0] != "/VMC/Ext/T":
            raise ValueError(f"VMC bundle with {len(names)} bones, expected {len(vmc.BONES)}")
        for addr, args in msgs:
            if addr == "/VMC/Ext/Bone/Pos":
                self.bones[str(args[0])] = [float(a) for a in args[1:]]  # type: ignore[arg-type]
        return None, native.FLAG_CALIBRATED, None, 0

    def close(self) -> None:
        self.sock.close()
