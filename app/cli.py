"""The ``suitlink`` command."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from ._version import __version__
from .fusion import FILTERS
from .native import describe as describe_core

#: BVH joint-name presets (suitlink.host.bvh_recorder.PRESETS; named here so the parser needs
#: no numpy, the tests check the two agree)
BVH_PRESETS = ("xsens", "cmu", "mixamo", "unreal", "humanik")


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def _positive_float(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be greater than zero")
    return value


def _non_negative(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be zero or more")
    return value


def _simulated_seconds(text: str) -> float:
    value = _positive_float(text)
    if value > 86400:
        raise argparse.ArgumentTypeError(f"{text!r}: at most 86400 simulated seconds (a day)")
    return value


def output_file(text: str) -> Path:
    """A file we are going to write: refused now, before any work, if it cannot be."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: is a directory")
    parent = path.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise argparse.ArgumentTypeError(f"{text}: not writable")
    return path


def output_dir(text: str) -> Path:
    """A directory we are going to write into (created if its parent exists)."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a directory")
    target = path if path.exists() else path.parent
    if not target.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: directory {str(target)!r} does not exist")
    if not os.access(target, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{text}: not writable")
    return path


def _body_height(text: str) -> float:
    value = _number(text)
    if not 0.5 <= value <= 2.5:
        raise argparse.ArgumentTypeError(f"height {text} m is outside 0.5..2.5 m")
    return value


def _rate(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of Hz") from None
    if not 1 <= value <= 2000:
        raise argparse.ArgumentTypeError(f"rate {value} Hz is outside 1..2000")
    return value


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be in [0, 1)")
    return value


class _Parser(argparse.ArgumentParser):
    """An argument error is one line naming the command and the problem (no usage block: the
    operator's journal should say what was wrong, ``--help`` says how it is used)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="suitlink",
        description="Protocol stack and tools for a 17-sensor inertial motion-capture suit.",
    )
    parser.add_argument("--version", action="version",
                        version=f"suitlink {__version__} ({describe_core()})")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    spec = sub.add_parser("spec", help="print the protocol's message table")
    spec.add_argument("--markdown", action="store_true",
                      help="print every message's field table as in docs/protocol.md")

    lb = sub.add_parser(
        "loopback",
        help="run a host and a device session through the codec in simulated time",
    )
    lb.add_argument("--seconds", type=_simulated_seconds, default=5.0,
                    help="simulated seconds (at most a day)")
    lb.add_argument("--rate", type=_rate, default=240, help="sample rate to configure, Hz")
    lb.add_argument("--loss", type=_probability, default=0.0,
                    help="probability that the link drops a device frame")
    lb.add_argument("--seed", type=int, default=1)
    lb.add_argument("--json", action="store_true", help="print the report as JSON")

    fu = sub.add_parser("fuse", help="orientations from a single-IMU recording (.npz or .csv)",
                        description="Run a recording through one orientation filter. Input: .npz "
                        "with imu_gyr (rad/s), imu_acc (m/s²), optional imu_mag (µT), "
                        "sampling_rate (Hz); or .csv with columns gyr_x..z, acc_x..z, optional "
                        "mag_x..z and time_s. Output: quat (w first, sensor → ENU) and euler_deg.")
    fu.add_argument("input", type=Path, help="recording, .npz or .csv")
    fu.add_argument("output", type=output_file, help="result, .npz or .csv")
    fu.add_argument("--filter", choices=FILTERS, default="ekf",
                    help="ekf (default), ekf-fixed (the integer twin), euler6 (the paper's)")
    fu.add_argument("--rate", type=_positive_float, help="sampling rate in Hz (overrides the file)")

    em = sub.add_parser("emulate", help="the suit's router in software, on a pty or TCP port",
                        description="Serve the protocol as a 17-sensor router would, fed by "
                        "procedural motion or a BVH file. Prints where to connect first.")
    where = em.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="serve on a new pty (the default)")
    where.add_argument("--tcp", metavar="HOST:PORT", help="serve on TCP (socket:// for pyserial)")
    where.add_argument("--usb", metavar="HOST:PORT",
                       help="serve the USB (and HID) cable for EmulatedUsbBackend.connect / "
                            "EmulatedHidDevice across processes")
    em.add_argument("--rate", type=_rate, default=100, help="sample rate, Hz (default 100)")
    em.add_argument("--motion", default="idle",
                    help="npose, tpose, idle, walk, arms, squat, turn; a script such as "
                         "npose:3,walk:20; or bvh:FILE (default idle)")
    em.add_argument("--map", type=Path, dest="bvh_map",
                    help="joint map for --motion bvh:FILE (default: the CMU map)")
    em.add_argument("--faults", default="", help="e.g. bitflip=1e-4,linkdrop=2@10,reboot@20 "
                    "(see docs/emulator.md) or @FILE")
    em.add_argument("--mode", choices=("raw", "orientation", "both"), default="raw",
                    help="output mode at power-up (the host may change it)")
    em.add_argument("--site", metavar="FIELD_UT,DIP_DEG[,DECL_DEG]",
                    help="the local geomagnetic field (default 49,65: central Europe)")
    em.add_argument("--misbehave", default="", metavar="KIND,...",
                    help="deliberate protocol faults for conformance testing: bad_crc, "
                         "skip_seq, wrong_nack, late_reply, rate_off")
    em.add_argument("--clock-start", type=int, default=0, metavar="US",
                    help="the router's clock at boot, µs (e.g. 4294000000 to see the 2^32 wrap "
                         "after about a second)")
    em.add_argument("--firmware", nargs="?", const="build", metavar="ELF",
                    help="run the reference router firmware (C, Cortex-M3) under QEMU instead "
                         "of the Python router: built from firmware/ (once per change) or the "
                         "image given; the sensors, motions, faults and truth stay the same "
                         "(docs/firmware.md)")
    em.add_argument("--qemu", default="", metavar="ARGS",
                    help="more arguments for QEMU with --firmware, e.g. '-icount shift=0' (count "
                         "instructions) or '-s -S' (wait for gdb on port 1234)")
    em.add_argument("--seed", type=int, default=0, help="the suit: its parts, mountings and "
                    "errors")
    em.add_argument("--session", type=int, default=0, help="another day with the same suit: "
                    "its accelerometers' biases moved a little, all else the same")
    em.add_argument("--truth", type=output_file, help="write the ground truth here (.npz)")
    em.add_argument("--duration", type=_positive_float, help="stop after this many seconds")
    ho = sub.add_parser("host", help="the daemon: read a router, fuse, stream poses over UDP",
                        description="Open the router's link (a serial path or pyserial URL, "
                        "usb://VID:PID, hid://VID:PID), fuse all 17 sensors, build the skeleton "
                        "and stream native UDP, VMC and MXTP (docs/outputs.md); record BVH, "
                        "captures and Euler CSV. Reconnects by itself. Every flag may also be "
                        "given in a TOML file (--config); flags win.")
    ho.add_argument("url", nargs="?", help="the router's link, e.g. /dev/ttyACM0 or "
                    "socket://127.0.0.1:7000 (or 'url' in the config file)")
    ho.add_argument("--config", type=Path, help="TOML file with any of these settings")
    ho.add_argument("--udp", action="append", metavar="HOST:PORT",
                    help="native UDP destination (repeatable; port defaults to 9750)")
    ho.add_argument("--vmc", action="append", metavar="HOST:PORT",
                    help="VMC (OSC) destination, repeatable (port defaults to 39539)")
    ho.add_argument("--vmc-rest", choices=("npose", "tpose"),
                    help="the VMC avatar's rest pose: npose (default), or tpose for VRM models")
    ho.add_argument("--mxtp", action="append", metavar="HOST:PORT",
                    help="Xsens-compatible MXTP destination, repeatable (port defaults to 9763)")
    ho.add_argument("--udp-rate", type=_positive_float,
                    help="datagrams per second, every output (default 60)")
    ho.add_argument("--rate", type=_rate, help="sample rate to configure, Hz (default 100)")
    ho.add_argument("--mode", choices=("raw", "orientation"),
                    help="raw (default): the host runs the EKF; orientation: the router does")
    ho.add_argument("--record", type=output_file, metavar="FILE.bvh",
                    help="record the skeleton as BVH (from the first calibrated pose)")
    ho.add_argument("--bvh-fps", type=_positive_float,
                    help="BVH frames per second (default: the sensors' sample rate)")
    ho.add_argument("--bvh-names", choices=tuple(BVH_PRESETS),
                    help="BVH joint names for the tool it goes to (default xsens)")
    ho.add_argument("--capture", type=output_file,
                    help="append every byte received to this capture")
    ho.add_argument("--euler-csv", type=output_file, help="write every pose's Euler angles here")
    ho.add_argument("--poses", type=output_file, metavar="FILE.npz",
                    help="write every pose here, in the convention of emulate --truth "
                    "(docs/outputs.md)")
    ho.add_argument("--control", metavar="HOST:PORT|unix:PATH",
                    help="local control socket: a loopback port (commands that change state "
                    "need the token the daemon writes) or a Unix socket (mode 0600)")
    ho.add_argument("--lsl", nargs="?", const="", metavar="ACTOR",
                    help="stream every pose to Lab Streaming Layer as a MoCap outlet (for the "
                    "actor, --actor's by default); needs pip install 'suitlink[lsl]' "
                    "(docs/outputs.md)")
    ho.add_argument("--actor", metavar="NAME",
                    help="who wears the suit (default 'suit'): in the status, the metrics' "
                    "labels, recordings' names and the LSL stream; suitlink studio sets it")
    ho.add_argument("--actor-id", type=int, metavar="N",
                    help="the actor's number 0..255 (default 0): in native datagrams (version 2 "
                    "when not 0) and MXTP's character id, for a receiver with several avatars")
    ho.add_argument("--record-dir", metavar="DIR",
                    help="where recordings started by a command (record start bvh|capture|poses, "
                    "from suitlink ctl or the live view) go (default: the current folder)")
    ho.add_argument("--web", metavar="HOST:PORT",
                    help="serve the live view (the skeleton, every sensor, calibration) on this "
                    "address, loopback by default; port 0 takes a free one; prints the page's "
                    "address with its token (docs/liveview.md)")
    ho.add_argument("--calibrate", choices=("npose", "tpose"),
                    help="a guided calibration in this pose (3 s countdown) as soon as the "
                    "router streams, instead of the automatic one at the first still moment")
    ho.add_argument("--calibration", metavar="FILE|none",
                    help="magnetometer calibrations per router, loaded at connection and saved "
                    "as they improve (default $XDG_STATE_HOME/suitlink/calibration.json; "
                    "none: no file)")
    ho.add_argument("--height", type=_body_height, metavar="METRES",
                    help="the subject's height: segment lengths, BVH offsets and the root's "
                    "translation are scaled from it (default 1.75)")
    ho.add_argument("--duration", type=_positive_float, help="stop after this many seconds")
    ho.add_argument("--stats-json", type=output_file,
                    help="write the final status here as JSON")
    ho.add_argument("--status-every", type=_non_negative,
                    help="seconds between status lines on stderr (default 5; 0: none)")

    li = sub.add_parser("listen", help="receive and check what the daemon sends over UDP")
    kind = li.add_mutually_exclusive_group()
    kind.add_argument("--udp", metavar="HOST:PORT", help="native datagrams (default :9750)")
    kind.add_argument("--vmc", metavar="HOST:PORT", help="VMC bundles (default :39539)")
    kind.add_argument("--mxtp", metavar="HOST:PORT", help="MXTP datagrams (default :9763)")
    li.add_argument("--duration", type=_positive_float)
    li.add_argument("--json", action="store_true", help="print only the final JSON summary")

    ct = sub.add_parser("ctl", help="send one command to a daemon's control socket",
                        description="e.g. suitlink ctl 127.0.0.1:9751 calibrate npose; "
                        "commands: status, metrics, heading-reset, calibrate npose|tpose|gyro|mag|acc")
    ct.add_argument("address", metavar="HOST:PORT|unix:PATH")
    ct.add_argument("words", nargs="+", metavar="COMMAND")
    ct.add_argument("--token-file", type=Path,
                    help="the daemon's control token (default: where the daemon writes it)")

    rp = sub.add_parser("replay", help="a capture through the same pipeline and outputs")
    rp.add_argument("capture", type=Path)
    rp.add_argument("--udp", action="append", metavar="HOST:PORT")
    rp.add_argument("--vmc", action="append", metavar="HOST:PORT")
    rp.add_argument("--mxtp", action="append", metavar="HOST:PORT")
    rp.add_argument("--udp-rate", type=_positive_float, default=60.0)
    rp.add_argument("--record", type=output_file, metavar="FILE.bvh")
    rp.add_argument("--bvh-fps", type=_positive_float,
                    help="BVH frames per second (default: the capture's sample rate)")
    rp.add_argument("--euler-csv", type=output_file)
    rp.add_argument("--poses", type=output_file, metavar="FILE.npz")
    rp.add_argument("--bvh-names", choices=tuple(BVH_PRESETS), default="xsens")
    rp.add_argument("--height", type=_body_height, default=1.75, metavar="METRES")

    co = sub.add_parser("conformance", help="the protocol's conformance checks against a device",
                        description="Run every check against the device on URL (any link of "
                        "suitlink host) and print each with its evidence; exit 0 only if all "
                        "pass.")
    rs = sub.add_parser("reprocess", help="a raw capture smoothed over the whole take, as BVH "
                        "or a pose take file",
                        description="Replay a raw capture (suitlink host --capture) through "
                        "the daemon as it ran, smooth every sensor's orientation over the whole "
                        "take (an RTS pass backwards over the filter), fit every magnetometer "
                        "and gyroscope again on the whole take with that tilt, replay and smooth "
                        "it again with those calibrations from the first sample, take the body "
                        "calibrations again on the smoothed orientations, and write the "
                        "calibrated poses as BVH (.bvh) or a pose take file (.npz).")
    rs.add_argument("capture", type=Path)
    rs.add_argument("output", type=output_file, help="OUT.bvh or OUT.npz")
    rs.add_argument("--height", type=_body_height, default=1.75, metavar="METRES")
    rs.add_argument("--bvh-names", choices=tuple(BVH_PRESETS), default="xsens")
    rs.add_argument("--keep-calibration", action="store_true",
                    help="keep the sensor calibrations the live run learnt (no refit on the "
                    "whole take)")
    rs.add_argument("--save-calibration", type=output_file, metavar="FILE",
                    help="store the whole take's calibrations in this calibration file (for "
                    "the capture's router: suitlink host --calibration FILE starts with them)")
    rs.add_argument("--calibration", type=Path, metavar="FILE",
                    help="the calibration file the live run started from (read only): its "
                    "accelerometer calibrations, which a take cannot fit, serve the reprocess")
    rs.add_argument("--skeleton-pass", action="store_true",
                    help="replay once more with each accelerometer less the linear "
                    "acceleration the smoothed skeleton gives its sensor")
    co.add_argument("url")
    co.add_argument("--json", type=output_file, help="write the report here")
    co.add_argument("--stream-seconds", type=_positive_float, default=3.0)

    an = sub.add_parser("analyze", help="the seed paper's error analysis between two recordings",
                        description="Compare REFERENCE and CANDIDATE (BVH files, captures, or "
                        "the emulator's ground-truth .npz): per bone and per axis RMSE and max "
                        "error in degrees, and over all bones.")
    an.add_argument("reference", type=Path)
    an.add_argument("candidate", type=Path)
    an.add_argument("--bones", nargs="+", help="only these bones (default: all in both)")
    an.add_argument("--fps", type=_positive_float, default=24.0,
                    help="compare at this frame rate (default 24, as in the seed)")
    an.add_argument("--plot", type=output_dir, metavar="DIR", help="write trend plots (PNG) here")
    an.add_argument("--plot-bones", nargs="+", default=["LeftShoulder", "LeftUpperLeg"],
                    help="bones to plot (default: left shoulder and left thigh, as the paper)")
    an.add_argument("--json", type=output_file, help="write the report here")

    stu = sub.add_parser("studio", help="several suits: one supervised daemon per suit",
                         description="Read a studio file ([studio] defaults, one [[suit]] per "
                         "suit with its actor and url, any suitlink host key) and run one "
                         "daemon process per suit: restarted alone when it fails, pinned to a "
                         "core of its own where there are several, status per actor.")
    stu.add_argument("file", type=Path, metavar="STUDIO.toml")
    stu.add_argument("--duration", type=_positive_float, help="stop after this many seconds")
    stu.add_argument("--stats-json", type=output_file,
                     help="write every suit's status here (labelled by actor) when it stops")
    stu.add_argument("--run-dir", type=Path,
                     help="where the daemons' configs, logs and control sockets go (default: "
                     "a new private folder)")
    de = sub.add_parser("demo", help="emulator, daemon and a UDP listener together, no hardware")
    de.add_argument("--motion", default="npose:3,walk:20,turn:4,squat:6,arms:6,idle:10",
                    help="as for suitlink emulate")
    de.add_argument("--duration", type=_positive_float, help="stop after this many seconds")
    de.add_argument("--faults", default="", help="as for suitlink emulate")
    de.add_argument("--rate", type=_rate, default=100)
    de.add_argument("--suits", type=int, default=1, metavar="N",
                    help="N emulated suits, a daemon process each under the studio's "
                    "supervisor (docs/studio.md); default 1")
    de.add_argument("--web", default="127.0.0.1:0", metavar="HOST:PORT|none",
                    help="the live view's address (default: a free loopback port; none: no "
                    "page)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return _run(parser, args)
    except BrokenPipeError:
        # the reader went away (suitlink spec | head): not an error of ours, and nothing to say
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        return 130


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    if args.command == "spec":
        from .protocol.spec import markdown_messages, message_table

        print(markdown_messages() if args.markdown else message_table())
        return 0
    if args.command == "loopback":
        from .loopback import format_report, run_loopback

        report = run_loopback(args.seconds, args.rate, args.loss, args.seed)
        print(format_report(report, args.json))
        return 0 if report.host_state == "streaming" else 1
    if args.command == "host":
        from .hosting import run_host

        return run_host(args)
    if args.command == "listen":
        from .hosting import run_listen

        fmt = "vmc" if args.vmc else "mxtp" if args.mxtp else "native"
        where = args.vmc or args.mxtp or args.udp or {"native": "127.0.0.1:9750",
                                                      "vmc": "127.0.0.1:39539",
                                                      "mxtp": "127.0.0.1:9763"}[fmt]
        return run_listen(where, args.duration, args.json, fmt)
    if args.command == "analyze":
        from .analyze import run_analyze

        return run_analyze(args.reference, args.candidate, args.bones, args.fps, args.plot,
                           args.plot_bones, args.json)
    if args.command == "conformance":
        from .hosting import run_conformance_cli

        return run_conformance_cli(args.url, args.json, args.stream_seconds)
    if args.command == "ctl":
        from .ctl import run_ctl

        return run_ctl(args.address, " ".join(args.words), args.token_file)
    if args.command == "replay":
        from .hosting import run_replay

        return run_replay(args.capture, args.udp, args.vmc, args.mxtp, args.udp_rate,
                          args.record, args.bvh_fps, args.euler_csv, args.poses, args.height,
                          args.bvh_names)
    if args.command == "reprocess":
        from .hosting import run_reprocess

        return run_reprocess(args.capture, args.output, args.height, args.bvh_names,
                             not args.keep_calibration, args.skeleton_pass,
                             args.save_calibration, args.calibration)
    if args.command == "studio":
        from .hosting import run_studio

        return run_studio(args.file, args.duration, args.stats_json, args.run_dir)
    if args.command == "demo":
        from .hosting import run_demo

        if not 1 <= args.suits <= 16:
            parser.error("--suits must be 1..16")
        return run_demo(args.motion, args.duration, args.faults, args.rate, args.web,
                        args.suits)
    if args.command == "emulate":
        from .emulate import run_emulate

        return run_emulate(pty=args.pty, tcp=args.tcp, usb=args.usb, rate=args.rate, motion=args.motion,
                           bvh_map=args.bvh_map, faults=args.faults, seed=args.seed,
                           session=args.session, truth=args.truth, duration=args.duration,
                           mode=args.mode,
                           site=args.site, misbehave=args.misbehave,
                           clock_start=args.clock_start, firmware=args.firmware,
                           qemu_args=args.qemu)
    if args.command == "fuse":
        from .fuse import InputError, run_fuse

        try:
            print(run_fuse(args.input, args.output, args.filter, args.rate))
        except InputError as e:
            print(f"suitlink fuse: {e}", file=sys.stderr)
            return 2
        return 0
    parser.print_help(sys.stderr)
    return 2
