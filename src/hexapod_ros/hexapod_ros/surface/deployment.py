"""One surface description for simulation and hardware: which CAN bus carries which masters, with
which transport, served by which sector process on which host (pure: no rclpy, no I/O but YAML).

A deployment file (`deployment:` section, docs/surface.md has an example with 6 socketcan
buses):

    deployment:
      control_rate: 10.0            # [Hz] leg commands while moving, and the controllers' status rate
      sectors:                      # processes running their buses' drivers and masters' pose commands
        - {name: sector0, host: sector-a}
      buses:
        - name: can0
          sector: sector0
          protocol: hexapod_stepper
          transport: {interface: socketcan, channel: can0}
          masters: [0, 1, 2]         # the masters on this bus; hexapod ids 1, 2, 3 in this order ...
          hexapod_ids: []            # ... unless given here (same length)
      simulators: []                # simulation only: sim-driver processes and the buses each serves
      hosts:                        # network hosts (docs/surface.md "Several hosts"); optional
        - {name: sector-a, address: 10.77.0.2}
        - {name: control, address: 10.77.0.1, roles: [manager, recorder]}
      diameter: 0.0                 # [m] layout diameter the buses are planned for (0 = configured)
      surface_config: ""            # the manager's surface YAML ('' = packaged default)
      realtime: {sector: 50, simulator: 45, recorder: 40}  # SCHED_FIFO priorities (0: normal)

`hexapod-ros surface host --deployment FILE --host NAME` starts on one host what the file puts
there: the simulators and sectors whose `host` is NAME, and the surface manager and the recorder
when NAME's `roles` name them.

`simulated(...)` builds the deployment `hexapod-ros surface run` uses by default: as many buses
as the planned worst-case load allows (every master streaming at the control rate and answering
with its statuses, heartbeats at 5 Hz, under `max_bus_load`), spread over the sectors and over
simulator processes, each bus an slcan pseudo-terminal behind a stable link. The same code
runs either: only the file differs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

from hexapod_msgs_py.names import SURFACE_NAMESPACE, master_namespace
from hexapod_ros.config_loading import ConfigError, load_file, require
from hexapod_ros.driver.config import PROTOCOLS, DriverConfig, HexapodEntry
from hexapod_ros.driver.transport import TransportConfig
from hexapod_ros.protocol.busload import DEFAULT_BITRATE, DEFAULT_DATA_BITRATE, bus_load, update_time
from hexapod_ros.protocol.ids import MAX_HEXAPOD_ID
from hexapod_ros.scheduling import DEFAULT_PRIORITY, PRIORITY_RULE, valid_priority

HEARTBEAT_RATE = 5.0  # [Hz] of the simulated controllers and the load plan


@dataclass(frozen=True)
class SectorSpec:
    """A sector process: its name (also its ROS namespace /surface/<name>) and host."""

    name: str
    host: str = "localhost"

    def validate(self) -> None:
        require(self.name.isidentifier(), f"sector name {self.name!r} must be a plain identifier")


@dataclass(frozen=True)
class BusSpec:
    """One CAN bus: its name, sector, protocol, transport and the masters it carries."""

    name: str
    sector: str
    transport: TransportConfig = field(default_factory=TransportConfig)
    masters: tuple[int, ...] = ()
    hexapod_ids: tuple[int, ...] = ()  # () = 1, 2, 3, ... in the order of `masters`
    protocol: str = "hexapod_stepper"
    fd_targets: bool = False  # the six targets of a hexapod in one CAN FD frame (needs transport.data_bitrate)

    def validate(self) -> None:
        require(self.name.isidentifier(), f"bus name {self.name!r} must be a plain identifier")
        require(0 < len(self.masters) <= MAX_HEXAPOD_ID,
                f"bus {self.name}: 1..{MAX_HEXAPOD_ID} masters per bus, got {len(self.masters)}")
        require(len(set(self.masters)) == len(self.masters), f"bus {self.name}: a master listed twice")
        require(not self.hexapod_ids or len(self.hexapod_ids) == len(self.masters),
                f"bus {self.name}: hexapod_ids must name one id per master")
        require(self.protocol in PROTOCOLS, f"bus {self.name}: protocol must be one of {PROTOCOLS}")

    def ids(self) -> tuple[int, ...]:
        return self.hexapod_ids or tuple(range(1, len(self.masters) + 1))

    def planned_load(self, control_rate: float) -> float:
        """Worst-case utilisation with every hexapod streaming at `control_rate` [Hz] and answering
        with its statuses, heartbeats at HEARTBEAT_RATE (protocol/busload.py)."""
        t = self.transport
        if not self.fd_targets:
            return bus_load(len(self.masters), control_rate, HEARTBEAT_RATE, t.bitrate).utilisation
        heartbeat = bus_load(1, 0.0, HEARTBEAT_RATE, t.bitrate).utilisation
        per_update = update_time(True, t.bitrate, t.data_bitrate or DEFAULT_DATA_BITRATE)
        return len(self.masters) * (per_update * control_rate + heartbeat)


@dataclass(frozen=True)
class SimulatorSpec:
    """A sim-driver process (simulation only): its name, host and the buses it serves. Its buses
    are either pseudo-terminals (channels DIR/bus0, DIR/bus1, ...) or TCP endpoints on the
    simulator's host (channels socket://127.0.0.1:P, P+1, ...); `control` is its control socket
    ('' = DIR/control.sock beside pty links; TCP buses need it)."""

    name: str
    buses: tuple[str, ...]
    host: str = "localhost"
    control: str = ""


@dataclass(frozen=True)
class RealtimeSpec:
    """The SCHED_FIFO priority each kind of process of the surface asks for (1-99; 0: normal
    scheduling), as hexapod_ros.scheduling sets it. The order is what must not wait: the
    sectors (control steps), the simulators (they stand in for controllers with processors of
    their own), the recorder (every message kept); the manager runs at normal priority."""

    sector: int = 0
    simulator: int = 0
    recorder: int = 0

    def validate(self) -> None:
        for name in ("sector", "simulator", "recorder"):
            value = getattr(self, name)
            require(valid_priority(value), f"realtime.{name} must be {PRIORITY_RULE}, got {value!r}")


#: The priorities `hexapod-ros surface run` gives its simulated deployment (docs/surface.md,
#: "Late control steps": at 10 Hz on 2 cores, 49 late control steps of 1,260 and 74 joint_states
#: lost at normal priority, 0 and 0 with these)
SIMULATED_REALTIME = RealtimeSpec(sector=DEFAULT_PRIORITY, simulator=DEFAULT_PRIORITY - 5, recorder=DEFAULT_PRIORITY - 10)


#: What a host can run besides its simulators and sectors.
MANAGER, RECORDER = "manager", "recorder"
HOST_ROLES = (MANAGER, RECORDER)


@dataclass(frozen=True)
class HostSpec:
    """A network host of a multi-host deployment: its address on the surface's network and the
    roles it plays besides the sectors and simulators placed on it (HOST_ROLES)."""

    name: str
    address: str = ""
    roles: tuple[str, ...] = ()

    def validate(self) -> None:
        require(bool(self.name), "a host needs a name")
        for role in self.roles:
            require(role in HOST_ROLES, f"host {self.name}: unknown role {role!r} (roles: {list(HOST_ROLES)})")


@dataclass(frozen=True)
class Deployment:
    """See the module text."""

    control_rate: float = 10.0
    sectors: tuple[SectorSpec, ...] = ()
    buses: tuple[BusSpec, ...] = ()
    simulators: tuple[SimulatorSpec, ...] = ()
    hosts: tuple[HostSpec, ...] = ()
    driver_config: str = ""  # a driver YAML whose settings (timeouts, speed) every bus driver starts from
    namespace: str = SURFACE_NAMESPACE
    max_bus_load: float = 0.5  # planned worst-case utilisation every bus must stay at or under
    diameter: float = 0.0  # [m] the layout the buses carry (0 = the surface configuration's)
    surface_config: str = ""  # the manager's surface YAML ('' = packaged default)
    realtime: RealtimeSpec = field(default_factory=RealtimeSpec)

    def validate(self) -> None:
        require(0.5 <= self.control_rate <= 200.0, f"control_rate must be in [0.5, 200] Hz, got {self.control_rate}")
        require(0 < self.max_bus_load <= 1, f"max_bus_load must be in (0, 1], got {self.max_bus_load}")
        self.realtime.validate()
        for b in self.buses:
            load = b.planned_load(self.control_rate)
            require(load <= self.max_bus_load + 1e-9,
                    f"bus {b.name}: {len(b.masters)} hexapods at {self.control_rate:g} Hz plan {100 * load:.1f}% of the "
                    f"bus, over max_bus_load {100 * self.max_bus_load:g}% (more buses, a lower rate, or fd_targets)")
        sectors = [s.name for s in self.sectors]
        require(len(set(sectors)) == len(sectors), "sector names must be distinct")
        names = [b.name for b in self.buses]
        require(len(set(names)) == len(names), "bus names must be distinct")
        masters = [m for b in self.buses for m in b.masters]
        require(len(set(masters)) == len(masters), "a master is on two buses")
        for b in self.buses:
            require(b.sector in sectors, f"bus {b.name}: unknown sector {b.sector!r} (sectors: {sectors})")
        for sim in self.simulators:
            for name in sim.buses:
                require(name in names, f"simulator {sim.name}: unknown bus {name!r}")
        served = [n for sim in self.simulators for n in sim.buses]
        require(len(set(served)) == len(served), "a bus is served by two simulators")
        sector_host = {s.name: s.host for s in self.sectors}
        for sim in self.simulators:
            for b in (b for b in self.buses if b.name in sim.buses and tcp_port_of(b.transport.channel) is not None):
                # a simulator serves its TCP ports on its own loopback only
                require(sector_host[b.sector] == sim.host,
                        f"bus {b.name}: {b.transport.channel} is on {sim.name}'s host {sim.host!r}, its sector "
                        f"{b.sector} on {sector_host[b.sector]!r}")
        require(self.diameter >= 0, f"diameter must be >= 0 m, got {self.diameter}")
        hosts = {h.name for h in self.hosts}
        require(len(hosts) == len(self.hosts), "host names must be distinct")
        for role in HOST_ROLES:
            require(len(self.hosts_with(role)) <= 1, f"more than one host has the role {role!r}")
        for item in list(self.sectors) + list(self.simulators):
            require(not hosts or item.host in hosts or item.host == "localhost",
                    f"{item.name}: unknown host {item.host!r}")

    @classmethod
    def from_yaml(cls, path: str | Path) -> Deployment:
        return load_file(cls, path, section="deployment")

    def to_yaml(self) -> str:
        """The file form (what `from_yaml` reads back)."""
        def bus(b: BusSpec) -> dict:
            return {"name": b.name, "sector": b.sector, "protocol": b.protocol, "fd_targets": b.fd_targets,
                    "transport": vars(b.transport), "masters": list(b.masters), "hexapod_ids": list(b.hexapod_ids)}
        data = {"control_rate": self.control_rate, "max_bus_load": self.max_bus_load, "namespace": self.namespace,
                "driver_config": self.driver_config, "diameter": self.diameter,
                "surface_config": self.surface_config, "realtime": vars(self.realtime),
                "sectors": [vars(s) for s in self.sectors], "buses": [bus(b) for b in self.buses],
                "simulators": [{"name": s.name, "host": s.host, "buses": list(s.buses), "control": s.control}
                               for s in self.simulators],
                "hosts": [{"name": h.name, "address": h.address, "roles": list(h.roles)} for h in self.hosts]}
        return yaml.safe_dump({"deployment": data}, sort_keys=False, default_flow_style=None, width=110)

    # -- read-outs -----------------------------------------------------------------------------
    def host_names(self) -> list[str]:
        """Every host the file names: its `hosts`, and those its sectors and simulators are on."""
        names = [h.name for h in self.hosts]
        for item in list(self.sectors) + list(self.simulators):
            if item.host not in names:
                names.append(item.host)
        return names

    def hosts_with(self, role: str) -> list[str]:
        return [h.name for h in self.hosts if role in h.roles]

    def on_host(self, host: str) -> dict:
        """What runs on `host`: {"simulators": [...], "sectors": [...], "roles": [...]}."""
        roles = [r for h in self.hosts if h.name == host for r in h.roles]
        return {"simulators": [s.name for s in self.simulators if s.host == host],
                "sectors": [s.name for s in self.sectors if s.host == host], "roles": roles}

    def placed(self, hosts: dict[str, str], addresses: dict[str, str] | None = None,
               roles: dict[str, tuple[str, ...]] | None = None) -> Deployment:
        """This deployment with sectors and simulators moved to hosts (`hosts`: {sector or
        simulator name: host}) and a `hosts` list of every host named (addresses, roles)."""
        addresses, roles = addresses or {}, roles or {}
        sectors = tuple(replace(s, host=hosts.get(s.name, s.host)) for s in self.sectors)
        sims = tuple(replace(s, host=hosts.get(s.name, s.host)) for s in self.simulators)
        names = list(dict.fromkeys([*hosts.values(), *roles, *addresses]))
        specs = tuple(HostSpec(n, addresses.get(n, ""), tuple(roles.get(n, ()))) for n in names)
        placed = replace(self, sectors=sectors, simulators=sims, hosts=specs)
        placed.validate()
        return placed

    def sector(self, name: str) -> SectorSpec:
        for s in self.sectors:
            if s.name == name:
                return s
        raise ConfigError(f"no sector {name!r} in the deployment (sectors: {[s.name for s in self.sectors]})")

    def buses_of(self, sector: str) -> list[BusSpec]:
        return [b for b in self.buses if b.sector == sector]

    def masters_of(self, sector: str) -> list[int]:
        return [m for b in self.buses_of(sector) for m in b.masters]

    def master_count(self) -> int:
        return sum(len(b.masters) for b in self.buses)

    def bus_of_master(self) -> dict[int, BusSpec]:
        return {m: b for b in self.buses for m in b.masters}

    def bus_driver_config(self, bus: BusSpec, base: DriverConfig | None = None) -> DriverConfig:
        """The DriverConfig of one bus's driver: `base` (the deployment's driver YAML) with the
        bus's protocol, transport and hexapods, each in its master's namespace."""
        base = base or DriverConfig.from_yaml(self.driver_config or None)
        entries = tuple(HexapodEntry(hid, master_namespace(m, root=self.namespace)) for hid, m in
                        zip(bus.ids(), bus.masters))
        config = replace(base, protocol=bus.protocol, transport=bus.transport, hexapods=entries,
                         hexapod_id=entries[0].id, fd_targets=bus.fd_targets)
        config.validate()
        return config

    def check_covers(self, n_masters: int) -> None:
        """Every master 0..n_masters-1 on exactly one bus (ConfigError naming the gaps)."""
        on_buses = {m for b in self.buses for m in b.masters}
        missing = sorted(set(range(n_masters)) - on_buses)
        extra = sorted(on_buses - set(range(n_masters)))
        if missing or extra:
            raise ConfigError(f"the deployment's buses do not carry the surface's {n_masters} masters: "
                              + (f"missing {missing[:10]}" if missing else "")
                              + (f" unknown {extra[:10]}" if extra else ""))


def hexapods_per_bus(control_rate: float, max_bus_load: float = 0.5, bitrate: int = DEFAULT_BITRATE) -> int:
    """Most hexapods one bus carries with its planned worst case under `max_bus_load`."""
    n = MAX_HEXAPOD_ID
    while n > 1 and bus_load(n, control_rate, HEARTBEAT_RATE, bitrate).utilisation >= max_bus_load:
        n -= 1
    return n


def tcp_port_of(channel: str) -> int | None:
    """The port of a local TCP channel socket://127.0.0.1:PORT, else None (a pty, a device)."""
    prefix = "socket://127.0.0.1:"
    tail = channel[len(prefix):] if channel.startswith(prefix) else ""
    return int(tail) if tail.isdigit() else None


def planned_bus_count(n_masters: int, control_rate: float, max_bus_load: float = 0.5, buses: int | None = None) -> int:
    """How many buses `simulated` plans: as few as keep each under `max_bus_load`, at least `buses`."""
    per_bus = hexapods_per_bus(control_rate, max_bus_load)
    return max(1, math.ceil(n_masters / per_bus), min(buses or 1, n_masters))


#: How the simulated deployment's buses reach their simulators: slcan over a pseudo-terminal, or
#: slcan over TCP on 127.0.0.1 (python-can's socket:// channel, as to a serial-over-LAN adapter).
SIM_TRANSPORTS = ("pty", "tcp")


def simulated(n_masters: int, link_dir: Path, control_rate: float = 10.0, sectors: int = 2, simulators: int = 2,
              max_bus_load: float = 0.5, driver_config: str = "", buses: int | None = None,
              transport: str = "pty", tcp_port: int = 0, realtime: RealtimeSpec | None = None) -> Deployment:
    """The simulated deployment (see the module text): buses of at most `hexapods_per_bus`
    masters (at least `buses` of them), balanced; contiguous buses per sector and per simulator,
    bus j of simulator s on the link `link_dir/sim<s>/bus<j>`, or with `transport="tcp"` bus k on
    socket://127.0.0.1:`tcp_port`+k (ports the caller found free: `free_port_block`); every
    process at normal priority unless `realtime` says otherwise."""
    require(transport in SIM_TRANSPORTS, f"transport must be one of {list(SIM_TRANSPORTS)}, got {transport!r}")
    require(transport != "tcp" or 0 < tcp_port, "a TCP deployment needs its first port (tcp_port > 0)")
    n_buses = planned_bus_count(n_masters, control_rate, max_bus_load, buses)
    sectors = max(1, min(sectors, n_buses))
    simulators = max(1, min(simulators, n_buses))
    base, extra = divmod(n_masters, n_buses)
    bus_masters, first = [], 0
    for k in range(n_buses):
        count = base + (1 if k < extra else 0)
        bus_masters.append(tuple(range(first, first + count)))
        first += count
    sector_specs = tuple(SectorSpec(f"sector{s}") for s in range(sectors))
    sim_buses: list[list[str]] = [[] for _ in range(simulators)]
    buses = []
    for k, masters in enumerate(bus_masters):
        sector = sector_specs[k * sectors // n_buses].name  # contiguous buses per sector
        sim = k * simulators // n_buses
        name = f"can{k}"
        channel = (f"socket://127.0.0.1:{tcp_port + k}" if transport == "tcp"
                   else str(link_dir / f"sim{sim}" / f"bus{len(sim_buses[sim])}"))
        sim_buses[sim].append(name)
        buses.append(BusSpec(name, sector, TransportConfig(interface="slcan", channel=channel), masters))
    sims = tuple(SimulatorSpec(f"sim{s}", tuple(names),
                               control=str(link_dir / f"sim{s}" / "control.sock") if transport == "tcp" else "")
                 for s, names in enumerate(sim_buses) if names)
    deployment = Deployment(control_rate=control_rate, sectors=sector_specs, buses=tuple(buses), simulators=sims,
                            driver_config=driver_config, max_bus_load=max_bus_load,
                            realtime=realtime or RealtimeSpec())
    deployment.validate()
    return deployment
