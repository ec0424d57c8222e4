"""Rewrite protocol/vectors/v1.0/vectors.json from the generator."""

from pathlib import Path

from . import VERSION, render

path = Path(__file__).with_name(VERSION) / "vectors.json"
path.write_text(render(), encoding="utf-8")
print(f"wrote {path}")
