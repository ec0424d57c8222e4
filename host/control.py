"""The daemon's control socket: one line in, one reply out; hardened for a shared machine.

Where it listens: a loopback TCP port (``127.0.0.1:9751``; another address only when allowed
explicitly), or a Unix socket (``unix:/run/user/1000/suitlink.sock``) created with mode 0600.

Who may change state: reading (``status``, ``metrics``, ``help``) is open to any connection;
commands that change the suit's state (calibrations, heading reset) need proof of being the
daemon's user. On a Unix socket the file mode is that proof. On TCP, a connection first sends
``auth TOKEN``, the per-run token the daemon writes to a file only its owner can read
(:func:`token_path`; ``suitlink ctl`` reads it by itself).

What it refuses: anything that looks like HTTP (a request line or a header: a web page in the
operator's browser can reach loopback ports, and must not be able to command the suit) closes the
connection without executing a line of it; more than ``max_clients`` connections at once (the
newest is told and closed); a connection idle for ``idle_timeout_s``; a line over 4 KiB; bytes
that are not UTF-8. Nothing a client does can raise out of :meth:`ControlServer.poll`, which the
daemon's loop calls and which never blocks (``selectors``, so any number of descriptors).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import selectors
import socket
import stat
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ControlServer", "ControlStats", "exchange", "looks_like_http", "read_token", "token_path",
           "write_token"]

MAX_LINE = 4096
_HTTP_REQUEST = re.compile(rb"^[A-Z]{3,10} \S+ HTTP/\d")
_HTTP_HEADER = re.compile(rb"^(host|origin|user-agent|content-type|content-length|accept|"
                          rb"connection|referer|sec-[a-z-]+|upgrade)\s*:", re.IGNORECASE)
_HTTP_METHODS = (b"GET ", b"POST ", b"PUT ", b"HEAD ", b"OPTIONS ", b"DELETE ", b"PATCH ",
                 b"CONNECT ", b"TRACE ")

#: handler(line, authorised) → reply line
Handler = Callable[[str, bool], str]


def looks_like_http(line: bytes) -> bool:
    """An HTTP request line or header: what a browser sends before any body it was given."""
    return bool(_HTTP_REQUEST.match(line) or _HTTP_HEADER.match(line)
                or line.startswith(_HTTP_METHODS))


def _runtime_dir() -> Path:
    base = os.environ.get("XDG_RUNTIME_DIR")
    if base and Path(base).is_dir():
        return Path(base)
    d = Path(tempfile.gettempdir()) / f"suitlink-{os.getuid()}"
    d.mkdir(mode=0o700, exist_ok=True)
    st = d.stat()
    if st.st_uid != os.getuid() or stat.S_IMODE(st.st_mode) & 0o077:
        raise PermissionError(f"{d} is not a private directory of this user")
    return d


def token_path(host: str, port: int) -> Path:
    """Where the daemon listening on ``host:port`` keeps its control token."""
    safe = re.sub(r"[^A-Za-z0-9.-]", "_", host)
    return _runtime_dir() / f"suitlink-control-{safe}-{port}.token"


def write_token(path: Path) -> str:
    """A fresh random token in a file only this user can read (replacing an old one)."""
    token = secrets.token_hex(16)
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    return token


def read_token(path: Path) -> str:
    return path.read_text().strip()


@dataclass
class ControlStats:
    connections: int = 0
    commands: int = 0
    refused_http: int = 0
    refused_full: int = 0
    refused_auth: int = 0
    idle_closed: int = 0
    bad_lines: int = 0


class _Client:
    __slots__ = ("authorised", "buf", "last_s")

    def __init__(self, now_s: float, authorised: bool) -> None:
        self.buf = bytearray()
        self.last_s = now_s
        self.authorised = authorised


class ControlServer:
    """``address`` is ``(host, port)`` for TCP or a filesystem path (str or Path) for a Unix
    socket. ``handler(line, authorised)`` answers one command."""

    def __init__(self, address: tuple[str, int] | str | Path, handler: Handler, *,
                 allow_remote: bool = False, max_clients: int = 16, idle_timeout_s: float = 30.0,
                 token_file: Path | None = None) -> None:
        self._handler = handler
        self.max_clients = max_clients
        self.idle_timeout_s = idle_timeout_s
        self.stats = ControlStats()
        self._sel = selectors.DefaultSelector()
        self._clients: dict[socket.socket, _Client] = {}
        self.token: str | None = None
        self.token_file: Path | None = None
        self.unix_path: Path | None = None
        if isinstance(address, tuple):
            host, port = address
            if not allow_remote and host not in ("127.0.0.1", "localhost", "::1"):
                raise ValueError(f"control socket on {host!r}: only loopback unless allowed "
                                 "(it can recalibrate the suit)")
            self._server = socket.create_server((host, port))
            self.address: tuple[str, int] | str = self._server.getsockname()[:2]
            self.token_file = token_file or token_path(host, self.address[1])
            self.token = write_token(self.token_file)
        else:
            path = Path(address)
            if path.exists() and not path.is_socket():
                raise ValueError(f"{path}: exists and is not a socket")
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
            self._server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            old = os.umask(0o177)
            try:
                self._server.bind(str(path))
            finally:
                os.umask(old)
            os.chmod(path, 0o600)
            self._server.listen(16)
            self.unix_path = path
            self.address = str(path)
        self._server.setblocking(False)
        self._sel.register(self._server, selectors.EVENT_READ)

    @property
    def address_text(self) -> str:
        a = self.address
        return f"unix:{a}" if isinstance(a, str) else f"{a[0]}:{a[1]}"

    @property
    def clients(self) -> int:
        return len(self._clients)

    def poll(self, now_s: float = 0.0) -> None:
        """Accept, read and answer whatever is ready; close idle connections. Never blocks."""
        for key, _ in self._sel.select(0):
            s = key.fileobj
            assert isinstance(s, socket.socket)
            if s is self._server:
                self._accept(now_s)
            else:
                self._read(s, now_s)
        if self._clients:
            for s, c in list(self._clients.items()):
                if now_s - c.last_s > self.idle_timeout_s:
                    self.stats.idle_closed += 1
                    self._reply(s, {"error": f"idle for {self.idle_timeout_s:g} s: closed"})
                    self._drop(s)

    def _accept(self, now_s: float) -> None:
        for _ in range(64):  # a burst of connections is taken in one poll, boundedly
            try:
                conn, _ = self._server.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # out of descriptors: leave it in the backlog for later
                return
            self.stats.connections += 1
            if len(self._clients) >= self.max_clients:
                self.stats.refused_full += 1
                with contextlib.suppress(OSError):
                    conn.setblocking(False)
                    conn.send(json.dumps({"error": f"too many control connections "
                                                   f"(limit {self.max_clients})"}).encode() + b"\n")
                conn.close()
                continue
            conn.setblocking(False)
            self._clients[conn] = _Client(now_s, authorised=self.unix_path is not None)
            self._sel.register(conn, selectors.EVENT_READ)

    def _read(self, s: socket.socket, now_s: float) -> None:
        c = self._clients.get(s)
        if c is None:
            return
        try:
            data = s.recv(MAX_LINE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(s)
            return
        c.last_s = now_s
        c.buf += data
        while True:
            line, sep, rest = bytes(c.buf).partition(b"\n")
            if not sep:
                break
            c.buf[:] = rest
            if not self._line(s, c, line.rstrip(b"\r")):
                return
        if len(c.buf) > MAX_LINE:
            self.stats.bad_lines += 1
            self._reply(s, {"error": f"line longer than {MAX_LINE} bytes"})
            self._drop(s)
        elif c.buf and looks_like_http(bytes(c.buf)):
            self._refuse_http(s)

    def _line(self, s: socket.socket, c: _Client, raw: bytes) -> bool:
        """Answer one line; False if the connection was closed."""
        if looks_like_http(raw):
            self._refuse_http(s)
            return False
        try:
            text = raw.decode("utf-8").strip()
        except UnicodeDecodeError:
            self.stats.bad_lines += 1
            return self._reply(s, {"error": "not UTF-8"})
        if not text:
            return True
        self.stats.commands += 1
        words = text.split()
        if words[0] == "auth":
            ok = self.token is not None and len(words) == 2 and \
                secrets.compare_digest(words[1], self.token)
            if not ok:
                self.stats.refused_auth += 1
                return self._reply(s, {"error": "wrong token"})
            c.authorised = True
            return self._reply(s, {"ok": "authorised"})
        try:
            reply = self._handler(text, c.authorised)
        except Exception as e:  # one bad command must not stop the daemon: its error is the reply
            reply = json.dumps({"error": f"{type(e).__name__}: {e}"})
        return self._reply(s, reply)

    def _refuse_http(self, s: socket.socket) -> None:
        self.stats.refused_http += 1
        self._reply(s, {"error": "this is not an HTTP server: nothing was executed"})
        self._drop(s)

    def _reply(self, s: socket.socket, reply: str | dict[str, object]) -> bool:
        text = reply if isinstance(reply, str) else json.dumps(reply)
        try:
            s.sendall(text.rstrip("\n").encode() + b"\n")
        except OSError:
            self._drop(s)
            return False
        return True

    def _drop(self, s: socket.socket) -> None:
        if self._clients.pop(s, None) is not None:
            self._sel.unregister(s)
        s.close()

    def close(self) -> None:
        for s in list(self._clients):
            self._drop(s)
        self._sel.unregister(self._server)
        self._server.close()
        self._sel.close()
        if self.unix_path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.unix_path.unlink()
        if self.token_file is not None:
            with contextlib.suppress(FileNotFoundError):
                self.token_file.unlink()


def exchange(s: socket.socket, line: str) -> bytes:
    """A client's side: send one command line, read its one-line reply (b"" if the daemon
    closed without one)."""
    s.sendall(line.encode() + b"\n")
    reply = b""
    while not reply.endswith(b"\n"):
        chunk = s.recv(65536)
        if not chunk:
            break
        reply += chunk
    return reply
