"""Start what a deployment assigns to one host: its simulator processes (simulation) and its sector
processes, each a child of this process (stopped by pid, ending with it), in that order, and
wait until each serves; on a host with the `manager` or `recorder` role (surface/deployment.py
HostSpec) also the surface manager (`hexapod-ros surface manager`) and the recorder
(`hexapod-ros record`).

Used by `hexapod-ros surface run` (every part on this machine) and `hexapod-ros surface host
--deployment FILE --host NAME` (one host of several: `run_host`).
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hexapod_ros.child_process import start_child, stop_process
from hexapod_ros.sim.process import SimDriverProcess
from hexapod_ros.surface.deployment import MANAGER, RECORDER, Deployment, tcp_port_of


def start_recorder(bag: str, regex: str, env: dict | None = None, split_s: float = 0.0, priority: int = 0,
                   **kwargs):
    """The surface's recorder (`hexapod-ros record`), a child at this process's niceness (run
    below the sectors, at nice 10, it lost messages at 10 Hz: docs/surface.md, "Benchmarks") or
    under SCHED_FIFO at `priority` (the deployment's realtime.recorder): every topic matching
    `regex` to the bag directory `bag`, a new file every `split_s` s (0 = one file)."""
    args = [sys.executable, "-m", "hexapod_ros.cli.main", "record", "-o", bag, "-e", regex]
    if split_s:
        args += ["-d", f"{split_s:g}"]
    if priority:
        args += ["--realtime-priority", str(priority)]
    return start_child(args, env=env, **kwargs)


class HostError(RuntimeError):
    """A process of the host did not start; the message names it and its own last words."""


def on_host(item_host: str, host: str | None) -> bool:
    """Whether an item placed on `item_host` runs here (`host` None: everything runs here)."""
    return host is None or item_host == host


class HostProcesses:
    """The simulators and sectors of `host` (None = all) of `deployment`, started by `start()`.

    `deployment_file` is the YAML the sector processes read (written here when not given);
    `status_rate` of the simulated controllers is the deployment's control rate."""

    def __init__(self, deployment: Deployment, host: str | None = None, deployment_file: Path | None = None,
                 env: dict | None = None, hexapod_config: str = "", extra_sim_args: tuple[str, ...] = (),
                 tcp: bool = False) -> None:
        self.deployment = deployment
        self.host = host
        self.env = env
        self.hexapod_config = hexapod_config
        self.extra_sim_args = tuple(extra_sim_args)
        self.tcp = tcp  # simulators also serve socket://127.0.0.1:PORT per bus (a second host per bus)
        self._tmp = None
        if deployment_file is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="hexapod-deployment-")
            deployment_file = Path(self._tmp.name) / "deployment.yaml"
            deployment_file.write_text(deployment.to_yaml())
        self.deployment_file = Path(deployment_file)
        self.simulators: dict[str, SimDriverProcess] = {}
        self.simulators_only: list[str] | None = None
        self.sectors: dict[str, subprocess.Popen] = {}
        self._sector_logs: dict[str, object] = {}
        self.roles: dict[str, subprocess.Popen] = {}  # manager / recorder of this host
        self.record: str | None = None  # the recorder's bag directory
        self.log_dir: Path | None = None  # each sector's, the manager's and the recorder's stderr (None: kept unnamed)

    # -- simulators ----------------------------------------------------------------------------
    def start_simulators(self, timeout: float = 60.0) -> None:
        d = self.deployment
        buses = {b.name: b for b in d.buses}
        for sim in d.simulators:
            if not on_host(sim.host, self.host) or (self.simulators_only and sim.name not in self.simulators_only):
                continue
            ids = [",".join(str(i) for i in buses[name].ids()) for name in sim.buses]
            extra = ("--status-rate", f"{d.control_rate:g}", "--realtime-priority", str(d.realtime.simulator)) \
                + self.extra_sim_args
            if self.hexapod_config:
                extra += ("--hexapod-config", self.hexapod_config)
            process = SimDriverProcess(buses=ids, extra=extra, env=self.env, startup_timeout=timeout,
                                       **self._simulator_endpoints(sim, [buses[n].transport.channel for n in sim.buses]))
            self.simulators[sim.name] = process
            try:
                process.start()
            except RuntimeError as exc:
                raise HostError(f"simulator {sim.name}: {exc}") from None

    def _simulator_endpoints(self, sim, channels: list[str]) -> dict:
        """SimDriverProcess arguments for the channels of `sim`'s buses: pty links DIR/bus0,
        DIR/bus1, ... or TCP ports P, P+1, ... on 127.0.0.1 (and, with `self.tcp`, a TCP endpoint
        beside each link)."""
        ports = [tcp_port_of(c) for c in channels]
        if all(p is not None for p in ports):
            if ports != list(range(ports[0], ports[0] + len(ports))) or not sim.control:
                raise HostError(f"simulator {sim.name}: TCP buses need consecutive ports and a control socket "
                                f"(got {channels}, control {sim.control!r})")
            Path(sim.control).parent.mkdir(parents=True, exist_ok=True)
            return {"control": Path(sim.control), "tcp_port": ports[0], "pty": False}
        links = [Path(c) for c in channels]
        link_dir = links[0].parent
        if any(p is not None for p in ports) or any(c.parent != link_dir or c.name != f"bus{k}"
                                                      for k, c in enumerate(links)):
            raise HostError(f"simulator {sim.name}: its buses' channels must be {link_dir}/bus0, bus1, ... "
                            f"or socket://127.0.0.1:P, P+1, ... (got {channels})")
        return {"link_dir": link_dir, "control": Path(sim.control) if sim.control else link_dir / "control.sock",
                "tcp_port": 0 if self.tcp else None}

    def tcp_channel(self, bus: str) -> str:
        """The socket:// channel of `bus` on its simulator (tcp=True, or a TCP deployment)."""
        sim, k = self.simulator_of(bus)
        urls = [c for c in sim.channels if tcp_port_of(c) is not None]
        return urls[k]

    def restart_simulator(self, name: str, timeout: float = 60.0) -> SimDriverProcess:
        """Start simulator `name` again (after it died): same buses, same links, published afresh."""
        old = self.simulators.pop(name, None)
        if old is not None:
            old.stop()
        self.simulators_only = [name]
        try:
            self.start_simulators(timeout)
        finally:
            self.simulators_only = None
        return self.simulators[name]

    def simulator_of(self, bus: str) -> tuple[SimDriverProcess, int]:
        """The simulator process serving `bus` and the bus's index in it."""
        for sim in self.deployment.simulators:
            if bus in sim.buses:
                return self.simulators[sim.name], sim.buses.index(bus)
        raise KeyError(f"no simulator serves bus {bus!r}")

    # -- sectors -------------------------------------------------------------------------------
    def sector_args(self, name: str) -> list[str]:
        args = [sys.executable, "-m", "hexapod_ros.cli.main", "surface", "sector",
                "--deployment", str(self.deployment_file), "--sector", name]
        if self.hexapod_config:
            args += ["--hexapod-config", self.hexapod_config]
        return args

    def _log_file(self, name: str):
        """Where a child's stderr goes: a file of `log_dir` if given, else an anonymous one
        (drained by the kernel: a pipe nobody reads would block the child)."""
        if self.log_dir is None:
            return tempfile.TemporaryFile()
        self.log_dir.mkdir(parents=True, exist_ok=True)
        return open(self.log_dir / f"{name}.log", "w+b")  # noqa: SIM115 - closed in stop()

    def start_sector(self, name: str) -> subprocess.Popen:
        log = self._log_file(name)
        self._sector_logs[name] = log
        proc = start_child(self.sector_args(name), env=self.env, stdout=subprocess.DEVNULL, stderr=log)
        self.sectors[name] = proc
        return proc

    def start_sectors(self) -> None:
        for sector in self.deployment.sectors:
            if on_host(sector.host, self.host):
                self.start_sector(sector.name)

    # -- manager and recorder (a host of several with these roles) -------------------------------
    def start_roles(self, record: str | None = None, record_regex: str = "") -> None:
        """The manager and the recorder if this host has their role (`record`: the bag
        directory; None: the default bags/surface_<time>/)."""
        from hexapod_ros.bag.recorder_config import default_bag_directory
        from hexapod_ros.nodes.surface_sweep import RECORD_ALL

        if self.host is None:
            return
        roles = self.deployment.on_host(self.host)["roles"]
        cli = [sys.executable, "-m", "hexapod_ros.cli.main"]
        if MANAGER in roles:
            self._start_role(MANAGER, cli + ["surface", "manager", "--deployment", str(self.deployment_file)])
        if RECORDER in roles:
            self.record = str(record or default_bag_directory("surface"))
            log = self._role_log(RECORDER)
            self.roles[RECORDER] = start_recorder(self.record, record_regex or RECORD_ALL, self.env,
                                                  priority=self.deployment.realtime.recorder,
                                                  stdout=sys.stderr, stderr=log)

    def _role_log(self, name: str):
        log = self._log_file(name)
        self._sector_logs[name] = log
        return log

    def _start_role(self, name: str, args: list[str]) -> None:
        self.roles[name] = start_child(args, env=self.env, stdout=sys.stderr, stderr=self._role_log(name))

    def start(self, record: str | None = None, record_regex: str = "") -> HostProcesses:
        try:
            self.start_roles(record, record_regex)  # the recorder first: it records the others' start
            self.start_simulators()
            self.start_sectors()
        except BaseException:
            self.stop()
            raise
        return self

    def check(self) -> None:
        """HostError naming a sector (or this host's manager or recorder) that exited, with its
        last words."""
        for name, proc in list(self.sectors.items()) + list(self.roles.items()):
            if proc.poll() is not None:
                raise HostError(f"{'sector ' if name in self.sectors else ''}{name} exited with {proc.returncode}: "
                                f"{self.last_words(name)}")

    def last_words(self, name: str, lines: int = 3) -> str:
        log = self._sector_logs.get(name)
        if log is None:
            return ""
        log.seek(0)
        text = [ln for ln in log.read().decode(errors="replace").splitlines() if ln.strip()]
        return " | ".join(text[-lines:]) or "no message"

    def stop(self) -> None:
        """The manager first (no more commands), sectors (their drivers stop and disable the
        axes), the simulators, and the recorder last (it records the others' end)."""
        manager = self.roles.pop(MANAGER, None)
        if manager is not None:
            stop_process(manager)
        for name, proc in list(self.sectors.items()):
            stop_process(proc)
            log = self._sector_logs.pop(name, None)
            if log is not None:
                log.close()
        self.sectors.clear()
        for sim in list(self.simulators.values()):
            sim.stop()
        self.simulators.clear()
        recorder = self.roles.pop(RECORDER, None)
        if recorder is not None:
            stop_process(recorder, timeout=30.0)
        for name in (MANAGER, RECORDER):
            log = self._sector_logs.pop(name, None)
            if log is not None:
                log.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def wait_exit(self, stop_flag, poll: float = 0.2) -> None:
        """Block until `stop_flag` is set or a sector exits (HostError)."""
        while not stop_flag.is_set():
            self.check()
            stop_flag.event.wait(poll)
            time.sleep(0)


def run_host(deployment_file: str, host: str, record: str | None = None, log=print, log_dir: str | None = None) -> int:
    """`hexapod-ros surface host --deployment FILE --host NAME`: start what FILE puts on NAME
    and stay until SIGINT/SIGTERM (0) or until one of its processes exits (1); every child
    ends with this process. An unreadable file or a host it does not name: one line, 2."""
    import os

    from hexapod_ros.config_loading import ConfigError
    from hexapod_ros.nodes.spinning import StopFlag

    stop = StopFlag().install()
    try:
        deployment = Deployment.from_yaml(deployment_file)
    except ConfigError as exc:
        print(f"surface host: {exc}", file=sys.stderr)
        return 2
    if host not in deployment.host_names():
        print(f"surface host: no host {host!r} in {deployment_file} (hosts: {', '.join(deployment.host_names())})",
              file=sys.stderr)
        return 2
    here = deployment.on_host(host)
    if not (here["simulators"] or here["sectors"] or here["roles"]):
        print(f"surface host: {deployment_file} puts nothing on host {host!r}", file=sys.stderr)
        return 2
    # DDS stays on loopback unless the host's environment says otherwise (SUBNET, static peers)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # Publications leave through Fast DDS's own thread, not the caller's: with the default
    # synchronous mode a publish to a host whose link is down blocks in the kernel (its datagrams
    # wait for an ARP answer that never comes, and the socket's send buffer fills) for seconds,
    # and a sector's control step and its drivers' measurements stall with it (measured: 1.4 s in
    # a status publish, 6 s in a joint_states publish, masters faulted after the link returned).
    # Asynchronous publication keeps the control path of every host independent of the network.
    env.setdefault("RMW_FASTRTPS_PUBLICATION_MODE", "ASYNCHRONOUS")
    processes = HostProcesses(deployment, host, Path(deployment_file), env=env)
    processes.log_dir = Path(log_dir) if log_dir else None
    code = 0
    try:
        processes.start(record)
        log(f"host {host}: simulators {here['simulators'] or '-'}, sectors {here['sectors'] or '-'}"
            + "".join(f", {r}" for r in here["roles"])
            + (f" (recording to {processes.record})" if RECORDER in here["roles"] else "") + ": running", flush=True)
        processes.wait_exit(stop)
    except HostError as exc:
        print(f"surface host {host}: {exc}", file=sys.stderr)
        code = 1
    finally:
        processes.stop()
        stop.ignore_from_now()
    return code
