"""Several hosts on one machine, for the tests and benchmarks of a surface over several hosts:
Linux network namespaces, one per host, each joined by a veth pair to a bridge that lives in a
namespace of its own, on a private subnet (10.77.0.0/24 by default) that exists only inside
them. Nothing is routed between that subnet and the machine's own interfaces: the root
namespace holds no end of any veth, so a packet of a host can reach the other hosts and nothing
else. Each host's loopback is up (its own processes talk over it); a multicast route on its
veth carries DDS discovery.

DDS in a host: `dds_env()` sets ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET (discovery on the host's
interfaces, the private subnet) and FASTDDS_BUILTIN_TRANSPORTS=UDPv4: Fast DDS's shared-memory
transport would otherwise carry the data between processes it believes on one machine (all the
namespaces share /dev/shm), past the veth, so that cutting a host's link would not cut its data.
It also points Fast DDS at config/fastdds_hosts.xml (UDP socket buffers of 4 MB, as a real host
of the surface should have: see that file).

Needs root (CAP_NET_ADMIN) and iproute2; `unavailable()` says why not, for a test to skip.
The namespaces are named after this process (`hx<pid>-...`) and deleted by `delete()`.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from hexapod_ros.config_loading import default_config_path


class NetnsError(RuntimeError):
    """An `ip` command failed; the message is the command and what it printed."""


def _ip(*args: str, check: bool = True) -> str:
    proc = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and proc.returncode != 0:
        raise NetnsError(f"ip {' '.join(args)}: {proc.stderr.strip() or proc.returncode}")
    return proc.stdout


def _udp_stats(snmp: str) -> dict[str, int]:
    """The `Udp:` counters of a /proc/net/snmp text (a header line of names, a line of values)."""
    rows = [line.split()[1:] for line in snmp.splitlines() if line.startswith("Udp:")]
    return dict(zip(rows[0], map(int, rows[1]))) if len(rows) >= 2 else {}


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can): no iproute2, not root, or the kernel
    refused `ip netns add`."""
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (CAP_NET_ADMIN)"
    name = f"hx{os.getpid()}-probe"
    try:
        _ip("netns", "add", name)
    except (NetnsError, OSError, subprocess.TimeoutExpired) as exc:
        return f"the kernel refused `ip netns add`: {exc}"
    _ip("netns", "del", name, check=False)
    return None


def real_interfaces() -> dict[str, dict[str, int]]:
    """The machine's own interfaces (root namespace, loopback excepted): {name: {tx_packets,
    rx_packets, tx_bytes, rx_bytes}} from /sys/class/net."""
    out = {}
    for path in sorted(Path("/sys/class/net").iterdir()):
        if path.name == "lo":
            continue
        stats = path / "statistics"
        out[path.name] = {key: int((stats / key).read_text()) for key in
                          ("tx_packets", "rx_packets", "tx_bytes", "rx_bytes")}
    return out


@dataclass(frozen=True)
class NetHost:
    """One host: its name, network namespace, address on the private subnet, veth on the bridge."""

    name: str
    netns: str
    address: str
    port: str  # the bridge's end of the host's veth (in the bridge namespace)


class PrivateNetwork:
    """Hosts `names` on `subnet`.0/24 (see the module text): `create()`, then `exec_args()` to run
    a command on a host, `cut()`/`restore()` its link, `counters()` of its interface; `delete()`."""

    def __init__(self, names: list[str], subnet: str = "10.77.0", tag: str | None = None) -> None:
        if len(set(names)) != len(names) or not names:
            raise ValueError("host names must be distinct, at least one")
        if len(names) > 250:
            raise ValueError("at most 250 hosts on a /24")
        self.tag = tag or f"hx{os.getpid()}"
        self.subnet = subnet
        self.bridge_netns = f"{self.tag}-br"
        self.hosts = {n: NetHost(n, f"{self.tag}-h{i}", f"{subnet}.{i + 1}", f"p{i}") for i, n in enumerate(names)}
        self._created: list[str] = []

    # -- life ------------------------------------------------------------------------------------
    def create(self) -> PrivateNetwork:
        try:
            self._create()
        except BaseException:
            self.delete()
            raise
        return self

    def _create(self) -> None:
        br = self.bridge_netns
        _ip("netns", "add", br)
        self._created.append(br)
        _ip("-n", br, "link", "set", "lo", "up")
        # no multicast snooping: without an IGMP querier it could stop DDS discovery's multicast
        _ip("-n", br, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        _ip("-n", br, "link", "set", "br0", "up")
        for h in self.hosts.values():
            _ip("netns", "add", h.netns)
            self._created.append(h.netns)
            # both ends made inside the namespaces: no end ever exists in the root namespace
            _ip("-n", br, "link", "add", h.port, "type", "veth", "peer", "name", "eth0", "netns", h.netns)
            _ip("-n", br, "link", "set", h.port, "master", "br0")
            _ip("-n", br, "link", "set", h.port, "up")
            _ip("-n", h.netns, "link", "set", "lo", "up")
            _ip("-n", h.netns, "addr", "add", f"{h.address}/24", "dev", "eth0")
            _ip("-n", h.netns, "link", "set", "eth0", "up")
            _ip("-n", h.netns, "route", "add", "224.0.0.0/4", "dev", "eth0")

    def delete(self) -> None:
        """Every namespace this network made (their veths and the bridge go with them)."""
        for name in reversed(self._created):
            _ip("netns", "del", name, check=False)
        self._created.clear()

    def __enter__(self) -> PrivateNetwork:
        return self.create()

    def __exit__(self, *exc) -> None:
        self.delete()

    # -- use -------------------------------------------------------------------------------------
    def exec_args(self, host: str, args: list[str]) -> list[str]:
        """`args` run on `host` (in its namespace)."""
        return ["ip", "netns", "exec", self.hosts[host].netns, *args]

    def cut(self, host: str) -> None:
        """Take the host's link down at the bridge (as a pulled cable: its processes go on)."""
        _ip("-n", self.bridge_netns, "link", "set", self.hosts[host].port, "down")

    def restore(self, host: str) -> None:
        _ip("-n", self.bridge_netns, "link", "set", self.hosts[host].port, "up")

    def counters(self, host: str) -> dict[str, int]:
        """The host's interface counters: tx/rx packets and bytes."""
        data = json.loads(_ip("-n", self.hosts[host].netns, "-s", "-j", "link", "show", "dev", "eth0"))
        stats = data[0]["stats64"]
        udp = _udp_stats(_ip("netns", "exec", self.hosts[host].netns, "cat", "/proc/net/snmp"))
        return {"tx_packets": stats["tx"]["packets"], "rx_packets": stats["rx"]["packets"],
                "tx_bytes": stats["tx"]["bytes"], "rx_bytes": stats["rx"]["bytes"],
                # datagrams the kernel dropped because a socket's receive buffer was full (a reader
                # too slow for its traffic: what DDS's reliable protocol must then repair)
                "udp_rcvbuf_errors": udp.get("RcvbufErrors", 0)}

    @staticmethod
    def dds_env(base: dict[str, str], domain_id: int) -> dict[str, str]:
        """`base` with DDS confined to the host's interfaces (see the module text) in `domain_id`."""
        env = dict(base)
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", FASTDDS_BUILTIN_TRANSPORTS="UDPv4",
                   ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED="1",
                   FASTRTPS_DEFAULT_PROFILES_FILE=str(default_config_path("fastdds_hosts.xml")))
        env.pop("ROS_STATIC_PEERS", None)
        return env
