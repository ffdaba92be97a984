"""`hexapod-ros surface ...`: the active surface's layout, fit and elevation sweep (core only)."""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from hexapod_ros.config_loading import ConfigError
from hexapod_ros.surface.config import SurfaceConfig
from hexapod_ros.surface.deployment import SIM_TRANSPORTS
from hexapod_ros.surface.layout import MASTER, generate_layout, load_layout, save_layout
from hexapod_ros.surface.model import RIGID_ERROR_NAMES, SurfaceModel


def register(subparsers) -> None:
    p = subparsers.add_parser("surface", help="the master-slave active surface: layout, fit, elevation sweep")
    sub = p.add_subparsers(dest="surface_command", metavar="SUBCOMMAND")

    lay = sub.add_parser("layout", help="print the panel layout (counts against the paper, or every panel as JSON)")
    _common(lay)
    lay.add_argument("--json", action="store_true", help="one JSON object: counts, and per panel id, role, centre, "
                     "corners, and for a slave its three masters and node points")
    lay.add_argument("--save", metavar="PATH", help="also write the layout (.json, .yaml or .csv)")
    lay.set_defaults(func=run_layout)

    fit = sub.add_parser("fit", help="master corrections for an elevation (and optional Zernike shape / random errors)")
    _common(fit)
    fit.add_argument("--elevation", type=float, default=None, metavar="DEG", help="gravity table elevation [deg]")
    fit.add_argument("--zernike", action="append", default=[], metavar="J=VALUE",
                     help="commanded Zernike mode (Noll J, coefficient [m]); repeatable")
    fit.add_argument("--random-errors", type=float, default=0.0, metavar="M",
                     help="add seeded random per-panel errors of this piston RMS [m] (tip/tilt in rad alike, "
                          "in-plane x4), as a stand-in for a holography map")
    fit.add_argument("--seed", type=int, default=0)
    fit.add_argument("--json", action="store_true", help="JSON, with every master's pose and panel's errors")
    fit.set_defaults(func=run_fit)

    sweep = sub.add_parser("sweep", help="RMS and efficiency against elevation, before and after correction")
    _common(sweep)
    sweep.add_argument("--start", type=float, default=0.0, metavar="DEG")
    sweep.add_argument("--stop", type=float, default=90.0, metavar="DEG")
    sweep.add_argument("--step", type=float, default=15.0, metavar="DEG")
    sweep.add_argument("--json", action="store_true")
    sweep.set_defaults(func=run_sweep)
    register_run(sub)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="PATH", default=None, help="surface YAML (default: the packaged config/surface.yaml)")
    p.add_argument("--layout", metavar="PATH", default=None, help="a saved layout file instead of the configured one")


def _load(args):
    cfg = SurfaceConfig.from_yaml(args.config)
    if args.layout:
        layout = load_layout(args.layout)
    elif cfg.layout_file:
        layout = load_layout(cfg.resolve(cfg.layout_file))
    else:
        layout = generate_layout(cfg.layout)
    return cfg, layout


def _round(values, digits: int = 9):
    return np.round(np.asarray(values, dtype=float), digits).tolist()


def run_layout(args) -> int:
    try:
        cfg, layout = _load(args)
    except (ConfigError, ValueError) as exc:
        print(json.dumps({"error": str(exc)}))
        return 2
    if args.save:
        save_layout(layout, args.save)
    counts = layout.counts()
    if args.json:
        slave_of = {s.panel: s for s in layout.slaves}
        panels = []
        for p in layout.panels:
            entry = {"id": p.id, "role": p.role, "centre": _round(p.centre), "corners": _round(p.corners)}
            if p.role == MASTER:
                k = int(layout.master_of_panel[p.id])
                entry["master"] = k
                entry["namespace"] = layout.masters[k].namespace
            else:
                s = slave_of[p.id]
                entry["masters"] = [int(k) for k in s.masters]
                entry["master_panels"] = [int(layout.masters[k].panel) for k in s.masters]
                entry["nodes"] = _round(s.nodes)
            panels.append(entry)
        print(json.dumps({"pattern": layout.pattern, "diameter": layout.diameter, "focal_length": layout.focal_length,
                          "counts": counts, "notes": layout.notes, "panels": panels}))
        return 0
    paper = counts["paper"]
    print(f"{layout.pattern} layout, D = {layout.diameter:g} m, f = {layout.focal_length:g} m")
    print(f"{'':22s}{'this':>8s}{'paper':>8s}")
    for key in ("panels", "masters", "slaves", "actuators", "precision_actuators", "classic_actuators"):
        print(f"{key:22s}{counts[key]:8d}{paper[key]:8d}")
    print(f"precision actuators / classic: {100 * counts['precision_fraction_of_classic']:.1f}% (paper: 37%)")
    for key, value in layout.notes.items():
        print(f"{key}: {value}")
    return 0


def _zernike_arg(items) -> dict[int, float]:
    out = {}
    for item in items:
        j, _, value = item.partition("=")
        out[int(j)] = float(value)
    return out


def run_fit(args) -> int:
    try:
        cfg, layout = _load(args)
        model = SurfaceModel.from_config(cfg, layout=layout)
        zernike = _zernike_arg(args.zernike)
    except (ConfigError, ValueError) as exc:
        print(json.dumps({"error": str(exc)}))
        return 2
    measured = None
    if args.random_errors > 0:
        rng = np.random.default_rng(args.seed)
        scale = args.random_errors * np.array([4, 4, 1, 1, 1, 4], dtype=float)  # pose order
        measured = rng.normal(size=(model.n_panels, 6)) * scale
    d = model.deformation(args.elevation, zernike=zernike or None, measured=measured)
    home = model.evaluate(d, np.zeros((model.n_masters, 6)))
    independent = model.fit_independent(d)
    coupled = model.fit(d)
    summary = {name: {"rms": sol.rms, "efficiency": sol.efficiency, "limited_masters": int(sol.limited.sum())}
               for name, sol in (("uncorrected", home), ("independent", independent), ("coupled", coupled))}
    result = {"elevation_deg": args.elevation, "wavelength": model.ruze.wavelength, "summary": summary}
    if args.json:
        result["master_poses"] = _round(coupled.master_poses, 12)
        result["rigid_error_names"] = list(RIGID_ERROR_NAMES)
        result["panel_errors"] = _round(coupled.rigid_errors, 12)
        print(json.dumps(result))
        return 0
    print(f"elevation {args.elevation} deg, wavelength {model.ruze.wavelength * 1e3:g} mm, "
          f"{model.n_masters} masters / {model.n_panels} panels")
    print(f"{'':14s}{'RMS [um]':>12s}{'efficiency':>12s}{'limited':>9s}")
    for name, s in summary.items():
        print(f"{name:14s}{s['rms'] * 1e6:12.3f}{s['efficiency']:12.6f}{s['limited_masters']:9d}")
    return 0


def run_sweep(args) -> int:
    try:
        cfg, layout = _load(args)
        model = SurfaceModel.from_config(cfg, layout=layout)
    except (ConfigError, ValueError) as exc:
        print(json.dumps({"error": str(exc)}))
        return 2
    rows = []
    for el in np.arange(args.start, args.stop + 1e-9, args.step):
        d = model.deformation(float(el))
        home = model.evaluate(d, np.zeros((model.n_masters, 6)))
        fit = model.fit(d)
        rows.append({"elevation_deg": float(el), "rms_before": home.rms, "efficiency_before": home.efficiency,
                     "rms_after": fit.rms, "efficiency_after": fit.efficiency, "limited_masters": int(fit.limited.sum())})
    if args.json:
        print(json.dumps({"wavelength": model.ruze.wavelength, "synthetic_gravity": bool(model.gravity and model.gravity.synthetic),
                          "rows": rows}))
        return 0
    if model.gravity is not None and model.gravity.synthetic:
        print("gravity table: SYNTHETIC (config/surface_gravity_synthetic.yaml), not a real dish")
    print(f"{'elev [deg]':>10s}{'RMS before [um]':>17s}{'eff before':>12s}{'RMS after [um]':>16s}{'eff after':>12s}")
    for r in rows:
        print(f"{r['elevation_deg']:10.1f}{r['rms_before'] * 1e6:17.3f}{r['efficiency_before']:12.6f}"
              f"{r['rms_after'] * 1e6:16.4f}{r['efficiency_after']:12.6f}")
    return 0


def register_run(sub) -> None:
    run = sub.add_parser("run", help="the surface end to end on its real stack (simulators, sector processes with "
                         "the drivers of their CAN buses, manager, recorder), an elevation sweep, RMS and efficiency "
                         "before/after, recorded to MCAP (bags/surface_<time>/ by default)")
    run.add_argument("--elevations", type=float, nargs="+", default=[15.0, 30.0, 45.0, 60.0, 75.0, 90.0])
    run.add_argument("--sectors", type=_count, default=2, help="sector processes (default 2)")
    run.add_argument("--simulators", type=_count, default=2, help="simulator processes (default 2)")
    run.add_argument("--diameter", type=float, default=0.0, help="layout diameter [m] (0 = configured)")
    run.add_argument("--control-rate", type=float, default=10.0,
                     help="[Hz] leg commands while moving and controller statuses (default 10)")
    run.add_argument("--max-bus-load", type=float, default=0.5, help="planned worst-case load per bus (default 0.5)")
    buses = run.add_mutually_exclusive_group()
    buses.add_argument("--deployment", metavar="FILE", default=None,
                       help="run the buses of this deployment file (real adapters) instead of the simulated one")
    buses.add_argument("--transport", choices=SIM_TRANSPORTS, default="pty",
                       help="the simulated buses: slcan over a pseudo-terminal (default) or over TCP on 127.0.0.1")
    where = run.add_mutually_exclusive_group()
    where.add_argument("--record", metavar="BAG_DIR", default=None,
                       help="bag directory to record to (default: bags/surface_<YYYYmmdd_HHMMSS>/ under the "
                            "current directory; recorded by a `hexapod-ros record` child process)")
    where.add_argument("--no-record", action="store_true", help="do not record an MCAP bag")
    run.add_argument("--no-realtime", action="store_true",
                     help="the simulated deployment's sectors, simulators and recorder at normal priority (default: "
                          "SCHED_FIFO 50, 45 and 40, where the system allows it; a deployment file says its own)")
    run.add_argument("--record-aggregate", action="store_true",
                     help="record only the inputs and aggregate outputs (not every master's topics)")
    run.add_argument("--hold", type=float, default=0.0, metavar="S",
                     help="keep the surface running this long after the sweep (inf: until Ctrl-C), e.g. for the "
                          "console")
    run.add_argument("--settle-timeout", type=float, default=120.0, metavar="S",
                     help="longest wait for every master to reach an elevation's poses (default 120 s)")
    run.add_argument("--json", action="store_true")
    run.set_defaults(func=run_run)

    sector = sub.add_parser("sector", help="one sector process of a deployment: the pose-command node of its masters "
                            "and the driver of each of its buses")
    sector.add_argument("--deployment", required=True, metavar="FILE")
    sector.add_argument("--sector", required=True, metavar="NAME")
    sector.add_argument("--hexapod-config", default="", metavar="PATH")
    sector.add_argument("--pose-command-config", default="", metavar="PATH")
    sector.add_argument("--stats-period", type=float, default=1.0, metavar="S")
    sector.set_defaults(func=run_sector)

    host = sub.add_parser("host", help="one host of a deployment over several: its simulators and sector processes, "
                          "and the manager and recorder if the file gives it their roles; until Ctrl-C")
    host.add_argument("--deployment", required=True, metavar="FILE")
    host.add_argument("--host", required=True, metavar="NAME")
    host.add_argument("--record", metavar="BAG_DIR", default=None,
                      help="the recorder's bag directory on a host with the recorder role (default: "
                           "bags/surface_<YYYYmmdd_HHMMSS>/)")
    host.add_argument("--log-dir", metavar="DIR", default=None,
                      help="write each sector's (and the manager's, the recorder's) stderr to DIR/<name>.log")
    host.set_defaults(func=run_host)

    manager = sub.add_parser("manager", help="the surface manager of a deployment (its layout: the file's diameter "
                             "and surface_config); with --elevations an elevation sweep, then a JSON result")
    manager.add_argument("--deployment", required=True, metavar="FILE")
    manager.add_argument("--elevations", type=float, nargs="+", default=None, metavar="DEG",
                         help="run an elevation sweep of the surface (every master reached at each) and exit")
    manager.add_argument("--settle-timeout", type=float, default=120.0, metavar="S")
    manager.add_argument("--startup-timeout", type=float, default=300.0, metavar="S",
                         help="longest wait for every master to report before the sweep (default 300 s)")
    manager.set_defaults(func=run_manager)


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= value <= 64:
        raise argparse.ArgumentTypeError(f"{value} must be in 1..64")
    return value


def run_defaults(extra: list[str]) -> int:
    """`hexapod-ros surface run EXTRA...` parsed by its own parser (the main job's entry)."""
    parser = argparse.ArgumentParser(prog="hexapod-ros")
    register_run(parser.add_subparsers())
    args = parser.parse_args(["run", *extra])
    return args.func(args)


def run_sector(args) -> int:
    from hexapod_ros.nodes.sector import main

    argv = ["--deployment", args.deployment, "--sector", args.sector, "--stats-period", str(args.stats_period)]
    if args.hexapod_config:
        argv += ["--hexapod-config", args.hexapod_config]
    if args.pose_command_config:
        argv += ["--pose-command-config", args.pose_command_config]
    return main(argv)


def run_host(args) -> int:
    from hexapod_ros.deploy.host import run_host as run

    return run(args.deployment, args.host, args.record, log_dir=args.log_dir)


def run_manager(args) -> int:
    from hexapod_ros.deploy.run import run_manager as run

    if args.elevations is not None and not args.settle_timeout > 0:
        print(f"surface manager: --settle-timeout {args.settle_timeout} must be a positive number of seconds",
              file=sys.stderr)
        return 2
    return run(args.deployment, args.elevations, args.settle_timeout, args.startup_timeout)


def run_run(args) -> int:
    import math
    import os

    from hexapod_ros.bag.recorder_config import default_bag_directory
    from hexapod_ros.deploy.host import HostError
    from hexapod_ros.deploy.run import Interrupted, RunOptions, run_surface
    from hexapod_ros.nodes.spinning import StopFlag
    from hexapod_ros.nodes.surface_sweep import RECORD_AGGREGATE, RECORD_ALL

    stop = StopFlag().install()
    if args.deployment is None:  # simulated: DDS discovery stays on loopback whatever the shell says
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    else:
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if not (0.5 <= args.control_rate <= 200.0):
        print(f"surface run: --control-rate {args.control_rate} must be in [0.5, 200] Hz", file=sys.stderr)
        return 2
    if not (0.0 < args.max_bus_load <= 1.0):
        print(f"surface run: --max-bus-load {args.max_bus_load} must be in (0, 1]", file=sys.stderr)
        return 2
    if not args.settle_timeout > 0:
        print(f"surface run: --settle-timeout {args.settle_timeout} must be a positive number of seconds",
              file=sys.stderr)
        return 2
    if math.isnan(args.hold) or args.hold < 0:
        print(f"surface run: --hold {args.hold} must be >= 0 s", file=sys.stderr)
        return 2
    if args.no_realtime and args.deployment is not None:
        print("surface run: --no-realtime is for the simulated deployment; a deployment file says its priorities "
              "in its realtime: section", file=sys.stderr)
        return 2
    record = None if args.no_record else (args.record or str(default_bag_directory("surface")))
    log = (lambda *a: None) if args.json else print  # the recorder itself says where it records
    options = RunOptions(elevations=tuple(args.elevations), sectors=args.sectors, simulators=args.simulators,
                         diameter=args.diameter, control_rate=args.control_rate, max_bus_load=args.max_bus_load,
                         deployment=args.deployment, transport=args.transport, record=record, log=log,
                         hold=args.hold, realtime=not args.no_realtime,
                         settle_timeout=args.settle_timeout,
                         record_regex=RECORD_AGGREGATE if args.record_aggregate else RECORD_ALL)
    try:
        result = run_surface(options, stop)
    except Interrupted:
        print("surface run: stopped", file=sys.stderr)
        return 130
    except (HostError, RuntimeError, ConfigError) as exc:
        print(f"surface run: {exc}", file=sys.stderr)
        return 1
    finally:
        stop.ignore_from_now()
    if args.json:
        print(json.dumps(result))
    else:
        if result["synthetic_gravity"]:
            print("gravity table: SYNTHETIC (config/surface_gravity_synthetic.yaml), not a real dish")
        peak = max(result["bus_utilisation_peak"].values(), default=0.0)
        print(f"{result['control_rate_hz']:g} Hz: {result['late_steps']} late of {result['control_steps']} control "
              f"steps, step time max {result['step_time_max_s'] * 1e3:.0f} ms; peak bus load {100 * peak:.1f}%")
    return 0 if all(r["all_reached"] for r in result["rows"]) else 1
