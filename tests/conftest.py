"""Test-wide settings: hypothesis profiles (CI=true selects the derandomised ``ci`` profile),
and a state directory of the run's own for the daemons the tests start."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", derandomize=True, deadline=None, max_examples=100, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, max_examples=100)
settings.load_profile("ci" if os.environ.get("CI") else os.environ.get("HYPOTHESIS_PROFILE", "dev"))

# Every daemon the tests start, in process or as a subprocess, keeps its calibration file in a
# directory of this run, never in the user's ~/.local/state. The first process of the run makes
# it (xdist's workers inherit the variable).
if "SUITLINK_TEST_STATE" not in os.environ:
    import atexit
    import shutil
    import tempfile

    _state = tempfile.mkdtemp(prefix="suitlink-test-state-")
    os.environ["SUITLINK_TEST_STATE"] = os.environ["XDG_STATE_HOME"] = _state
    atexit.register(shutil.rmtree, _state, True)


def pytest_xdist_auto_num_workers(config: object) -> int:
    """``-n auto``: one worker per core and one more. About a quarter of the suite's worker time
    is real-time waiting (QEMU, the browser, LSL, the studio's subprocesses on their links), and
    the extra worker keeps a core busy through it. A test's xdist_group still runs on one worker
    (the QEMU and browser tests share one, so those two never run side by side); the real-time
    tests' thresholds are set for a loaded machine."""
    return (os.process_cpu_count() if hasattr(os, "process_cpu_count") else os.cpu_count() or 1) + 1
