"""The deployment description: the simulated default plans every bus under half its capacity,
covers every master once, and reads back from its file; a file with a mistake names it."""
from __future__ import annotations

import pytest

from hexapod_ros.config_loading import ConfigError
from hexapod_ros.protocol.busload import bus_load
from hexapod_ros.surface.deployment import HEARTBEAT_RATE, Deployment, hexapods_per_bus, simulated


@pytest.mark.parametrize("rate", [2.0, 5.0, 10.0])
def test_the_default_surface_is_planned_under_half_of_every_bus(tmp_path, rate):
    d = simulated(162, tmp_path, control_rate=rate)
    d.check_covers(162)
    for bus in d.buses:
        assert bus_load(len(bus.masters), rate, HEARTBEAT_RATE).utilisation <= 0.5
        assert len(bus.masters) <= 31
    assert sorted(m for b in d.buses for m in b.masters) == list(range(162))
    # as few buses as that allows, balanced
    per_bus = hexapods_per_bus(rate)
    assert len(d.buses) == -(-162 // per_bus)
    assert max(len(b.masters) for b in d.buses) - min(len(b.masters) for b in d.buses) <= 1


def test_ten_hertz_takes_seven_buses_in_two_sectors_and_two_simulators(tmp_path):
    d = simulated(162, tmp_path, control_rate=10.0)
    assert len(d.buses) == 7 and {b.sector for b in d.buses} == {"sector0", "sector1"}
    assert [len(s.buses) for s in d.simulators] == [4, 3]


def test_a_deployment_reads_back_from_its_file(tmp_path):
    d = simulated(40, tmp_path / "links", control_rate=10.0, buses=3)
    path = tmp_path / "deployment.yaml"
    path.write_text(d.to_yaml())
    assert Deployment.from_yaml(path) == d


@pytest.mark.parametrize("mistake, needle", [
    (lambda d: d.replace("sector: sector0", "sector: sectr0", 1), "unknown sector 'sectr0'"),
    (lambda d: d.replace("control_rate: 10.0", "control_rte: 10.0"), "control_rte"),
    (lambda d: d.replace("deployment:", "deploymnt:"), "deploymnt"),
])
def test_a_deployment_file_with_a_mistake_names_it(tmp_path, mistake, needle):
    text = simulated(40, tmp_path / "links", buses=2).to_yaml()
    path = tmp_path / "deployment.yaml"
    path.write_text(mistake(text))
    with pytest.raises(ConfigError, match=needle):
        Deployment.from_yaml(path)


def test_an_example_for_six_socketcan_buses_is_valid():
    from helpers import CONFIG_DIR

    d = Deployment.from_yaml(CONFIG_DIR / "deployment_socketcan.yaml")
    assert len(d.buses) == 6 and all(b.transport.interface == "socketcan" for b in d.buses)
    d.check_covers(162)
    assert d.simulators == ()


def test_a_bus_planned_over_the_bound_is_refused(tmp_path):
    from dataclasses import replace

    d = simulated(162, tmp_path, control_rate=10.0)
    crowded = replace(d.buses[0], masters=tuple(range(28)))
    with pytest.raises(ConfigError, match=r"28 hexapods at 10 Hz plan 53.3% of the bus"):
        load_section_of(replace(d, buses=(crowded,)))


def load_section_of(d: Deployment) -> None:
    """Validate `d` as the loader does (the message names the bus)."""
    try:
        d.validate()
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc


def test_a_tcp_deployment_puts_bus_k_on_port_p_plus_k_and_reads_back(tmp_path):
    from hexapod_ros.surface.deployment import tcp_port_of

    d = simulated(162, tmp_path / "links", control_rate=10.0, transport="tcp", tcp_port=31000)
    assert [tcp_port_of(b.transport.channel) for b in d.buses] == list(range(31000, 31000 + len(d.buses)))
    assert all(b.transport.interface == "slcan" for b in d.buses)
    assert [s.control for s in d.simulators] == [str(tmp_path / "links" / f"sim{s}" / "control.sock")
                                                 for s in range(len(d.simulators))]
    path = tmp_path / "deployment.yaml"
    path.write_text(d.to_yaml())
    assert Deployment.from_yaml(path) == d
    assert tcp_port_of("/tmp/links/sim0/bus0") is None and tcp_port_of("socket://10.0.0.2:5000") is None


@pytest.mark.parametrize("kwargs, needle", [
    ({"transport": "udp"}, "transport must be one of"),
    ({"transport": "tcp"}, "needs its first port"),
])
def test_a_simulated_deployment_with_a_wrong_transport_names_it(tmp_path, kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        simulated(12, tmp_path, **kwargs)


@pytest.mark.parametrize("channels, needle", [
    (["socket://127.0.0.1:31000", "socket://127.0.0.1:31002"], "consecutive ports"),
    (["socket://127.0.0.1:31000", "/tmp/l/bus1"], "must be"),
    (["/tmp/l/bus0", "/tmp/m/bus1"], "must be"),
])
def test_a_simulator_with_channels_it_cannot_serve_is_refused_before_it_starts(tmp_path, channels, needle):
    from dataclasses import replace

    from hexapod_ros.deploy.host import HostError, HostProcesses

    d = simulated(12, tmp_path / "links", buses=2, simulators=1, transport="tcp", tcp_port=31000)
    buses = tuple(replace(b, transport=replace(b.transport, channel=c)) for b, c in zip(d.buses, channels))
    host = HostProcesses(replace(d, buses=buses), deployment_file=tmp_path / "unused.yaml")
    with pytest.raises(HostError, match=needle):
        host.start_simulators()
    assert host.simulators == {}


def test_free_port_block_finds_consecutive_ports_that_bind():
    import socket

    from hexapod_ros.sim.process import free_port_block

    first = free_port_block(5)
    held = []
    try:
        for port in range(first, first + 5):
            s = socket.socket()
            held.append(s)
            s.bind(("127.0.0.1", port))
    finally:
        for s in held:
            s.close()


def test_a_tcp_bus_whose_sector_is_on_another_host_than_its_simulator_is_refused(tmp_path):
    d = simulated(12, tmp_path / "links", buses=2, sectors=2, simulators=2, transport="tcp", tcp_port=31000)
    d.placed({"sector0": "a", "sector1": "b", "sim0": "a", "sim1": "b"}).validate()  # each beside its sector
    with pytest.raises(ValueError, match=r"bus can1: socket://127.0.0.1:31001 is on sim1's host 'a', its sector"):
        d.placed({"sector0": "a", "sector1": "b", "sim0": "a", "sim1": "a"}).validate()
