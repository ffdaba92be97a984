"""A sector's pose-command node (many hexapods) plans the pose_cmds of a control step together:
a pose_cmd waits at most one control period, and whatever comes for its hexapod in between (a
stop, home, recover, a driver that stops executing) wins over it: it is dropped, said, never
started afterwards. A state that refuses every command refuses it on arrival. The node is real
(rclpy, its own context) and driven by calling its callbacks in order, which fixes the order of
events the executor would otherwise choose."""
from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from std_srvs.srv import Trigger

from hexapod_msgs_py.names import PoseStatus

pytestmark = pytest.mark.ros


def pose_cmd(z: float) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "hexapod_home"
    msg.pose.position.z = z
    msg.pose.orientation.w = 1.0
    return msg


@pytest.fixture
def sector(rclpy_context):
    from hexapod_ros.nodes.pose_command_node import PoseCommandNode

    node = PoseCommandNode(namespace="/batch", namespaces=["/batch/m000", "/batch/m001", "/batch/m002"],
                           context=rclpy_context)
    for h in node.hexapods:  # a driver that executes, the platform measured at home
        c = h.commander
        c.driver_changed("ready", True, "", False)
        c.measured(node.hexapod.inverse(node.hexapod.home_pose), time.monotonic())
        c.accept_estimate(node.hexapod.home_pose)
    try:
        yield node
    finally:
        node.destroy_node()


def states(node) -> list[str]:
    return [h.commander.state for h in node.hexapods]


def test_the_pose_cmds_of_a_control_step_start_together_with_it(sector):
    for h in sector.hexapods:
        sector._on_pose_cmd(h, pose_cmd(0.001))
    assert states(sector) == [PoseStatus.IDLE] * 3  # waiting for the control step
    sector._on_tick()
    assert states(sector) == [PoseStatus.MOVING] * 3
    targets = np.array([h.commander.target for h in sector.hexapods])
    assert np.allclose(targets[:, 2], sector.hexapod.home_pose[2] + 0.001)


def test_a_stop_home_or_recover_after_a_pose_cmd_wins_over_it(sector):
    h0, h1, h2 = sector.hexapods
    for h in sector.hexapods:
        sector._on_pose_cmd(h, pose_cmd(0.002))
    sector._on_stop(h0, Trigger.Response())
    sector._on_recover(h1, Trigger.Response())
    sector._on_tick()
    assert h0.commander.move is None and h0.commander.state != PoseStatus.MOVING
    assert h1.commander.move is None and h1.commander.state != PoseStatus.MOVING
    assert h2.commander.state == PoseStatus.MOVING  # the others go on
    for _ in range(5):  # and nothing starts later either
        sector._on_tick()
    assert h0.commander.move is None and h1.commander.move is None


def test_a_driver_that_stops_executing_before_the_control_step_drops_the_waiting_command(sector):
    from hexapod_msgs_py.names import DriverState
    from hexapod_msgs_py.status import DriverStatus

    h0 = sector.hexapods[0]
    sector._on_pose_cmd(h0, pose_cmd(0.002))
    disabled = DriverStatus(DriverState.DISABLED, homed=True, enabled=False, link_up=True)
    sector._on_driver_status(h0, disabled.to_msg("driver", "hexapod 1"))
    assert h0.commander.state == PoseStatus.UNAVAILABLE, h0.commander.reason
    ready = DriverStatus(DriverState.READY, homed=True, enabled=True, link_up=True)
    sector._on_driver_status(h0, ready.to_msg("driver", "hexapod 1"))  # enabled again before the step
    sector._on_tick()
    assert h0.commander.move is None and h0.commander.state == PoseStatus.IDLE


def test_a_state_that_refuses_every_command_refuses_it_on_arrival(sector):
    h0 = sector.hexapods[0]
    h0.commander.fault("stall on v1")
    sector._on_pose_cmd(h0, pose_cmd(0.001))
    assert h0.commander.last_rejection.startswith("in fault (stall on v1)")
    h0.commander.recover()  # recovered before the control step: the refused command stays refused
    sector._on_tick()
    assert h0.commander.move is None and h0.commander.state == PoseStatus.IDLE


def test_a_late_control_step_is_counted_and_said_where_its_time_went(sector):
    period = sector.config.control_period
    sector._on_tick()
    due = sector._next_tick
    sector._on_tick()  # on time: right after the last one
    assert sector.late_ticks == 0
    while time.monotonic() < due + 2 * period:  # the executor's thread kept away for two periods
        pass
    sector._on_tick()
    assert sector.late_ticks == 1 and sector.ticks == 3
    stats = sector.take_stats()
    assert stats["late_total"] == 1 and len(stats["late_recent"]) == 1
    late = stats["late_recent"][0]
    assert late["started_late_s"] >= period and 0 <= late["frames_written_after_s"] <= late["step_s"]
    assert abs(late["at"] - time.time()) < 60
    phases = late["planning_s"] + late["streaming_s"] + late["writing_frames_s"]
    assert abs(phases - late["frames_written_after_s"]) < 0.001
    if "on_cpu_s" in late:  # Linux: the kept-away thread spun, so it was on a CPU, not waiting
        assert 0 <= late["on_cpu_s"] <= late["step_s"] + 0.01 and late["waiting_for_cpu_s"] >= 0
        assert late["waiting_for_cpu_before_s"] >= 0


def test_a_late_step_names_its_slowest_bus_write(sector):
    """A bus driver in the process (here a consumer of the first hexapod's leg commands) says at
    its flush where its time went; a late step's record carries the slowest one's account."""
    from hexapod_ros.driver.backend import CommandTimes
    from hexapod_ros.nodes import local_link

    delivered: list = []
    flushed: list = []
    consumer = local_link.Consumer(delivered.append, lambda: None, lambda: None,
                                   flush=lambda: flushed.append(1) or CommandTimes(0.0, 0.0, 0.0, 0.001, 0.001))
    local_link.consume(local_link.LEG_CMD, sector.context, "/batch/m000", consumer)
    try:
        for h in sector.hexapods:
            sector._on_pose_cmd(h, pose_cmd(0.002))
        sector._on_tick()  # the moves start, their first samples go out
        due = sector._next_tick
        while time.monotonic() < due + 2 * sector.config.control_period:  # the executor's thread kept away
            pass
        sector._on_tick()
        assert delivered and len(flushed) == 2
        late = sector.late_steps[-1]
        assert late["slowest_bus_write"]["sending_s"] == 0.001
        assert 0 <= late["slowest_bus_write"]["took_s"] <= late["writing_frames_s"] + 0.001
    finally:
        local_link.withdraw(local_link.LEG_CMD, sector.context, "/batch/m000", consumer)
