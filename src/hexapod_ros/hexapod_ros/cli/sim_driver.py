"""`hexapod-ros sim-driver`: the simulated stepper controllers as their own process, speaking
SLCAN over a pseudo-terminal and/or socket://127.0.0.1:PORT; `hexapod-ros sim-driver-ctl`
sends one fault-injection line to a running simulator's control socket (docs/driver.md)."""
from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from pathlib import Path

from hexapod_ros.scheduling import add_realtime_argument, ask_for_fifo


def parse_hexapod_ids(text: str) -> list[int]:
    """'1', '1,3,5' or '1-8,12' -> sorted distinct ids."""
    ids: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            low, high = (int(v) for v in part.split("-", 1))
            ids.update(range(low, high + 1))
        else:
            ids.add(int(part))
    if not ids:
        raise argparse.ArgumentTypeError("at least one hexapod id")
    return sorted(ids)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not a TCP port (0..65535; 0 = any free port)")
    return port


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and value < 1e5):
        raise argparse.ArgumentTypeError(f"{text} must be a rate in (0, 100000) Hz")
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (value > 0 and value < 1e3):
        raise argparse.ArgumentTypeError(f"{text} must be a positive number")
    return value


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sim-driver", help="simulated stepper controllers behind an SLCAN pty or TCP endpoint",
        description="Simulate the stepper controllers of one or more hexapods on one CAN bus. Prints the "
                    "channel to open with python-can's slcan interface as the first line of stdout.")
    p.add_argument("--protocol", choices=("hexapod_stepper", "cia402"), default="hexapod_stepper",
                   help="the drives to simulate: the project's steppers, or CANopen CiA 402 drives (docs/cia402.md)")
    p.add_argument("--cia402", action="append", default=[], metavar="OPTION",
                   help="an option of the CiA 402 simulator, e.g. --cia402=--increments-per-mm=1000 "
                        "(python -m hexapod_ros.sim.cia402.main --help lists them)")
    p.add_argument("--hexapod-ids", type=parse_hexapod_ids, default=None, metavar="IDS",
                   help="hexapod ids served on the (one) bus: '1', '1,2,3' or '1-8' (1..31; default 1)")
    p.add_argument("--bus", dest="buses", action="append", type=parse_hexapod_ids, default=[], metavar="IDS",
                   help="one more simulated bus carrying these hexapod ids (repeat for several buses; each bus "
                        "gets its own pty or TCP port, its channel printed on its own line, in order)")
    p.add_argument("--link-dir", type=Path, default=None,
                   help="with several buses: stable symlinks DIR/bus0, DIR/bus1, ... to their ptys")
    p.add_argument("--no-pty", dest="pty", action="store_false", help="do not open a pseudo-terminal")
    p.add_argument("--tcp-port", type=_port, default=None, metavar="PORT",
                   help="also serve socket://127.0.0.1:PORT (0 = a free port); several hosts may connect")
    p.add_argument("--link", type=Path, default=None,
                   help="symlink to the pty at this stable path (restarts keep it; one bus only)")
    p.add_argument("--channel-file", type=Path, default=None,
                   help="write the channel(s), one per line, to this file once ready")
    p.add_argument("--control", type=Path, default=None, metavar="SOCKET",
                   help="UNIX socket for run-time fault injection (line protocol, see docs/driver.md)")
    p.add_argument("--status-rate", type=_rate, default=100.0, help="status frames per axis per second [Hz]")
    p.add_argument("--heartbeat-rate", type=_rate, default=5.0, help="heartbeats per controller per second [Hz]")
    p.add_argument("--hexapod-config", type=Path, default=None, help="hexapod.yaml for strokes and step")
    p.add_argument("--max-speed", type=_positive, default=0.04, help="axis speed limit [m/s]")
    p.add_argument("--acceleration", type=_positive, default=0.8, help="axis acceleration [m/s^2]")
    p.add_argument("--home-speed", type=_positive, default=0.02, help="homing speed [m/s]")
    p.add_argument("--switch-margin", type=_positive, default=0.0005,
                   help="limit switches this far beyond the configured strokes [m]")
    p.add_argument("--unhomed", action="store_true", help="controllers boot without a zero (need homing)")
    p.add_argument("--fault", action="append", default=[], metavar="'KIND key=value ...'",
                   help="inject a fault at start (same syntax as the control channel's 'fault' command)")
    p.add_argument("--log-level", default="WARNING")
    add_realtime_argument(p)
    p.set_defaults(func=run_sim_driver)

    c = subparsers.add_parser("sim-driver-ctl", help="send one fault-injection/control line to a running sim-driver")
    c.add_argument("--control", type=Path, required=True, metavar="SOCKET")
    c.add_argument("line", nargs="+", help="e.g. fault stall axis=v1 | clear all | state")
    c.set_defaults(func=run_sim_driver_ctl)


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def run_sim_driver(args) -> int:
    # first: the threads of either simulator inherit it (hexapod_ros.scheduling)
    ask_for_fifo(args.realtime_priority, "sim-driver")
    if args.protocol == "cia402":  # CANopen CiA 402 drives: their own simulator (sim/cia402)
        from hexapod_ros.sim.cia402.main import main_from_args
        return main_from_args(args)
    if args.cia402:
        print("sim-driver: --cia402 options need --protocol cia402", file=sys.stderr)
        return 2
    import time

    from hexapod_ros.config_loading import ConfigError
    from hexapod_ros.kinematics.geometry import HexapodConfig
    from hexapod_ros.memory import freeze_startup_objects
    from hexapod_ros.sim.bus import SimBus, default_axis_params
    from hexapod_ros.sim.server import SlcanServer

    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="sim-driver %(levelname)s %(message)s")
    try:
        config = HexapodConfig.from_yaml(args.hexapod_config)
    except ConfigError as exc:
        print(f"sim-driver: {exc}", file=sys.stderr)
        return 2
    for path in [args.link, args.control, args.channel_file] + ([args.link_dir / "x"] if args.link_dir else []):
        if path is not None and not path.parent.is_dir():
            print(f"sim-driver: {path}: directory {path.parent} does not exist", file=sys.stderr)
            return 2
    step = config.step
    params = default_axis_params(
        vertical_stroke_steps=round(config.limits.vertical_stroke / step),
        horizontal_stroke_steps=round(config.limits.horizontal_stroke / step),
        switch_margin_steps=round(args.switch_margin / step),
        max_speed=args.max_speed / step, acceleration=args.acceleration / step, home_speed=args.home_speed / step)
    if args.hexapod_ids is not None and args.buses:
        print("sim-driver: give either --hexapod-ids (one bus) or --bus (one per bus), not both", file=sys.stderr)
        return 2
    id_sets = args.buses or [args.hexapod_ids or [1]]
    if args.link is not None and len(id_sets) > 1:
        print("sim-driver: --link names one bus's pty; with several buses use --link-dir", file=sys.stderr)
        return 2
    try:
        buses = [SimBus(ids, params, status_rate=args.status_rate, heartbeat_rate=args.heartbeat_rate,
                        homed=not args.unhomed, now=time.monotonic()) for ids in id_sets]
    except ValueError as exc:
        print(f"sim-driver: {exc}", file=sys.stderr)
        return 2
    for line in args.fault:
        reply = buses[0].control(f"fault {line}", time.monotonic())
        if not reply.startswith("ok"):
            print(f"sim-driver: --fault {line!r}: {reply}", file=sys.stderr)
            return 2
    links = [args.link] if args.link is not None else None
    if args.link_dir is not None:
        links = [args.link_dir / f"bus{k}" for k in range(len(buses))]
    try:
        server = SlcanServer(buses, pty=args.pty, tcp_port=args.tcp_port, links=links, control_path=args.control)
    except OSError as exc:
        print(f"sim-driver: cannot serve: {exc.strerror or exc}"
              + (f" ({exc.filename})" if getattr(exc, "filename", None) else ""), file=sys.stderr)
        return 2
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    # the file first: whoever reads the printed channel may look for the file next
    if args.channel_file is not None:
        _write_atomically(args.channel_file, "".join(f"{c}\n" for c in server.channels))
    for channel in server.channels:
        print(channel, flush=True)
    logging.getLogger("hexapod_ros.sim").info("serving buses %s on %s", id_sets, server.channels)
    freeze_startup_objects()  # the buses and the server live as long as the process (hexapod_ros.memory)
    server.run()
    return 0


def run_sim_driver_ctl(args) -> int:
    from hexapod_ros.sim.server import send_control

    try:
        reply = send_control(args.control, " ".join(args.line))
    except OSError as exc:
        print(f"sim-driver-ctl: cannot reach {args.control}: {exc}", file=sys.stderr)
        return 1
    print(reply)
    return 0 if reply.startswith("ok") else 1
