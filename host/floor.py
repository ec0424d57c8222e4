"""The studio's floor: every actor of ``suitlink studio`` (or ``demo --suits N``) in one live view.

Each suit's daemon serves its own live view on a loopback port of its choosing, with a token the
supervisor gave it (``SUITLINK_WEB_TOKEN``). The floor is one more page server, at the address
the studio names: a :class:`WebHub` with a channel per actor, fed by a :class:`Relay` per actor
that is a client of that daemon's live view. A relay finds its daemon through the daemon's
control socket (its status says where the page is served), so a restarted daemon on a new port
is found again; it tags every message with the actor (``"actor": NAME``, appended: the page
routes by it) and carries the floor's requests to the daemon, with the daemon's token only when
the request came with the floor's.

Nothing here waits on a daemon from the supervisor's loop: each relay has a thread, and a daemon
that is gone only leaves its actor's channel quiet (the page shows it as not streaming) and its
requests answered with the reason.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .web import PageRequest, WebHub, WebServer, new_token

__all__ = ["Floor", "Relay", "tag"]

#: where each actor stands on the floor by default: a row along east, this far apart (inertial
#: suits know only where each started, so the studio places them; ``floor = [E, N]`` per suit)
SPACING_M = 1.5
KIND = re.compile(r'\{"t": ?"(\w+)"')


def tag(text: str, actor: str) -> str:
    """A daemon's message with the actor appended (last, so it wins over a daemon's own
    ``actor`` field in every JSON reader)."""
    if not text.endswith("}"):
        raise ValueError(f"not a JSON object: {text[:40]!r}")
    return f"{text[:-1]},\"actor\":{json.dumps(actor)}}}"


Locate = Callable[[], "str | None"]


class Relay:
    """One actor's daemon, relayed onto the floor's hub (a thread; see the module's words)."""

    def __init__(self, hub: WebHub, actor: str, locate: Locate, token: str | None, *,
                 retry_s: float = 0.5) -> None:
        self.hub = hub
        self.actor = actor
        self.locate = locate  #: the daemon's live-view address (host:port), None if unknown
        self.token = token  #: the daemon's live-view token
        self.retry_s = retry_s
        self.state = "looking for the daemon"
        self.connects = 0
        self.relayed = 0
        self._pending: dict[int, PageRequest] = {}
        self._next_id = 1
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"floor {actor}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from websockets.exceptions import WebSocketException

        while not self._stop.is_set():
            address = self.locate()
            if address is None:
                self.state = "daemon not running or not serving its live view"
                self._refuse_waiting(self.state)
                self._stop.wait(self.retry_s)
                continue
            try:
                self._relay(address)
            except (OSError, WebSocketException) as e:
                self.state = f"lost the daemon's live view at {address}: {e}"
            self._refuse_waiting(self.state)
            self._stop.wait(self.retry_s)

    def _relay(self, address: str) -> None:
        from websockets.sync.client import connect
        from websockets.typing import Origin

        # no more poses from the daemon than the floor sends on (it encodes each for us)
        url = f"ws://{address}/ws?max_pose_hz={self.hub.max_pose_hz:g}"
        with connect(url, origin=Origin(f"http://{address}"), proxy=None, compression=None,
                     open_timeout=2.0, max_size=1 << 20) as ws:
            self.connects += 1
            self.state = f"relaying {address}"
            while not self._stop.is_set():
                for req in self.hub.take_requests(self.actor):
                    ident = self._next_id
                    self._next_id += 1
                    self._pending[ident] = req
                    ws.send(json.dumps({"id": ident, "command": req.line,
                                        "token": self.token if req.authorised else None}))
                try:
                    text = ws.recv(timeout=0.02)
                except TimeoutError:
                    continue
                if isinstance(text, str):
                    self._forward(text)

    def _forward(self, text: str) -> None:
        kind = KIND.match(text)  # every daemon message opens with its type: {"t": "pose", ...
        what = kind.group(1) if kind else None
        if what == "pose":
            self.hub.publish_pose(tag(text, self.actor), self.actor)
        elif what == "status":
            self.hub.publish_status(tag(text, self.actor), self.actor)
        elif what == "truth":
            self.hub.publish_truth(tag(text, self.actor), self.actor)
        elif what == "reply":
            msg = json.loads(text)
            req = self._pending.pop(msg.get("id"), None)
            if req is not None:
                self.hub.answer(req, {k: v for k, v in msg.items()
                                      if k not in ("t", "id", "actor")})
        else:
            return  # hello (the floor says its own) or a newer daemon's message
        self.relayed += 1

    def _refuse_waiting(self, why: str) -> None:
        for req in list(self._pending.values()) + self.hub.take_requests(self.actor):
            self.hub.answer(req, {"ok": False, "command": req.line,
                                  "error": f"{self.actor}: {why}"})
        self._pending.clear()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def control_locator(control: Path, ask: Callable[[Path, str, float], dict[str, Any] | None]) \
        -> Locate:
    """Where a daemon serves its live view, from its status over its control socket."""
    def locate() -> str | None:
        status = ask(control, "status", 0.5)
        web = (status or {}).get("web") or {}
        address = web.get("address")
        return address if isinstance(address, str) else None
    return locate


class Floor:
    """The floor's server and a relay per actor.

    ``actors`` are (name, id, (east, north) metres, locate, daemon token)."""

    def __init__(self, host: str, port: int,
                 actors: list[tuple[str, int, tuple[float, float], Locate, str | None]], *,
                 max_pose_hz: float = 60.0, clock: Callable[[], float] = time.monotonic) -> None:
        described = [{"name": name, "id": ident, "offset": [float(e), float(n)]}
                     for name, ident, (e, n), _, _ in actors]
        self.hub = WebHub(new_token(), max_pose_hz=max_pose_hz, actors=described)
        self.server = WebServer(self.hub, host, port, clock=clock)
        self.relays = [Relay(self.hub, name, locate, token)
                       for name, _, _, locate, token in actors]

    @property
    def url(self) -> str:
        return self.server.url

    def stats(self) -> dict[str, Any]:
        return {"address": f"{self.server.host}:{self.server.port}", **self.hub.stats(),
                "relays": {r.actor: {"state": r.state, "connects": r.connects,
                                     "relayed": r.relayed} for r in self.relays}}

    def close(self) -> None:
        for r in self.relays:
            r.close()
        self.server.close()
