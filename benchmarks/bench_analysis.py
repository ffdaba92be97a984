"""Wall time of `hexapod-ros analyze` with the packaged configuration, printed as JSON.

    .venv/bin/python benchmarks/bench_analysis.py [--repeats N] [--no-figures]

Target (issue 7, 2-core machine): well under a minute for the whole report, including the
2e5-sample Monte Carlo. The figure is the best of the repeats (the least disturbed by other
load); the per-section times are those of that best run.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

from hexapod_ros.analysis.report import run_analysis
from hexapod_ros.analysis.settings import AnalysisSettings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--no-figures", action="store_true")
    args = parser.parse_args()
    settings = AnalysisSettings.from_yaml()
    best = None
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            _, timing = run_analysis(settings, out, figures=not args.no_figures)
            wall = time.perf_counter() - start
        if best is None or wall < best[0]:
            best = (wall, timing)
    wall, timing = best
    print(json.dumps({
        "benchmark": "analyze",
        "wall_seconds": round(wall, 3),
        "compute_seconds": {k: round(v, 3) for k, v in timing["compute_seconds"].items()},
        "figure_seconds_total": round(sum(timing["figure_seconds"].values()), 3),
        "figures": len(timing["figure_seconds"]),
        "monte_carlo_samples": settings.error.samples,
        "quantisation_samples": settings.error.quantisation_samples,
        "repeats": args.repeats,
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "machine": platform.machine(),
    }, indent=1))


if __name__ == "__main__":
    main()
