"""The small real data the tests use, shipped in tests/data (credits in tests/data/README.md):
a 30 s cut of two BROAD trials and the CMU walk. Nothing here needs ../shared, so a fresh clone
runs every test; the benchmarks read the full data sets from ../shared/data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "data"
BROAD_CUTS = {
    "05_undisturbed_slow_rotation_with_breaks_B": "05_undisturbed_slow_rotation_with_breaks_B_28-58s",
    "32_disturbed_attached_magnet_1cm": "32_disturbed_attached_magnet_1cm_28-58s",
}


def broad_trial(name: str) -> dict[str, np.ndarray]:
    """The shipped cut of a BROAD trial (seconds 28–58; its values unchanged)."""
    path = DATA / "broad" / f"{BROAD_CUTS[name]}.npz"
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def cmu_bvh() -> Path:
    """CMU subject 131, trial 01 (start, walk, stop), as shipped."""
    return DATA / "cmu_131_01_walk.bvh"
