"""How many suits one machine sustains, and the LSL path beside the native UDP path.

For 1, 2, 3 suits (``--suits``), each a `suitlink emulate` at 17 x 240 Hz and a daemon under
`suitlink studio` with every output on (native UDP, VMC and MXTP to local sockets at 60
datagrams a second, the rate an avatar is drawn at; LSL at the full sample rate; a BVH and a
pose-take recording; each daemon's live view relayed onto the studio's floor, which a page
client reads): per suit, frames, frames lost, poses skipped (the daemon posing only the newest
of a backlog), over the whole run and over the measured seconds (after start-up), and the
daemon's latency p99. A count of suits is sustained when every suit lost nothing and skipped
nothing over the measured seconds.

Beside it, for the first suit of each run, in the same run: the LSL path's latency (an inlet
here: LSL's clock at the pull minus the sample's stamp, i.e. from the sample instant) and its
time-stamp error against the emulator's ground truth (each truth sample's instant on the host's
monotonic clock, which LSL's clock is on Linux), and the native UDP path's latency over the same
span (receipt minus the sample instant of the datagram's device time, by the same mapping).
And the floor's page: poses a second per actor and the latency from a daemon's dispatch to the
page, through the relay.

    python benchmarks/studio.py [--seconds 30] [--suits 1,2,3] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, cast

import numpy as np

RATE = 240


def _emulate(truth: Path, seconds: float) -> tuple[subprocess.Popen[str], str]:
    p = subprocess.Popen([sys.executable, "-m", "suitlink", "emulate", "--rate", str(RATE),
                          "--motion", "walk", "--truth", str(truth), "--duration",
                          str(seconds)], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    return p, p.stdout.readline().split(": ", 1)[1].strip()


def run(n: int, seconds: float, work: Path) -> dict[str, object]:
    import pylsl  # type: ignore[import-untyped]

    from suitlink.host.native import decode

    sinks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    for s in sinks:
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
    native_port, vmc_port, mxtp_port = (s.getsockname()[1] for s in sinks)
    emus = [_emulate(work / f"truth{k}.npz", seconds + 25) for k in range(n)]
    suits = "".join(f'''
[[suit]]
actor = "actor{k}"
url = "{path}"
''' for k, (_, path) in enumerate(emus))
    studio_file = work / "studio.toml"
    studio_file.write_text(f'''
[studio]
status_every = 0
rate = {RATE}
calibration = "none"
lsl = true
udp = ["127.0.0.1:{native_port}"]
vmc = ["127.0.0.1:{vmc_port}"]
mxtp = ["127.0.0.1:{mxtp_port}"]
udp_rate = 60
web = "127.0.0.1:0"
record_dir = "{work / 'takes'}"
{suits}''')
    stats = work / "studio.json"
    studio = subprocess.Popen([sys.executable, "-m", "suitlink", "studio", str(studio_file),
                               "--duration", str(seconds + 8), "--run-dir", str(work / "run"),
                               "--stats-json", str(stats)], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True)
    page = FloorPage(studio)
    lsl_lat: list[float] = []
    lsl_stamps: list[float] = []
    udp_lat: list[tuple[float, int]] = []  #: (receipt, the pose's device time)
    try:
        found = pylsl.resolve_byprop("name", "suitlink actor0", timeout=15)
        inlet = pylsl.StreamInlet(found[0]) if found else None
        if inlet is not None:
            inlet.open_stream(timeout=10)
        for k in range(n):  # start the recordings: every output on
            for kind in ("bvh", "poses"):
                _ctl(work / "run" / f"actor{k}.sock", f"record start {kind}")
        for sock in sinks:  # what queued while the recordings were started is not measured
            try:
                while sock.recv(4096):
                    pass
            except BlockingIOError:
                pass
        if inlet is not None:
            inlet.pull_chunk(timeout=0.0, max_samples=100000)
        at_start = [_counts(_ctl(work / "run" / f"actor{k}.sock", "status")) for k in range(n)]
        page.measure = True
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if inlet is not None:
                _, stamps = inlet.pull_chunk(timeout=0.002)
                now = pylsl.local_clock()
                lsl_lat += [now - t for t in stamps]
                lsl_stamps += stamps
            while True:
                try:
                    data = sinks[0].recv(2048)
                except BlockingIOError:
                    break
                d = decode(data)
                if d.actor == 1:  # the first suit (actor ids count from 1)
                    udp_lat.append((time.monotonic(), d.device_time_us))
            for s in sinks[1:]:
                try:
                    while s.recv(4096):
                        pass
                except BlockingIOError:
                    pass
        page.measure = False
        at_end = [_counts(_ctl(work / "run" / f"actor{k}.sock", "status")) for k in range(n)]
        studio.wait(timeout=60)
    finally:
        page.close()
        if studio.poll() is None:
            studio.send_signal(signal.SIGTERM)
            studio.wait(timeout=30)
        summaries = []
        for p, _ in emus:
            p.send_signal(signal.SIGTERM)
            out, _ = p.communicate(timeout=60)
            summaries.append(json.loads(out.strip().splitlines()[-1]))
        for s in sinks:
            s.close()
    final = json.loads(stats.read_text())["suits"]
    per = []
    for k in range(n):
        st = final[f"actor{k}"]["status"] or {}
        dec = st.get("decoder", {})
        per.append({"actor": f"actor{k}", "frames": st.get("frames"),
                    "lost": dec.get("seq_lost"), "skipped": st.get("poses_skipped"),
                    # over the measured seconds only (the rest is start-up: the outlet, the
                    # inlet, the recordings and the floor's relay opening)
                    "lost_measured": at_end[k][0] - at_start[k][0],
                    "skipped_measured": at_end[k][1] - at_start[k][1],
                    "p99_ms": (st.get("latency") or {}).get("p99_us", float("nan")) / 1e3,
                    "restarts": final[f"actor{k}"]["restarts"]})
    row: dict[str, object] = {"suits": n, "per_suit": per,
                              "sustained": all(p["lost_measured"] == 0 and
                                               p["skipped_measured"] == 0 and
                                               p["restarts"] == 0 for p in per)}
    if lsl_lat:
        row["lsl_latency_p50_ms"] = float(np.percentile(lsl_lat, 50)) * 1e3
        row["lsl_latency_p99_ms"] = float(np.percentile(lsl_lat, 99)) * 1e3
        row["lsl_stamp_error"] = _stamp_error(np.array(lsl_stamps), work / "truth0.npz",
                                              summaries[0])
    row["floor"] = page.summary(seconds)
    if udp_lat:  # from the sample instant (the truth's clock mapping) to receipt, as for LSL
        got = np.array(udp_lat)
        lat = got[:, 0] - (summaries[0]["started_monotonic_s"] + got[:, 1] / 1e6)
        row["udp_latency_p50_ms"] = float(np.percentile(lat, 50)) * 1e3
        row["udp_latency_p99_ms"] = float(np.percentile(lat, 99)) * 1e3
    return row


class FloorPage:
    """The studio's floor read as a page reads it: a WebSocket client in a process of its own
    (in this one it would wait for the GIL behind the LSL and UDP loops, and measure that);
    poses a second per actor and the latency from the daemon's dispatch to the page."""

    def __init__(self, studio: subprocess.Popen[str]) -> None:
        import multiprocessing as mp

        assert studio.stdout is not None
        self.stdout = studio.stdout
        self._ctx = mp.get_context("fork")
        self._measure = self._ctx.Event()
        self._stop = self._ctx.Event()
        self._results = self._ctx.Queue()
        self._proc: Any = None
        self.error: str | None = None
        self._thread = threading.Thread(target=self._start, daemon=True)
        self._thread.start()

    @property
    def measure(self) -> bool:
        return self._measure.is_set()

    @measure.setter
    def measure(self, on: bool) -> None:
        (self._measure.set if on else self._measure.clear)()

    def _start(self) -> None:
        for line in self.stdout:  # the floor's address, then the rest unread
            if line.startswith("live view: "):
                host = line.split(": ", 1)[1].strip().split("/")[2]
                self._proc = self._ctx.Process(target=_read_floor, daemon=True, args=(
                    host, self._measure, self._stop, self._results))
                self._proc.start()
                return
        self.error = "the studio printed no live view"

    def summary(self, seconds: float) -> dict[str, object]:
        self._stop.set()
        self._thread.join(timeout=5)
        poses: dict[str, int] = {}
        lat: list[float] = []
        if self._proc is not None:
            poses, lat, self.error = self._results.get(timeout=30)
            self._proc.join(timeout=10)
        return {"poses_per_s": {a: n / seconds for a, n in sorted(poses.items())},
                "latency_p50_ms": float(np.percentile(lat, 50)) if lat else None,
                "latency_p99_ms": float(np.percentile(lat, 99)) if lat else None,
                "error": self.error}

    def close(self) -> None:
        self._stop.set()


def _read_floor(host: str, measure: Any, stop: Any, results: Any) -> None:
    from websockets.exceptions import ConnectionClosedOK, WebSocketException
    from websockets.sync.client import connect
    from websockets.typing import Origin

    poses: dict[str, int] = {}
    lat: list[float] = []
    error = None
    try:
        with connect(f"ws://{host}/ws", origin=Origin(f"http://{host}"), proxy=None,
                     compression=None) as ws:
            while not stop.is_set():
                try:
                    text = ws.recv(timeout=0.1)
                except TimeoutError:
                    continue
                if measure.is_set() and isinstance(text, str) and text.startswith('{"t":"pose"'):
                    m = json.loads(text)
                    lat.append(time.time() * 1e3 - m["wall_us"] / 1e3)
                    poses[m["actor"]] = poses.get(m["actor"], 0) + 1
    except ConnectionClosedOK:
        pass  # the studio stopped at the end of the run
    except (OSError, WebSocketException) as e:
        error = str(e)
    results.put((poses, lat, error))


def _stamp_error(stamps: np.ndarray, truth: Path, summary: dict) -> dict[str, float]:  # type: ignore[type-arg]
    """Each LSL stamp against the nearest truth sample's instant on the monotonic clock."""
    t = np.load(truth)
    instants = summary["started_monotonic_s"] + t["time_us"] / 1e6  # --clock-start 0, no drift
    idx = np.clip(np.searchsorted(instants, stamps), 1, len(instants) - 1)
    nearest = np.where(np.abs(instants[idx] - stamps) < np.abs(instants[idx - 1] - stamps),
                       instants[idx], instants[idx - 1])
    err = np.abs(stamps - nearest) * 1e3
    return {"median_ms": float(np.median(err)), "p99_ms": float(np.percentile(err, 99)),
            "max_ms": float(err.max()), "samples": len(err)}


def _ctl(path: Path, line: str) -> dict[str, Any]:
    """One control command to a daemon, its JSON reply (waiting while the daemon starts)."""
    from suitlink.host.studio import ask

    for _ in range(100):
        reply = ask(path, line, 2.0)
        if reply is not None:
            return reply
        time.sleep(0.1)
    return {}


def _counts(status: dict[str, Any]) -> tuple[int, int]:
    """(frames lost, poses skipped) so far, from a daemon's status."""
    return (int((status.get("decoder") or {}).get("seq_lost", 0)),
            int(status.get("poses_skipped", 0)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--suits", default="1,2,3")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    try:
        import pylsl  # noqa: F401
    except (ImportError, RuntimeError) as e:
        print(f"skipped: pylsl is needed ({e})")
        return 0
    rows = []
    for n in (int(x) for x in args.suits.split(",")):
        with tempfile.TemporaryDirectory() as d:
            row = run(n, args.seconds, Path(d))
        rows.append(row)
        per = "; ".join(f"{p['actor']} {p['frames']} frames, lost {p['lost']} "
                        f"({p['lost_measured']} measured), skipped {p['skipped']} "
                        f"({p['skipped_measured']} measured), p99 {p['p99_ms']:.2f} ms"
                        for p in row["per_suit"])  # type: ignore[attr-defined]
        print(f"{n} suit(s) at 17 x {RATE} Hz, every output on: "
              f"{'sustained' if row['sustained'] else 'NOT sustained'} — {per}", flush=True)
        se = cast("dict[str, Any]", row.get("lsl_stamp_error", {}))
        print(f"   LSL latency p50 {row.get('lsl_latency_p50_ms', float('nan')):.2f} ms, p99 "
              f"{row.get('lsl_latency_p99_ms', float('nan')):.2f} ms; time-stamp error vs "
              f"truth median {se.get('median_ms', float('nan')):.3f} ms, p99 "
              f"{se.get('p99_ms', float('nan')):.3f} ms ({se.get('samples', 0)} samples); "
              f"native UDP latency p50 {row.get('udp_latency_p50_ms', float('nan')):.2f} ms, "
              f"p99 {row.get('udp_latency_p99_ms', float('nan')):.2f} ms", flush=True)
        fl = row["floor"]
        rates = ", ".join(f"{a} {r:.1f}" for a, r in fl["poses_per_s"].items())  # type: ignore[index]
        print(f"   the floor's page: poses/s {rates or 'none'}; dispatch -> page p50 "
              f"{fl['latency_p50_ms'] or float('nan'):.2f} ms, p99 "  # type: ignore[index]
              f"{fl['latency_p99_ms'] or float('nan'):.2f} ms"  # type: ignore[index]
              + (f" ({fl['error']})" if fl["error"] else ""), flush=True)  # type: ignore[index]
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
