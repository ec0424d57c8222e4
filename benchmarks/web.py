"""The live view's cost and pace, in headless Chromium against `suitlink host --web`:

* pose → page latency (the daemon's wall clock at dispatch to the page's at the message, same
  machine), p50 and p99, at 60 and 120 poses a second;
* the page's frame rate (requestAnimationFrame frames drawn a second) at each;
* the daemon's CPU (`suitlink host`, user + system time a second, the emulator in a process
  of its own) and its own latency p50/p99 (pose decoded to datagram sent), with no page and
  with the page, in the same run — the anchor is the daemon without a page; between the two, a
  plain WebSocket client in this process (no browser) separates the server's own cost from the
  browser's, which shares the machine's two cores with the daemon.

Targets (issue 13): the page at >= 60 fps with 60 poses/s, pose-to-page p99 <= 20 ms on loopback,
the daemon's latency unchanged within noise with a page connected.

    python benchmarks/web.py [--seconds 20] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from support.browser import browser, missing  # type: ignore[import-not-found]  # tests/


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _socket_client(url: str, stop: list[bool], lat: list[float]) -> None:
    """A page without a browser: a WebSocket client that takes every message."""
    from websockets.sync.client import connect

    base = url.split("#", 1)[0].rstrip("/")
    origin = base
    with connect(base.replace("http://", "ws://") + "/ws", origin=origin) as ws:  # type: ignore[call-overload]
        while not stop[0]:
            try:
                msg = json.loads(ws.recv(timeout=0.2))
            except TimeoutError:
                continue
            if msg.get("t") == "pose":
                lat.append(time.time() * 1e3 - msg["wall_us"] / 1e3)


def run(rate: int, seconds: float, page: bool | str) -> dict[str, object]:
    """The emulator and the daemon as separate processes, as in a studio; the daemon sends
    native UDP to a listener here (its latency figure) and serves the page."""
    from suitlink.host.listen import Listener

    listener = Listener("127.0.0.1", 0)
    emu = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--rate", str(rate),
                            "--motion", "walk:600"], stdout=subprocess.PIPE, text=True)
    assert emu.stdout is not None
    path = emu.stdout.readline().split(": ", 1)[1].strip()
    host = subprocess.Popen([sys.executable, "-m", "suitlink", "host", path, "--rate", str(rate),
                             "--web", "127.0.0.1:0", "--udp", f"127.0.0.1:{listener.address[1]}",
                             "--duration", str(seconds + 15), "--status-every", "0",
                             "--calibration", "none"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert host.stderr is not None
    url = None
    for _ in range(10):
        line = host.stderr.readline()
        if line.startswith("live view: "):
            url = line.split(": ", 1)[1].strip()
            break
    if url is None:
        raise SystemExit("the daemon printed no live view address")
    driver = None
    row: dict[str, object] = {"rate_hz": rate, "page": page}

    def pump(s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            listener.poll(0.05)
    stop = [False]
    socket_lat: list[float] = []
    client = None
    try:
        if page == "socket":
            import threading
            client = threading.Thread(target=_socket_client, args=(url, stop, socket_lat))
            client.start()
        elif page:
            driver = browser(1280, 800)
            driver.get(url)
            end = time.monotonic() + 20
            while time.monotonic() < end and not driver.execute_script(
                    "return window.suitlink && window.suitlink.state.poses > 50"):
                pump(0.2)
        pump(3.0)  # past the handshake and the first calibration
        if driver is not None:
            driver.execute_script("window.suitlink.state.latencyMs.length = 0;")
            f0 = driver.execute_script("return window.suitlink.view.frames")
            p0 = driver.execute_script("return window.suitlink.state.poses")
        socket_lat.clear()
        c0, t0 = _cpu_s(host.pid), time.monotonic()
        pump(seconds)
        c1, t1 = _cpu_s(host.pid), time.monotonic()
        if socket_lat:
            lat = sorted(socket_lat)
            row["page_poses_per_s"] = len(lat) / (t1 - t0)
            row["page_latency_p50_ms"] = lat[len(lat) // 2]
            row["page_latency_p99_ms"] = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
        row["daemon_cpu_pct"] = 100 * (c1 - c0) / (t1 - t0)
        if driver is not None:
            f1 = driver.execute_script("return window.suitlink.view.frames")
            p1 = driver.execute_script("return window.suitlink.state.poses")
            lat = sorted(driver.execute_script("return window.suitlink.state.latencyMs"))
            row["page_fps"] = (f1 - f0) / (t1 - t0)
            row["page_poses_per_s"] = (p1 - p0) / (t1 - t0)
            if lat:
                row["page_latency_p50_ms"] = lat[len(lat) // 2]
                row["page_latency_p99_ms"] = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
    finally:
        stop[0] = True
        if client is not None:
            client.join(timeout=5)
        if driver is not None:
            driver.quit()
        host.send_signal(signal.SIGTERM)
        out, _ = host.communicate(timeout=60)
        emu.send_signal(signal.SIGTERM)
        emu.communicate(timeout=60)
        listener.close()
    final = json.loads(out.strip().splitlines()[-1])
    latency = final.get("latency") or {}
    row["daemon_latency_p50_ms"] = latency.get("p50_us", float("nan")) / 1e3
    row["daemon_latency_p99_ms"] = latency.get("p99_us", float("nan")) / 1e3
    row["web"] = final.get("web")
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    absent = missing()
    if absent:
        print(f"skipped: {', '.join(absent)} not found")
        return 0
    rows = []
    print(f"{'poses/s':>8s} {'page':>9s} {'page fps':>9s} {'page p50':>9s} {'page p99':>9s} "
          f"{'daemon CPU':>11s} {'daemon p50':>11s} {'daemon p99':>11s}")
    for rate in (60, 120):
        for page in (False, "socket", True):
            r = run(rate, args.seconds, page)
            rows.append(r)

            def f(key: str, unit: str = "", digits: int = 1, r: dict = r) -> str:  # type: ignore[type-arg]
                v = r.get(key)
                return "-" if v is None else f"{v:.{digits}f}{unit}"
            shown = {False: "none", "socket": "socket", True: "Chromium"}[page]
            print(f"{rate:>8d} {shown:>9s} {f('page_fps'):>9s} "
                  f"{f('page_latency_p50_ms', ' ms'):>9s} {f('page_latency_p99_ms', ' ms'):>9s} "
                  f"{f('daemon_cpu_pct', ' %'):>11s} {f('daemon_latency_p50_ms', ' ms', 2):>11s} "
                  f"{f('daemon_latency_p99_ms', ' ms', 2):>11s}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
