"""The control language: one line, one JSON reply. Parsing and dispatch only; the daemon acts.

=========================  ========  =====================================================
command                    changes?  what it does
=========================  ========  =====================================================
``status``                 no        the daemon's status (as ``--stats-json`` writes it)
``metrics``                no        Prometheus text exposition
``help``                   no        the commands
``calibrate npose|tpose [S]`` yes    a guided pose calibration: what to do, a countdown of S
                                    seconds (default 3), then the first still moment in that pose
``calibrate gyro [MS]``    yes       the router's gyro-bias calibration (100..65535 ms)
``calibrate mag [MS]``     yes       the router's magnetometer calibration (raw mode: the daemon's
                                    own, from a fresh start, with the coverage still missing in
                                    ``status``; MS is ignored)
``calibrate acc``          yes       the accelerometers' (raw mode, the daemon's): their still
                                    poses collected afresh; lay each sensor still on each of its
                                    sides, ``status`` says which it still needs
``heading-reset``          yes       turn the body to face Unity's forward, tilt untouched
``record start|stop KIND`` yes       start or stop a recording: KIND ``bvh``, ``capture`` (the raw
                                    bytes) or ``poses`` (the take file), ``all`` for stop; the
                                    daemon names the file in its recording folder (``--record-dir``)
=========================  ========  =====================================================

A command that changes state is refused, saying why, on a connection that has not proved it is
the daemon's user (see :mod:`.control`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Protocol

__all__ = ["COMMANDS", "RECORDINGS", "Command", "CommandError", "Controllable", "execute", "parse"]

#: verb → (changes state, usage)
COMMANDS: dict[str, tuple[bool, str]] = {
    "status": (False, "status"),
    "metrics": (False, "metrics"),
    "help": (False, "help"),
    "calibrate": (True, "calibrate npose|tpose [SECONDS]|gyro [MS]|mag [MS]|acc"),
    "heading-reset": (True, "heading-reset"),
    "record": (True, "record start bvh|capture|poses, record stop bvh|capture|poses|all"),
}
RECORDINGS = ("bvh", "capture", "poses")
_DEFAULT_MS = {"gyro": 2000, "mag": 15000}


class CommandError(ValueError):
    """A line that is not a command; the message says what is wrong."""


@dataclass(frozen=True)
class Command:
    verb: str
    kind: str | None = None  #: calibrate's kind
    duration_ms: int | None = None  #: calibrate gyro|mag (acc: 0, the daemon's own routine)
    countdown_s: float = 3.0  #: calibrate npose|tpose
    action: str | None = None  #: record's start or stop

    @property
    def changes_state(self) -> bool:
        return COMMANDS[self.verb][0]


def parse(line: str) -> Command:
    words = line.split()
    if not words:
        raise CommandError("empty command")
    verb, args = words[0], words[1:]
    if verb not in COMMANDS:
        raise CommandError(f"unknown command {verb!r}; try help")
    if verb == "record":
        if len(args) != 2 or args[0] not in ("start", "stop") or \
                args[1] not in RECORDINGS + (("all",) if args[0] == "stop" else ()):
            raise CommandError(f"usage: {COMMANDS['record'][1]}")
        return Command(verb, args[1], action=args[0])
    if verb != "calibrate":
        if args:
            raise CommandError(f"{verb} takes no arguments; usage: {COMMANDS[verb][1]}")
        return Command(verb)
    if not args:
        raise CommandError(f"usage: {COMMANDS['calibrate'][1]}")
    kind = args[0]
    if kind in ("npose", "tpose"):
        if len(args) > 2:
            raise CommandError(f"usage: calibrate {kind} [SECONDS]")
        try:
            countdown = float(args[1]) if len(args) > 1 else 3.0
        except ValueError:
            raise CommandError(f"countdown {args[1]!r} is not a number of seconds") from None
        if not 0 <= countdown <= 60:
            raise CommandError("countdown must be 0..60 s")
        return Command(verb, kind, countdown_s=countdown)
    if kind in _DEFAULT_MS:
        if len(args) > 2:
            raise CommandError(f"usage: calibrate {kind} [MS]")
        try:
            ms = int(args[1]) if len(args) > 1 else _DEFAULT_MS[kind]
        except ValueError:
            raise CommandError(f"duration {args[1]!r} is not whole ms") from None
        if not 100 <= ms <= 65535:
            raise CommandError("duration must be 100..65535 ms")
        return Command(verb, kind, ms)
    if kind == "acc":
        if len(args) > 1:
            raise CommandError("usage: calibrate acc (the routine lasts as long as it takes)")
        return Command(verb, kind, 0)
    raise CommandError(f"unknown calibration {kind!r}: npose, tpose, gyro, mag, acc")


class Controllable(Protocol):
    """What a command acts on (the daemon). Each action returns a reply message or raises
    ValueError / RuntimeError saying why it cannot be done now."""

    def status(self) -> dict[str, Any]: ...

    def metrics(self) -> str: ...

    def calibrate_pose(self, kind: str, countdown_s: float) -> str: ...

    def calibrate_router(self, kind: str, duration_ms: int) -> str: ...

    def heading_reset(self) -> str: ...

    def record(self, action: str, kind: str) -> str: ...


def execute(target: Controllable, line: str, authorised: bool = True) -> str:
    """Parse and run one line; the reply is one line (JSON, or text for ``metrics``)."""
    try:
        cmd = parse(line)
    except CommandError as e:
        return json.dumps({"error": str(e)})
    if cmd.changes_state and not authorised:
        return json.dumps({"error": f"{cmd.verb} changes the suit's state: send 'auth TOKEN' "
                                    "first (the token file is readable only by the daemon's "
                                    "user), or use the Unix control socket"})
    try:
        if cmd.verb == "status":
            return json.dumps(target.status())
        if cmd.verb == "metrics":
            return target.metrics()
        if cmd.verb == "help":
            return json.dumps({"commands": [usage for _, usage in COMMANDS.values()],
                               "changing_state": [v for v, (c, _) in COMMANDS.items() if c]})
        if cmd.verb == "heading-reset":
            return json.dumps({"ok": target.heading_reset()})
        if cmd.verb == "record":
            assert cmd.action is not None and cmd.kind is not None
            return json.dumps({"ok": target.record(cmd.action, cmd.kind)})
        assert cmd.kind is not None
        if cmd.duration_ms is None:
            return json.dumps({"ok": target.calibrate_pose(cmd.kind, cmd.countdown_s)})
        return json.dumps({"ok": target.calibrate_router(cmd.kind, cmd.duration_ms)})
    except (ValueError, RuntimeError) as e:
        return json.dumps({"error": str(e)})
