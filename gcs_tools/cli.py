"""The ``ftc`` console command: ground-station tools speaking MAVLink (pymavlink) only.

Subcommands: sitl, keygen, watch, cmd, param, mission, inject, tune, record, replay, plot, demo,
figures, campaign, warmup. Every tool that talks to a vehicle takes ``--connect`` (a pymavlink
connection string, default ``udpin:0.0.0.0:14550`` as QGroundControl listens) and works against a
real PX4 SITL as well.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from gcs_tools.client import VehicleClient

DEFAULT_CONNECT = "udpin:0.0.0.0:14550"


def _add_link_options(p: argparse.ArgumentParser, leaf: bool = False) -> None:
    """--connect/--timeout/--target-*; on a leaf (``ftc cmd arm --connect ..``) the defaults are
    suppressed so the value given before the action is kept."""

    def d(value: object) -> object:
        return argparse.SUPPRESS if leaf else value

    p.add_argument(
        "--connect",
        default=d(DEFAULT_CONNECT),
        help=f"pymavlink connection string (default {DEFAULT_CONNECT}, as QGC listens)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=d(5.0),
        help="seconds to wait for the vehicle's HEARTBEAT (default 5)",
    )
    p.add_argument(
        "--key",
        default=d(None),
        metavar="FILE",
        help="MAVLink 2 signing key file (`ftc keygen FILE`): sign every message (default: unsigned)",
    )
    p.add_argument("--target-system", type=int, default=d(1), help="vehicle sysid (default 1)")
    p.add_argument("--target-component", type=int, default=d(1), help="vehicle compid (default 1)")


def _nonneg_float(text: str) -> float:
    v = float(text)
    if v < 0:
        raise argparse.ArgumentTypeError("must be >= 0")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``ftc`` (every subcommand and option)."""
    parser = argparse.ArgumentParser(prog="ftc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("sitl", help="start the simulator + autopilot pair")
    p.add_argument("--vehicle", default="eth", help="vehicle name or TOML file (default eth)")
    p.add_argument("--speed", type=_nonneg_float, default=1.0, help="1 real time, 0 as fast as possible")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--gcs-port", type=int, default=14550)
    p.add_argument("--api-port", type=int, default=14540)
    p.add_argument("--sim-port", type=int, default=4560)
    p.add_argument("--tlog", default=None, help="autopilot writes a tlog of its GCS link")
    p.add_argument(
        "--log-dir",
        default=None,
        metavar="DIR",
        help="autopilot writes one ULog per arming to DIR/YYYY-MM-DD/HH_MM_SS.ulg (default ./logs, as PX4; '' = none)",
    )
    p.add_argument(
        "--params", default="ftc_params.json", help="autopilot parameter file, kept across restarts (%(default)s)"
    )
    p.add_argument("--fault", action="append", default=[], metavar="SPEC", help="simulator fault (repeatable)")
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key file for the autopilot's links (`ftc keygen FILE`; default: signing off, "
        "or the key a GCS set with SETUP_SIGNING, kept next to --params)",
    )
    p.add_argument("--gps", choices=("rtk", "standard"), default=None)
    p.add_argument(
        "--lockstep",
        choices=("on", "off"),
        default="on",
        help="on (default): the simulator waits for every answer (PX4 lockstep); off: free-running on the wall "
        "clock times --speed (> 0), as a vehicle runs",
    )

    p = sub.add_parser("keygen", help="write a new random MAVLink 2 signing key file (32 bytes)")
    p.add_argument("file", help="key file to create")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")

    p = sub.add_parser("watch", help="live terminal view of the vehicle")
    _add_link_options(p)
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--duration", type=_nonneg_float, default=None, help="stop after S seconds")

    p = sub.add_parser("cmd", help="send a vehicle command and print the ack")
    _add_link_options(p)
    csub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name in ("arm", "disarm"):
        c = csub.add_parser(name)
        c.add_argument("--force", action="store_true", help="p2 = 21196 (skip checks)")
    c = csub.add_parser("takeoff")
    c.add_argument("--alt", type=float, default=None, help="altitude m (default: vehicle MIS_TAKEOFF_ALT)")
    for name in ("land", "rtl", "hold"):
        csub.add_parser(name)
    c = csub.add_parser("mode")
    c.add_argument(
        "name",
        help="PX4 mode: MANUAL, ALTCTL, POSCTL, ACRO, OFFBOARD, STABILIZED, TAKEOFF, "
        "LOITER/HOLD, MISSION, RTL, LAND, READY",
    )
    c = csub.add_parser("goto", help="reposition to a point of the local NED frame (origin: home's local origin)")
    c.add_argument("north", type=float, help="m")
    c.add_argument("east", type=float, help="m")
    c.add_argument("down", type=float, help="m (negative is up)")

    for leaf in csub.choices.values():
        _add_link_options(leaf, leaf=True)

    p = sub.add_parser("param", help="PARAM protocol v1")
    _add_link_options(p)
    psub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    psub.add_parser("list")
    c = psub.add_parser("get")
    c.add_argument("name")
    c = psub.add_parser("set")
    c.add_argument("name")
    c.add_argument("value")
    c = psub.add_parser("save")
    c.add_argument("file")
    c = psub.add_parser("load")
    c.add_argument("file")

    for leaf in psub.choices.values():
        _add_link_options(leaf, leaf=True)

    p = sub.add_parser("mission", help="mission protocol: upload / download a QGC WPL 110 file, clear")
    _add_link_options(p)
    msub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    c = msub.add_parser("upload", help="upload a QGC WPL 110 plain-text mission file")
    c.add_argument("file")
    c = msub.add_parser("download", help="download the vehicle's mission (print it, or -o FILE)")
    c.add_argument("-o", "--output", default=None, metavar="FILE", help="write a QGC WPL 110 file")
    msub.add_parser("clear", help="MISSION_CLEAR_ALL")
    for leaf in msub.choices.values():
        _add_link_options(leaf, leaf=True)
        leaf.add_argument(
            "--retries", type=int, default=5, help="resends after an unanswered wait (default 5, as QGroundControl)"
        )
        leaf.add_argument(
            "--retry-timeout", type=float, default=1.5, metavar="S",
            help="seconds to wait for each answer (default 1.5, as QGroundControl)",
        )  # fmt: skip

    p = sub.add_parser("inject", help="MAV_CMD_INJECT_FAILURE (needs SYS_FAILURE_EN = 1 on the vehicle)")
    _add_link_options(p)
    isub = p.add_subparsers(dest="target", required=True, metavar="TARGET")
    c = isub.add_parser("motor")
    c.add_argument("number", type=int, help="motor 1..n")
    c.add_argument("--type", dest="failure_type", required=True, choices=("off", "partial", "stuck", "ok"))
    c.add_argument(
        "--lambda",
        dest="lam",
        type=float,
        default=None,
        help="effectiveness on rotor speed for partial, 0..1 (default 0.5)",
    )
    c = isub.add_parser("sensor")
    c.add_argument("sensor", choices=("gyro", "accel", "mag", "baro", "gps"))
    c.add_argument("--type", dest="failure_type", required=True, choices=("off", "stuck", "garbage", "ok"))
    c.add_argument("--instance", type=int, default=0, help="sensor instance, 0 = all")

    for leaf in isub.choices.values():
        _add_link_options(leaf, leaf=True)

    p = sub.add_parser("tune", help="relay autotune (MAV_CMD_DO_AUTOTUNE_ENABLE)")
    _add_link_options(p)
    p.add_argument("--abort", action="store_true")
    p.add_argument("--no-wait", action="store_true", help="return after the ack")
    p.add_argument("--tune-timeout", type=float, default=300.0, help="seconds to wait for the end")

    p = sub.add_parser("record", help="record a tlog")
    _add_link_options(p)
    p.add_argument("out", help="OUT.tlog")
    p.add_argument("--duration", type=_nonneg_float, default=None, help="seconds (default: until Ctrl-C)")

    p = sub.add_parser("replay", help="replay a tlog to UDP")
    p.add_argument("tlog", help="IN.tlog")
    p.add_argument("--speed", type=_nonneg_float, default=1.0, help="pacing factor, 0 = as fast as possible")
    p.add_argument("--out", default="udp:127.0.0.1:14550", help="udp:HOST:PORT (default %(default)s)")

    p = sub.add_parser("plot", help="plot a tlog or a ULog to PNG")
    p.add_argument("tlog", help="IN.tlog or IN.ulg (read with pyulog)")
    p.add_argument("-o", "--output", required=True, help="OUT.png")
    p.add_argument("--title", default=None)

    p = sub.add_parser("demo", help="run the fault-tolerance demo scenario")
    p.add_argument("--out", default="./ftc_demo_out", help="output directory (default %(default)s)")
    p.add_argument("--vehicle", default="eth")
    p.add_argument("--seed", type=int, default=None, help="simulation seed (default 1; 0 is a seed like any other)")
    p.add_argument("--speed", type=_nonneg_float, default=0.0, help="0 = as fast as possible (default)")

    from gcs_tools.campaign import add_arguments as _campaign_arguments
    from gcs_tools.figures import add_arguments as _figure_arguments

    p = sub.add_parser("warmup", help="compile the flight kernels of both processes ahead (numba, once)")
    p.add_argument("--vehicle", default="eth", help="vehicle name or TOML file (default eth)")
    _campaign_arguments(sub.add_parser("campaign", help="seeded fault flights on Dask: results table, summary, plots"))

    _figure_arguments(sub.add_parser("figures", help="regenerate the report's figures 4.x and 5.x as PNGs"))
    return parser


def _client(args: argparse.Namespace) -> VehicleClient:
    from autopilot.signing import load_key_file
    from gcs_tools.client import VehicleClient

    key = None
    if getattr(args, "key", None):
        key, _ = load_key_file(Path(args.key))
    return VehicleClient(
        args.connect, target_system=args.target_system, target_component=args.target_component, signing_key=key
    )


def _keygen(path: Path, force: bool, out: TextIO) -> int:
    from autopilot.signing import generate_key, save_key_file

    if path.exists() and not force:
        print(f"ftc keygen: {path} exists (use --force to overwrite)", file=sys.stderr)
        return 2
    try:
        save_key_file(path, generate_key())
    except OSError as exc:
        print(f"ftc keygen: cannot write {path}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wrote a new 32-byte signing key to {path} (mode 600)", file=out)
    return 0


def _run(args: argparse.Namespace) -> int:
    out = sys.stdout
    if args.command == "sitl":
        from gcs_tools.sitl import SitlConfig, run_sitl

        if args.lockstep == "off" and not args.speed > 0:
            print(
                "ftc sitl: error: --lockstep off needs --speed > 0 (0 = as fast as possible exists only in lockstep, "
                "where the simulator waits for the autopilot)",
                file=sys.stderr,
            )
            return 2
        return run_sitl(
            SitlConfig(
                vehicle=args.vehicle,
                speed=args.speed,
                seed=args.seed,
                gcs_port=args.gcs_port,
                api_port=args.api_port,
                sim_port=args.sim_port,
                tlog=args.tlog,
                log_dir=args.log_dir,
                params=args.params,
                faults=tuple(args.fault),
                gps=args.gps,
                lockstep=args.lockstep == "on",
                signing_key=args.signing_key,
            ),
            out,
        )
    if args.command == "warmup":
        from gcs_tools.warmup import run_warmup

        return run_warmup(args.vehicle)
    if args.command == "keygen":
        return _keygen(Path(args.file), args.force, out)
    if args.command == "campaign":
        from gcs_tools.campaign import run as run_campaign

        return run_campaign(args, out)
    if args.command == "figures":
        from gcs_tools.figures import run as run_figures

        return run_figures(args)
    if args.command == "replay":
        from ftc_common.tlog import TlogError
        from gcs_tools.replay import parse_udp_destination, replay

        try:
            replay(args.tlog, parse_udp_destination(args.out), args.speed, log=sys.stderr)
        except (OSError, TlogError, ValueError) as exc:
            print(f"ftc replay: {exc}", file=sys.stderr)
            return 2
        return 0
    if args.command == "plot":
        from ftc_common.tlog import TlogError
        from gcs_tools.plot import plot_tlog

        try:
            data = plot_tlog(args.tlog, args.output, args.title)
        except (OSError, TlogError, ValueError) as exc:
            print(f"ftc plot: {exc}", file=sys.stderr)
            return 2
        if data.truncation is not None:
            print(
                f"{args.tlog}: last record truncated at byte {data.truncation.offset}; plotted the rest",
                file=sys.stderr,
            )
        print(f"wrote {args.output} ({data.messages} messages, {len(data.events)} events)", file=out)
        return 0
    if args.command == "demo":
        try:
            import gcs_tools.demo as demo  # written by the lead
        except ModuleNotFoundError as exc:
            if exc.name != "gcs_tools.demo":
                raise
            print("ftc demo: gcs_tools.demo is not installed", file=sys.stderr)
            return 2

        return int(demo.main(args) or 0)

    from autopilot.signing import SigningKeyError
    from gcs_tools import commands

    mission_items = None
    if args.command == "mission":  # bad options and a bad file are refused before connecting
        if args.retries < 0 or not args.retry_timeout > 0:
            print("ftc mission: --retries must be >= 0 and --retry-timeout > 0", file=sys.stderr)
            return 2
        if args.action == "upload":
            from gcs_tools.mission_file import MissionFileError, read_mission_file

            try:
                mission_items = read_mission_file(Path(args.file))
            except MissionFileError as exc:
                print(f"ftc mission upload: {exc}", file=sys.stderr)
                return 2
    try:
        client = _client(args)
    except (ConnectionError, SigningKeyError) as exc:
        print(f"ftc {args.command}: {exc}", file=sys.stderr)
        return 2
    with client:
        if args.command == "record":
            from gcs_tools.record import record

            try:
                record(client, args.out, args.duration, log=sys.stderr)
            except OSError as exc:
                print(f"ftc record: {exc}", file=sys.stderr)
                return 2
            return 0
        if args.command == "watch":
            from gcs_tools.watch import run_watch

            return run_watch(client, args.once, args.duration, out)
        if not commands.connect_vehicle(client, args.timeout, out):
            return 1
        if args.command == "cmd":
            if args.action == "goto":
                return commands.run_goto(client, args.north, args.east, args.down, args.timeout, out)
            if args.action == "mode":
                try:
                    mode = commands.parse_mode(args.name)
                except ValueError as exc:
                    print(f"ftc cmd mode: {exc}", file=sys.stderr)
                    return 2
                return commands.run_command(client, f"mode {mode.label}", commands.mode_command(mode), out)
            spec = commands.vehicle_command(
                args.action, force=getattr(args, "force", False), alt_m=getattr(args, "alt", None)
            )
            return commands.run_command(client, args.action, spec, out)
        if args.command == "param":
            extra = [
                a
                for a in (
                    getattr(args, "name", None),
                    getattr(args, "value", None),
                    getattr(args, "file", None),
                )
                if a is not None
            ]
            return commands.run_param(client, args.action, extra, out)
        if args.command == "mission":
            return commands.run_mission(
                client, args.action, out, items=mission_items, output=getattr(args, "output", None),
                retries=args.retries, timeout_s=args.retry_timeout,
            )  # fmt: skip
        if args.command == "inject":
            try:
                if args.target == "motor":
                    spec = commands.inject_command("motor", args.number, args.failure_type, args.lam)
                    label = f"inject motor {args.number} {args.failure_type}"
                else:
                    spec = commands.inject_command("sensor", args.sensor, args.failure_type, instance=args.instance)
                    label = f"inject {args.sensor} {args.failure_type}"
            except ValueError as exc:
                print(f"ftc inject: {exc}", file=sys.stderr)
                return 2
            return commands.run_inject(client, spec, label, out)
        if args.command == "tune":
            return commands.run_tune(client, args.abort, not args.no_wait, args.tune_timeout, out)
    raise AssertionError(f"unhandled command {args.command}")  # pragma: no cover


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ftc``; returns (and the console script exits with) the status code."""
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`: exit quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
