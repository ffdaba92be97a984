"""`hexapod-ros surface run`: the surface end to end on its real stack, and an elevation sweep.

By default the simulated deployment (surface/deployment.simulated): sim-driver processes with
one pseudo-terminal per bus (or one TCP port per bus on 127.0.0.1: `transport="tcp"`), the
sector processes (one pose-command node and one driver per bus
each, python-can slcan to the simulators), the recorder (`hexapod-ros record`) and the surface
manager in this process. With `deployment=FILE` the same code runs the buses of the file (real
adapters: no simulator is started unless the file lists some). Every child is stopped by pid at
the end, and ends with this process whatever ends it.
"""
from __future__ import annotations

import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from hexapod_ros.child_process import stop_process
from hexapod_ros.config_loading import default_config_path
from hexapod_ros.deploy.host import HostProcesses, start_recorder
from hexapod_ros.memory import freeze_startup_objects, keep_large_blocks_mapped, release_free_memory_every
from hexapod_ros.sim.process import free_port_block
from hexapod_ros.surface.deployment import RECORDER, SIMULATED_REALTIME, Deployment, planned_bus_count, simulated

DEFAULT_ELEVATIONS = (15.0, 30.0, 45.0, 60.0, 75.0, 90.0)


class Interrupted(RuntimeError):
    """The run was stopped (SIGINT/SIGTERM) before it finished."""


@dataclass
class RunOptions:
    elevations: tuple[float, ...] = DEFAULT_ELEVATIONS
    sectors: int = 2
    simulators: int = 2
    diameter: float = 0.0  # [m], 0 = configured
    control_rate: float = 10.0  # [Hz]
    max_bus_load: float = 0.5
    transport: str = "pty"  # the simulated buses: slcan over a pty, or over TCP on 127.0.0.1 (SIM_TRANSPORTS)
    deployment: str | None = None  # a deployment file instead of the simulated one
    record: str | None = None  # bag directory, None = no recording
    record_regex: str = ""
    settle_timeout: float = 120.0
    startup_timeout: float = 120.0
    hold: float = 0.0  # [s] to keep running after the sweep (for a console); inf = until stopped
    realtime: bool = True  # the simulated deployment's processes under SCHED_FIFO (SIMULATED_REALTIME)
    log: object = field(default=print)


def write_surface_yaml(directory: Path, model_cfg) -> Path:
    """The packaged surface.yaml with the gravity table by absolute path and a 4 Hz state rate."""
    data = yaml.safe_load(default_config_path("surface.yaml").read_text())
    data["model"]["gravity_table"] = str(default_config_path(model_cfg.model.gravity_table))
    data["manager"]["publish_period"] = 0.25
    path = directory / "surface.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def write_simulated(workdir: Path, n_masters: int, control_rate: float, transport: str = "pty", sectors: int = 2,
                    simulators: int = 2, max_bus_load: float = 0.5,
                    realtime: bool = True) -> tuple[Deployment, Path]:
    """The simulated deployment of `n_masters` (surface.deployment.simulated; over TCP on a block
    of ports free now; with `realtime`, its processes at SIMULATED_REALTIME's priorities),
    written to `workdir`/deployment.yaml: the deployment and its file."""
    port = 0
    if transport == "tcp":
        port = free_port_block(planned_bus_count(n_masters, control_rate, max_bus_load))
    deployment = simulated(n_masters, workdir / "links", control_rate, sectors, simulators, max_bus_load,
                           transport=transport, tcp_port=port, realtime=SIMULATED_REALTIME if realtime else None)
    path = workdir / "deployment.yaml"
    path.write_text(deployment.to_yaml())
    return deployment, path


def sweep(session, elevations, settle_timeout: float, result: dict, log=print) -> None:
    """The elevation sweep of a running surface (nodes/surface_sweep.SweepSession): per elevation
    a row in result["rows"], then the control-step and bus totals and the manager's update times."""
    freeze_startup_objects()  # the manager's model and per-master state live as long as the run
    session.m.measuring = True
    for el in elevations:
        row = session.elevation(el, settle_timeout)
        result["rows"].append(row)
        log(f"{el:6.1f} deg  RMS {row['rms_before'] * 1e6:9.3f} -> {row['rms_after'] * 1e6:8.4f} um   efficiency "
            f"{row['efficiency_before']:.5f} -> {row['efficiency_after']:.5f}   cycle {row['cycle_s']:.2f} s"
            + ("" if row["all_reached"] else f"  (NOT all reached: {row['not_reached']})"))
    # one more stats report of every sector, the last states and diagnostics into the bag
    n_reports = {s: session.m.stats_last.get(s, {}).get("steps_total", -1) for s in session.m.stats_last}
    session.spin_until(lambda: all(session.m.stats_last.get(s, {}).get("steps_total", -1) > n
                                   for s, n in n_reports.items()), 5.0)
    result.update(session.totals())
    result["manager_update_s"] = list(session.manager.update_times)


def run_manager(deployment_file: str, elevations=None, settle_timeout: float = 120.0,
                startup_timeout: float = 300.0) -> int:
    """`hexapod-ros surface manager --deployment FILE [--elevations ...]`: the surface manager of
    the file's layout until SIGINT/SIGTERM, or with `elevations` a sweep of the running surface
    (its hosts started elsewhere) and its result as one JSON line. A file that does not fit the
    layout: one line, exit 2."""
    import json
    import time

    keep_large_blocks_mapped()  # the manager's fits (hexapod_ros.memory)
    release_free_memory_every()

    from rclpy.parameter import Parameter

    from hexapod_ros.config_loading import ConfigError
    from hexapod_ros.nodes.spinning import StopFlag, run_nodes
    from hexapod_ros.nodes.surface_manager_node import SurfaceManagerNode, build_model
    from hexapod_ros.nodes.surface_sweep import RECORD_ALL, SweepSession

    try:
        deployment = Deployment.from_yaml(deployment_file)
        model, _ = build_model(surface_config=deployment.surface_config, diameter=deployment.diameter)
        deployment.check_covers(model.n_masters)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"surface manager: {exc}", file=sys.stderr)
        return 2
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if elevations is None:
        return run_nodes(lambda context: ([SurfaceManagerNode(context=context, model=model, parameter_overrides=[
            Parameter("surface_config", value=deployment.surface_config)])], None),
            ["surface_manager"], "surface manager")
    stop = StopFlag().install()
    log = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731 - stdout keeps the JSON

    def check() -> None:
        if stop.is_set():
            raise Interrupted("stopped by a signal")

    result = {"masters": model.n_masters, "hosts": deployment.host_names(), "rows": [],
              "control_rate_hz": deployment.control_rate, "sectors": len(deployment.sectors),
              "buses": len(deployment.buses)}
    session = None
    try:
        session = SweepSession(model, deployment.surface_config, [s.name for s in deployment.sectors],
                               [b.name for b in deployment.buses], check=check, log=log)
        t0 = time.monotonic()
        result["masters_up_s"] = session.wait_for_masters(startup_timeout)
        log(f"{model.n_masters} masters up after {time.monotonic() - t0:.1f} s")
        if deployment.hosts_with(RECORDER):
            # as `surface run` does: the sweep waits until the recorder host (started with the
            # others, `surface host --record`) subscribed to every topic, or its bag misses the
            # first masters' moves (measured: 162 masters, 1,318 topics, 40-42 s across hosts)
            result.update(session.wait_for_recorder(RECORD_ALL, startup_timeout))
        log(f"sweep of {len(elevations)} elevations starts")
        sweep(session, elevations, settle_timeout, result, log)
    except Interrupted:
        print("surface manager: stopped", file=sys.stderr)
        return 130
    except RuntimeError as exc:
        print(f"surface manager: {exc}", file=sys.stderr)
        return 1
    finally:
        if session is not None:
            session.close()
        stop.ignore_from_now()
    print(json.dumps(result), flush=True)
    return 0 if all(r["all_reached"] for r in result["rows"]) else 1


def run_surface(o: RunOptions, stop_flag=None) -> dict:
    """Run the surface and the sweep (see the module text); a JSON-ready dict of the results."""
    import time

    keep_large_blocks_mapped()  # the manager runs in this process (hexapod_ros.memory)
    releasing = release_free_memory_every()

    from hexapod_ros.nodes.surface_manager_node import build_model
    from hexapod_ros.nodes.surface_sweep import RECORD_ALL, SweepSession

    log = o.log
    model, cfg = build_model(diameter=o.diameter)
    work = tempfile.TemporaryDirectory(prefix="hexapod-surface-")
    workdir = Path(work.name)
    if o.deployment:
        deployment = Deployment.from_yaml(o.deployment)
        deployment_file = Path(o.deployment)
    else:
        deployment, deployment_file = write_simulated(workdir, model.n_masters, o.control_rate, o.transport,
                                                      o.sectors, o.simulators, o.max_bus_load, o.realtime)
    deployment.check_covers(model.n_masters)
    surface_yaml = write_surface_yaml(workdir, cfg)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    regex = o.record_regex or RECORD_ALL
    result = {"masters": model.n_masters, "slaves": model.n_slaves, "panels": model.n_panels,
              "control_rate_hz": deployment.control_rate, "wavelength": model.ruze.wavelength,
              "synthetic_gravity": bool(model.gravity and model.gravity.synthetic), "rows": [],
              "sectors": [{"name": s.name, "masters": len(deployment.masters_of(s.name)),
                           "buses": [b.name for b in deployment.buses_of(s.name)]} for s in deployment.sectors],
              "buses": [{"name": b.name, "masters": len(b.masters), "sector": b.sector,
                         "channel": b.transport.channel} for b in deployment.buses],
              "simulators": len(deployment.simulators), "realtime": vars(deployment.realtime)}
    recorder = None
    host = HostProcesses(deployment, None, deployment_file, env=env)
    session = None
    try:
        if o.record:
            # its stdout (recording to / closed ...) to our stderr: --json keeps stdout to itself
            recorder = start_recorder(o.record, regex, env, priority=deployment.realtime.recorder, stdout=sys.stderr)
        t_start = time.monotonic()
        host.start()
        if stop_flag is not None and stop_flag.is_set():
            raise Interrupted("stopped by a signal")
        def check() -> None:  # every wait of the sweep ends on a stop request or a dead sector
            if stop_flag is not None and stop_flag.is_set():
                raise Interrupted("stopped by a signal")
            host.check()

        session = SweepSession(model, str(surface_yaml), [s.name for s in deployment.sectors],
                               [b.name for b in deployment.buses], check=check, log=log)
        result["masters_up_s"] = session.wait_for_masters(o.startup_timeout)
        if o.record:
            result.update(session.wait_for_recorder(regex, o.startup_timeout))
            result["bag"] = o.record
        result["startup_s"] = time.monotonic() - t_start
        log(f"{model.n_masters} masters up on {len(deployment.buses)} CAN buses in {len(deployment.sectors)} sector "
            f"process(es) after {result['startup_s']:.1f} s")
        result["sweep_started_wall_s"] = time.time()  # for a bag check: what the sweep's recording must hold
        sweep(session, o.elevations, o.settle_timeout, result, log)
        result["sweep_ended_wall_s"] = time.time()
        if o.hold:
            deadline = time.monotonic() + o.hold
            try:
                while time.monotonic() < deadline:
                    session.spin_until(lambda: False, 0.2)
            except Interrupted:
                pass
        return result
    finally:
        releasing.set()
        if session is not None:
            session.close()
        host.stop()
        if recorder is not None:
            stop_process(recorder, timeout=30.0)
        work.cleanup()
