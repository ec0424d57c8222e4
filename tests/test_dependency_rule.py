"""The dependency rule of the house plan, checked on the source: native and firmware (the router
firmware's build, whose C uses native's sources) import nothing of the project; protocol,
transport and fusion nothing else but native; formats only those and fusion (its quaternion
helpers); emulator and host import only those (the emulator also firmware, to run it), never
each other; no generic top-level name is installed. (native/tools holds build scripts, not the
package.)"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROOMS = ["native", "firmware", "protocol", "transport", "fusion", "formats", "emulator", "host"]
ALLOWED = {
    "native": set(),
    "firmware": set(),
    "protocol": {"native"},
    "transport": {"native"},
    "fusion": {"native"},
    "formats": {"fusion", "native"},
    "emulator": {"protocol", "transport", "fusion", "formats", "native", "firmware"},
    "host": {"protocol", "transport", "fusion", "formats", "native"},
}


def _project_imports(path: Path, room: str, root: Path = ROOT) -> set[str]:
    """Rooms (or the root package) that a module imports."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: set[str] = set()
    depth_in_room = len(path.relative_to(root / room).parts)  # 1 for room/x.py
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "suitlink":
                    found.add(parts[1] if len(parts) > 1 else "suitlink")
                elif parts[0] in ROOMS:
                    found.add(parts[0])
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level == 0:
                parts = mod.split(".")
                if parts[0] == "suitlink":
                    found.add(parts[1] if len(parts) > 1 else "suitlink")
                elif parts[0] in ROOMS:
                    found.add(parts[0])
            elif node.level >= depth_in_room + 1:
                # climbs out of the room: `from ..x import` at the room's top level
                target = mod.split(".")[0] if mod else (node.names[0].name if node.names else "")
                found.add(target or "suitlink")
    return found - {room}


@pytest.mark.parametrize("room", ROOMS)
def test_room_imports_only_what_the_rule_allows(room) -> None:
    files = sorted(p for p in (ROOT / room).rglob("*.py")
                   if p.relative_to(ROOT).parts[:2] != ("native", "tools"))
    assert files, f"{room}/ has no modules"
    for path in files:
        bad = _project_imports(path, room) - ALLOWED[room]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}, not allowed for {room}/"


def test_the_checker_catches_a_violation(tmp_path) -> None:
    fake = tmp_path / "fusion"
    fake.mkdir()
    (fake / "bad.py").write_text(
        "from suitlink.host import daemon\nfrom ..emulator import x\nfrom . import ok\n"
    )
    assert _project_imports(fake / "bad.py", "fusion", tmp_path) == {"host", "emulator"}


def test_only_the_suitlink_package_is_installed() -> None:
    import tomllib

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert all(p == "suitlink" or p.startswith("suitlink.") for p in cfg["packages"])
    assert all(k == "suitlink" or k.startswith("suitlink.") for k in cfg["package-dir"])
