"""Surface update compute time for the default surface and larger ones, printed as JSON.

    .venv/bin/python benchmarks/bench_surface.py [--diameters 30 60 90 110] [--repeats 20]
    .venv/bin/python benchmarks/bench_surface.py --e2e "30:1:5" "30:2:5" "60:3:2" [--elevations 30 60 90]

Per diameter (the default layout rules, pitch 1.22 m): layout generation, model build (sparse
coupling B), first fit (factorisation of the normal equations), a surface update (a new
elevation: re-fit with the cached factor, limits check of every hexapod included), a re-fit
around three faulted masters (a new factorisation), the surface-state evaluation from reported
poses (what the manager does every publish period), and the manager core's whole update.
Times are medians [s]; "growth" is the fitted exponent t ~ masters^k of the update time.

--e2e DIAMETER:GROUPS:RATE runs the simulated surface end to end (`hexapod-ros surface run`:
GROUPS group processes with every master's pose-command and driver cores on simulated CAN
buses, the manager in this process, all over loopback DDS) and reports per elevation the cycle
time (elevation published -> every master reached), the startup time, the largest group step
time against the control period (keeping up means step < period) and the bus loads.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from dataclasses import replace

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


def e2e(cases, elevations, settle_timeout) -> dict:
    from hexapod_ros.nodes.surface_sim import run_sweep

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))
    out = []
    for case in cases or ["30:1:5", "30:2:5"]:
        d, groups, rate = case.split(":")
        r = run_sweep(elevations, groups=int(groups), diameter=float(d), control_rate=float(rate),
                      settle_timeout=settle_timeout, log=lambda *a: None)
        period = 1.0 / float(rate)
        out.append({
            "diameter_m": float(d), "masters": r["masters"], "group_processes": int(groups), "control_rate_hz": float(rate),
            "startup_s": r["startup_s"], "cycle_s": [row["cycle_s"] for row in r["rows"]],
            "all_reached": all(row["all_reached"] for row in r["rows"]),
            "rms_before_um": [row["rms_before"] * 1e6 for row in r["rows"]],
            "rms_after_um": [row["rms_after"] * 1e6 for row in r["rows"]],
            "group_step_time_max_s": r["group_step_time_max_s"], "group_step_time_median_s": r["group_step_time_median_s"],
            "control_period_s": period, "group_steps": r["group_steps"], "group_overruns": r["group_overruns"],
            "keeps_up": r["group_overruns"] == 0,
            "manager_update_max_s": max(r["manager_update_s"], default=None),
            "max_bus_utilisation": r["max_bus_utilisation"],
            "buses": sum(len(rows) for rows in r["bus_loads"].values()),
        })
    return {"benchmark": "surface_end_to_end", "python": platform.python_version(), "cpus": os.cpu_count(),
            "elevations_deg": elevations, "cases": out}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--diameters", type=float, nargs="+", default=[30.0, 60.0, 90.0, 110.0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--e2e", nargs="*", default=None, metavar="D:GROUPS:RATE")
    parser.add_argument("--elevations", type=float, nargs="+", default=[30.0, 60.0, 90.0])
    parser.add_argument("--settle-timeout", type=float, default=60.0)
    args = parser.parse_args()
    if args.e2e is not None:
        print(json.dumps(e2e(args.e2e, args.elevations, args.settle_timeout), indent=1))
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
    }, indent=1))


if __name__ == "__main__":
    main()
