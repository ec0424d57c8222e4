"""``suitlink emulate``: the suit's router in software, on a pty or a TCP port.

The first line printed says where to connect (``pty: /dev/pts/N`` or ``tcp: socket://H:P``);
a summary of what was sent and injected is printed when it stops (duration reached, SIGINT or
SIGTERM). ``--truth FILE.npz`` saves the ground truth of every sample sent. ``--firmware`` runs
the C router firmware under QEMU in place of the Python router, behind the same endpoint.
"""

from __future__ import annotations

import json
import shlex
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

from .emulator.faults import FaultError, FaultPlan
from .emulator.firmware import FirmwareRouter
from .emulator.motion import MotionError
from .emulator.router import Router, RouterConfig, default_device_info
from .emulator.runner import motion_source, serve
from .emulator.sensors import Site
from .firmware import FirmwareError, build, image_size
from .formats.bvh import BvhError
from .protocol.catalogue import OutputMode
from .transport import LinkError, PtyEndpoint, TcpEndpoint

__all__ = ["run_emulate"]

MODES = {"raw": OutputMode.RAW, "orientation": OutputMode.ORIENTATION, "both": OutputMode.BOTH}


def _parse_tcp(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise LinkError(f"--tcp {text!r}: expected HOST:PORT") from None
    if not 0 <= p < 65536:
        raise LinkError(f"--tcp {text!r}: port out of range")
    return host or "127.0.0.1", p


def _parse_site(text: str) -> Site:
    parts = text.split(",")
    try:
        field, dip = float(parts[0]), float(parts[1])
        decl = float(parts[2]) if len(parts) > 2 else 0.0
    except (IndexError, ValueError):
        raise MotionError(f"--site {text!r}: expected FIELD_UT,DIP_DEG[,DECLINATION_DEG]") from None
    if not (0 < field < 1000 and -90 <= dip <= 90):
        raise MotionError(f"--site {text!r}: field must be in (0, 1000) µT, dip in [-90, 90]°")
    return Site(field, dip, decl)


def run_emulate(*, pty: bool, tcp: str | None, usb: str | None, rate: int, motion: str,
                bvh_map: Path | None, faults: str, seed: int, truth: Path | None,
                duration: float | None, mode: str, site: str | None = None,
                misbehave: str = "", clock_start: int = 0, firmware: str | None = None,
                qemu_args: str = "", session: int = 0) -> int:
    try:
        if session < 0:
            raise MotionError(f"--session {session}: a session is a number from 0")
        if not 0 <= clock_start < 1 << 32:
            raise MotionError(f"--clock-start {clock_start}: must be in 0..2^32-1 µs")
        rates = default_device_info().rates_hz
        if rate not in rates:
            raise MotionError(f"--rate {rate}: the router offers {', '.join(map(str, rates))} Hz")
        where = _parse_site(site) if site else Site()
        source = motion_source(motion, bvh_map)
        plan = FaultPlan.parse(faults) if faults else FaultPlan()
        config = RouterConfig(rate_hz=rate, seed=seed, session=session, output_mode=MODES[mode],
                              site=where,
                              record_truth=truth is not None, misbehave=misbehave,
                              clock_start_us=clock_start)
        router: Router | FirmwareRouter
        if qemu_args and firmware is None:
            raise MotionError("--qemu goes with --firmware (the Python router runs no QEMU)")
        if firmware is not None:
            if usb is not None:
                raise LinkError("--usb serves the Python router's USB cable; the firmware's "
                                "link is its UART: use --pty or --tcp")
            image = build() if firmware == "build" else Path(firmware)
            router = FirmwareRouter(image, source, config, plan,
                                    qemu_args=tuple(shlex.split(qemu_args)))
        else:
            router = Router(source, config, plan)
        endpoint: PtyEndpoint | TcpEndpoint
        if tcp is not None:
            endpoint = TcpEndpoint(*_parse_tcp(tcp))
            print(f"tcp: {endpoint.url}", flush=True)
        elif usb is not None:
            endpoint = TcpEndpoint(*_parse_tcp(usb))
            print(f"usb: {endpoint.host}:{endpoint.port}", flush=True)
        else:
            endpoint = PtyEndpoint()
            print(f"pty: {endpoint.path}", flush=True)
        if isinstance(router, FirmwareRouter):
            size = image_size(router.image)
            print(f"firmware: {router.image} ({size.text} B code, {size.ram} B RAM), under QEMU "
                  "mps2-an385", file=sys.stderr, flush=True)
    except (BvhError, MotionError, FaultError, LinkError, FirmwareError, ValueError) as e:
        print(f"suitlink emulate: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    with endpoint:
        if isinstance(router, FirmwareRouter):
            try:
                with router:
                    report = router.serve(endpoint, duration_s=duration, stop=stop)
            except FirmwareError as e:
                print(f"suitlink emulate: {e}", file=sys.stderr)
                return 1
        else:
            report = serve(router, endpoint, duration_s=duration, stop=stop)
    summary = {"seconds": round(report.seconds, 3), "started_monotonic_s": report.start,
               "bytes_out": report.bytes_out,
               "bytes_in": report.bytes_in, "faults": router.counters.as_dict()}
    if isinstance(router, FirmwareRouter):
        r = router.radio
        summary["firmware"] = {"boots": router.boots, "samples_taken": r.taken,
                               "stale_periods": r.stale, "cost": vars(r.cost)}
    if truth is not None:
        summary["truth_samples"] = router.save_truth(truth)
        summary["truth"] = str(truth)
    print(json.dumps(summary), flush=True)
    return 0
