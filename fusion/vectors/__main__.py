"""Rewrite fusion/vectors/ekf-v3/vectors.json from the generator."""

from pathlib import Path

from . import VERSION, render

path = Path(__file__).with_name(VERSION) / "vectors.json"
path.parent.mkdir(exist_ok=True)
path.write_text(render(), encoding="utf-8")
print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")
