"""``suitlink analyze REFERENCE CANDIDATE``: the comparison of :mod:`suitlink.host.analysis`,
printed as the paper's table, with JSON and trend plots on request."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .host.analysis import AXES, AnalyzeError, compare, load_recording, plot_trends

__all__ = ["run_analyze"]


def run_analyze(reference: Path, candidate: Path, bones: list[str] | None, fps: float,
                plot: Path | None, plot_bones: list[str], json_path: Path | None) -> int:
    try:
        ref, cand = load_recording(reference), load_recording(candidate)
        result = compare(ref, cand, bones, fps)
        pngs = plot_trends(result, plot_bones, plot) if plot is not None else []
    except AnalyzeError as e:
        print(f"suitlink analyze: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"suitlink analyze: cannot write the plots in {plot}: {e}", file=sys.stderr)
        return 2
    result.pop("_series")
    print(f"{'bone':18s}" + "".join(f"{ax + ' RMSE':>12s}{ax + ' max':>11s}" for ax in AXES))
    for name, axes in result["bones"].items():
        print(f"{name:18s}" + "".join(f"{axes[ax]['rmse_deg']:>12.4f}{axes[ax]['max_deg']:>11.4f}"
                                       for ax in AXES))
    print(f"all bones: RMSE {result['rmse_deg']:.4f}°, max {result['max_deg']:.4f}° over "
          f"{result['frames']} frames at {result['fps']:g} fps (lag {result['lag_s']:+.3f} s)")
    for p in pngs:
        print(f"plot: {p}")
    if json_path is not None:
        try:
            json_path.write_text(json.dumps(result, indent=1))
        except OSError as e:
            print(f"suitlink analyze: --json {json_path}: {e}", file=sys.stderr)
            return 2
    return 0
