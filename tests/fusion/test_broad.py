"""The filters on recorded data with optical ground truth (BROAD; skipped without ../shared)."""

from __future__ import annotations

import pytest

from suitlink.fusion.metrics import rmse_deg
from suitlink.fusion.offline import fuse
from support.data import broad_trial

N = 30_000  # the first 105 s of each trial: enough movement, half the time


@pytest.mark.parametrize(("trial", "limit"), [("05_undisturbed_slow_rotation_with_breaks_B", 2.0),
                                              ("32_disturbed_attached_magnet_1cm", 3.0)])
def test_ekf_on_broad(trial: str, limit: float) -> None:
    t = {k: v[:N] if v.ndim else v for k, v in broad_trial(trial).items()}
    q = fuse(t["imu_gyr"], t["imu_acc"], t["imu_mag"], float(t["sampling_rate"]), "ekf")
    err = rmse_deg(q, t["opt_quat"], t["movement"])
    assert err.total_deg < limit
    assert err.inclination_deg < 1.0
