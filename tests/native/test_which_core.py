"""Which core runs is visible and can be chosen: ``suitlink --version`` names it, and
``SUITLINK_PURE_PYTHON=1`` makes every user of the core take the Python code."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

from suitlink.native import FORCE_PURE_ENV

#: whether the extension is built (whatever the environment of this process chose)
BUILT = importlib.util.find_spec("suitlink.native._core") is not None

PROBE = ("import suitlink.native as n; from suitlink.protocol import Decoder; "
         "from suitlink.fusion.ekf import Ekf; from suitlink.fusion.ekf_fixed import EkfFixed; "
         "print(n.ACTIVE, Decoder().native, Ekf(1).native, EkfFixed(1).native)")


def _run(args: list[str], pure: bool) -> str:
    env = {k: v for k, v in os.environ.items() if k != FORCE_PURE_ENV}
    if pure:
        env[FORCE_PURE_ENV] = "1"
    return subprocess.run(args, env=env, capture_output=True, text=True, check=True,
                          timeout=60).stdout


def test_version_names_the_active_core() -> None:
    cli = [sys.executable, "-m", "suitlink", "--version"]
    forced = _run(cli, pure=True)
    assert f"core: pure Python ({FORCE_PURE_ENV} is set)" in forced
    default = _run(cli, pure=False)
    assert ("core: native (C, native/src)" if BUILT else "core: pure Python") in default


def test_the_environment_variable_forces_the_pure_core_everywhere() -> None:
    assert _run([sys.executable, "-c", PROBE], pure=True).split() == \
        ["python", "False", "False", "False"]
    want = ["native", "True", "True", "True"] if BUILT else \
        ["python", "False", "False", "False"]
    assert _run([sys.executable, "-c", PROBE], pure=False).split() == want
