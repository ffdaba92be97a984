"""The surface on its real stack, reduced: 12 masters on 2 CAN buses, 2 sector processes (the
pose-command node of their masters and the driver of their bus), 2 simulator processes behind
python-can's slcan; commands and statuses over DDS. Targets reached to the step; a stall faults
one hexapod only; a dead simulator faults exactly the hexapods of its bus, which rejoin after a
restart and a recover without a jump; every frame seen on a bus decodes by its real identifier
with the generated DBC (cantools)."""
from __future__ import annotations

import json
import os
import resource
import threading

import numpy as np
import pytest
from bringup_helpers import expected_steps
from helpers import ros_env, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]

N_MASTERS = 12  # the 9 m layout


class Surface:
    """The stack (HostProcesses) and a probe node: pose_cmd out, status and driver_status in."""

    def __init__(self, tmp_path, context, transport: str = "pty", realtime=None):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PoseStamped

        from hexapod_msgs_py.names import master_namespace
        from hexapod_msgs_py.qos import COMMAND_QOS, STATUS_QOS
        from hexapod_ros.deploy.host import HostProcesses
        from hexapod_ros.sim.process import free_port_block
        from hexapod_ros.surface.deployment import simulated

        port = free_port_block(2) if transport == "tcp" else 0
        self.deployment = simulated(N_MASTERS, tmp_path / "links", control_rate=10.0, sectors=2, simulators=2,
                                    buses=2, transport=transport, tcp_port=port, realtime=realtime)
        assert [len(b.masters) for b in self.deployment.buses] == [6, 6]
        self.host = HostProcesses(self.deployment, env=ros_env(), tcp=True)
        self.host.log_dir = tmp_path / "logs"  # each sector's log, kept with the test's tmp_path
        self.host.start()
        self.node = rclpy.create_node("surface_probe", context=context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.status: dict[int, str] = {}
        self.driver: dict[int, dict] = {}
        self.pubs = {}
        for k in range(N_MASTERS):
            ns = master_namespace(k)
            self.pubs[k] = self.node.create_publisher(PoseStamped, f"{ns}/pose_cmd", COMMAND_QOS)
            self.node.create_subscription(DiagnosticStatus, f"{ns}/status",
                                          lambda m, k=k: self.status.__setitem__(k, m.message), STATUS_QOS)
            self.node.create_subscription(
                DiagnosticStatus, f"{ns}/driver_status",
                lambda m, k=k: self.driver.__setitem__(k, {kv.key: kv.value for kv in m.values}), STATUS_QOS)

    def spin(self):
        self.executor.spin_once(timeout_sec=0.05)
        self.host.check()

    def until(self, predicate, timeout=60.0) -> bool:
        return wait_for(predicate, timeout, spin=self.spin)

    def state(self, k) -> str:
        return self.status.get(k, "").split(":")[0]

    def bus_of(self, k):
        return self.deployment.bus_of_master()[k]

    def steps(self, k) -> list[int]:
        bus = self.bus_of(k)
        sim, index = self.host.simulator_of(bus.name)
        hexapod_id = bus.ids()[bus.masters.index(k)]
        return sim.all_steps(index)[hexapod_id]

    def command(self, k, offset):
        from geometry_msgs.msg import PoseStamped

        # a command is volatile: published before discovery matched it to the master's
        # subscription, it reaches nobody (as `ros2 topic pub` too waits for a subscriber)
        assert self.until(lambda: self.pubs[k].get_subscription_count() > 0, 60), f"master {k}: no pose_cmd subscriber"
        msg = PoseStamped()
        msg.header.frame_id = "hexapod_home"
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in offset)
        msg.pose.orientation.w = 1.0
        self.pubs[k].publish(msg)

    def recover(self, k):
        from std_srvs.srv import Trigger

        from hexapod_msgs_py.names import master_namespace

        client = self.node.create_client(Trigger, f"{master_namespace(k)}/pose_command/recover")
        try:
            assert self.until(client.service_is_ready, 30)
            future = client.call_async(Trigger.Request())
            assert self.until(future.done, 30)
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self):
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self.host.stop()


@pytest.fixture
def surface(tmp_path, rclpy_context):
    from hexapod_ros.surface.deployment import SIMULATED_REALTIME
    s = Surface(tmp_path, rclpy_context, realtime=SIMULATED_REALTIME)  # as `surface run` starts it
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def surface_over_tcp(tmp_path, rclpy_context):
    s = Surface(tmp_path, rclpy_context, transport="tcp")
    try:
        yield s
    finally:
        s.close()


HOME = np.array([0, 0, 0.25, 0, 0, 0])


def _every_master_reaches_its_offset_to_the_step(s: Surface) -> None:
    """Each master commanded to `offset_of(k)` from home: its steps equal the inverse kinematics',
    then it is idle."""
    for k in range(N_MASTERS):
        s.command(k, offset_of(k))
    expected = {k: expected_steps(HOME + np.r_[offset_of(k), 0, 0, 0]) for k in range(N_MASTERS)}
    assert s.until(lambda: all(s.steps(k) == expected[k] for k in range(N_MASTERS)), 120), \
        {k: (s.state(k), s.steps(k), expected[k]) for k in range(N_MASTERS) if s.steps(k) != expected[k]}
    assert s.until(lambda: all(s.state(k) == "idle" for k in range(N_MASTERS)), 60), s.status


def offset_of(k) -> np.ndarray:
    return np.array([0.0005 * (k % 4), -0.0003 * (k % 3), 0.0002 * k])


def _policy(pid: int) -> tuple[int, int]:
    return os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority


def _every_thread_is(pid: int, policy: tuple[int, int]) -> bool:
    tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    return len(tids) > 1 and all(_policy(t) == policy for t in tids)


def test_a_reduced_surface_on_its_real_stack(surface):
    s = surface
    assert s.until(lambda: all(s.state(k) == "idle" for k in range(N_MASTERS)), 120), s.status
    # as `surface run` starts them: every thread of the sectors and the simulators under SCHED_FIFO
    # at the deployment's priorities (root here; elsewhere a warning and normal scheduling)
    realtime = s.deployment.realtime
    # (a user who may not: tests/test_scheduling.py covers the refusal)
    if os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= realtime.sector:
        for proc in s.host.sectors.values():
            assert _every_thread_is(proc.pid, (os.SCHED_FIFO, realtime.sector))
        for sim in s.host.simulators.values():
            assert _every_thread_is(sim.pid, (os.SCHED_FIFO, realtime.simulator))
    assert _policy(os.getpid())[0] == os.SCHED_OTHER  # and nothing else
    # every frame on bus 0, read as a second host on its simulator's TCP endpoint
    frames, stop = [], threading.Event()
    listener = threading.Thread(target=_listen, args=(s.host.tcp_channel("can0"), frames, stop), daemon=True)
    listener.start()
    # 1. targets reached to the step
    _every_master_reaches_its_offset_to_the_step(s)
    stop.set()
    listener.join(10)
    _check_frames_decode_with_the_bus_dbc(frames)

    # 2. a stall on one hexapod faults it only
    stalled = 2
    bus = s.bus_of(stalled)
    sim, index = s.host.simulator_of(bus.name)
    hid = bus.ids()[bus.masters.index(stalled)]
    assert sim.control(f"fault stall axis=v1 hexapod={hid} bus={index}").startswith("ok")
    neighbour = bus.masters[(bus.masters.index(stalled) + 1) % len(bus.masters)]
    s.command(stalled, [0, 0, 0.002])
    s.command(neighbour, [0, 0, 0.001])
    assert s.until(lambda: s.state(stalled) == "fault", 60), s.status.get(stalled)
    target = expected_steps(HOME + np.r_[0, 0, 0.001, 0, 0, 0])
    assert s.until(lambda: s.steps(neighbour) == target and s.state(neighbour) == "idle", 60)
    assert all(s.state(k) == "idle" for k in range(N_MASTERS) if k != stalled), s.status

    _a_dead_simulator_faults_its_buses_only_and_they_rejoin(s, exclude={stalled})


def test_a_reduced_surface_over_tcp_reaches_its_targets_and_rejoins_a_restarted_simulator(surface_over_tcp):
    """The same stack with every bus slcan over TCP (socket://127.0.0.1:PORT), as to a serial-over-
    LAN adapter: targets to the step, and after the simulator behind a port died and came back on
    the same port, its hexapods fault, reconnect, recover and move again."""
    s = surface_over_tcp
    assert all(b.transport.channel.startswith("socket://127.0.0.1:") for b in s.deployment.buses)
    assert s.until(lambda: all(s.state(k) == "idle" for k in range(N_MASTERS)), 120), s.status
    _every_master_reaches_its_offset_to_the_step(s)
    _a_dead_simulator_faults_its_buses_only_and_they_rejoin(s, exclude=set())


def _a_dead_simulator_faults_its_buses_only_and_they_rejoin(s: Surface, exclude: set) -> None:
    """Kill simulator 1: exactly the hexapods of its buses fault (the others, but `exclude`, stay
    idle); restarted, its axes at home, a recover brings each back without moving it; one moves."""
    victim = s.deployment.simulators[1]
    victim_buses = set(victim.buses)
    on_victim = {k for k in range(N_MASTERS) if s.bus_of(k).name in victim_buses}
    s.host.simulators[victim.name].proc.kill()
    assert s.until(lambda: all(s.state(k) == "fault" for k in on_victim), 60), s.status
    assert all(s.state(k) in ("idle", "fault") for k in range(N_MASTERS))
    assert all(s.state(k) == "idle" for k in range(N_MASTERS) if k not in on_victim | exclude), s.status
    # restarted, its axes stand at home (a new simulator); recover: they rejoin where they stand
    s.host.restart_simulator(victim.name)
    assert s.until(lambda: all(s.driver.get(k, {}).get("link_up") == "true" for k in on_victim), 60)
    for k in sorted(on_victim):
        assert s.until(lambda k=k: s.recover(k).success and s.state(k) == "idle", 60), (k, s.status.get(k))
    moved = {k: steps for k in sorted(on_victim) if (steps := s.steps(k)) != [0] * 6}
    assert not moved, f"moved on recovery (steps per hexapod): {moved}; states {s.status}"
    k = min(on_victim)
    s.command(k, [0.001, 0, 0])
    assert s.until(lambda: s.steps(k) == expected_steps(HOME + np.r_[0.001, 0, 0, 0, 0, 0]), 60)


def _listen(channel: str, frames: list, stop: threading.Event) -> None:
    from hexapod_ros.driver.transport import TransportConfig, open_bus

    bus = open_bus(TransportConfig(interface="slcan", channel=channel))
    try:
        while not stop.is_set():
            batch = bus.recv_batch(0.1)
            frames.extend(batch.to_messages())
    finally:
        bus.shutdown()


def _check_frames_decode_with_the_bus_dbc(frames) -> None:
    """Every frame seen on the bus decodes with cantools by its real identifier (the shipped bus
    DBC, not the templates the codec uses)."""
    from importlib import resources

    import cantools

    db = cantools.database.load_string(
        (resources.files("hexapod_ros.protocol") / "hexapod_stepper_bus.dbc").read_text(), database_format="dbc")
    kinds = set()
    assert len(frames) > 100
    for frame in frames:
        message = db.get_message_by_frame_id(frame.arbitration_id)
        message.decode(bytes(frame.data))
        kinds.add(message.name.split("_")[0])
    assert {"AxisCommand", "AxisStatus", "Heartbeat"} <= kinds, kinds
    json.dumps(sorted(kinds))
