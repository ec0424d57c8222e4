"""What the C core costs, counted in instructions so that figures compare across machines:

* on this host, with valgrind's callgrind (deterministic whatever the machine's load): one
  decode of a 17-sensor RAW_FRAME, one 17-sensor float EKF step and one fixed-point step — in
  the C core alone (native/tests/bench_core.c), through the Python binding, and on the
  pure-Python core; each as the difference between N and 2N repetitions, so start-up cancels;
* on a Cortex-M3 without FPU (``arm-none-eabi-gcc -mcpu=cortex-m3 -O2``, int32 state words),
  run under QEMU's mps2-an385 with ``-icount shift=0`` (one instruction per ns of virtual time,
  read through SysTick, checked against a loop of known length): the fixed-point step for 17
  sensors, a RAW_FRAME encode and decode, and what they mean at 72 MHz for 100/240/1000 Hz;
  plus the code and RAM size of the core (``arm-none-eabi-size``).

Each part is skipped, saying why, where its tool (gcc, valgrind, arm-none-eabi-gcc,
qemu-system-arm) is missing.

    python benchmarks/native_core.py [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import cast

ROOT = Path(__file__).resolve().parents[1]
NATIVE = ROOT / "native"
CORE = sorted((NATIVE / "src").glob("*.c"))
FW_CORE = [p for p in CORE if p.stem != "ekf"]  # the router's files (the float EKF is the host's)
MHZ = 72

PY_SETUP = """
import numpy as np, sys
from suitlink.protocol import Decoder, RawFrame, encode
from suitlink.fusion.ekf import Ekf
from suitlink.fusion.ekf_fixed import EkfFixed
native = sys.argv[2] == "native"
n = int(sys.argv[3])
rng = np.random.default_rng(0)
s = np.zeros((17, 9), np.int64); s[:, 2] = 2048; s[:, 3:6] = rng.normal(0, 30, (17, 3))
frame = encode(RawFrame.from_slots(s), seq=1)
g = rng.normal(0, 1, (17, 3)); a = np.tile([0, 0, 9.81], (17, 1)); m = np.tile([0, 20, -40], (17, 1))
gc = rng.integers(-300, 300, (17, 3)).astype(np.int16)
ac = np.tile(np.array([0, 0, 2048], np.int16), (17, 1))
mc = np.tile(np.array([20, 140, -270], np.int16), (17, 1))
op = sys.argv[1]
if op == "decode":  # n frames of the prepared stream in reads of 12 (4 KiB), through feed_batch
    dec = Decoder(native=native)
    stream = open(sys.argv[4], "rb").read()
    size = len(frame)
    for k in range(0, n, 12):
        dec.feed_batch(stream[k * size:(k + 12) * size])
elif op == "ekf":
    e = Ekf(17, native=native)
    for k in range(20): e.step(g, a, m, 1e-3)
    for k in range(n): e.step(g, a, m, 1e-3)
elif op == "fixed":
    f = EkfFixed(17, native=native)
    for k in range(20): f.step(gc, ac, mc, 1000)
    for k in range(n): f.step(gc, ac, mc, 1000)
"""


def _run(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    done: subprocess.CompletedProcess[str] = subprocess.run(  # type: ignore[call-overload]
        cmd, capture_output=True, text=True, check=True, timeout=900, **kw)
    return done


def _callgrind(cmd: list[str], tmp: Path) -> int:
    out = tmp / "cg.out"
    run = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", *cmd],
                         capture_output=True, text=True, timeout=1800, check=True)
    m = re.search(r"refs:\s+([\d,]+)", run.stderr)
    assert m, run.stderr[-500:]
    return int(m.group(1).replace(",", ""))


def host(tmp: Path, result: dict[str, object]) -> None:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        print("host C figures: skipped (no C compiler)")
        return
    exe = tmp / "bench_core"
    _run([cc, "-std=c99", "-O2", "-ffp-contract=off", f"-I{NATIVE / 'include'}",
          str(NATIVE / "tests" / "bench_core.c"), *map(str, CORE), "-lm", "-o", str(exe)])
    times = dict(line.split()[:2] for line in _run([str(exe)]).stdout.splitlines()
                 if "_ns " in line)
    result["host_c_ns"] = {k: float(v) for k, v in times.items()}
    if shutil.which("valgrind") is None:
        print("instruction counts: skipped (valgrind is not installed: apt-get install valgrind)")
        return
    counts: dict[str, dict[str, float]] = {}
    reps = {"decode": 2000, "ekf": 500, "fixed": 500}
    base = _callgrind([str(exe), "none", "0"], tmp)
    counts["C core"] = {op: (_callgrind([str(exe), op, str(n)], tmp) - base) / n
                        for op, n in reps.items()}
    script = tmp / "ops.py"
    script.write_text(PY_SETUP)
    stream = tmp / "stream.bin"  # 17-sensor RAW_FRAMEs, made once: no encoding in the counts
    _run([sys.executable, "-c", "import sys, numpy as np\n"
          "from suitlink.protocol import RawFrame, encode\n"
          "s = np.zeros((17, 9), np.int64); s[:, 2] = 2048\n"
          "open(sys.argv[1], 'wb').write(b''.join(encode(RawFrame.from_slots(s), seq=k & 0xFFFF)"
          " for k in range(5000)))", str(stream)])
    # enough repetitions that each difference dwarfs the run-to-run variation of CPython's own
    # start-up (a few million instructions)
    py_reps = {"native": {"decode": 2400, "ekf": 1000, "fixed": 1000},
               "pure": {"decode": 1200, "ekf": 40, "fixed": 8}}
    for core, ops in py_reps.items():
        if core == "native":
            import suitlink.native as nat

            if nat.core is None:
                print("Python-binding counts: skipped (the C core is not built)")
                continue
        row = {}
        for op, n in ops.items():
            one = _callgrind([sys.executable, str(script), op, core, str(n), str(stream)], tmp)
            two = _callgrind([sys.executable, str(script), op, core, str(2 * n), str(stream)],
                             tmp)
            row[op] = (two - one) / n
        counts["Python, C core" if core == "native" else "Python, pure core"] = row
    result["instructions"] = counts
    print("\ninstructions per operation on this host (callgrind; N vs 2N repetitions)")
    print(f"{'':22s}{'decode 17-sensor frame':>24s}{'float EKF step x17':>20s}"
          f"{'fixed EKF step x17':>20s}")
    for name, row in counts.items():
        print(f"{name:22s}{row['decode']:>24,.0f}{row['ekf']:>20,.0f}{row['fixed']:>20,.0f}")
    print("\nC core alone, ns on this machine (best of 5): " +
          ", ".join(f"{k} {v:,.0f}" for k, v in cast("dict[str, float]", result["host_c_ns"]).items()))


def cortex_m3(tmp: Path, result: dict[str, object]) -> None:
    gcc = shutil.which("arm-none-eabi-gcc")
    if gcc is None:
        print("\nCortex-M3 figures: skipped (no arm-none-eabi-gcc: apt-get install "
              "gcc-arm-none-eabi)")
        return
    flags = ["-mcpu=cortex-m3", "-mthumb", "-std=c99", "-Wall", "-Wextra", "-Werror",
             "-ffreestanding", "-DSL_FIXED_STATE_INT32", f"-I{NATIVE / 'include'}",
             # <string.h> and <math.h> for a machine without newlib: the firmware's two
             # freestanding headers (no C library is linked either way)
             f"-I{ROOT / 'firmware' / 'board' / 'mps2_an385' / 'libc'}"]
    sizes: dict[str, dict[str, int]] = {}
    for opt in ("-O2", "-Os"):
        for src in FW_CORE:
            obj = tmp / f"{src.stem}{opt}.o"
            _run([gcc, *flags, opt, "-c", str(src), "-o", str(obj)])
            text, data, bss = map(int, _run(["arm-none-eabi-size", str(obj)]).stdout
                                  .splitlines()[1].split()[:3])
            sizes.setdefault(opt, {})[src.stem] = text + data
    result["m3_code_bytes"] = sizes
    print("\nCortex-M3 code size of the router's core (bytes of flash, per file)")
    for opt, row in sizes.items():
        print(f"  {opt}: " + ", ".join(f"{k} {v}" for k, v in row.items()) +
              f"; total {sum(row.values())}")
    qemu = shutil.which("qemu-system-arm")
    if qemu is None:
        print("Cortex-M3 instruction counts: skipped (no qemu-system-arm: apt-get install "
              "qemu-system-arm)")
        return
    elf = tmp / "cost.elf"
    cost = NATIVE / "tests" / "cortex_m3"
    _run([gcc, *flags, "-O2", "-nostdlib", "-T", str(cost / "mps2_an385.ld"), str(cost / "cost.c"),
          *map(str, FW_CORE), "-lgcc", "-o", str(elf)])
    text, data, bss = map(int, _run(["arm-none-eabi-size", str(elf)]).stdout.splitlines()[1]
                          .split()[:3])
    out = _run([qemu, "-M", "mps2-an385", "-nographic", "-monitor", "null", "-serial", "stdio",
                "-icount", "shift=0", "-semihosting-config", "enable=on,target=native",
                "-kernel", str(elf)]).stdout
    counts = {k: int(v) for k, v in re.findall(r"^(\w+) (\d+)$", out, re.M)}
    assert counts.get("calibration_2000") == 2000, f"the instruction count is off: {out}"
    result["m3"] = {"instructions": counts, "image": {"text": text, "data": data, "bss": bss}}
    print(f"\nCortex-M3 under QEMU mps2-an385 (-icount shift=0, checked: a 2000-instruction "
          f"loop reads {counts['calibration_2000']}); image text {text} B, data {data} B, "
          f"bss {bss} B (state for 17 sensors, decoder, buffers)")
    print(f"{'operation':24s}{'instructions':>14s}   share of a {MHZ} MHz core at 100 / 240 / "
          f"1000 Hz (1 cycle per instruction: a lower bound)")
    for name in ("fixed_step_17_9axis", "fixed_step_17_6axis", "raw_frame_encode_17",
                 "raw_frame_decode_17"):
        n = counts[name]
        shares = " / ".join(f"{n * hz / (MHZ * 1e6):.0%}" for hz in (100, 240, 1000))
        print(f"{name:24s}{n:>14,}   {shares}")
    step = counts["fixed_step_17_9axis"] + counts["raw_frame_encode_17"]
    print(f"=> filter + frame for 17 sensors: {step:,} instructions, at most "
          f"{MHZ * 1e6 / step:.0f} samples/s on a {MHZ} MHz Cortex-M3")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    result: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as d:
        host(Path(d), result)
        cortex_m3(Path(d), result)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
