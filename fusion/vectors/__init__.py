"""Bit-exact test vectors for the fixed-point EKF, for a firmware port to check itself against.

``ekf-v3/vectors.json`` holds, per scenario, the integer coefficients (:class:`FixedCoefficients`),
the sample period in µs, which sensors' magnetometers are marked calibrated
(``mag_calibrated``, :attr:`FixedState.mag_calibrated`), the int16 counts fed at each step
(gyroscope, accelerometer, and magnetometer or null, per sensor) and the state words expected
after every step: the quaternion
(Q1.30), the gyro bias (Q6.25 rad/s), the diagonal of P (Q16.15) and the low-passed specific force
(Q5.26 g). ``python -m suitlink.fusion.vectors`` rewrites the file; a test keeps the file and the
generator identical and runs :func:`check_vector` on each scenario.
"""

from __future__ import annotations

import dataclasses
import json
from importlib import resources
from typing import Any

import numpy as np

from ..ekf import GRAVITY_M_S2, EkfParams
from ..ekf_fixed import EkfFixed, FixedCoefficients, SensorScales
from ..quaternion import from_axis_angle, normalize
from ..synthetic import imu_from_rates

__all__ = ["VERSION", "build_vectors", "check_vector", "load_vectors"]

VERSION = "ekf-v3"
DT_US = 10_000  # 100 Hz
STEPS = 200
WORDS = ("q", "bias", "p_diag", "acc_lp")


def _counts(x: np.ndarray, lsb: float) -> np.ndarray:
    out: np.ndarray = np.clip(np.round(x / lsb), -32768, 32767).astype(np.int64)
    return out


def _scenario(name: str, note: str, traces: list[Any], mag: bool,
              calibrated: tuple[bool, ...] = ()) -> dict[str, Any]:
    sc = SensorScales()
    gyr = np.stack([_counts(t.gyr_rad_s, np.radians(sc.gyr_lsb_dps)) for t in traces], axis=1)
    acc = np.stack([_counts(t.acc_m_s2, sc.acc_lsb_g * GRAVITY_M_S2) for t in traces], axis=1)
    mg = np.stack([_counts(t.mag_ut, sc.mag_lsb_ut) for t in traces], axis=1) if mag else None
    f = EkfFixed(len(traces), EkfParams(), sc, native=False)  # the reference writes the file
    cal = [bool(c) for c in calibrated] or [False] * len(traces)
    f.state.mag_calibrated[:] = cal
    steps = []
    for k in range(STEPS):
        f.step(gyr[k], acc[k], None if mg is None else mg[k], DT_US)
        steps.append({"in": {"gyr": gyr[k].tolist(), "acc": acc[k].tolist(),
                             "mag": None if mg is None else mg[k].tolist()},
                      "out": f.state.words()})
    return {"name": name, "note": note, "sensors": len(traces), "dt_us": DT_US,
            "scales": dataclasses.asdict(sc), "mag_calibrated": cal, "steps": steps}


def build_vectors() -> dict[str, Any]:
    """Regenerate every scenario (deterministic: seeded, integer-only filter)."""
    dt = DT_US * 1e-6
    t = np.arange(STEPS) * dt
    turn = np.stack([1.5 * np.sin(2 * np.pi * 0.7 * t), 0.8 * np.cos(2 * np.pi * 0.4 * t),
                     2.0 * np.sin(2 * np.pi * 0.3 * t + 1.0)], axis=1)
    tumble = [imu_from_rates(turn, dt, normalize(np.array([0.9, 0.1, -0.3, 0.2])), gyr_noise=0.01,
                             acc_noise=0.05, mag_noise=0.5, seed=1),
              imu_from_rates(-turn[:, ::-1], dt, from_axis_angle([0, 1, 0], 1.4), gyr_noise=0.01,
                             acc_noise=0.05, mag_noise=0.5, seed=2)]
    still = np.zeros((STEPS, 3))
    rest = [imu_from_rates(still, dt, from_axis_angle([1, 0, 0], 0.3), gyr_noise=0.002,
                           gyr_bias=np.array([0.02, -0.01, 0.005]), acc_noise=0.02, seed=3),
            imu_from_rates(still, dt, from_axis_angle([0, 0, 1], 2.0), gyr_noise=0.002,
                           gyr_bias=np.array([-0.015, 0.0, 0.01]), acc_noise=0.02, seed=4)]
    magnet = [imu_from_rates(turn * 0.3, dt, seed=5, acc_noise=0.05, mag_noise=0.3),
              imu_from_rates(turn * 0.3, dt, seed=6, acc_noise=0.05, mag_noise=0.3)]
    slow = imu_from_rates(turn * 0.1, dt, from_axis_angle([0, 0, 1], 0.5), gyr_noise=0.005,
                          acc_noise=0.05, mag_noise=0.3, seed=7)
    m = magnet[1].mag_ut.copy()
    m[STEPS // 2:] += [60.0, -30.0, 40.0]
    magnet[1] = dataclasses.replace(magnet[1], mag_ut=m)
    return {
        "version": VERSION,
        "coefficients": dataclasses.asdict(FixedCoefficients.from_params(EkfParams(),
                                                                         SensorScales())),
        "words": {"q": "Q1.30 (w, x, y, z) per sensor", "bias": "Q6.25 rad/s per sensor",
                  "p_diag": "Q16.15, angle in 2^-10 rad, bias in 2^-13 rad/s",
                  "acc_lp": "Q5.26 g, earth frame"},
        "scenarios": [
            _scenario("tumble", "two sensors turning fast, with noise", tumble, True),
            _scenario("rest_bias", "two sensors at rest with a gyro bias: the rest detector "
                      "fires after 1 s", rest, True),
            _scenario("magnet", "slow motion; sensor 1 gets a magnet halfway", magnet, True),
            _scenario("six_axis", "the tumble without a magnetometer", tumble, False),
            _scenario("calibrated", "two sensors turning slowly alike, sensor 0's magnetometer "
                      "marked calibrated (its heading trusted more at rest, less in motion)",
                      [slow, slow], True, (True, False)),
        ],
    }


def load_vectors() -> dict[str, Any]:
    text = resources.files(__package__).joinpath(VERSION, "vectors.json").read_text("utf-8")
    out: dict[str, Any] = json.loads(text)
    return out


def render() -> str:
    return json.dumps(build_vectors(), separators=(",", ":")) + "\n"


def check_vector(scenario: dict[str, Any], coefficients: dict[str, int] | None = None, *,
                 native: bool | None = None) -> list[str]:
    """Run one scenario through :class:`EkfFixed` (its C core or, ``native=False``, the Python
    code); the list of disagreements (empty: conforms)."""
    sc = SensorScales(**scenario["scales"])
    f = EkfFixed(scenario["sensors"], EkfParams(), sc, native=native)
    f.state.mag_calibrated[:] = scenario.get("mag_calibrated", [False] * scenario["sensors"])
    problems = []
    if coefficients is not None and dataclasses.asdict(f.c) != coefficients:
        problems.append("coefficients differ from the file's")
    for k, st in enumerate(scenario["steps"]):
        i = st["in"]
        f.step(i["gyr"], i["acc"], i["mag"], scenario["dt_us"])
        got = f.state.words()
        problems += [f"{scenario['name']} step {k}: {w} is {got[w]}, expected {st['out'][w]}"
                     for w in WORDS if got[w] != st["out"][w]]
        if problems:
            break
    return problems
