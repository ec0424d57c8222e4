"""Every command against bad input: missing, truncated, wrong-type and unwritable paths and
out-of-range numbers. Each must end with a non-zero exit and one line on stderr that names the
problem, never a traceback, and before doing the work whose result it could not keep.

Run in-process (``suitlink.cli.main``), so an exception that escapes fails the test as what it
is; argparse's refusals are its SystemExit(2)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suitlink.cli import main

pytestmark = pytest.mark.xdist_group("cli_errors")  # shared fixtures: computed once, on one worker

SMALL_BVH = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tEnd Site
\t{
\t\tOFFSET 0 10 0
\t}
}
MOTION
Frames: 999999999
Frame Time: 0.0083333
0 0 0 0 0 0
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    rec = d / "rec.npz"
    rng = np.random.default_rng(0)
    np.savez(rec, imu_gyr=rng.normal(0, 0.01, (200, 3)),
             imu_acc=np.tile([0, 0, 9.81], (200, 1)), sampling_rate=np.float64(100))
    truncated = d / "cut.npz"
    truncated.write_bytes(rec.read_bytes()[:300])
    huge = d / "huge.bvh"
    huge.write_text(SMALL_BVH)
    dir_bvh = d / "folder.bvh"
    dir_bvh.mkdir()
    return {"rec": rec, "cut": truncated, "huge": huge, "dirbvh": dir_bvh, "dir": d,
            "nodir": d / "no" / "such" / "dir"}


def _cases(f: dict[str, Path]) -> list[tuple[list[str], str]]:
    nodir, rec = f["nodir"], f["rec"]
    return [
        # unwritable outputs, refused before any work
        (["fuse", str(rec), str(nodir / "out.npz")], "does not exist"),
        (["fuse", str(rec), str(f["dir"])], "is a directory"),
        (["emulate", "--truth", str(nodir / "t.npz"), "--duration", "1"], "does not exist"),
        (["host", "mem://x", "--stats-json", str(nodir / "s.json")], "does not exist"),
        (["host", "mem://x", "--record", str(f["dir"])], "is a directory"),
        (["analyze", str(f["huge"]), str(f["huge"]), "--json", str(nodir / "r.json")],
         "does not exist"),
        (["analyze", str(f["huge"]), str(f["huge"]), "--plot", str(rec)], "not a directory"),
        (["replay", str(rec), "--record", str(nodir / "x.bvh")], "does not exist"),
        (["conformance", "mem://x", "--json", str(nodir / "c.json")], "does not exist"),
        # missing, truncated and wrong-type inputs
        (["fuse", str(f["dir"] / "missing.npz"), str(f["dir"] / "o.npz")], "missing.npz"),
        (["fuse", str(f["cut"]), str(f["dir"] / "o.npz")], "cut.npz"),
        (["analyze", str(f["cut"]), str(f["huge"])], "cut.npz"),
        (["analyze", str(f["dirbvh"]), str(f["huge"])], "folder.bvh"),
        (["analyze", str(f["huge"]), str(f["huge"])], "999999999 frames declared"),
        (["replay", str(f["huge"])], "not a suitlink capture"),
        (["replay", str(f["dir"] / "none.slcap")], "cannot read"),
        (["host", "--config", str(f["huge"])], "not valid TOML"),
        (["emulate", "--motion", f"bvh:{f['huge']}", "--duration", "1"], "999999999"),
        # numbers out of range or not finite
        (["emulate", "--faults", "drift=inf", "--duration", "1"], "drift"),
        (["emulate", "--session", "-1", "--duration", "1"], "a session is a number from 0"),
        (["emulate", "--motion", "acccal:20", "--duration", "1"], "acccal needs at least 42 s"),
        (["emulate", "--faults", "junk=nan", "--duration", "1"], "and finite"),
        (["emulate", "--faults", "bitflip=nan", "--duration", "1"], "probability"),
        (["loopback", "--seconds", "1e300"], "at most 86400"),
        (["loopback", "--seconds", "inf"], "finite"),
        (["host", "mem://x", "--status-every", "-1"], "zero or more"),
        (["host", "mem://x", "--status-every", "nan"], "finite"),
        (["host", "mem://x", "--duration", "nan"], "finite"),
        (["host", "mem://x", "--udp", "127.0.0.1:99999"], "out of range"),
        (["host", "/dev/null", "--udp", "127.0.0.1:notaport"], "not a number"),
        (["host", "/dev/null", "--udp-rate", "0"], "greater than zero"),
        (["host", "mem://x", "--control", "unix:"], "needs a path"),
        (["host", "mem://x", "--height", "3.5"], "outside 0.5..2.5 m"),
        (["host", "mem://x", "--height", "tall"], "not a number"),
        (["replay", str(f["huge"]), "--height", "0.1"], "outside 0.5..2.5 m"),
        (["demo", "--rate", "0"], "outside 1..2000"),
        (["listen", "--udp", "127.0.0.1:port"], "not a number"),
        (["ctl", "127.0.0.1:0", "status"], "out of range"),
        (["analyze", str(f["huge"]), str(f["huge"]), "--fps", "-3"], "greater than zero"),
    ]


def test_every_bad_input_gets_one_line_and_a_non_zero_exit(
        files: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    failures = []
    for argv, words in _cases(files):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse's refusal
            rc = int(e.code or 0)
        err = capsys.readouterr().err.strip()
        last = err.splitlines()[-1] if err else ""
        if rc == 0 or words not in err or "Traceback" in err:
            failures.append((argv, rc, err))
        elif len(err.splitlines()) != 1 or not err.startswith("suitlink "):
            failures.append((argv, "not one line", err))
        assert last, argv
    assert not failures, "\n".join(map(str, failures))


def test_a_closed_pipe_is_not_a_traceback() -> None:
    # suitlink spec | head -1: the reader goes away early
    code = "import sys; from suitlink.cli import main; sys.exit(main(['spec', '--markdown']))"
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    assert p.stdout is not None and p.stderr is not None
    p.stdout.read(10)
    p.stdout.close()
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipe" not in err
