"""The device side of a TCP link: a router reachable as pyserial's ``socket://HOST:PORT``.

One host at a time: a new connection replaces the old one (a host that crashed and reconnects
is served at once). While no host is connected, reads return nothing and writes are discarded
and counted, as bytes sent down an unplugged cable are.
"""

from __future__ import annotations

import select
import socket

from .link import LinkBase, LinkError

__all__ = ["TcpEndpoint"]


class TcpEndpoint(LinkBase):
    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        try:
            self._server = socket.create_server((host, port), reuse_port=False)
        except OSError as e:
            raise LinkError(f"cannot listen on {host}:{port}: {e}") from e
        self._server.setblocking(False)
        self.host, self.port = self._server.getsockname()[:2]
        self.name = f"tcp {self.host}:{self.port}"
        self._client: socket.socket | None = None
        self.connections = 0
        self.discarded = 0

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    @property
    def connected(self) -> bool:
        return self._client is not None

    def _accept(self) -> None:
        try:
            conn, _ = self._server.accept()
        except BlockingIOError:
            return
        if self._client is not None:
            self._client.close()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = conn
        self.connections += 1

    def _drop(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def _read(self, max_bytes: int, timeout_s: float | None) -> bytes:
        watch = [self._server] + ([self._client] if self._client else [])
        ready, _, _ = select.select(watch, [], [], timeout_s)
        if self._server in ready:
            self._accept()
        if self._client is None or self._client not in ready:
            return b""
        try:
            data = self._client.recv(max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            self._drop()
            return b""
        if not data:  # the host hung up; wait for the next one
            self._drop()
        return data

    def _write(self, data: bytes) -> None:
        self._accept()
        if self._client is None:
            self.discarded += len(data)
            return
        try:
            self._client.sendall(data)
        except BlockingIOError:
            self.discarded += len(data)  # the host is not reading: drop, as a radio would
        except OSError:
            self._drop()
            self.discarded += len(data)

    def _close(self) -> None:
        self._drop()
        self._server.close()

