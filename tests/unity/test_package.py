"""The Unity package as Unity's importer reads it: a .meta with a unique GUID beside every file
and folder, assembly definitions for the runtime, the editor and the sample, references that
resolve, and a scene and prefab whose scripts and objects exist. And every C# file of the
package compiles under Mono against stand-ins of the UnityEngine and UnityEditor API it uses
(no Unity editor runs here; tests/unity/test_retargeting.py runs the retargeting itself)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "unity" / "SuitlinkReceiver"
HERE = Path(__file__).parent
GUID = re.compile(r"^guid: ([0-9a-f]{32})$", re.M)


def _assets() -> list[Path]:
    """What Unity imports: everything but .meta files, folders ending in ~ themselves (never
    imported) included only through their contents (imported as samples)."""
    out = []
    for p in sorted(PKG.rglob("*")):
        rel = p.relative_to(PKG)
        if p.suffix == ".meta" or rel.name.endswith("~"):
            continue
        out.append(p)
    return out


def _guid(p: Path) -> str:
    m = GUID.search(Path(str(p) + ".meta").read_text())
    assert m, f"{p}.meta has no guid line"
    return m.group(1)


def test_every_file_and_folder_has_a_meta_with_a_unique_guid() -> None:
    assets = _assets()
    assert len(assets) >= 15
    missing = [str(p.relative_to(PKG)) for p in assets if not Path(str(p) + ".meta").exists()]
    assert not missing, f"no .meta for {missing}"
    guids = [_guid(p) for p in assets]
    assert len(set(guids)) == len(guids)
    orphans = [m for m in PKG.rglob("*.meta") if not Path(str(m)[:-5]).exists()]
    assert not orphans, f"metas without an asset: {orphans}"
    for p in assets:
        text = Path(str(p) + ".meta").read_text()
        assert text.startswith("fileFormatVersion: 2\n")
        assert ("folderAsset: yes" in text) == p.is_dir(), p
        if p.suffix == ".cs":
            assert "MonoImporter:" in text, p
        if p.suffix == ".asmdef":
            assert "AssemblyDefinitionImporter:" in text, p


def test_assembly_definitions_cover_every_script_and_reference_each_other() -> None:
    defs = {p: json.loads(p.read_text()) for p in PKG.rglob("*.asmdef")}
    by_name = {d["name"]: p for p, d in defs.items()}
    assert set(by_name) == {"Suitlink.Receiver", "Suitlink.Receiver.Editor",
                            "Suitlink.Samples.StickFigure"}
    runtime_guid = _guid(by_name["Suitlink.Receiver"])
    for name in ("Suitlink.Receiver.Editor", "Suitlink.Samples.StickFigure"):
        assert defs[by_name[name]]["references"] == [f"GUID:{runtime_guid}"]
    assert defs[by_name["Suitlink.Receiver.Editor"]]["includePlatforms"] == ["Editor"]
    assert defs[by_name["Suitlink.Receiver"]]["includePlatforms"] == []
    for cs in PKG.rglob("*.cs"):  # Unity compiles a package's script only inside an asmdef
        assert any(cs.is_relative_to(p.parent) for p in defs), f"{cs} is in no assembly"


def test_the_manifest_names_its_sample_and_the_sample_resolves() -> None:
    manifest = json.loads((PKG / "package.json").read_text())
    assert re.fullmatch(r"[a-z0-9.-]+", manifest["name"]) and manifest["version"].count(".") == 2
    guids = {_guid(p): p for p in _assets() if p.suffix == ".cs"}
    for sample in manifest["samples"]:
        folder = PKG / sample["path"]
        assert folder.is_dir(), sample
        for asset in list(folder.glob("*.unity")) + list(folder.glob("*.prefab")):
            text = asset.read_text()
            assert text.startswith("%YAML 1.1\n%TAG !u! tag:unity3d.com,2011:\n")
            anchors = set(re.findall(r"^--- !u!\d+ &(\d+)$", text, re.M))
            refs = set(re.findall(r"\{fileID: (\d+)\}", text)) - {"0"}
            assert refs <= anchors, f"{asset.name}: objects referenced but absent {refs - anchors}"
            scripts = re.findall(r"m_Script: \{fileID: 11500000, guid: ([0-9a-f]{32}), type: 3\}",
                                 text)
            assert scripts and all(g in guids for g in scripts), asset.name
            assert "StickFigureAvatar" in guids[scripts[0]].name


@pytest.mark.skipif(shutil.which("mcs") is None,
                    reason="Mono's C# compiler (mcs) is not installed (Debian: apt-get install "
                           "mono-mcs); .ci/run installs it when it can")
@pytest.mark.xdist_group("unity")
def test_every_script_compiles_against_the_api_it_uses(tmp_path: Path) -> None:
    sources = [str(p) for p in sorted(PKG.rglob("*.cs"))]
    stand_ins = [str(HERE / "UnityStandIn.cs"), str(HERE / "UnityCompileStandIn.cs")]
    r = subprocess.run(["mcs", "-langversion:7", "-target:library", "-warnaserror+",
                        "-out:" + str(tmp_path / "package.dll"), *sources, *stand_ins],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    assert len(sources) == 5
