"""Surface update compute time for the default surface and larger ones, printed as JSON.

    .venv/bin/python benchmarks/bench_surface.py [--diameters 30 60 90 110] [--repeats 20]
    .venv/bin/python benchmarks/bench_surface.py --e2e 30:2:2 30:2:5 30:2:10 [--elevations 30 60 90] [--old-commit SHA]

Per diameter (the default layout rules, pitch 1.22 m): layout generation, model build (sparse
coupling B), first fit (factorisation of the normal equations), a surface update (a new
elevation: re-fit with the cached factor, limits check of every hexapod included), a re-fit
around three faulted masters (a new factorisation), the surface-state evaluation from reported
poses (what the manager does every publish period), and the manager core's whole update. And a
sector's planning of 81 pose_cmds that come at once, one by one and in one batch.
Times are medians [s]; "growth" is the fitted exponent t ~ masters^k of the update time.

--e2e DIAMETER:SECTORS:RATE runs the surface end to end on its real stack (`hexapod-ros surface
run`: SECTORS sector processes with the pose-command node of their masters and a driver per CAN
bus, python-can slcan to two simulator processes, the manager in this process, loopback DDS) and
reports the cycle time per elevation (elevation published -> every master reached), the control
steps and the late ones (started a period late or longer than a period), step times, planned and
measured load and frames/s per bus, and the CPU share of every kind of process. The processes
run at `surface run`'s priorities (SIMULATED_REALTIME), or all at normal priority with ':normal'.
In the same run,
the previous in-process path (group processes with simulated buses inside them) from
--old-commit, at 2 Hz, for the ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hexapod_ros.surface.config import SurfaceConfig
from hexapod_ros.surface.layout import generate_layout
from hexapod_ros.surface.manager import SurfaceManager
from hexapod_ros.surface.model import SurfaceModel


def _median(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench(diameter: float, repeats: int) -> dict:
    cfg = SurfaceConfig.from_yaml()
    t = time.perf_counter()
    layout = generate_layout(replace(cfg.layout, diameter=diameter))
    t_layout = time.perf_counter() - t
    t = time.perf_counter()
    model = SurfaceModel.from_config(cfg, layout=layout)
    t_build = time.perf_counter() - t
    d60 = model.deformation(60.0)
    t = time.perf_counter()
    model.fit(d60)
    t_first = time.perf_counter() - t
    elevations = iter(np.linspace(0, 90, 10_000))
    t_update = _median(lambda: model.fit(model.deformation(float(next(elevations)))), repeats)
    rng = np.random.default_rng(0)

    def faulted_refit():
        bad = rng.choice(model.n_masters, 3, replace=False)
        model.fit(d60, fixed={int(k): np.zeros(6) for k in bad})

    t_fault = _median(faulted_refit, max(3, repeats // 4))
    manager = SurfaceManager(model, cfg.manager)
    manager.set_elevation(45.0)
    for k in range(model.n_masters):
        manager.on_pose(k, model.hexapod.home_pose, 0.0)
        manager.on_status(k, "idle", "", 0.0)
    t_state = _median(lambda: manager.state(0.1), repeats)
    t_manager = _median(lambda: manager.update(0.1), repeats)
    return {
        "diameter_m": diameter, "panels": layout.n_panels, "masters": layout.n_masters, "slaves": layout.n_slaves,
        "hexapods": layout.n_masters, "unknowns": 6 * layout.n_masters,
        "layout_generation_s": t_layout, "model_build_s": t_build, "first_fit_with_factorisation_s": t_first,
        "surface_update_s": t_update, "refit_three_faulted_s": t_fault, "state_evaluation_s": t_state,
        "manager_update_s": t_manager,
    }


def sector_burst(masters: int, repeats: int, rate: float = 10.0) -> dict:
    """A sector's pose-command step when the manager commands its masters at once (a new
    elevation): every pose_cmd validated and planned, every sample of every path inverse-solved
    and checked, one by one (`PoseCommander.command`) and in one batch (`plan_moves`, what the
    sector's node does), median [s]."""
    from hexapod_ros.kinematics import Hexapod
    from hexapod_ros.motion.pose_commander import PoseCommandConfig, PoseCommander, plan_moves

    hexapod = Hexapod()
    config = replace(PoseCommandConfig.from_yaml(), control_rate_hz=rate)
    rng = np.random.default_rng(1)
    # what a new elevation asks of a master: a few mm of piston and tilt
    targets = [hexapod.home_pose + np.r_[0, 0, rng.uniform(1e-3, 3e-3), rng.uniform(-1e-3, 1e-3, 2), 0]
               for _ in range(masters)]

    def commanders():
        out = []
        for _ in range(masters):
            c = PoseCommander(hexapod, config)
            c.driver_changed("ready", True, "", False)
            c.measured(hexapod.inverse(hexapod.home_pose), 0.0)
            c.accept_estimate(hexapod.home_pose)
            out.append(c)
        return out

    one, batch = [], []
    for _ in range(repeats):
        cs = commanders()
        t = time.perf_counter()
        for c, target in zip(cs, targets):
            c.command(target, 0.0)
        one.append(time.perf_counter() - t)
        cs = commanders()
        t = time.perf_counter()
        plan_moves(list(zip(cs, targets)), 0.0)
        batch.append(time.perf_counter() - t)
    return {"masters": masters, "control_rate_hz": rate, "one_by_one_s": statistics.median(one),
            "batch_s": statistics.median(batch)}


class ProcessMeter:
    """CPU time of this process and of every descendant, grouped by what it is (sector, simulator,
    recorder, manager = this process), sampled from /proc while the run goes on."""

    KINDS = (("surface sector", "sector"), ("sim-driver", "simulator"), (" record ", "recorder"),
             ("surface_group_node", "group"))

    def __init__(self) -> None:
        self.cpu: dict[int, tuple[str, float]] = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    @staticmethod
    def _read(pid: int):
        try:
            stat = open(f"/proc/{pid}/stat").read()
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            return None
        fields = stat[stat.rindex(")") + 2:].split()
        return int(fields[1]), (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK"), cmd

    def _sample(self) -> None:
        me = os.getpid()
        table = {}
        for entry in os.listdir("/proc"):
            if entry.isdigit():
                row = self._read(int(entry))
                if row is not None:
                    table[int(entry)] = row
        for pid, (ppid, cpu, cmd) in table.items():
            chain, hops = ppid, 0
            while chain not in (0, 1, me) and chain in table and hops < 6:
                chain, hops = table[chain][0], hops + 1
            if pid == me or chain == me:
                kind = next((k for needle, k in self.KINDS if needle in cmd), "manager" if pid == me else "other")
                self.cpu[pid] = (kind, cpu)

    def _run(self) -> None:
        while not self.stop.wait(0.5):
            self._sample()

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()

    def by_kind(self, seconds: float) -> dict:
        """{kind: (processes, CPU seconds, share of one core over `seconds`)}."""
        out: dict[str, list] = {}
        for kind, cpu in self.cpu.values():
            row = out.setdefault(kind, [0, 0.0])
            row[0] += 1
            row[1] += cpu
        return {k: {"processes": n, "cpu_s": round(c, 2), "core_share": round(c / seconds, 3)} for k, (n, c) in
                out.items()}


def e2e_case(diameter: float, sectors: int, rate: float, elevations, settle_timeout: float,
             transport: str = "pty", record: bool = False, realtime: bool = True) -> dict:
    import tempfile

    from hexapod_ros.deploy.run import RunOptions, run_surface

    bag_dir = tempfile.TemporaryDirectory(prefix="hexapod-bench-bag-") if record else None
    bag_check = None
    t0 = time.monotonic()
    try:
        with ProcessMeter() as meter:
            r = run_surface(RunOptions(elevations=tuple(elevations), sectors=sectors, simulators=2,
                                       diameter=diameter, control_rate=rate, settle_timeout=settle_timeout,
                                       transport=transport, record=f"{bag_dir.name}/bag" if record else None,
                                       realtime=realtime, log=lambda *a: None))
        if record:  # what the recorder kept of the sweep (soak_surface's check, the `mcap` library)
            from soak_surface import _bag_check

            bag_check = _bag_check(Path(bag_dir.name) / "bag", r["sweep_started_wall_s"], r["sweep_ended_wall_s"])
    finally:
        if bag_dir is not None:
            bag_dir.cleanup()
    wall = time.monotonic() - t0
    return {
        "path": f"real stack (sector processes, python-can slcan over {'TCP' if transport == 'tcp' else 'a pty'}, "
                "simulator processes)",
        "transport": transport, "recorded": record, "bag": bag_check, "realtime_priorities": r["realtime"],
        "diameter_m": diameter, "masters": r["masters"], "sectors": sectors, "buses": len(r["buses"]),
        "simulators": r["simulators"], "control_rate_hz": rate, "control_period_s": 1.0 / rate,
        "startup_s": r["startup_s"], "cycle_s": [row["cycle_s"] for row in r["rows"]],
        "all_reached": all(row["all_reached"] for row in r["rows"]),
        "not_reached": [row["not_reached"] for row in r["rows"] if not row["all_reached"]][:3],
        "rms_after_um": [row["rms_after"] * 1e6 for row in r["rows"]],
        "control_steps": r["control_steps"], "late_steps": r["late_steps"],
        "step_time_max_s": r["step_time_max_s"], "step_time_p99_max_s": r["step_time_p99_max_s"],
        "late_step_detail": r["late_step_detail"],
        "per_sector": r["per_sector"], "bus_utilisation_peak": r["bus_utilisation_peak"],
        "bus_planned_worst_case": r["bus_planned_worst_case"],
        "bus_frames_per_second_peak": r["bus_frames_per_second_peak"],
        "manager_update_max_s": max(r["manager_update_s"], default=None),
        "cpu": meter.by_kind(wall), "wall_s": wall,
    }


def old_case(commit: str, diameter: float, groups: int, rate: float, elevations, settle_timeout: float) -> dict:
    """The previous in-process path (group processes with the cores on SimBus inside them), run
    from `commit` in a git worktree of its own, for the ratio."""
    import subprocess
    import sys
    import tempfile

    root = Path(__file__).resolve().parents[1]
    work = Path(tempfile.mkdtemp(prefix="hexapod-old-"))
    tree = work / "tree"
    subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(tree), commit], check=True,
                   capture_output=True)
    try:
        # the editable install's finder would import today's package: run the old tree alone
        boot = ("import sys; sys.meta_path[:] = [f for f in sys.meta_path if '__editable__' not in "
                "str(getattr(f, '__module__', ''))]; sys.argv = ['hexapod-ros'] + sys.argv[1:]; "
                "from hexapod_ros.cli.main import main; sys.exit(main())")
        env = dict(os.environ, PYTHONPATH=f"{tree}/src/hexapod_ros:{tree}/src/hexapod_msgs_py")
        args = [sys.executable, "-c", boot, "surface", "run", "--groups", str(groups), "--control-rate", str(rate),
                "--diameter", str(diameter), "--no-record", "--json", "--elevations", *map(str, elevations)]
        t0 = time.monotonic()
        with ProcessMeter() as meter:
            proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=3600, cwd=work)
        wall = time.monotonic() - t0
        if proc.returncode not in (0, 1):
            return {"path": f"in-process groups ({commit[:8]})", "error": proc.stderr[-500:]}
        r = json.loads(proc.stdout)
        return {"path": f"in-process groups ({commit[:8]})", "diameter_m": diameter, "masters": r["masters"],
                "groups": groups, "control_rate_hz": rate, "cycle_s": [row["cycle_s"] for row in r["rows"]],
                "all_reached": all(row["all_reached"] for row in r["rows"]), "group_steps": r["group_steps"],
                "late_steps": r["group_overruns"], "step_time_max_s": r["group_step_time_max_s"],
                "cpu": meter.by_kind(wall), "wall_s": wall}
    finally:
        subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(tree)], capture_output=True)


def cpu_per_master_step(case: dict) -> float | None:
    """CPU seconds of the whole run per master per second of control [s/(master s)]."""
    if "cpu" not in case or not case.get("wall_s"):
        return None
    total = sum(v["cpu_s"] for v in case["cpu"].values())
    return total / case["masters"] / case["wall_s"]


def e2e(cases, elevations, settle_timeout, old_commit: str | None) -> dict:
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
    out = []
    for case in cases or ["30:2:2", "30:2:5", "30:2:10"]:
        d, sectors, rate, *how = case.split(":")  # D:SECTORS:RATE[:pty|tcp[:record][:normal]]
        transport = how[0] if how else "pty"
        out.append(e2e_case(float(d), int(sectors), float(rate), elevations, settle_timeout, transport,
                            record="record" in how[1:], realtime="normal" not in how[1:]))
    result = {"benchmark": "surface_end_to_end", "python": platform.python_version(), "cpus": os.cpu_count(),
              "elevations_deg": elevations, "cases": out}
    if old_commit:
        old = old_case(old_commit, 30.0, 2, 2.0, elevations, settle_timeout)
        result["old_in_process_path"] = old
        new2 = next((c for c in out if c["control_rate_hz"] == 2.0 and c["diameter_m"] == 30.0), None)
        if new2 is not None and "error" not in old:
            result["ratio_at_2_hz"] = {
                "cpu_per_master_second_old_over_new": cpu_per_master_step(old) / cpu_per_master_step(new2),
                "cycle_old_over_new": statistics.median(old["cycle_s"]) / statistics.median(new2["cycle_s"])}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--diameters", type=float, nargs="+", default=[30.0, 60.0, 90.0, 110.0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--e2e", nargs="*", default=None, metavar="D:SECTORS:RATE[:pty|tcp[:record][:normal]]",
                        help="end-to-end cases: diameter, sector processes, control rate, the simulated buses' "
                             "transport (default pty), whether the recorder runs too, and 'normal' for every "
                             "process at normal priority (default: `surface run`'s SCHED_FIFO priorities)")
    parser.add_argument("--old-commit", default="2543883", metavar="SHA",
                        help="with --e2e: also run the previous in-process path from this commit, for the ratio "
                             "('' = skip)")
    parser.add_argument("--elevations", type=float, nargs="+", default=[30.0, 60.0, 90.0])
    parser.add_argument("--settle-timeout", type=float, default=60.0)
    args = parser.parse_args()
    if args.e2e is not None:
        print(json.dumps(e2e(args.e2e, args.elevations, args.settle_timeout, args.old_commit or None), indent=1))
        return
    rows = [bench(d, args.repeats) for d in args.diameters]
    growth = None
    if len(rows) >= 2:
        m = np.log([r["masters"] for r in rows])
        growth = {key: float(np.polyfit(m, np.log([r[key] for r in rows]), 1)[0])
                  for key in ("surface_update_s", "refit_three_faulted_s", "state_evaluation_s")}
    print(json.dumps({
        "benchmark": "surface_update_compute", "python": platform.python_version(), "cpus": os.cpu_count(),
        "rows": rows, "growth_exponent_vs_masters": growth,
        "sector_burst_81_masters": sector_burst(81, args.repeats),
    }, indent=1))


if __name__ == "__main__":
    main()
