"""Start `hexapod-ros sim-driver` as its own process from Python (bringup, surface, benchmarks,
tests), and stop it by its pid. The simulator is always a separate process so that the driver
talks to it through a real pseudo-terminal or socket, exactly as to an adapter; it ends with its
parent (child_process.start_child)."""
from __future__ import annotations

import json
import os
import random
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hexapod_ros.child_process import start_child, stop_process
from hexapod_ros.sim.server import send_control


def free_port_block(count: int, low: int = 20000, high: int = 60000, attempts: int = 200) -> int:
    """A first port P such that P .. P+count-1 on 127.0.0.1 are free now (for a simulator's TCP
    buses, which take consecutive ports); raises RuntimeError if none is found. Another program
    may still take one before the simulator binds it: the simulator's start then fails, naming it."""
    rng = random.Random()
    for _ in range(attempts):
        first = rng.randrange(low, high - count)
        held = []
        try:
            for port in range(first, first + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                held.append(s)
                s.bind(("127.0.0.1", port))
            return first
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise RuntimeError(f"no {count} consecutive free TCP ports on 127.0.0.1")


class SimDriverProcess:
    """`with SimDriverProcess(hexapod_ids="1-4", link=tmp / "bus0", control=tmp / "ctl") as sim:`
    then `sim.channel` (what to put in `transport.channel`) and `sim.control("fault stall axis=v1")`.

    Several buses: `buses=["1-26", "1-26"]` (and `link_dir=` for stable links DIR/bus0, ...):
    `sim.channels[k]` is bus k's channel. `tcp_port` (0 = any free port) adds a
    socket://127.0.0.1:PORT endpoint per bus that many driver nodes can share; `pty=False` serves
    TCP only. `extra` are further sim-driver arguments.
    """

    def __init__(self, hexapod_ids: str = "1", link: str | Path | None = None, control: str | Path | None = None,
                 tcp_port: int | None = None, pty: bool = True, extra: tuple[str, ...] = (),
                 env: dict[str, str] | None = None, startup_timeout: float = 30.0,
                 buses: list[str] | None = None, link_dir: str | Path | None = None) -> None:
        self.args = [sys.executable, "-m", "hexapod_ros.cli.main", "sim-driver"]
        n_buses = 1
        if buses:
            n_buses = len(buses)
            for ids in buses:
                self.args += ["--bus", str(ids)]
        else:
            self.args += ["--hexapod-ids", str(hexapod_ids)]
        if link is not None:
            self.args += ["--link", str(link)]
        if link_dir is not None:
            Path(link_dir).mkdir(parents=True, exist_ok=True)
            self.args += ["--link-dir", str(link_dir)]
        if control is not None:
            self.args += ["--control", str(control)]
        if tcp_port is not None:
            self.args += ["--tcp-port", str(tcp_port)]
        if not pty:
            self.args.append("--no-pty")
        self.args += list(extra)
        self.control_path = Path(control) if control is not None else None
        self.endpoints = n_buses * (int(pty) + int(tcp_port is not None))
        self.env = env
        self.startup_timeout = startup_timeout
        self.proc: subprocess.Popen | None = None
        self.channels: list[str] = []
        self._stderr_file = None

    @property
    def channel(self) -> str:
        """The first channel the simulator printed (the link or pty path, else the TCP URL)."""
        return self.channels[0]

    def start(self) -> SimDriverProcess:
        """Start the process and wait for its channel lines; raises RuntimeError naming the
        simulator's own error if it fails."""
        # unbuffered bytes: a buffered reader could swallow the second line where select cannot see it;
        # stderr to a file, not a pipe: nobody reads it while the simulator runs, and a full pipe
        # would block the simulator; it is read back only to explain a failed start
        self._stderr_file = tempfile.TemporaryFile()
        self.proc = start_child(self.args, stdout=subprocess.PIPE, stderr=self._stderr_file, bufsize=0,
                                env=self.env if self.env is not None else dict(os.environ))
        try:
            deadline = time.monotonic() + self.startup_timeout
            pending = b""
            while len(self.channels) < self.endpoints:
                ready, _, _ = select.select([self.proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
                chunk = os.read(self.proc.stdout.fileno(), 4096) if ready else b""
                if not chunk:
                    raise RuntimeError(f"sim-driver did not start: {self._failure(ready)}")
                pending += chunk
                *lines, pending = pending.split(b"\n")
                self.channels += [line.decode().strip() for line in lines if line.strip()]
            # the channel is printed before the loop runs: wait until it serves (control answers)
            while self.control_path is not None:
                try:
                    if send_control(self.control_path, "ping", timeout=1.0).startswith("ok"):
                        break
                except OSError:
                    pass
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise RuntimeError(f"sim-driver does not answer on {self.control_path}: {self._failure(True)}")
                time.sleep(0.02)
        except BaseException:
            self.stop()
            raise
        return self

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def _failure(self, stream_ended: bool) -> str:
        """Why the start failed: the simulator's last stderr line once it has exited. An end of
        stdout comes before the process is reapable, so wait for its exit a little first."""
        if stream_ended:
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                pass
        if self.proc.poll() is not None:
            self._stderr_file.seek(0)
            lines = [ln for ln in self._stderr_file.read().decode(errors="replace").splitlines() if ln.strip()]
            detail = lines[-1].strip() if lines else "no message"
            return f"exited with {self.proc.returncode}: {detail}"
        return f"no channel printed within {self.startup_timeout:g} s"

    def control(self, line: str) -> str:
        """One line on the control socket (needs `control=`); returns 'ok ...' or 'error ...'."""
        if self.control_path is None:
            raise RuntimeError("started without a control socket")
        return send_control(self.control_path, line)

    def state(self, hexapod_id: int = 1, bus: int = 0) -> dict:
        """The simulated controllers of one hexapod (per axis: steps, state, faults, ...)."""
        reply = self.control(f"state hexapod={hexapod_id} bus={bus}")
        if not reply.startswith("ok "):
            raise RuntimeError(f"sim-driver state: {reply}")
        return json.loads(reply[3:])

    def steps(self, hexapod_id: int = 1, bus: int = 0) -> list[int]:
        """The six step counters (v1 v2 v3 h1 h2 h3) of one simulated hexapod."""
        axes = self.state(hexapod_id, bus)["axes"]
        return [int(axes[name]["steps"]) for name in ("v1", "v2", "v3", "h1", "h2", "h3")]

    def all_steps(self, bus: int = 0) -> dict[int, list[int]]:
        """{hexapod id: six step counters} of every hexapod of one bus (one cheap query)."""
        reply = self.control(f"steps bus={bus}")
        if not reply.startswith("ok "):
            raise RuntimeError(f"sim-driver steps: {reply}")
        return {int(k): v for k, v in json.loads(reply[3:]).items()}

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL, to this pid only; returns the exit code."""
        proc = self.proc
        if proc is None:
            return None
        stop_process(proc, timeout)
        if proc.stdout is not None:
            proc.stdout.close()
        if self._stderr_file is not None:
            self._stderr_file.close()
        return proc.returncode

    def __enter__(self) -> SimDriverProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
