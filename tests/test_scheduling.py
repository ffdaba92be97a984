"""SCHED_FIFO for the processes that must not wait (hexapod_ros.scheduling), and its refusal."""
from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import REPO_ROOT

from hexapod_ros.config_loading import ConfigError
from hexapod_ros.scheduling import ThreadTimes, priority_argument, use_fifo, valid_priority
from hexapod_ros.surface.deployment import SIMULATED_REALTIME, Deployment, simulated

#: runs in a child: FIFO at 7, then a thread started afterwards reports its own policy
PROBE = """
import os, sys, threading
from hexapod_ros.scheduling import use_fifo
policy = lambda tid=0: (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
before = threading.Event(); threading.Thread(target=before.wait, daemon=True).start()  # started before
why = use_fifo(7)
seen = []
t = threading.Thread(target=lambda: seen.append(policy()))
t.start(); t.join()
def alive_policy(tid):  # a joined thread can stay listed in /proc a moment after it ended
    try:
        return policy(tid)
    except ProcessLookupError:
        return None
policies = [alive_policy(int(t)) for t in os.listdir("/proc/self/task")]
print(why or "ok", seen[0] == (os.SCHED_FIFO, 7),
      len([p for p in policies if p is not None]) >= 2 and all(p in (None, (os.SCHED_FIFO, 7)) for p in policies))
"""


def _probe(prefix: tuple[str, ...] = ()) -> list[str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    out = subprocess.run([*prefix, sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120,
                         env=env, cwd="/")
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root (or an rtprio limit) to be granted SCHED_FIFO")
def test_the_policy_is_every_thread_s_those_started_before_and_after_included():
    assert _probe() == ["ok", "True", "True"]


@pytest.mark.skipif(not shutil.which("setpriv") or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= 7,
                    reason="needs setpriv and an rtprio limit below 7")
def test_a_process_without_the_right_is_told_why_and_runs_on_normally():
    # without CAP_SYS_NICE (root's way past the rtprio limit) and with the limit at 0, as a user
    # outside the realtime group is
    words = _probe(("setpriv", "--bounding-set=-sys_nice", "--inh-caps=-sys_nice"))
    line = " ".join(words[:-2])
    assert line.startswith("SCHED_FIFO priority 7 refused (Operation not permitted): running at normal priority")
    assert words[-2:] == ["False", "False"]


def test_zero_is_normal_scheduling_and_changes_nothing():
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    assert use_fifo(0) is None
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


@pytest.mark.parametrize("value", [-1, 100, 2.5, True, "50", None])
def test_a_priority_outside_0_to_99_is_refused(value):
    assert not valid_priority(value)
    with pytest.raises(ValueError, match="integer in 0..99"):
        use_fifo(value)


def test_the_command_line_option_takes_0_to_99_only():
    import argparse
    assert priority_argument("50") == 50
    for text in ("100", "-1", "fast", "2.5"):
        with pytest.raises(argparse.ArgumentTypeError, match="0..99"):
            priority_argument(text)


@pytest.mark.parametrize("command", [["sim-driver", "--no-pty"], ["record"]])
def test_a_wrong_priority_on_a_command_line_is_one_line_and_exit_2(command):
    out = subprocess.run([sys.executable, "-m", "hexapod_ros.cli.main", *command, "--realtime-priority", "120"],
                         capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "--realtime-priority: '120' is not a priority: an integer in 0..99" in out.stderr


def test_a_deployment_carries_its_priorities_and_refuses_a_wrong_one(tmp_path: Path):
    d = simulated(12, tmp_path / "links", buses=2, realtime=SIMULATED_REALTIME)
    path = tmp_path / "deployment.yaml"
    path.write_text(d.to_yaml())
    assert Deployment.from_yaml(path).realtime == SIMULATED_REALTIME
    assert simulated(12, tmp_path / "links", buses=2).realtime.sector == 0  # normal unless asked
    path.write_text(d.to_yaml().replace("sector: 50", "sector: 150"))
    with pytest.raises(ConfigError, match=r"realtime.sector must be an integer in 0..99"):
        Deployment.from_yaml(path)
    path.write_text(d.to_yaml().replace("recorder: 40", "recordr: 40"))
    with pytest.raises(ConfigError, match="unknown key.*recordr"):
        Deployment.from_yaml(path)


def _spin_on_cpu(times: ThreadTimes, seconds: float) -> tuple[float, float, float]:
    """Spin until this thread has had `seconds` of CPU: (wall, on CPU, waiting for a CPU) deltas."""
    t0, (cpu0, wait0) = time.monotonic(), times.read()
    while times.read()[0] - cpu0 < seconds:
        pass
    cpu1, wait1 = times.read()
    return time.monotonic() - t0, cpu1 - cpu0, wait1 - wait0


@pytest.mark.skipif(not Path("/proc/thread-self/schedstat").exists(), reason="needs Linux /proc/thread-self/schedstat")
def test_thread_times_count_the_calling_thread_s_cpu_and_its_wait_for_one():
    times = ThreadTimes()
    try:
        # asleep is neither on a CPU nor waiting for one
        cpu0, wait0 = times.read()
        done = threading.Event()
        done.wait(0.05)  # the time to be accounted, not a wait for something
        cpu1, wait1 = times.read()
        assert cpu1 - cpu0 < 0.02 and wait1 - wait0 < 0.02
        # another thread's work is not this thread's: each thread reads its own file
        other = []
        worker = threading.Thread(target=lambda: other.append(_spin_on_cpu(times, 0.05)))
        worker.start()
        worker.join()
        assert other[0][1] >= 0.05
        # a CPU shared with a process that spins: this thread waits for it part of the time
        affinity = os.sched_getaffinity(0)
        spinner = subprocess.Popen([sys.executable, "-c", "import signal\nsignal.signal(signal.SIGINT, "
                                    "signal.SIG_DFL)\nwhile True: pass"])
        try:
            os.sched_setaffinity(spinner.pid, {min(affinity)})
            os.sched_setaffinity(0, {min(affinity)})
            wall, cpu, wait = _spin_on_cpu(times, 0.3)
        finally:
            os.sched_setaffinity(0, affinity)
            spinner.kill()
            spinner.wait()
        assert cpu >= 0.3 and wait > 0.05, (wall, cpu, wait)
        assert wall >= cpu + 0.8 * wait
    finally:
        times.close()
