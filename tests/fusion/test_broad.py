"""The filter on recorded data with optical ground truth: the first 20 s of the two shipped BROAD
cuts (an undisturbed trial with breaks, and a magnet attached to the sensor), run as two sensors
of one vectorised filter."""

from __future__ import annotations

import numpy as np

from suitlink.fusion.metrics import rmse_deg
from suitlink.fusion.offline import fuse
from support.data import broad_trial

LIMITS = {"05_undisturbed_slow_rotation_with_breaks_B": 2.0,
          "32_disturbed_attached_magnet_1cm": 3.0}


def test_ekf_on_broad() -> None:
    trials = [broad_trial(name) for name in LIMITS]
    rate = float(trials[0]["sampling_rate"])
    assert all(float(t["sampling_rate"]) == rate for t in trials)
    n = min(min(t["imu_gyr"].shape[0] for t in trials), round(20 * rate))  # the first 20 s
    stack = {k: np.stack([t[k][:n] for t in trials], axis=1)
             for k in ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement")}
    q = fuse(stack["imu_gyr"], stack["imu_acc"], stack["imu_mag"], rate, "ekf")
    for i, (name, limit) in enumerate(LIMITS.items()):
        err = rmse_deg(q[:, i], stack["opt_quat"][:, i], stack["movement"][:, i])
        assert err.total_deg < limit, (name, err)
        assert err.inclination_deg < 1.0, (name, err)
