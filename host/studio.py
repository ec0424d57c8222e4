"""Several suits: one daemon process per suit, supervised.

``suitlink studio studio.toml`` reads a ``[studio]`` table (defaults every suit shares) and one
``[[suit]]`` table per suit (an ``actor`` name, the router's ``url``, and any key of
``suitlink host``'s config). Each suit gets a daemon of its own, a ``suitlink host`` process:

* **isolation**: a daemon that fails (a router that misbehaves, a crash) is restarted after a
  growing pause (1 s, doubling to 30 s) and the others never notice; where the machine has
  several cores, each daemon is pinned to its own (``sched_setaffinity``);
* **the actor everywhere the daemon can carry it**: recordings go to ``record_dir/ACTOR``, the
  LSL outlet (``lsl = true``) is named for the actor, the control socket is
  ``RUNDIR/ACTOR.sock``, the status lines and the studio's status file are labelled per actor;
* **one status**: the supervisor asks each daemon for its status over its control socket every
  ``status_every`` seconds and prints one line per actor; ``--stats-json`` gets them all.

The supervisor is a small loop over :class:`Suit` objects; :class:`Studio` takes the process
starter and the clock as arguments, so its restart logic is tested without real processes.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .config import KEYS, ConfigError
from .control import exchange
from .floor import SPACING_M
from .web import WEB_TOKEN_ENV, new_token

if TYPE_CHECKING:
    from .floor import Floor

__all__ = ["Studio", "StudioError", "Suit", "ask", "load_studio"]

ACTOR = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
BACKOFF_MIN_S = 1.0
BACKOFF_MAX_S = 30.0


class StudioError(ConfigError):
    """A studio file that cannot be used: names the file, the suit and the key."""


@dataclass
class Suit:
    actor: str
    ident: int
    settings: dict[str, Any]  #: suitlink host's config keys for this suit
    process: Any = None
    started_at: float = 0.0
    restarts: int = 0
    next_start: float = 0.0
    backoff_s: float = BACKOFF_MIN_S
    exits: list[str] = field(default_factory=list)
    last_status: dict[str, Any] | None = None
    core: int | None = None
    floor: tuple[float, float] = (0.0, 0.0)  #: where the actor stands on the floor, east/north m
    web_token: str | None = None  #: its live view's token, when the floor relays it


def load_studio(path: Path) -> tuple[dict[str, Any], list[Suit]]:
    """The studio table and the suits, checked: unknown keys, duplicate actors, bad names."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise StudioError(f"{path}: {e}") from None
    studio = data.pop("studio", {})
    suits_raw = data.pop("suit", [])
    if data:
        raise StudioError(f"{path}: unknown table(s) {sorted(data)}; a studio file has "
                          "[studio] and [[suit]]")
    allowed = set(KEYS) - {"duration", "actor", "actor_id"}
    for key in studio:
        if key not in allowed | {"status_every"}:
            raise StudioError(f"{path}: [studio] has an unknown key {key!r}")
    if not isinstance(suits_raw, list) or not suits_raw:
        raise StudioError(f"{path}: no [[suit]]: a studio needs at least one suit")
    suits: list[Suit] = []
    seen: set[str] = set()
    for n, raw in enumerate(suits_raw):
        where = f"{path}: suit {n + 1}"
        actor = raw.get("actor")
        if not isinstance(actor, str) or not ACTOR.match(actor):
            raise StudioError(f"{where}: actor must be a name of 1-32 letters, digits, _ or -")
        if actor in seen:
            raise StudioError(f"{where}: actor {actor!r} is there twice")
        seen.add(actor)
        if "url" not in raw:
            raise StudioError(f"{where} ({actor}): no url: which router is this suit's?")
        place = raw.get("floor", [SPACING_M * n, 0.0])
        if not (isinstance(place, list) and len(place) == 2
                and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        and abs(v) <= 1000 for v in place)):
            raise StudioError(f"{where} ({actor}): floor must be [east, north] in metres")
        settings = {k: v for k, v in studio.items() if k not in ("status_every", "web")}
        if "web" in studio:  # the floor's address; each daemon serves on loopback for it
            settings["web"] = "127.0.0.1:0"
        for key, value in raw.items():
            if key in ("actor", "floor"):
                continue
            if key not in allowed:
                raise StudioError(f"{where} ({actor}): unknown key {key!r}")
            settings[key] = value
        settings["actor"] = actor
        settings["actor_id"] = n + 1  # the datagrams' number: 1, 2, ... (0 is "no studio")
        if settings.get("lsl") is True:
            settings["lsl"] = actor
        elif settings.get("lsl") is False:
            settings.pop("lsl")
        settings["record_dir"] = str(Path(str(settings.get("record_dir", "."))) / actor)
        suits.append(Suit(actor, n + 1, settings,
                          floor=(float(place[0]), float(place[1]))))
    return studio, suits


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))  # a TOML basic string is a JSON string


Starter = Callable[[Suit, Path], Any]


def start_daemon(suit: Suit, config: Path) -> subprocess.Popen[bytes]:
    """A ``suitlink host`` for the suit, pinned to its core where there are several; what it
    says goes to ``ACTOR.log`` beside its config (appended across restarts)."""
    env = dict(os.environ)
    if suit.web_token is not None:
        env[WEB_TOKEN_ENV] = suit.web_token
    with config.with_suffix(".log").open("ab") as log:
        proc = subprocess.Popen([sys.executable, "-m", "suitlink", "host", "--config",
                                 str(config), "--status-every", "0"], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=log, env=env)
    if suit.core is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(proc.pid, {suit.core})
        except OSError as e:  # a container may refuse: the suit runs unpinned, and says so
            suit.exits.append(f"not pinned to core {suit.core}: {e}")
    return proc


class Studio:
    """The supervisor: start, watch, restart, ask for status."""

    def __init__(self, suits: list[Suit], run_dir: Path, *, start: Starter = start_daemon,
                 clock: Callable[[], float], cores: list[int] | None = None) -> None:
        self.suits = suits
        self.run_dir = run_dir
        self._start = start
        self.clock = clock
        cores = cores if cores is not None else sorted(os.sched_getaffinity(0)) \
            if hasattr(os, "sched_getaffinity") else []
        if len(cores) > 1:
            for k, s in enumerate(suits):
                s.core = cores[k % len(cores)]
        for s in suits:
            s.settings["control"] = f"unix:{self.control_path(s)}"
            if s.settings.get("web") and s.web_token is None:
                s.web_token = new_token()

    def floor(self, host: str, port: int) -> Floor:
        """The floor: every actor's live view on one page (each daemon must serve its own)."""
        from .floor import Floor, control_locator

        return Floor(host, port, [(s.actor, s.ident, s.floor,
                                   control_locator(self.control_path(s), ask), s.web_token)
                                  for s in self.suits])

    def control_path(self, suit: Suit) -> Path:
        return self.run_dir / f"{suit.actor}.sock"

    def config_path(self, suit: Suit) -> Path:
        return self.run_dir / f"{suit.actor}.toml"

    def write_config(self, suit: Suit) -> Path:
        path = self.config_path(suit)
        path.write_text("".join(f"{k} = {_toml_value(v)}\n" for k, v in suit.settings.items()),
                        encoding="utf-8")
        return path

    def poll(self) -> list[str]:
        """Start what is due, notice what exited; returns what happened, in words."""
        now = self.clock()
        said = []
        for s in self.suits:
            if s.process is None:
                if now >= s.next_start:
                    s.process = self._start(s, self.write_config(s))
                    s.started_at = now
                    pid = getattr(s.process, "pid", None)
                    if pid is not None:  # for an operator (or a test) who wants to signal it
                        (self.run_dir / f"{s.actor}.pid").write_text(f"{pid}\n")
                    said.append(f"{s.actor}: daemon started" +
                                (f" (restart {s.restarts})" if s.restarts else ""))
                continue
            code = s.process.poll()
            if code is None:
                if now - s.started_at > 10 * BACKOFF_MIN_S:
                    s.backoff_s = BACKOFF_MIN_S  # ran well for a while: a fresh start next time
                continue
            why = _log_tail(self.config_path(s).with_suffix(".log"))
            s.exits.append(f"{now:.1f}s exit {code}: {why}" if why else f"{now:.1f}s exit {code}")
            s.process = None
            s.restarts += 1
            s.next_start = now + s.backoff_s
            said.append(f"{s.actor}: daemon exited with {code}{': ' + why if why else ''}; "
                        f"restarting in {s.backoff_s:.0f} s (the other suits go on)")
            s.backoff_s = min(BACKOFF_MAX_S, s.backoff_s * 2)
        return said

    def ask_status(self, timeout_s: float = 1.0) -> dict[str, Any]:
        """Every suit's status, labelled by actor (None for a daemon that does not answer)."""
        out: dict[str, Any] = {}
        for s in self.suits:
            s.last_status = ask(self.control_path(s), "status", timeout_s)
            web = (s.last_status or {}).get("web") or {}
            out[s.actor] = {"id": s.ident, "running": s.process is not None,
                            "pid": getattr(s.process, "pid", None),
                            "restarts": s.restarts, "core": s.core, "exits": s.exits[-5:],
                            "control": str(self.control_path(s)),
                            "live_view": web.get("address"), "status": s.last_status}
        return out

    def stop(self) -> None:
        for s in self.suits:
            if s.process is not None:
                s.process.terminate()
        for s in self.suits:
            if s.process is not None:
                try:
                    s.process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    s.process.kill()
                s.process = None


def _log_tail(path: Path) -> str:
    """The last line a daemon wrote to its log (why it stopped, mostly)."""
    try:
        with path.open("rb") as f:
            f.seek(max(0, f.seek(0, 2) - 4096))
            text = f.read().decode(errors="replace")
    except OSError:
        return ""
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1][:200] if lines else ""


def ask(path: Path, line: str, timeout_s: float) -> dict[str, Any] | None:
    """One control command to a daemon over its Unix socket: its JSON reply, or None when it
    does not answer (not running, not yet listening, or a reply that is not JSON)."""
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(timeout_s)
            s.connect(str(path))
            buf = exchange(s, line)
    except OSError:
        return None
    try:
        reply = json.loads(buf)
    except ValueError:
        return None
    return reply if isinstance(reply, dict) else None


def status_line(actor: str, entry: dict[str, Any]) -> str:
    st = entry.get("status")
    if st is None:
        state = "running, not answering" if entry["running"] else "restarting"
        return f"{actor:<12} {state} (restarts {entry['restarts']})"
    dec = st.get("decoder", {})
    return (f"{actor:<12} {st.get('state', '?'):<10} {st.get('rate_hz', '?')} Hz  frames "
            f"{st.get('frames', 0)}  lost {dec.get('seq_lost', 0)}  poses {st.get('poses', 0)}  "
            f"restarts {entry['restarts']}")
