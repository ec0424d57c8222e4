"""The reference router firmware on its target (QEMU mps2-an385, Cortex-M3 without FPU):

* **size**: code (flash) and RAM of the image as ``arm-none-eabi-size`` reports it, at -O2 (the
  default build), -Os, and -Os with the byte-wise CRC table;
* **cost on the target**, counted by the firmware itself: QEMU runs with ``-icount shift=0``
  (one instruction per ns of virtual time), the firmware times each 17-sensor fixed-point step
  and each RAW_FRAME encode on its 25 MHz timer (40 instructions a tick) and reports the sums in
  its COST packets; the same operations in the C core alone, measured by
  benchmarks/native_core.py's harness, are the anchor it must match; with what that means for a
  72 MHz part at 100 / 240 / 1000 Hz, and the stack's high-water mark;
* **the UART's receive rate** under QEMU (firmware/tests/uart_rate.c), the reason the emulated
  radio is the board's Ethernet controller;
* **streaming**: `suitlink host` against `suitlink emulate --firmware` at 17 x 100 Hz and
  17 x 240 Hz for ``--seconds`` each (frames, frames lost, stale periods, the daemon's latency),
  beside the same daemon against the Python router in the same run.

    python benchmarks/firmware.py [--seconds 120] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, cast

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

MHZ = 72
INSTRUCTIONS_PER_TICK = 40  # -icount shift=0: 1 ns per instruction; the timer ticks at 25 MHz


def sizes(result: dict[str, object]) -> None:
    from suitlink.firmware import build, image_size

    rows = {}
    with tempfile.TemporaryDirectory() as d:
        for k, (name, flags) in enumerate((("-O2", ""), ("-Os", "-Os"),
                                           ("-Os, small CRC", "-Os -DSL_CRC32_SMALL"))):
            size = image_size(build(Path(d) / f"b{k}", extra_cflags=flags))
            rows[name] = {"text": size.text, "data": size.data, "bss": size.bss,
                          "flash": size.flash, "ram": size.ram}
    nm = subprocess.run(["arm-none-eabi-nm", "-S", "-t", "d", str(build())], capture_output=True,
                        text=True, check=True).stdout.split()
    router_b = int(nm[nm.index("router") - 2]) if "router" in nm else None  # the sl_router
    result["size"] = rows
    result["router_struct_bytes"] = router_b
    print("Image size (arm-none-eabi-size; RAM includes the 8 KiB stack)")
    print(f"{'build':18s}{'flash B':>10s}{'RAM B':>10s}")
    for name, r in rows.items():
        print(f"{name:18s}{r['flash']:>10,}{r['ram']:>10,}")
    print(f"of the RAM, the router's state (sl_router): {router_b:,} B")


def cost(result: dict[str, object], seconds: float) -> None:
    from suitlink.emulator.firmware import FirmwareRouter, LinkProbe
    from suitlink.emulator.motion import build_script
    from suitlink.emulator.router import RouterConfig
    from suitlink.firmware import build

    image = build()
    with FirmwareRouter(image, lambda r: build_script("walk:60", r), RouterConfig(rate_hz=100),
                        qemu_args=("-icount", "shift=0")) as fr:
        probe = LinkProbe(fr)
        probe.stream(3, lambda p: False, timeout_s=seconds)
        c = fr.radio.cost
    if not c.steps or not c.frames:
        raise SystemExit(f"the firmware sent no cost report in {seconds} s: {c}")
    ns_per_tick = 1e9 / c.tick_hz
    step = c.fuse_ticks * ns_per_tick / c.steps  # 1 instruction per ns under -icount shift=0
    enc = c.encode_ticks * ns_per_tick / c.frames
    anchor: dict[str, int] = {}
    try:
        import native_core

        m3: dict[str, object] = {}
        with tempfile.TemporaryDirectory() as d:
            native_core.cortex_m3(Path(d), m3)
        anchor = cast("dict[str, Any]", m3.get("m3", {})).get("instructions", {})
    except (ImportError, subprocess.CalledProcessError, KeyError) as e:
        print(f"(the C core's own harness could not run: {e})")
    result["cost"] = {"steps": c.steps, "frames": c.frames, "step_instructions": step,
                      "encode_instructions": enc, "stack_used_bytes": c.stack_used,
                      "core_alone": anchor}
    print(f"\nCost on the target, the firmware's own counters over {c.steps} periods "
          f"(QEMU -icount shift=0, {INSTRUCTIONS_PER_TICK} instructions a timer tick)")
    print(f"{'operation':34s}{'firmware':>12s}{'core alone':>12s}   share of {MHZ} MHz at "
          "100 / 240 / 1000 Hz (1 cycle per instruction: a lower bound)")
    for name, n, key in (("fixed-point step, 17 sensors", step, "fixed_step_17_9axis"),
                         ("RAW_FRAME encode, 17 sensors", enc, "raw_frame_encode_17")):
        core = anchor.get(key)
        shares = " / ".join(f"{n * hz / (MHZ * 1e6):.0%}" for hz in (100, 240, 1000))
        print(f"{name:34s}{n:>12,.0f}{(f'{core:,}' if core else '-'):>12s}   {shares}")
    total = step + enc
    print(f"=> {total:,.0f} instructions a period in orientation + raw mode: at most "
          f"{MHZ * 1e6 / total:.0f} Hz on a {MHZ} MHz Cortex-M3 (raw mode alone: "
          f"{MHZ * 1e6 / enc:,.0f} Hz); stack high-water mark {c.stack_used} B of 8192")


def uart_rate(result: dict[str, object]) -> None:
    """Bytes per second QEMU delivers into the board's CMSDK UARTs (firmware/tests/uart_rate.c):
    one UART alone, then four at once."""
    import socket
    import threading

    from suitlink.firmware import SOURCE_DIR

    with tempfile.TemporaryDirectory() as d:
        elf = Path(d) / "uart_rate.elf"
        subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m3", "-mthumb", "-O2", "-std=c99",
                        "-Wall", "-Wextra", "-Werror", "-nostdlib", "-T",
                        str(SOURCE_DIR / "board" / "mps2_an385" / "mps2_an385.ld"),
                        str(SOURCE_DIR / "tests" / "uart_rate.c"), "-o", str(elf)], check=True)
        listeners, args = [], ["qemu-system-arm", "-M", "mps2-an385", "-display", "none",
                               "-monitor", "none", "-kernel", str(elf), "-serial", "null"]
        for k in range(4):
            path = f"{d}/u{k}"
            ls = socket.socket(socket.AF_UNIX)
            ls.bind(path)
            ls.listen(1)
            listeners.append(ls)
            args += ["-chardev", f"socket,id=u{k},path={path}", "-serial", f"chardev:u{k}"]
        qemu = subprocess.Popen(args, stdin=subprocess.DEVNULL)
        try:
            conns = [ls.accept()[0] for ls in listeners]
            time.sleep(0.3)
            rows = {}
            n = 60_000

            def push(k: int, got: list[int]) -> None:
                c = conns[k]
                c.sendall(b"x" * (n - 1) + b"E")
                answer = b""
                while len(answer) < 4:
                    answer += c.recv(4 - len(answer))
                got[k] = int.from_bytes(answer, "little")
            for lanes in (1, 4):
                got = [0] * lanes
                t0 = time.perf_counter()
                threads = [threading.Thread(target=push, args=(k, got)) for k in range(lanes)]
                for t in threads:
                    t.start()
                for t in threads:
                    t.join()
                dt = time.perf_counter() - t0
                if got != [n] * lanes:
                    raise SystemExit(f"the UART lost bytes: {got}")
                rows[lanes] = lanes * n / dt
        finally:
            qemu.kill()
            qemu.wait()
    result["uart_rx_bytes_per_s"] = rows
    need = 17 * 9 * 2 * 240
    print(f"\nQEMU's CMSDK UART, receiving (interrupt per byte): {rows[1] / 1e3:.1f} kB/s on one, "
          f"{rows[4] / 1e3:.1f} kB/s over four at once; 17 sensors' samples at 240 Hz need "
          f"{need / 1e3:.0f} kB/s (hence the radio on the Ethernet controller)")


def _suitlink(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "suitlink", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def stream(result: dict[str, object], seconds: float) -> None:
    from suitlink.host.listen import Listener

    rows = []
    for router in ("firmware", "python"):
        for rate in (100, 240):
            listener = Listener("127.0.0.1", 0)
            emu = _suitlink("emulate", *(["--firmware"] if router == "firmware" else []),
                            "--motion", "walk")
            assert emu.stdout is not None
            path = emu.stdout.readline().split(": ", 1)[1].strip()
            host = _suitlink("host", path, "--rate", str(rate), "--duration", str(seconds + 3),
                             "--status-every", "0", "--udp",
                             f"127.0.0.1:{listener.address[1]}")
            deadline = time.monotonic() + seconds + 60
            while host.poll() is None and time.monotonic() < deadline:
                listener.poll(0.05)
            out, err = host.communicate(timeout=60)
            emu.send_signal(signal.SIGTERM)
            emu_out, _ = emu.communicate(timeout=60)
            listener.close()
            if host.returncode != 0:
                raise SystemExit(f"suitlink host failed against the {router} router: {err}")
            status = json.loads(out.strip().splitlines()[-1])
            summary = json.loads(emu_out.strip().splitlines()[-1])
            lat = status.get("latency", {})
            row = {"router": router, "rate_hz": rate, "frames": status["frames"],
                   "seq_lost": status["decoder"]["seq_lost"],
                   "crc_errors": status["decoder"]["crc_errors"],
                   "missing_samples": status["missing_samples"],
                   "stale_periods": summary.get("firmware", {}).get("stale_periods", 0),
                   "p50_ms": lat.get("p50_us", float("nan")) / 1e3,
                   "p99_ms": lat.get("p99_us", float("nan")) / 1e3,
                   "udp_received": listener.stats.summary()["received"]}
            rows.append(row)
            print(f"  {router:9s}{rate:>5d} Hz {row['frames']:>9,} frames, {row['seq_lost']} lost, "
                  f"{row['crc_errors']} CRC errors, {row['stale_periods']} stale periods; daemon "
                  f"latency p50 {row['p50_ms']:.2f} ms, p99 {row['p99_ms']:.2f} ms", flush=True)
    result["stream"] = rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0,
                    help="how long each streaming run lasts (default 120)")
    ap.add_argument("--cost-seconds", type=float, default=20.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    from suitlink.firmware import missing_tools

    why = missing_tools()
    if why:
        print(f"skipped: {why}")
        return 0
    result: dict[str, object] = {}
    sizes(result)
    uart_rate(result)
    cost(result, args.cost_seconds)
    print(f"\nStreaming, suitlink host against each router for {args.seconds:.0f} s "
          "(17 sensors, walk)")
    stream(result, args.seconds)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
