"""Surface update compute time for the default surface and larger ones, printed as JSON.

    .venv/bin/python benchmarks/bench_surface.py [--diameters 30 60 90 110] [--repeats 20]

Per diameter (the default layout rules, pitch 1.22 m): layout generation, model build (sparse
coupling B), first fit (factorisation of the normal equations), a surface update (a new
elevation: re-fit with the cached factor, limits check of every hexapod included), a re-fit
around three faulted masters (a new factorisation), the surface-state evaluation from reported
poses (what the manager does every publish period), and the manager core's whole update.
Times are medians [s]; "growth" is the fitted exponent t ~ masters^k of the update time.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--diameters", type=float, nargs="+", default=[30.0, 60.0, 90.0, 110.0])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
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
