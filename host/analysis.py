"""The seed paper's error analysis (its sections 5, 6), behind ``suitlink analyze``.

Two motion recordings, in any pairing of BVH files, daemon captures (replayed through the
pipeline) and the emulator's ground-truth .npz, are brought to one frame rate, aligned in time,
and compared bone by bone: per bone and per axis (roll, pitch, yaw of each bone's local
rotation, as the paper's Table 2 defines them) the RMSE and maximum error in degrees, and the
same over all bones — the paper's table. Bones are matched by name; our captures and truth use
the 23 segment names, and their rotations are expressed in the axes of the BVH files the
daemon records, so a recording and its BVH compare directly.
"""

from __future__ import annotations

import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..formats.bvh import BvhError, parse_bvh, to_bvh_axes
from ..fusion.euler import quat_to_euler
from ..fusion.quaternion import from_matrix
from ..fusion.skeleton import SEGMENTS, local_rotations, slerp

__all__ = ["AXES", "AnalyzeError", "Recording", "compare", "load_recording", "plot_trends"]

Array = npt.NDArray[np.float64]
AXES = ("roll", "pitch", "yaw")


class AnalyzeError(ValueError):
    """Recordings that cannot be compared; says which and why."""


@dataclass(frozen=True)
class Recording:
    source: str
    fps: float
    bones: tuple[str, ...]
    q: Array  #: (T, bones, 4) local rotations, w first


def _progress(label: str, done: int, total: int) -> None:
    if sys.stderr.isatty() and total > 2000:
        width = 30
        k = width * done // max(total, 1)
        print(f"\r{label} [{'#' * k}{'.' * (width - k)}] {done}/{total}", end="",
              file=sys.stderr, flush=True)
        if done >= total:
            print(file=sys.stderr)


def _ours_in_bvh_axes(q_local: Array) -> Array:
    """Our parent-relative rotations as the daemon's BVH recorder writes them."""
    return from_matrix(to_bvh_axes(q_local))


def load_recording(path: Path) -> Recording:
    if not path.exists():
        raise AnalyzeError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        try:
            bvh = parse_bvh(path.read_text(encoding="utf-8", errors="strict"), str(path))
        except (BvhError, UnicodeDecodeError) as e:
            raise AnalyzeError(str(e)) from None
        except OSError as e:
            raise AnalyzeError(f"{path}: cannot read ({e.strerror or e})") from None
        return Recording(str(path), bvh.rate_hz, tuple(j.name for j in bvh.joints),
                         bvh.local_rotations())
    if suffix == ".npz":
        try:
            with np.load(path) as z:
                q_seg, rate = z["q_segment"], float(z["rate_hz"])
        except (KeyError, OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
            raise AnalyzeError(f"{path}: not an emulator ground truth (.npz with q_segment, "
                               f"rate_hz): {e}") from None
        return Recording(str(path), rate, SEGMENTS, _ours_in_bvh_axes(local_rotations(q_seg)))
    from ..formats.capture import CaptureError
    from .pipeline import Pose
    from .replay import replay

    poses: list[Pose] = []
    try:
        report = replay(path, lambda p: poses.append(p) if p.calibrated else None)
    except CaptureError as e:
        raise AnalyzeError(f"{path}: not a BVH, a ground truth .npz or a capture ({e})") from None
    if len(poses) < 2 or report.rate_hz is None:
        raise AnalyzeError(f"{path}: the capture holds fewer than two calibrated poses")
    q = np.array([p.q_local for p in poses])
    return Recording(str(path), float(report.rate_hz), SEGMENTS, _ours_in_bvh_axes(q))


def _resample(rec: Recording, fps: float, label: str) -> Array:
    n = int(np.floor((rec.q.shape[0] - 1) / rec.fps * fps)) + 1
    out = np.empty((n, rec.q.shape[1], 4))
    for k in range(n):
        f = k * rec.fps / fps
        i = min(int(f), rec.q.shape[0] - 2)
        out[k] = slerp(rec.q[i], rec.q[i + 1], f - i)
        if k % 500 == 0:
            _progress(label, k, n)
    _progress(label, n, n)
    return out


def compare(ref: Recording, cand: Recording, bones: list[str] | None = None, fps: float = 24.0,
            max_lag_s: float = 2.0) -> dict[str, Any]:
    """The paper's table, as a dict (JSON-able)."""
    common = [b for b in ref.bones if b in cand.bones]
    if bones:
        missing = [b for b in bones if b not in common]
        if missing:
            raise AnalyzeError(f"bone(s) {missing} not in both recordings; common: {common}")
        common = bones
    if not common:
        raise AnalyzeError(f"the hierarchies share no bone: {ref.source} has {list(ref.bones)[:6]}"
                           f"…, {cand.source} has {list(cand.bones)[:6]}…")
    if fps > min(ref.fps, cand.fps) * 1.001:  # frame times are printed rounded
        slow = ref if ref.fps < cand.fps else cand
        raise AnalyzeError(f"cannot compare at {fps:g} fps: {slow.source} has only "
                           f"{slow.fps:g} fps; choose --fps {slow.fps:g} or less")
    ri = [ref.bones.index(b) for b in common]
    ci = [cand.bones.index(b) for b in common]
    a = _resample(Recording(ref.source, ref.fps, ref.bones, ref.q[:, ri]), fps, "reference")
    b = _resample(Recording(cand.source, cand.fps, cand.bones, cand.q[:, ci]), fps, "candidate")
    # align in time: the lag (whole frames) that minimises the mean rotation difference
    best_lag, best = 0, np.inf
    max_lag = int(max_lag_s * fps)
    for lag in range(-max_lag, max_lag + 1):
        x, y = (a[lag:], b) if lag >= 0 else (a, b[-lag:])
        n = min(x.shape[0], y.shape[0])
        if n < max(10, fps):
            continue
        d = np.abs(np.sum(x[:n] * y[:n], axis=-1)).mean()
        if -d < best:
            best, best_lag = -d, lag
    x, y = (a[best_lag:], b) if best_lag >= 0 else (a, b[-best_lag:])
    n = min(x.shape[0], y.shape[0])
    if n < 2:
        raise AnalyzeError("the recordings do not overlap in time")
    ea, eb = np.degrees(quat_to_euler(x[:n])), np.degrees(quat_to_euler(y[:n]))
    err = (eb - ea + 180.0) % 360.0 - 180.0  # (n, bones, 3)
    per_bone = {}
    for k, name in enumerate(common):
        e = err[:, k]
        per_bone[name] = {ax: {"rmse_deg": float(np.sqrt(np.mean(e[:, j] ** 2))),
                               "max_deg": float(np.abs(e[:, j]).max())}
                          for j, ax in enumerate(AXES)}
    return {
        "rmse_deg": float(np.sqrt(np.mean(err ** 2))),
        "max_deg": float(np.abs(err).max()),
        "frames": int(n), "fps": fps, "lag_s": best_lag / fps,
        "reference": ref.source, "candidate": cand.source, "bones": per_bone,
        "_series": {"ref": ea, "cand": eb, "bones": common},
    }


def plot_trends(result: dict[str, Any], bones: list[str], out_dir: Path) -> list[Path]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise AnalyzeError("--plot needs matplotlib: pip install 'suitlink[plot]'") from None
    out_dir.mkdir(parents=True, exist_ok=True)
    s = result["_series"]
    t = np.arange(s["ref"].shape[0]) / result["fps"]
    paths = []
    for bone in bones:
        if bone not in s["bones"]:
            raise AnalyzeError(f"--plot bone {bone!r} is not among the compared bones")
        k = s["bones"].index(bone)
        r, c = s["ref"][:, k, 0], s["cand"][:, k, 0]
        fig, ax = plt.subplots(figsize=(8, 3.2), dpi=110)
        ax.plot(t, r, label="reference", color="black", lw=1.2)
        ax.plot(t, c, label="candidate", color="tab:red", lw=1.0, ls="--")
        ax.fill_between(t, np.minimum(r, c), np.maximum(r, c), color="tab:red", alpha=0.2,
                        label="error")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{bone} roll (°)")
        ax.set_title(f"{bone} roll: RMSE {result['bones'][bone]['roll']['rmse_deg']:.3f}°, "
                     f"max {result['bones'][bone]['roll']['max_deg']:.3f}°")
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        p = out_dir / f"{bone}_roll.png"
        fig.savefig(p)
        plt.close(fig)
        paths.append(p)
    return paths
