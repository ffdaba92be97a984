"""Kinematics throughput on this machine, printed as JSON.

    .venv/bin/python benchmarks/bench_kinematics.py [--quick]

Targets (issue 2, 2-core machine): batch inverse >= 1e6 poses/s, one-pose inverse <= 20 us,
batch forward >= 2e5 poses/s at full precision, assembly_modes <= 5 ms per configuration.
Each figure is the best of several repeats (the least disturbed by other load).
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from hexapod_ros.kinematics import Hexapod


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes (for a smoke run)")
    args = parser.parse_args()
    hexapod = Hexapod.from_config()
    rng = np.random.default_rng(0)
    n_batch = 100_000 if args.quick else 1_000_000
    n_forward = 20_000 if args.quick else 200_000
    n_modes = 20 if args.quick else 200
    spread = np.array([0.02, 0.02, 0.01, 0.05, 0.05, 0.05])
    poses = hexapod.home_pose + rng.uniform(-1, 1, (n_batch, 6)) * spread
    lengths = hexapod.inverse(poses)

    t_inv = best_of(lambda: hexapod.inverse(poses), 5)
    one = poses[0]
    reps = 2000 if args.quick else 20000
    t_one = best_of(lambda: [hexapod.inverse(one) for _ in range(reps)], 5) / reps
    fwd_in = lengths[:n_forward]
    t_fwd = best_of(lambda: hexapod.forward(fwd_in), 3)
    err = float(np.abs(hexapod.forward(fwd_in) - poses[:n_forward]).max())
    t_modes = best_of(lambda: [hexapod.assembly_modes(q) for q in lengths[:n_modes]], 3) / n_modes
    counts = [hexapod.assembly_modes(q).shape[0] for q in lengths[:n_modes]]

    print(json.dumps({
        "machine": {"python": platform.python_version(), "processor": platform.machine()},
        "inverse_batch_poses_per_s": n_batch / t_inv,
        "inverse_one_pose_us": t_one * 1e6,
        "forward_batch_poses_per_s": n_forward / t_fwd,
        "forward_max_pose_error": err,
        "assembly_modes_ms_per_configuration": t_modes * 1e3,
        "assembly_modes_found": {"min": min(counts), "max": max(counts)},
        "sizes": {"inverse": n_batch, "forward": n_forward, "modes": n_modes},
    }, indent=2))


if __name__ == "__main__":
    main()
