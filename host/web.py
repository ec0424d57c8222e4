"""The live view: the daemon serves a web page of the suit and streams it poses and status.

Three parts, one module (it owns the socket):

* :class:`WebHub`, the core, without I/O: the newest pose and the newest status, each client's
  view of them, and the requests the pages sent. The daemon publishes into it and never waits:
  a client that cannot keep up gets the newest pose when it is ready again and the ones in
  between are dropped and counted, never queued. Pose messages go to each client at most
  ``max_pose_hz`` a second; status four times a second. Requests that change the suit's state
  (calibrations, heading reset) need the page's token; reading needs nothing.
* :class:`WebServer`: the `websockets` library's threaded server on loopback (by default):
  the static page (``host/web/``) over HTTP, the messages over a WebSocket at ``/ws``. It
  refuses a WebSocket whose Origin is not the page's own, and any request whose Host is not the
  address it serves (a page from elsewhere, or a DNS-rebound name, gets 403).
* :class:`WebListener`, the daemon's listener that turns a pose into the page's message (joint
  positions by forward kinematics, rotations, the sensors' presence and status bits).

Messages (JSON, ``"t"`` says which; docs/liveview.md has every field): ``hello`` once, ``pose``,
``status``, ``reply`` (to a request ``{"id": N, "command": "calibrate npose", "token": T}``).
"""

from __future__ import annotations

import hmac
import json
import mimetypes
import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..fusion.quaternion import mul as q_mul
from ..fusion.skeleton import (
    PARENTS,
    SEGMENTS,
    SENSOR_NAMES,
    SENSOR_SEGMENTS,
    BodyModel,
    forward_kinematics,
)
from .commands import CommandError, parse
from .pipeline import Pose

__all__ = ["SCHEMA", "STATIC_DIR", "WEB_TOKEN_ENV", "WebHub", "WebListener", "WebServer"]

SCHEMA = 1
STATIC_DIR = Path(__file__).resolve().with_name("web")
MAX_REQUEST = 4096
#: the environment variable a supervisor sets to give a daemon its live view's token (the
#: studio's floor relays the daemon's page and needs it)
WEB_TOKEN_ENV = "SUITLINK_WEB_TOKEN"
#: the page loads only its own files (the import map is the one inline script), talks only to
#: its own socket, and may not be framed by another site
CSP = ("default-src 'self'; connect-src 'self'; img-src 'self' data:; frame-ancestors 'none'; "
       "script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'")


@dataclass
class Channel:
    """One suit's newest pose, truth and status (a daemon's hub has one; the studio's floor one
    per actor)."""

    pose: str | Callable[[], str] | None = None
    pose_version: int = 0
    encoded: tuple[int, str] = (0, "")  #: the newest pose, encoded once for all pages
    truth: str | Callable[[], str] | None = None  #: the emulator's truth, when it is known
    truth_version: int = 0
    status: str | None = None
    status_version: int = 0


@dataclass
class Seen:
    """What one page was last sent of one channel."""

    pose_version: int = 0
    status_version: int = 0
    truth_version: int = 0
    last_pose_s: float = -1e9


@dataclass
class ClientView:
    """What one page has been sent, and what is waiting for it."""

    ident: int
    seen: dict[str, Seen] = field(default_factory=dict)
    poses_sent: int = 0
    poses_dropped: int = 0  #: poses published while this client was busy or rate-limited
    replies: deque[str] = field(default_factory=lambda: deque(maxlen=32))
    hello_sent: bool = False
    max_pose_hz: float = 120.0  #: this page's pace (at most the hub's; ?max_pose_hz=N asks less)


@dataclass(frozen=True)
class PageRequest:
    client: int
    ident: Any
    line: str
    authorised: bool
    actor: str = ""  #: the channel the request is for (the floor's pages name an actor)


class WebHub:
    """The state between the daemon (publishing) and the pages (taking): thread-safe, never
    blocking the publisher, time passed in by the caller.

    Everything published goes to a channel, ``""`` for a daemon's one suit; the studio's floor
    (:mod:`.floor`) keeps a channel per actor, and then a request must name one of
    ``actors``."""

    def __init__(self, token: str, *, max_pose_hz: float = 120.0, max_clients: int = 8,
                 max_pending: int = 32, actors: list[dict[str, Any]] | None = None) -> None:
        self.token = token
        self.max_pose_hz = max_pose_hz
        self.max_clients = max_clients
        self.actors = actors  #: the floor's actors (name, id, offset), told to every page
        self._cond = threading.Condition()
        self._channels: dict[str, Channel] = {}
        self._clients: dict[int, ClientView] = {}
        self._next_id = 1
        self._requests: deque[PageRequest] = deque()
        self._max_pending = max_pending
        self.refused_clients = 0
        self.bad_requests = 0

    def _channel(self, name: str) -> Channel:
        ch = self._channels.get(name)
        if ch is None:
            ch = self._channels[name] = Channel()
        return ch

    # -- the daemon's side ------------------------------------------------------------------------

    def publish_pose(self, message: str | Callable[[], str], channel: str = "") -> None:
        """The newest pose: its message, or a function that makes it (called on a page's
        thread, once, when a page first needs this pose: the daemon's thread never encodes)."""
        with self._cond:
            ch = self._channel(channel)
            ch.pose = message
            ch.pose_version += 1
            self._cond.notify_all()

    def publish_truth(self, message: str | Callable[[], str], channel: str = "") -> None:
        """The emulator's ground truth of the newest sample (a message or a function making
        it, as for poses); pages get it with their next pose."""
        with self._cond:
            ch = self._channel(channel)
            ch.truth = message
            ch.truth_version += 1

    def publish_status(self, message: str, channel: str = "") -> None:
        with self._cond:
            ch = self._channel(channel)
            ch.status = message
            ch.status_version += 1
            self._cond.notify_all()

    def take_requests(self, actor: str | None = None) -> list[PageRequest]:
        """The pages' requests waiting (only those for ``actor``, when given)."""
        with self._cond:
            out = [r for r in self._requests if actor is None or r.actor == actor]
            for r in out:
                self._requests.remove(r)
            return out

    def answer(self, request: PageRequest, reply: dict[str, Any]) -> None:
        tag = {"actor": request.actor} if self.actors is not None else {}
        msg = json.dumps({"t": "reply", "id": request.ident, **reply, **tag})
        with self._cond:
            c = self._clients.get(request.client)
            if c is not None:
                c.replies.append(msg)
                self._cond.notify_all()

    def stats(self) -> dict[str, Any]:
        with self._cond:
            return {"clients": len(self._clients), "refused_clients": self.refused_clients,
                    "bad_requests": self.bad_requests,
                    "poses_sent": sum(c.poses_sent for c in self._clients.values()),
                    "poses_dropped": sum(c.poses_dropped for c in self._clients.values())}

    # -- the pages' side ---------------------------------------------------------------------------

    def connect(self, max_pose_hz: float | None = None) -> int | None:
        """A new page (at most ``max_pose_hz`` poses a second, if it asks for fewer than the
        hub's); None when there are ``max_clients`` already."""
        with self._cond:
            if len(self._clients) >= self.max_clients:
                self.refused_clients += 1
                return None
            ident = self._next_id
            self._next_id += 1
            pace = self.max_pose_hz if max_pose_hz is None else min(self.max_pose_hz,
                                                                    max_pose_hz)
            self._clients[ident] = ClientView(ident, seen={
                name: Seen(pose_version=ch.pose_version) for name, ch in self._channels.items()},
                max_pose_hz=pace)
            return ident

    def disconnect(self, ident: int) -> None:
        with self._cond:
            self._clients.pop(ident, None)

    def hello(self) -> str:
        msg: dict[str, Any] = {"t": "hello", "schema": SCHEMA, "segments": list(SEGMENTS),
                               "parents": [int(p) for p in PARENTS],
                               "sensors": list(SENSOR_NAMES),
                               "sensor_segments": [int(i) for i in SENSOR_SEGMENTS],
                               "max_pose_hz": self.max_pose_hz}
        if self.actors is not None:
            msg["actors"] = self.actors
        return json.dumps(msg)

    def due(self, ident: int, now_s: float) -> tuple[list[str], float]:
        """The messages to send this client now, and how long until it may get the next pose
        (0 when nothing newer is waiting: wait for a publish). Skipped poses are counted."""
        poses: list[tuple[str, int, str | Callable[[], str]]] = []
        truths: list[str | Callable[[], str]] = []
        with self._cond:
            c = self._clients[ident]
            out: list[str] = []
            if not c.hello_sent:
                c.hello_sent = True
                out.append(self.hello())
            while c.replies:
                out.append(c.replies.popleft())
            wait = 0.0
            for name, ch in self._channels.items():
                seen = c.seen.setdefault(name, Seen())
                if ch.status is not None and seen.status_version != ch.status_version:
                    seen.status_version = ch.status_version
                    out.append(ch.status)
                if ch.pose is None or seen.pose_version == ch.pose_version:
                    continue
                gap = 1.0 / c.max_pose_hz - (now_s - seen.last_pose_s)
                if gap > 0:
                    wait = gap if wait == 0 else min(wait, gap)
                    continue
                c.poses_dropped += ch.pose_version - seen.pose_version - 1
                seen.pose_version = ch.pose_version
                seen.last_pose_s = now_s
                c.poses_sent += 1
                poses.append((name, ch.pose_version, ch.pose))
                if ch.truth is not None and seen.truth_version != ch.truth_version:
                    seen.truth_version = ch.truth_version
                    truths.append(ch.truth)
        for name, version, source in poses:
            out.append(self._encode(name, version, source))
        out.extend(t if isinstance(t, str) else t() for t in truths)
        return out, wait

    def _encode(self, channel: str, version: int, source: str | Callable[[], str]) -> str:
        if isinstance(source, str):
            return source
        with self._cond:
            ch = self._channel(channel)
            if ch.encoded[0] == version:
                return ch.encoded[1]
        message = source()  # outside the lock: the publisher never waits for it
        with self._cond:
            if version >= ch.encoded[0]:
                ch.encoded = (version, message)
        return message

    def wait(self, timeout_s: float) -> None:
        """Sleep until something is published for anyone, or the timeout."""
        with self._cond:
            self._cond.wait(timeout_s)

    def receive(self, ident: int, text: str) -> str | None:
        """A message from a page: a request for the daemon (queued; its reply comes later), or
        an immediate refusal (returned)."""
        def refuse(why: str, req_id: Any = None) -> str:
            self.bad_requests += 1
            return json.dumps({"t": "reply", "id": req_id, "ok": False, "error": why})
        if len(text) > MAX_REQUEST:
            return refuse(f"a request is at most {MAX_REQUEST} bytes")
        try:
            msg = json.loads(text)
        except ValueError:
            return refuse("not JSON")
        if not isinstance(msg, dict) or not isinstance(msg.get("command"), str):
            return refuse('expected {"id": ..., "command": "...", "token": "..."}',
                          msg.get("id") if isinstance(msg, dict) else None)
        req_id = msg.get("id")
        actor = ""
        if self.actors is not None:
            names = [a["name"] for a in self.actors]
            actor = msg.get("actor")  # type: ignore[assignment]
            if actor not in names:
                return refuse(f"which actor? a request on the studio's floor names one of "
                              f"{names} (\"actor\": ...)", req_id)
        try:
            cmd = parse(msg["command"])
        except CommandError as e:
            return refuse(str(e), req_id)
        token = msg.get("token")
        authorised = isinstance(token, str) and hmac.compare_digest(token, self.token)
        if cmd.changes_state and not authorised:
            return refuse("this command changes the suit's state: it needs the page's token "
                          "(the address the daemon printed, #token=...)", req_id)
        with self._cond:
            if len(self._requests) >= self._max_pending:
                return refuse("busy: too many requests waiting", req_id)
            self._requests.append(PageRequest(ident, req_id, msg["command"], authorised,
                                              actor))
        return None


class WebListener:
    """The daemon's listener for the live view: at most the hub's pose rate, one message each."""

    name = "web"

    def __init__(self, hub: WebHub, model: Callable[[], BodyModel]) -> None:
        self.hub = hub
        self._model = model
        self._last_s = -1e9
        self._last_pose: Pose | None = None

    def on_pose(self, pose: Pose, now_s: float, wall_us: int) -> bool | None:
        if now_s - self._last_s < 1.0 / self.hub.max_pose_hz:
            return None  # the page could not show it: not worth the forward kinematics
        self._last_s = now_s
        self._last_pose = pose
        model = self._model()
        self.hub.publish_pose(lambda: pose_message(pose, model, wall_us))
        return None

    def on_truth(self, time_us: int, seq: int, q_segment: np.ndarray, root_m: np.ndarray) -> None:
        """The emulator's truth of a sample (Router.truth_tap), from the emulator's thread: the
        ghost is drawn in the newest pose's output frame (its heading reset) with the pose's
        pelvis, so it shows the orientation error, not the translation's."""
        pose = self._last_pose
        if pose is None:
            return
        model = self._model()
        self.hub.publish_truth(lambda: truth_message(seq, time_us, q_segment, pose, model))

    def close(self) -> None:
        return None


def truth_message(seq: int, time_us: int, q_segment: np.ndarray, pose: Pose,
                  model: BodyModel) -> str:
    q = q_mul(pose.world, q_segment)  # magnetic ENU -> the pose's output frame
    joints = forward_kinematics(q, model, pose.root_m)
    return json.dumps({"t": "truth", "seq": seq, "time_us": time_us,
                       "joints": np.round(joints, 4).tolist()}, separators=(",", ":"))


def pose_message(pose: Pose, model: BodyModel, wall_us: int) -> str:
    joints = forward_kinematics(pose.q_global, model, pose.root_m)
    return json.dumps({
        "t": "pose", "seq": pose.seq, "time_us": pose.device_time_us, "wall_us": wall_us,
        "calibrated": bool(pose.calibrated), "from_device": bool(pose.from_device),
        "root": np.round(pose.root_m, 4).tolist(),
        "joints": np.round(joints, 4).tolist(),
        "q": np.round(pose.q_global, 5).tolist(),
        "present": pose.present.astype(int).tolist(),
        "status": pose.status.astype(int).tolist(),
    }, separators=(",", ":"))


class WebServer:
    """The page and its WebSocket, on a thread of their own."""

    def __init__(self, hub: WebHub, host: str = "127.0.0.1", port: int = 0, *,
                 static_dir: Path = STATIC_DIR, clock: Callable[[], float] = time.monotonic) \
            -> None:
        from websockets.sync.server import serve

        self.hub = hub
        self.static_dir = static_dir
        self.clock = clock
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(16)
        self.host, self.port = host, sock.getsockname()[1]
        shown = f"[{host}]" if ":" in host else host
        self.allowed_hosts = {f"{shown}:{self.port}", f"localhost:{self.port}"}
        if host in ("127.0.0.1", "::1"):
            self.allowed_hosts |= {f"127.0.0.1:{self.port}", f"[::1]:{self.port}"}
        self.refused_http = 0
        self._server = serve(self._handle, sock=sock, process_request=self._http,
                             compression=None, max_size=MAX_REQUEST)
        self._thread = threading.Thread(target=self._server.serve_forever, name="web",
                                        daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        shown = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{shown}:{self.port}/#token={self.hub.token}"

    def _http(self, connection: Any, request: Any) -> Any:
        from websockets.datastructures import Headers
        from websockets.http11 import Response

        host = request.headers.get("Host", "")
        if host not in self.allowed_hosts:
            self.refused_http += 1
            return connection.respond(403, f"this server answers for {sorted(self.allowed_hosts)}")
        path = request.path.split("?", 1)[0]
        if path == "/ws":
            origin = request.headers.get("Origin")
            if origin != f"http://{host}":
                self.refused_http += 1
                return connection.respond(403, "the live view's socket is for its own page only")
            try:
                _page_rate(request.path)
            except ValueError as e:
                self.refused_http += 1
                return connection.respond(400, str(e))
            return None  # the WebSocket handshake goes on
        name = "index.html" if path in ("", "/") else path.lstrip("/")
        file = (self.static_dir / name).resolve()
        if not file.is_relative_to(self.static_dir) or not file.is_file():
            return connection.respond(404, f"{path}: not part of the live view")
        kind = mimetypes.guess_type(file.name)[0] or "application/octet-stream"
        if file.suffix in (".js", ".mjs"):
            kind = "text/javascript"
        body = file.read_bytes()
        headers = Headers([("Content-Type", f"{kind}; charset=utf-8" if kind.startswith("text")
                            else kind), ("Content-Length", str(len(body))),
                           ("Cache-Control", "no-cache"), ("X-Frame-Options", "DENY"),
                           ("Content-Security-Policy", CSP)])
        return Response(200, "OK", headers, body)

    def _handle(self, ws: Any) -> None:
        from websockets.exceptions import ConnectionClosed

        ident = self.hub.connect(_page_rate(ws.request.path))
        if ident is None:
            ws.close(1013, "too many pages open")
            return
        try:
            while True:
                msgs, wait = self.hub.due(ident, self.clock())
                for m in msgs:
                    ws.send(m)  # blocks on a slow page; the hub keeps only the newest pose
                try:
                    text = ws.recv(timeout=0)
                except TimeoutError:
                    text = None
                if isinstance(text, str):
                    refusal = self.hub.receive(ident, text)
                    if refusal is not None:
                        ws.send(refusal)
                    continue
                if text is not None:  # binary: not a request this server speaks
                    ws.send(json.dumps({"t": "reply", "id": None, "ok": False,
                                        "error": "requests are JSON text"}))
                    continue
                if not msgs:
                    self.hub.wait(wait if wait > 0 else 0.05)
        except ConnectionClosed:
            return
        finally:
            self.hub.disconnect(ident)

    def close(self) -> None:
        self._server.shutdown()
        self._thread.join(timeout=5)


def _page_rate(path: str) -> float | None:
    """The pose rate a client asks for with ``/ws?max_pose_hz=N`` (the studio's floor asks for
    its own), or None."""
    from urllib.parse import parse_qs, urlsplit

    values = parse_qs(urlsplit(path).query).get("max_pose_hz")
    if not values:
        return None
    try:
        hz = float(values[0])
    except ValueError:
        hz = float("nan")
    if not 0.1 <= hz <= 1000:
        raise ValueError(f"max_pose_hz={values[0]!r}: a rate from 0.1 to 1000 poses a second")
    return hz


def new_token() -> str:
    return secrets.token_urlsafe(18)
