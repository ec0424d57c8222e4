from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

BROAD = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "broad"


def broad_trial(name: str) -> dict[str, np.ndarray]:
    """One BROAD trial, or a skip that says why (a fresh clone has no ../shared)."""
    path = BROAD / f"{name}.npz"
    if not path.exists():
        pytest.skip(f"BROAD data not found at {path} (../shared is not checked out beside the repo)")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


SHARED_BVH = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "bvh"


def cmu_bvh() -> Path:
    path = SHARED_BVH / "cmu_131_01_walk.bvh"
    if not path.exists():
        pytest.skip(f"CMU BVH not found at {path} (../shared is not checked out beside the repo)")
    return path
