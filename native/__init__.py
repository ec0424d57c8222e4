"""suitlink's C core, for the host: the codec's hot path and both filters, compiled from the same
C99 sources a router's firmware builds (native/src, native/include; docs/native.md).

The core is an optional extension (``suitlink.native._core``): ``pip install`` builds it where a
C compiler exists and installs the package without it where none does. The pure-Python modules
stay the reference and the fallback; tests hold the two to each other. Set
``SUITLINK_PURE_PYTHON=1`` to use the pure-Python code even where the core is built.

Nothing here imports the rest of the project: the other rooms import this one.
"""

from __future__ import annotations

import os
from types import ModuleType

__all__ = ["ACTIVE", "FORCE_PURE_ENV", "core", "describe", "why_pure"]

FORCE_PURE_ENV = "SUITLINK_PURE_PYTHON"

core: ModuleType | None = None
why_pure = ""
if os.environ.get(FORCE_PURE_ENV, "") not in ("", "0"):
    why_pure = f"{FORCE_PURE_ENV} is set"
else:
    try:
        from . import _core as _loaded
    except ImportError as exc:
        why_pure = f"the C core is not built ({exc})"
    else:
        core = _loaded

#: "native" when the C core is in use, else "python"
ACTIVE = "native" if core is not None else "python"


def describe() -> str:
    """One line for ``suitlink --version``: which core is active, and why."""
    if core is not None:
        return "core: native (C, native/src)"
    return f"core: pure Python ({why_pure})"
