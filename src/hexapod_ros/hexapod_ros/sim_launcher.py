"""Start and stop `hexapod-ros sim-driver` as its own process (bringup --sim, tests, surface).

The simulator always runs as a separate process, so that the driver talks to it through a real
serial device exactly as it would to an adapter. It is stopped by its pid, never by name.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hexapod_ros.sim.server import send_control


class SimulatorError(RuntimeError):
    """The simulator did not start or does not answer."""


class SimulatorProcess:
    """One `hexapod-ros sim-driver` child: its pty channel, its control socket, its pid.

    hexapod_ids: the controllers it simulates on its bus; extra_args: more sim-driver flags
    (e.g. ['--fault', 'stall axis=v1']).
    """

    def __init__(self, hexapod_ids=(1,), extra_args=(), workdir: str | Path | None = None,
                 hexapod_config: str | Path | None = None, startup_timeout: float = 20.0):
        self.workdir = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="hexapod-sim-"))
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.channel_file = self.workdir / "channel"
        self.control_path = self.workdir / "control.sock"
        self.link = self.workdir / "tty"
        ids = ",".join(str(i) for i in hexapod_ids)
        self.args = [sys.executable, "-m", "hexapod_ros.cli.main", "sim-driver", "--hexapod-ids", ids,
                     "--channel-file", str(self.channel_file), "--control", str(self.control_path),
                     "--link", str(self.link)]
        if hexapod_config:
            self.args += ["--hexapod-config", str(hexapod_config)]
        self.args += list(extra_args)
        self.startup_timeout = startup_timeout
        self.proc: subprocess.Popen | None = None
        self.channel: str | None = None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def start(self) -> "SimulatorProcess":
        """Start the simulator and wait until its channel exists and its control socket answers."""
        for stale in (self.channel_file,):
            if stale.exists():
                stale.unlink()
        log = open(self.workdir / "sim-driver.log", "ab")
        # its own session: a Ctrl-C in the terminal reaches the bringup, which stops it in order
        self.proc = subprocess.Popen(self.args, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
        log.close()
        deadline = time.monotonic() + self.startup_timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise SimulatorError(f"sim-driver exited with {self.proc.returncode}; see {self.workdir / 'sim-driver.log'}")
            if self.channel_file.exists() and self.channel_file.read_text().strip() and self.control_path.exists():
                try:
                    if self.control("ping").startswith("ok"):
                        # the link is stable across simulator restarts; the pty name is not
                        self.channel = str(self.link) if self.link.exists() else self.channel_file.read_text().strip()
                        return self
                except OSError:
                    pass
            time.sleep(0.02)
        self.stop()
        raise SimulatorError(f"sim-driver did not come up within {self.startup_timeout:g} s")

    def control(self, line: str, timeout: float = 5.0) -> str:
        """Send one control line (fault injection, state); returns 'ok ...' or 'error ...'."""
        return send_control(self.control_path, line, timeout)

    def state(self, hexapod_id: int = 1) -> dict:
        """The simulated controllers of one hexapod: per axis steps, state, faults, ..."""
        reply = self.control(f"state hexapod={hexapod_id}")
        if not reply.startswith("ok "):
            raise SimulatorError(reply)
        return json.loads(reply[3:])

    def steps(self, hexapod_id: int = 1) -> list[int]:
        """The six step counters (v1 v2 v3 h1 h2 h3) of one simulated hexapod."""
        axes = self.state(hexapod_id)["axes"]
        return [int(axes[name]["steps"]) for name in ("v1", "v2", "v3", "h1", "h2", "h3")]

    def stop(self, timeout: float = 5.0) -> None:
        """SIGINT, then SIGTERM, then SIGKILL, to this pid only."""
        proc = self.proc
        if proc is None or proc.poll() is not None:
            return
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            try:
                os.kill(proc.pid, sig)
            except ProcessLookupError:
                return
            try:
                proc.wait(timeout)
                return
            except subprocess.TimeoutExpired:
                continue

    def __enter__(self) -> "SimulatorProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
