"""Socket addresses as the command line and the config file write them. Standard library only,
so ``suitlink ctl`` can use it without importing numpy."""

from __future__ import annotations

__all__ = ["parse_address"]


def parse_address(text: str, default_port: int, allow_zero: bool = False) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` → (host, port); ValueError names the problem.
    Port 0 (any free port) only where we listen (``allow_zero``)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(default_port)
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{text!r}: port {port!r} is not a number") from None
    if not (0 if allow_zero else 1) <= p < 65536:
        raise ValueError(f"{text!r}: port {p} is out of range")
    return host or "127.0.0.1", p
