"""Real-time scheduling of a control process: SCHED_FIFO, as ros2_control's controller manager
asks for its update loop (its `thread_priority`, 50), and as it does, carrying on at normal
priority, with one line saying why, where the system refuses (a user without an rtprio limit:
/etc/security/limits.conf, `@realtime - rtprio 99`, or a container without real-time runtime).

Why a whole process and not one thread: the control step runs on the executor's thread, but it
takes Python's GIL from the bus reader threads and is fed by the middleware's threads. A
SCHED_FIFO executor waiting for the GIL that a normally scheduled reader holds would wait for as
long as the scheduler keeps that reader off a core (priority inversion). Set before rclpy
starts, the policy is inherited by every thread the process starts later (the middleware's and
python-can's included).

What it buys, measured on this 2-core machine (docs/surface.md, "Late control steps and
SCHED_FIFO"): the default surface at 10 Hz with its recorder, a 60 s elevation sweep, had 36-49
late control steps of ~1,300 and 23-74 joint_states lost by the recorder at normal priority; with
the sectors, simulators and recorder under SCHED_FIFO (50, 45, 40), 0 late in 3 of 4 runs (3 of
4,440 in the fourth) and 0 lost in all 4. What it costs: the manager, left at normal priority,
gets what the others leave, so a cycle (elevation to every master reached) takes longer (p50
0.40-0.64 s against 0.33-0.34 s); and a SCHED_FIFO process that spins keeps normally scheduled
ones off its core, up to the kernel's real-time throttling (sched_rt_runtime_us: 95 % of each
core by default).
"""
from __future__ import annotations

import argparse
import os
import sys
import threading

#: ros2_control's default `thread_priority`
DEFAULT_PRIORITY = 50
PRIORITIES = range(0, 100)
#: what every refusal of a priority value says it must be
PRIORITY_RULE = "an integer in 0..99 (0: normal scheduling)"


def valid_priority(priority) -> bool:
    """An integer in 0..99 (0: normal scheduling, 1-99: SCHED_FIFO at that priority)."""
    return not isinstance(priority, bool) and isinstance(priority, int) and priority in PRIORITIES


def priority_argument(text: str) -> int:
    """argparse type of `--realtime-priority`."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if not valid_priority(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a priority: {PRIORITY_RULE}")
    return value


def add_realtime_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--realtime-priority", type=priority_argument, default=0, metavar="N",
                        help="run under SCHED_FIFO at priority N (1-99; default 0: normal scheduling); where the "
                             "system refuses, a warning and normal scheduling")


def use_fifo(priority: int) -> str | None:
    """Every thread of this process (those that exist, e.g. the BLAS library's, and every thread
    started from now on) under SCHED_FIFO at `priority` (1-99; 0 does nothing). None when done,
    else why not (the process is as it was)."""
    if not valid_priority(priority):
        raise ValueError(f"a real-time priority is {PRIORITY_RULE}, got {priority!r}")
    if priority == 0:
        return None
    if not hasattr(os, "sched_setscheduler"):
        return "SCHED_FIFO is not available on this system"
    param = os.sched_param(priority)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, param)  # this thread first: the ones it starts inherit it
    except OSError as exc:
        return (f"SCHED_FIFO priority {priority} refused ({exc.strerror or exc}): running at normal "
                f"priority (needs an rtprio limit of at least {priority}, or CAP_SYS_NICE)")
    try:
        others = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: this thread only
        others = []
    for tid in others:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:  # a thread that ended meanwhile
            pass
    return None


def ask_for_fifo(priority: int, prog: str) -> None:
    """`use_fifo` for a process's main, before rclpy starts: a refusal is one warning line on
    stderr, prefixed with `prog`, and the process carries on at normal priority."""
    refused = use_fifo(priority)
    if refused:
        print(f"{prog}: warning: {refused}", file=sys.stderr)


class ThreadTimes:
    """What the kernel counts for the calling thread: time on a CPU and time runnable but kept
    off one (waiting in a run queue), in seconds since the thread started (Linux
    /proc/thread-self/schedstat, which counts these two whether or not schedstats are enabled).

    Why: a late control step is either work (on a CPU), or waiting for a CPU (the scheduler ran
    something else: a higher priority, or the kernel's guarantee to normally scheduled threads,
    which since Linux 6.12 takes up to 50 ms of each CPU per second from real-time threads that
    keep them off it, the fair server), or neither (asleep: waiting for the GIL, a lock, I/O).
    The file is opened once per thread that reads it (it describes its opener); one read costs
    ~1 us. `read()` is None where there is no such file."""

    def __init__(self) -> None:
        self._fds: dict[int, int] = {}

    def read(self) -> tuple[float, float] | None:
        """(on CPU, waiting for a CPU) [s] of the calling thread, or None."""
        tid = threading.get_ident()
        fd = self._fds.get(tid)
        try:
            if fd is None:
                fd = self._fds[tid] = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
            on_cpu, waiting = os.pread(fd, 96, 0).split()[:2]
            return int(on_cpu) * 1e-9, int(waiting) * 1e-9
        except (OSError, ValueError):
            return None

    def close(self) -> None:
        for fd in self._fds.values():
            os.close(fd)
        self._fds.clear()
