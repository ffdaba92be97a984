"""What a SCHED_FIFO thread loses to normally scheduled ones on this kernel, printed as JSON.

    .venv/bin/python benchmarks/bench_fair_server.py [--seconds 5] [--priority 50]

A thread under SCHED_FIFO spins on CPU 0 and notes every gap in its own progress longer than
`--gap` (the time it was kept off the CPU), twice: alone, and with a normally scheduled process
spinning on the same CPU. Since Linux 6.12 the kernel's fair server (a deadline server for the
normal class, 50 ms per 1 s per CPU by default) runs normal threads that real-time ones have kept
off a CPU, preempting the real-time ones; before it, real-time throttling
(sched_rt_runtime_us, 95 % of each second) did the like. A sector's control step of more than
~46 ms that such a gap fell into would take more than its 100 ms; the late steps caught so far
were not that (they slept: docs/surface.md, "Late control steps and SCHED_FIFO"), but this is
what a late step with ~50 ms `waiting_for_cpu_s` would be.

Needs CAP_SYS_NICE (root); without it, one line saying so and exit 1.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from hexapod_ros.child_process import stop_process
from hexapod_ros.scheduling import add_realtime_argument, use_fifo


def gaps_while_spinning(seconds: float, gap: float) -> list[list[float]]:
    """[[seconds into the run, gap length]] of this thread's progress for `seconds`."""
    start = last = time.monotonic()
    out = []
    while last - start < seconds:
        now = time.monotonic()
        if now - last > gap:
            out.append([round(now - start, 3), round(now - last, 4)])
        last = now
    return out


def summary(gaps: list[list[float]], seconds: float) -> dict:
    lengths = sorted(g for _, g in gaps)
    starts = [t for t, _ in gaps]
    spacing = [b - a for a, b in zip(starts, starts[1:])]
    return {"gaps": len(gaps), "lost_share": round(sum(lengths) / seconds, 4),
            "gap_max_s": lengths[-1] if lengths else 0.0,
            "gap_median_s": lengths[len(lengths) // 2] if lengths else 0.0,
            "spacing_median_s": round(sorted(spacing)[len(spacing) // 2], 3) if spacing else None,
            "first": gaps[:5]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_fair_server.py", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--gap", type=float, default=0.005, help="[s] shortest gap noted (default 5 ms)")
    add_realtime_argument(parser)
    args = parser.parse_args(argv)
    priority = args.realtime_priority or 50
    os.sched_setaffinity(0, {0})
    refused = use_fifo(priority)
    if refused:
        print(f"bench_fair_server.py: {refused}", file=sys.stderr)
        return 1
    result = {"benchmark": "fair_server", "kernel": os.uname().release, "priority": priority, "cpu": 0,
              "sched_rt_runtime_us": _read("/proc/sys/kernel/sched_rt_runtime_us"),
              "sched_rt_period_us": _read("/proc/sys/kernel/sched_rt_period_us")}
    result["alone"] = summary(gaps_while_spinning(args.seconds, args.gap), args.seconds)
    # a normally scheduled spinner on the same CPU (started before this one spins: it inherits
    # nothing of ours, as preexec_fn puts it back under SCHED_OTHER)
    spinner = subprocess.Popen([sys.executable, "-c", "import signal\nsignal.signal(signal.SIGINT, signal.SIG_DFL)\n"
                                "while True: pass"],
                               preexec_fn=lambda: os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0)))
    try:
        os.sched_setaffinity(spinner.pid, {0})
        result["beside_a_normal_spinner"] = summary(gaps_while_spinning(args.seconds, args.gap), args.seconds)
    finally:
        stop_process(spinner)
    print(json.dumps(result, indent=1))
    return 0


def _read(path: str) -> str | None:
    try:
        return open(path).read().strip()
    except OSError:
        return None


if __name__ == "__main__":
    sys.exit(main())
