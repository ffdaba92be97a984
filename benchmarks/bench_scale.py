"""How the surface scales past one machine, printed as JSON.

    .venv/bin/python benchmarks/bench_scale.py [--diameters 60 90 110] [--netns 30:2:10 60:3:2]
                                               [--elevations 30 60] [--skip-manager]

--diameters: the surface manager's core per layout (benchmarks/bench_surface.py's measure: a new
elevation's update, the state evaluation every publish period), plus what a host going away
costs it: the re-fit around one sector's masters (1/4 of the surface) and the 10 Hz watch that
looks for lost masters (`states()`).

--netns DIAMETER:SECTOR_HOSTS:RATE: the surface across hosts made of network namespaces
(deploy/netns.py; needs root): one host per sector with its simulator, the manager with the
elevation sweep (`surface manager --elevations`) on a host of its own, DDS on the private subnet
only. Per host: DDS traffic (bytes/s each way on its veth over the sweep), CPU (its processes'
user+system time over the sweep, in cores), and what it carries (masters, buses, frames/s on its
buses, late control steps). The discovery time is from the hosts' start to every master heard of
by the manager (the manager starts with them); the sweep's rows say whether every master reached
each elevation and how long it took. --record-host: a recorder host of its own as well (the
recorder role, `surface host --record`), and its bag read back after the run by the `mcap`
library (messages, topics, rosbag2's metadata against the files, every master's joint_states).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from bench_surface import _median, bench  # noqa: E402

from hexapod_ros.child_process import descendants  # noqa: E402


def manager_figures(diameter: float, repeats: int) -> dict:
    from dataclasses import replace

    from hexapod_ros.surface.config import SurfaceConfig
    from hexapod_ros.surface.layout import generate_layout
    from hexapod_ros.surface.manager import SurfaceManager
    from hexapod_ros.surface.model import SurfaceModel

    out = bench(diameter, repeats)
    cfg = SurfaceConfig.from_yaml()
    model = SurfaceModel.from_config(cfg, layout=generate_layout(replace(cfg.layout, diameter=diameter)))
    m = SurfaceManager(model, cfg.manager)
    m.set_elevation(45.0)
    for k in range(model.n_masters):
        m.on_pose(k, model.hexapod.home_pose, 0.0)
        m.on_status(k, "idle", "", 0.0)
    m.update(0.0)
    out["watch_states_s"] = _median(lambda: m.unavailable(0.1), repeats)
    quarter = model.n_masters // 4
    for k in range(quarter):  # one sector host of four goes silent
        m.table.pose_time[k] = m.table.status_time[k] = -10.0
    out["lost_sector_masters"] = quarter
    out["refit_around_lost_sector_s"] = _median(lambda: m.update(0.1), max(3, repeats // 4))
    return out


def _cpu(pids: list[int]) -> float:
    """user + system time [s] of these processes."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick
        except (OSError, IndexError):
            pass
    return total


def _tree(pid: int) -> list[int]:
    return [pid, *descendants(pid)]


def netns_run(diameter: float, sector_hosts: int, rate: float, elevations: list[float],
              recorder: bool = False, startup_timeout: float = 300.0) -> dict:
    from hexapod_ros.child_process import start_child, stop_process
    from hexapod_ros.deploy import netns
    from hexapod_ros.nodes.surface_manager_node import build_model
    from hexapod_ros.surface.deployment import simulated

    why = netns.unavailable()
    if why:
        return {"skipped": why}
    model, _ = build_model(diameter=diameter)
    names = ["control"] + [f"sector-{i}" for i in range(sector_hosts)] + (["recorder"] if recorder else [])
    work = Path(tempfile.mkdtemp(prefix="hexapod-scale-"))
    base = simulated(model.n_masters, work / "links", control_rate=rate, sectors=sector_hosts,
                     simulators=sector_hosts)
    placement = {s.name: f"sector-{i}" for i, s in enumerate(base.sectors)}
    placement.update({s.name: f"sector-{i}" for i, s in enumerate(base.simulators)})
    net = netns.PrivateNetwork(names, subnet="10.78.0").create()
    deployment = base.placed(placement, addresses={h.name: h.address for h in net.hosts.values()},
                             roles={"recorder": ("recorder",)} if recorder else None)
    bag = work / "bag"
    from dataclasses import replace
    deployment = replace(deployment, diameter=diameter)
    path = work / "deployment.yaml"
    path.write_text(deployment.to_yaml())
    env = netns.PrivateNetwork.dds_env(os.environ, 40 + os.getpid() % 50)
    cli = [sys.executable, "-m", "hexapod_ros.cli.main", "surface"]
    hosts, manager = {}, None
    result = {"diameter_m": diameter, "masters": model.n_masters, "control_rate_hz": rate,
              "sector_hosts": sector_hosts, "buses": len(deployment.buses), "recorder_host": recorder,
              "logs": str(work / "logs")}  # each host's processes' stderr, kept after the run
    wall_start = wall_sweep = time.time()
    before_real = netns.real_interfaces()
    try:
        t0 = time.monotonic()
        for name in names[1:]:  # the recorder (last in names) records from the others' start
            extra = ["--record", str(bag)] if name == "recorder" else []
            hosts[name] = start_child(net.exec_args(name, [*cli, "host", "--deployment", str(path), "--host", name,
                                                           "--log-dir", str(work / "logs" / name), *extra]),
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        manager = start_child(net.exec_args("control", [*cli, "manager", "--deployment", str(path), "--elevations",
                                                        *[str(e) for e in elevations], "--settle-timeout", "300",
                                                        "--startup-timeout", str(startup_timeout)]),
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # the sweep starts once every master was heard of: measure traffic and CPU from then on
        started = None
        counters0 = cpu0 = None
        lines = []
        while True:
            line = manager.stderr.readline()
            if not line:
                break
            lines.append(line.strip())
            if "masters up after" in line:
                result["discovery_s"] = time.monotonic() - t0
            if "elevations starts" in line and started is None:  # after the recorder subscribed, if any
                started = time.monotonic()
                counters0 = {n: net.counters(n) for n in names}
                cpu0 = {n: _cpu(_tree(hosts[n].pid)) for n in hosts}
                cpu0["control"] = _cpu([manager.pid])
                wall_sweep = time.time()
        out = manager.stdout.read()
        manager.wait(60)
        elapsed = time.monotonic() - (started or t0)
        if counters0 is not None:
            counters1 = {n: net.counters(n) for n in names}
            cpu1 = {n: _cpu(_tree(hosts[n].pid)) for n in hosts}
            cpu1["control"] = _cpu([manager.pid]) if manager.poll() is None else cpu0["control"]
            result["sweep_s"] = elapsed
            result["hosts"] = {
                n: {"tx_bytes_per_s": (counters1[n]["tx_bytes"] - counters0[n]["tx_bytes"]) / elapsed,
                    "rx_bytes_per_s": (counters1[n]["rx_bytes"] - counters0[n]["rx_bytes"]) / elapsed,
                    "cpu_cores": (cpu1[n] - cpu0[n]) / elapsed if n != "control" else None,
                    "udp_rcvbuf_errors": counters1[n]["udp_rcvbuf_errors"] - counters0[n]["udp_rcvbuf_errors"],
                    "masters": sum(len(deployment.masters_of(s)) for s in deployment.on_host(n)["sectors"]),
                    "buses": sum(len(deployment.buses_of(s)) for s in deployment.on_host(n)["sectors"])}
                for n in names}
        try:
            sweep = json.loads(out.strip().splitlines()[-1])
        except (ValueError, IndexError):
            sweep = {"error": " | ".join(lines[-3:])}
        result["rows"] = [{k: r.get(k) for k in ("elevation_deg", "all_reached", "cycle_s", "rms_after")}
                          for r in sweep.get("rows", [])]
        for key in ("recorder_subscribed_s", "recorded_topics", "control_steps", "late_steps", "step_time_max_s",
                    "bus_frames_per_second_peak", "bus_utilisation_peak", "per_sector", "error"):
            if key in sweep:
                result[key] = sweep[key]
        upd = sweep.get("manager_update_s") or []
        if upd:
            result["manager_update_median_s"] = float(np.median(upd))
    finally:
        if manager is not None:
            stop_process(manager)
        for proc in hosts.values():  # the recorder last (it closes the bag)
            stop_process(proc, timeout=30.0)
        net.delete()
    if recorder:
        from soak_surface import _bag_check

        try:
            check = _bag_check(bag, wall_sweep, time.time())
        except Exception as exc:  # the figure is whether the bag is complete: say why not
            check = {"readable": False, "error": f"{type(exc).__name__}: {exc}"}
        masters_recorded = check.get("joint_states_topics_recorded", 0)
        result["bag"] = {**check, "every_master_recorded": masters_recorded == model.n_masters,
                         "recorded_from_wall_s": wall_start}
    after_real = netns.real_interfaces()
    result["real_interface_tx_packets_delta"] = {n: after_real[n]["tx_packets"] - c["tx_packets"]
                                                 for n, c in before_real.items() if n in after_real}
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--diameters", type=float, nargs="+", default=[60.0, 90.0, 110.0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--netns", nargs="*", default=[], metavar="D:HOSTS:RATE")
    parser.add_argument("--elevations", type=float, nargs="+", default=[30.0, 60.0])
    parser.add_argument("--skip-manager", action="store_true")
    parser.add_argument("--startup-timeout", type=float, default=300.0, metavar="S",
                        help="with --netns: longest wait for every master to report before the sweep")
    parser.add_argument("--record-host", action="store_true",
                        help="with --netns: a recorder host of its own records every topic; the bag is read back")
    args = parser.parse_args()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    out = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version()}, "manager": [], "netns": []}
    if not args.skip_manager:
        out["manager"] = [manager_figures(d, args.repeats) for d in args.diameters]
    for spec in args.netns:
        d, hosts, rate = spec.split(":")
        out["netns"].append(netns_run(float(d), int(hosts), float(rate), args.elevations, args.record_host,
                                     args.startup_timeout))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
