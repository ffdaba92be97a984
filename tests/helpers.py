"""Helpers the tests share (imported by test modules; conftest.py holds only the fixtures):
DDS confined to loopback with a per-run domain, child processes stopped by pid, polling waits."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from hexapod_ros.child_process import stop_process

# Before anything imports rclpy: DDS discovery on loopback only, and a domain of this run's own
# (the pid spreads parallel runs over domains 10..99 so that they do not cross-talk).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "config"
SHARED_DIR = REPO_ROOT.parent / "shared"


def ros_env(**extra: str) -> dict[str, str]:
    """Environment for a child process that may start rclpy: loopback DDS, this run's domain."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


class Spinner:
    """Spins nodes in a background thread until stopped. The thread ends before the executor
    shuts down: rclpy's `Executor.shutdown` does not wait for a callback in flight on another
    thread, which then fails on the destroyed guard condition (an AttributeError in the thread)."""

    def __init__(self, context, *nodes) -> None:
        import threading

        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            self.executor.add_node(node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def add(self, node) -> None:
        self.executor.add_node(node)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.executor.shutdown(timeout_sec=1)


class Processes:
    """Starts child processes and stops every one of them by its pid at teardown."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, args: list[str], **kwargs) -> subprocess.Popen:
        kwargs.setdefault("env", ros_env())
        kwargs.setdefault("stdout", subprocess.PIPE)
        kwargs.setdefault("stderr", subprocess.PIPE)
        kwargs.setdefault("text", True)
        proc = subprocess.Popen(args, start_new_session=True, **kwargs)
        self.procs.append(proc)
        return proc

    def hexapod_ros(self, *args: str, **kwargs) -> subprocess.Popen:
        """Start `hexapod-ros ARGS...` with this interpreter."""
        return self.start([sys.executable, "-m", "hexapod_ros.cli.main", *args], **kwargs)

    @staticmethod
    def stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
        """SIGINT, then SIGTERM, then SIGKILL, to this pid only."""
        stop_process(proc, timeout)
        for stream in (proc.stdout, proc.stderr, proc.stdin):
            if stream is not None:
                try:
                    stream.close()
                except OSError:
                    pass

    def stop_all(self) -> None:
        for proc in reversed(self.procs):
            self.stop(proc)
        self.procs.clear()


def wait_for(predicate, timeout: float, interval: float = 0.02, spin=None) -> bool:
    """Poll `predicate` (optionally calling `spin()` between polls) until true or `timeout` [s]."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if spin is not None:
            spin()
        else:
            time.sleep(interval)
    return bool(predicate())


def write_surface_config(directory: Path, **manager: float) -> Path:
    """A copy of config/surface.yaml in `directory` with the gravity table by absolute path and
    the given `manager` settings (e.g. status_timeout, publish_period); returns its path."""
    import yaml

    data = yaml.safe_load((CONFIG_DIR / "surface.yaml").read_text())
    data["model"]["gravity_table"] = str(CONFIG_DIR / "surface_gravity_synthetic.yaml")
    data["manager"].update(manager)
    path = directory / "surface.yaml"
    path.write_text(yaml.safe_dump(data))
    return path

