"""``suitlink ctl``: one command to a daemon's control socket, with no heavy imports.

It starts in a few tens of milliseconds (no numpy, no daemon, no emulator): the standard
library and :mod:`suitlink.host.control`'s token helpers only. For a TCP address it reads the
daemon's token file (the same user, :func:`~suitlink.host.control.token_path`, or
``--token-file``) and authenticates first, so commands that change state go through; for
``unix:PATH`` the socket's file mode is the authentication.
"""

from __future__ import annotations

import json
import socket
import sys
from pathlib import Path

from .host.addresses import parse_address
from .host.control import exchange, read_token, token_path

__all__ = ["run_ctl"]

DEFAULT_PORT = 9751


def _address(text: str) -> tuple[str, int] | str:
    if text.startswith("unix:"):
        return text[5:]
    return parse_address(text, DEFAULT_PORT)


def _exchange(s: socket.socket, line: str) -> str:
    return exchange(s, line).decode(errors="replace").strip()


def run_ctl(address: str, line: str, token_file: Path | None = None) -> int:
    """Send ``line``; print the reply. Exit 0 on success, 1 if the daemon said error, 2 if
    it could not be reached."""
    try:
        where = _address(address)
        if isinstance(where, str):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(5)
            s.connect(where)
            token = None
        else:
            s = socket.create_connection(where, timeout=5)
            path = token_file or token_path(*where)
            token = read_token(path) if path.exists() else None
        with s:
            if token is not None:
                auth = _exchange(s, f"auth {token}")
                if '"error"' in auth:
                    print(f"suitlink ctl: {address}: the token in {path} was refused "
                          "(a daemon from another run?)", file=sys.stderr)
            text = _exchange(s, line)
    except (ValueError, OSError) as e:
        print(f"suitlink ctl: {address}: {e}", file=sys.stderr)
        return 2
    if not text:
        print(f"suitlink ctl: {address}: the daemon closed the connection without a reply",
              file=sys.stderr)
        return 2
    print(text)
    try:
        return 1 if "error" in json.loads(text) else 0
    except (ValueError, TypeError):
        return 0  # metrics: plain text
