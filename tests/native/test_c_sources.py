"""The C core as a firmware author receives it: every core file compiles alone under
``-std=c99 -pedantic -Wall -Wextra -Werror`` (and in the microcontroller configurations), has no
writable global state and no CPython, its generated tables are what their generators write, and
the decoder and both filters survive the fuzz harness under AddressSanitizer and
UndefinedBehaviorSanitizer (gcc here; libFuzzer proper where clang is installed)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NATIVE = ROOT / "native"
CORE = sorted((NATIVE / "src").glob("*.c"))
STRICT = ["-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-Wconversion",
          "-Wno-sign-conversion", f"-I{NATIVE / 'include'}"]
CC = shutil.which("gcc") or shutil.which("cc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler (gcc or cc) on this machine")
pytestmark = pytest.mark.xdist_group("native-c")


def _compile(args: list[str], cwd: Path) -> None:
    assert CC is not None
    run = subprocess.run([CC, *args], cwd=cwd, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, f"{CC} {' '.join(args)}:\n{run.stderr}"


def test_core_has_the_modules_the_header_promises() -> None:
    names = {p.stem for p in CORE}
    assert names == {"crc32", "cobs", "frame", "messages", "ekf_fixed", "ekf"}
    for name in names:
        assert (NATIVE / "include" / "suitlink" / f"{name}.h").is_file(), f"no header for {name}"


@needs_cc
@pytest.mark.parametrize("config", [[], ["-DSL_FIXED_STATE_INT32"], ["-DSL_CRC32_SMALL"], ["-O2"]],
                         ids=["host", "int32-state", "small-crc", "optimised"])
def test_every_core_file_compiles_alone_with_every_warning_an_error(config, tmp_path) -> None:
    for src in CORE:
        _compile([*STRICT, *config, "-c", str(src), "-o", str(tmp_path / f"{src.stem}.o")], tmp_path)


@needs_cc
def test_core_objects_hold_no_writable_global_state(tmp_path) -> None:
    nm = shutil.which("nm")
    if nm is None:
        pytest.skip("nm (binutils) is not installed")
    for src in CORE:
        obj = tmp_path / f"{src.stem}.o"
        _compile([*STRICT, "-O2", "-c", str(src), "-o", str(obj)], tmp_path)
        symbols = subprocess.run([nm, str(obj)], capture_output=True, text=True, check=True).stdout
        # B/b: zeroed data, D/d: initialised data, C: common. Read-only tables are R/r.
        writable = [ln for ln in symbols.splitlines() if re.search(r"\s[BbDdC]\s", ln)]
        assert not writable, f"{src.name} keeps writable state: {writable}"


def test_core_sources_use_no_python_and_no_allocation() -> None:
    for path in [*CORE, *(NATIVE / "include" / "suitlink").glob("*.h")]:
        text = path.read_text(encoding="utf-8")
        assert "Python.h" not in text and "Py_" not in text, f"{path.name} uses CPython"
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), \
            f"{path.name} allocates memory"


def test_generated_tables_are_what_their_generators_write() -> None:
    for gen, out in (("gen_crc32_table.py", "crc32_table.h"),
                     ("gen_fixed_default.py", "ekf_fixed_default.h")):
        run = subprocess.run([sys.executable, str(NATIVE / "tools" / gen)], capture_output=True,
                             text=True, check=True, timeout=60)
        assert run.stdout == (NATIVE / "src" / out).read_text(encoding="utf-8"), \
            f"native/src/{out} is stale: run native/tools/{gen}"


def _sanitizer_build(tmp_path: Path) -> Path:
    exe = tmp_path / "fuzz_decoder"
    # -O0: a third of -O1's build time, and nothing optimised out of the sanitizers' sight
    # (the warnings at -O2 are test_every_core_file_compiles_alone_with_every_warning_an_error's)
    args = [*STRICT, "-O0", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
            str(NATIVE / "tests" / "fuzz_decoder.c"), *map(str, CORE), "-lm", "-o", str(exe)]
    assert CC is not None
    run = subprocess.run([CC, *args], cwd=tmp_path, capture_output=True, text=True, timeout=180)
    if run.returncode != 0 and ("asan" in run.stderr.lower() or "ubsan" in run.stderr.lower()):
        pytest.skip(f"this compiler has no sanitizer runtime: {run.stderr.strip()[:200]}")
    assert run.returncode == 0, run.stderr
    return exe


@needs_cc
def test_decoder_and_filters_are_clean_under_the_sanitizers(tmp_path) -> None:
    exe = _sanitizer_build(tmp_path)
    env = {**os.environ, "ASAN_OPTIONS": "detect_leaks=1", "UBSAN_OPTIONS": "print_stacktrace=1"}
    for seed in (1, 2, 3):
        run = subprocess.run([str(exe), "400", str(seed)], capture_output=True, text=True,
                             timeout=300, env=env)
        assert run.returncode == 0 and "runtime error" not in run.stderr, run.stderr[-3000:]
        assert run.stdout.strip() == "400 streams"


@needs_cc
def test_the_harness_catches_a_broken_decoder(tmp_path) -> None:
    """The harness can fail: a decoder that miscounts one byte of every frame is caught."""
    broken = tmp_path / "frame.c"
    text = (NATIVE / "src" / "frame.c").read_text(encoding="utf-8")
    assert "d->stats.frame_bytes += n;" in text
    broken.write_text(text.replace("d->stats.frame_bytes += n;", "d->stats.frame_bytes += n + 1;"),
                      encoding="utf-8")
    exe = tmp_path / "fuzz_broken"
    core = [str(broken) if p.name == "frame.c" else str(p) for p in CORE]
    _compile([*STRICT, "-O0", str(NATIVE / "tests" / "fuzz_decoder.c"), *core, "-lm", "-o",
              str(exe)], tmp_path)
    run = subprocess.run([str(exe), "50", "1"], capture_output=True, text=True, timeout=60)
    assert run.returncode != 0 and "check failed" in run.stderr


@pytest.mark.skipif(shutil.which("clang") is None,
                    reason="clang is not installed: libFuzzer needs it (apt-get install clang); "
                           "the gcc sanitizer run above drives the same target")
def test_libfuzzer_finds_nothing_in_a_short_run(tmp_path) -> None:
    exe = tmp_path / "fuzz_libfuzzer"
    # -O0 here too: the build takes 1.5 s instead of 7.5 s at -O1 and the 60 000 runs 5 s
    # instead of 1.5, with the same sanitizers and a little more coverage (nothing inlined away)
    args = ["clang", *STRICT[:5], f"-I{NATIVE / 'include'}", "-g", "-O0", "-DSL_LIBFUZZER",
            "-fsanitize=fuzzer,address,undefined", "-fno-sanitize-recover=all",
            str(NATIVE / "tests" / "fuzz_decoder.c"), *map(str, CORE), "-lm", "-o", str(exe)]
    build = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    if build.returncode != 0 and "libclang_rt.fuzzer" in build.stderr:
        pytest.skip("clang's libFuzzer runtime is not installed (apt-get install "
                    "libclang-rt-14-dev, or the clang version's libclang-rt-N-dev)")
    assert build.returncode == 0, build.stderr
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    # seeds: real frames of every kind, from the protocol's conformance vectors
    from suitlink.protocol.vectors import load_vectors

    for k, vec in enumerate(load_vectors()["vectors"]):
        (corpus / f"seed{k}").write_bytes(b"\x10" + bytes.fromhex(vec["hex"]))
    run = subprocess.run([str(exe), "-runs=60000", "-seed=1", "-max_len=4096", str(corpus)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "Done 60000 runs" in run.stderr


@needs_cc
def test_the_c_examples_of_the_docs_compile(tmp_path) -> None:
    """Every C block of docs/native.md is a whole translation unit that compiles as a firmware
    author would paste it (strict flags)."""
    text = (ROOT / "docs" / "native.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```c\n(.*?)```", text, re.S)
    assert len(blocks) >= 3, "docs/native.md lost its C examples"
    for k, code in enumerate(blocks):
        src = tmp_path / f"example{k}.c"
        src.write_text(code, encoding="utf-8")
        _compile([*STRICT, "-c", str(src), "-o", str(tmp_path / f"example{k}.o")], tmp_path)
