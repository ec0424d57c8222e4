"""The daemon's local control socket: one line in, one reply out, loopback only by default.

Commands (a reply is one line of JSON, or text for ``metrics``):

* ``status`` — the daemon's status, as ``--stats-json`` writes it
* ``calibrate npose`` — take the next sample as an N-pose (sensor-to-segment and heading)
* ``heading-reset`` — turn the whole body to face Unity's forward again, tilt untouched
* ``calibrate gyro [MS]`` / ``calibrate mag [MS]`` — start the router's gyro-bias or
  magnetometer calibration (CALIBRATE); its result appears under ``calibration`` in status
* ``metrics`` — text metrics in the Prometheus exposition format, for a monitoring system
* ``help``

Non-blocking: :meth:`ControlServer.poll` is called from the daemon's loop.
"""

from __future__ import annotations

import json
import select
import socket
from collections.abc import Callable

__all__ = ["ControlServer"]


class ControlServer:
    def __init__(self, host: str, port: int, handler: Callable[[str], str],
                 allow_remote: bool = False) -> None:
        if not allow_remote and host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError(f"control socket on {host!r}: only loopback unless allowed "
                             "(it can recalibrate the suit)")
        self._server = socket.create_server((host, port))
        self._server.setblocking(False)
        self.address = self._server.getsockname()[:2]
        self._handler = handler
        self._clients: dict[socket.socket, bytearray] = {}
        self.commands = 0

    def poll(self) -> None:
        watch = [self._server, *self._clients]
        ready, _, _ = select.select(watch, [], [], 0)
        for s in ready:
            if s is self._server:
                try:
                    conn, _ = self._server.accept()
                except BlockingIOError:
                    continue
                conn.setblocking(False)
                self._clients[conn] = bytearray()
                continue
            try:
                data = s.recv(4096)
            except (BlockingIOError, ConnectionError):
                data = b""
            if not data:
                self._drop(s)
                continue
            buf = self._clients[s]
            buf += data
            if len(buf) > 4096:
                self._reply(s, json.dumps({"error": "line too long"}))
                self._drop(s)
                continue
            while b"\n" in buf:
                line, _, rest = bytes(buf).partition(b"\n")
                buf[:] = rest
                self.commands += 1
                try:
                    text = line.decode("utf-8").strip()
                except UnicodeDecodeError:
                    self._reply(s, json.dumps({"error": "not UTF-8"}))
                    continue
                self._reply(s, self._handler(text))

    def _reply(self, s: socket.socket, text: str) -> None:
        try:
            s.sendall(text.rstrip("\n").encode() + b"\n")
        except OSError:
            self._drop(s)

    def _drop(self, s: socket.socket) -> None:
        self._clients.pop(s, None)
        s.close()

    def close(self) -> None:
        for s in list(self._clients):
            self._drop(s)
        self._server.close()
