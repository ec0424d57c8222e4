"""``suitlink fuse`` on real files, with the bad inputs users make: in-process through
``suitlink.cli.main`` (fast), and once as a real subprocess."""

from __future__ import annotations

import contextlib
import io
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from suitlink.fusion.metrics import rmse_deg
from suitlink.fusion.quaternion import from_axis_angle
from suitlink.fusion.synthetic import imu_from_rates

pytestmark = pytest.mark.xdist_group("fuse_cli")  # shared fixtures: computed once, on one worker


def run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    """The command in this process, its exit code and output as a subprocess would give."""
    from suitlink.cli import main

    out, err = io.StringIO(), io.StringIO()
    argv = ["fuse", *map(str, args)]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse's refusals
            rc = int(e.code or 0)
    return subprocess.CompletedProcess(argv, rc, out.getvalue(), err.getvalue())


def test_as_a_real_process(tmp_path: Path, trace) -> None:  # type: ignore[no-untyped-def]
    src = save_npz(tmp_path / "in.npz", trace)
    r = subprocess.run([sys.executable, "-m", "suitlink", "fuse", str(src),
                        str(tmp_path / "out.csv")], capture_output=True, text=True, timeout=120,
                       check=False)
    assert r.returncode == 0 and "600 orientations at 100 Hz" in r.stdout, r.stderr


@pytest.fixture(scope="module")
def trace():  # type: ignore[no-untyped-def]
    t = np.arange(600) * 0.01
    rates = np.stack([0.8 * np.sin(t), 0.5 * np.cos(0.7 * t), 0.3 * np.sin(0.3 * t)], 1)
    return imu_from_rates(rates, 0.01, from_axis_angle([1, 0, 0], 0.2), gyr_noise=0.01,
                          acc_noise=0.05, mag_noise=0.5)


def save_npz(path: Path, trace, **override) -> Path:  # type: ignore[no-untyped-def]
    data = {"imu_gyr": trace.gyr_rad_s, "imu_acc": trace.acc_m_s2, "imu_mag": trace.mag_ut,
            "sampling_rate": np.array(100.0)}
    data.update(override)
    np.savez(path, **{k: v for k, v in data.items() if v is not None})
    return path


@pytest.mark.parametrize("name", ["ekf", "ekf-fixed", "euler6"])
def test_npz_to_npz(tmp_path: Path, trace, name: str) -> None:  # type: ignore[no-untyped-def]
    src = save_npz(tmp_path / "in.npz", trace)
    r = run(src, tmp_path / "out.npz", "--filter", name)
    assert r.returncode == 0, r.stderr
    assert "600 orientations at 100 Hz" in r.stdout
    with np.load(tmp_path / "out.npz") as z:
        q, e = z["quat"], z["euler_deg"]
        assert str(z["filter"]) == name
    assert q.shape == (600, 4) and e.shape == (600, 3)
    assert rmse_deg(q[200:], trace.q_true[200:]).total_deg < 5.0


def test_csv_to_csv_with_time_column(tmp_path: Path, trace) -> None:  # type: ignore[no-untyped-def]
    src = tmp_path / "in.csv"
    cols = np.column_stack([np.arange(600) * 0.01, trace.gyr_rad_s, trace.acc_m_s2, trace.mag_ut])
    with src.open("w") as f:
        f.write("# recorded by a test\n")
        f.write("time_s,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z\n")
        np.savetxt(f, cols, delimiter=",", fmt="%.9g")
    r = run(src, tmp_path / "out.csv")
    assert r.returncode == 0, r.stderr
    out = np.loadtxt(tmp_path / "out.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "out.csv").read_text().splitlines()[0]
    assert header == "time_s,qw,qx,qy,qz,roll_deg,pitch_deg,yaw_deg"
    assert out.shape == (600, 8)
    assert rmse_deg(out[200:, 1:5], trace.q_true[200:]).total_deg < 5.0


def test_six_axis_csv_needs_a_rate(tmp_path: Path, trace) -> None:  # type: ignore[no-untyped-def]
    src = tmp_path / "in.csv"
    with src.open("w") as f:
        f.write("acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z\n")
        np.savetxt(f, np.column_stack([trace.acc_m_s2, trace.gyr_rad_s]), delimiter=",")
    r = run(src, tmp_path / "out.npz")
    assert r.returncode == 2 and "give --rate or a time_s column" in r.stderr
    r = run(src, tmp_path / "out.npz", "--rate", "100")
    assert r.returncode == 0 and "6-axis" in r.stdout


def test_bad_inputs_are_named(tmp_path: Path, trace) -> None:  # type: ignore[no-untyped-def]
    nan_acc = trace.acc_m_s2.copy()
    nan_acc[[7, 9]] = np.nan
    cases = [
        (save_npz(tmp_path / "a.npz", trace, imu_acc=None), "missing key(s) imu_acc"),
        (save_npz(tmp_path / "b.npz", trace, imu_gyr=trace.gyr_rad_s[:, :2]),
         "gyroscope must have shape (T, 3), got (600, 2)"),
        (save_npz(tmp_path / "c.npz", trace, imu_acc=nan_acc),
         "accelerometer has NaN or infinite values in rows 7, 9"),
        (save_npz(tmp_path / "d.npz", trace, imu_mag=trace.mag_ut[:100]),
         "magnetometer has 100 rows, gyroscope has 600"),
        (save_npz(tmp_path / "e.npz", trace, sampling_rate=np.array(-3.0)), "sampling rate"),
        (tmp_path / "missing.npz", "no such file"),
    ]
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    cases.append((tmp_path / "junk.npz", "not a readable .npz"))
    (tmp_path / "x.txt").write_text("1,2,3")
    cases.append((tmp_path / "x.txt", "unknown input format '.txt'"))
    (tmp_path / "h.csv").write_text("gyr_x,gyr_y\n1,2\n")
    cases.append((tmp_path / "h.csv", "header lacks column(s) gyr_z, acc_x"))
    for src, message in cases:
        r = run(src, tmp_path / "out.npz")
        assert r.returncode == 2, (src, r.stdout)
        assert message in r.stderr, (message, r.stderr)
        assert "Traceback" not in r.stderr
    r = run(save_npz(tmp_path / "ok.npz", trace), tmp_path / "out.mat")
    assert r.returncode == 2 and "unknown output format '.mat'" in r.stderr
    r = run(tmp_path / "ok.npz", tmp_path / "out.npz", "--filter", "madgwick")
    assert r.returncode == 2 and "invalid choice" in r.stderr
