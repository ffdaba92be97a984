"""Pose-command logic without ROS: validation, straight-line planning within limits, streaming."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hexapod_msgs_py.names import PoseStatus
from hexapod_ros.kinematics import Hexapod
from hexapod_ros.motion.pose_commander import (
    CommandRejected,
    PoseCommandConfig,
    PoseCommander,
    plan_moves,
    target_from_message,
)
from hexapod_ros.motion.trajectory import MotionLimits, TrapezoidProfile, plan_straight_move
from hexapod_ros.rotations import (
    pose_from_quaternion,
    quaternion_to_matrix,
    quaternion_to_rpy,
    rpy_to_quaternion,
    unit_quaternion_to_rpy,
)

HX = Hexapod()
HOME = HX.home_pose
CFG = PoseCommandConfig()
UNIT_Q = [0.0, 0.0, 0.0, 1.0]


def quat_z(angle):
    return [0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)]


# ------------------------------------------------------------------ message validation
def test_base_frame_is_absolute_and_home_frame_is_relative_to_home():
    absolute = target_from_message(HX, [0.001, 0, 0.251], UNIT_Q, "hexapod_base", 0.01)
    np.testing.assert_allclose(absolute, [0.001, 0, 0.251, 0, 0, 0], atol=1e-15)
    relative = target_from_message(HX, [0.001, 0, 0.001], quat_z(0.01), "hexapod_home", 0.01)
    np.testing.assert_allclose(relative, [0.001, 0, 0.251, 0, 0, 0.01], atol=1e-15)


def test_near_unit_quaternion_is_normalised_and_far_one_rejected():
    q = np.array(quat_z(0.02)) * 1.005
    target = target_from_message(HX, [0, 0, 0.25], q, "hexapod_base", 0.01)
    assert target[5] == pytest.approx(0.02, abs=1e-12)
    with pytest.raises(CommandRejected, match="quaternion norm 0.5 is far from 1"):
        target_from_message(HX, [0, 0, 0.25], [0, 0, 0, 0.5], "hexapod_base", 0.01)
    with pytest.raises(CommandRejected, match="quaternion norm 0 "):
        target_from_message(HX, [0, 0, 0.25], [0, 0, 0, 0], "hexapod_base", 0.01)


def test_one_quaternion_in_floats_gives_the_angles_of_the_array_form():
    rng = np.random.default_rng(7)
    q = rng.normal(size=(2000, 4))
    q[:20] = [0.5, 0.5, 0.5, 0.5]  # pitch +-90 deg (gimbal lock), where the formulas are most fragile
    q[20:40] = [-0.5, 0.5, -0.5, 0.5]
    q[40:60, :2] = 0.0  # yaw only
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    expected = quaternion_to_rpy(q)
    got = np.array([unit_quaternion_to_rpy(*row) for row in q.tolist()])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    # and the message's target is those angles, however the quaternion's sign or scale
    for row in q[::97]:
        for variant in (row, -row, 1.004 * row):
            target = target_from_message(HX, [0.0, 0.0, 0.25], variant, "hexapod_base", 0.01)
            np.testing.assert_allclose(quaternion_to_matrix(rpy_to_quaternion(target[3:])), quaternion_to_matrix(row),
                                       rtol=0, atol=1e-12)


def test_feedback_pose_is_read_at_any_quaternion_scale_and_refused_when_unusable():
    # the surface manager's and the markers' one reading of a master's pose / target message
    rng = np.random.default_rng(11)
    for q in rng.normal(size=(50, 4)):
        q /= np.linalg.norm(q)
        for scale in (1.0, 0.6, 3.0):
            pose = pose_from_quaternion([0.1, -0.2, 0.3], scale * q)
            np.testing.assert_allclose(pose[:3], [0.1, -0.2, 0.3], rtol=0, atol=0)
            np.testing.assert_allclose(pose[3:], quaternion_to_rpy(q), rtol=0, atol=1e-12)
    assert pose_from_quaternion([0.0, 0.0, 0.25], [0.0, 0.0, 0.0, 0.4]) is None  # not a rotation
    assert pose_from_quaternion([float("nan"), 0.0, 0.25], UNIT_Q) is None
    assert pose_from_quaternion([0.0, 0.0, 0.25], [0.0, float("inf"), 0.0, 1.0]) is None


@pytest.mark.parametrize("position, quaternion, frame, needle", [
    ([float("nan"), 0, 0.25], UNIT_Q, "hexapod_base", "non-finite position"),
    ([0, 0, 0.25], [0, 0, float("inf"), 1], "hexapod_base", "non-finite orientation"),
    ([0, 0, 0.25], UNIT_Q, "map", "frame_id 'map' is neither"),
    ([0, 0, 0.25], UNIT_Q, "", "frame_id '' is neither"),
])
def test_bad_messages_are_rejected_with_their_reason(position, quaternion, frame, needle):
    with pytest.raises(CommandRejected, match=needle):
        target_from_message(HX, position, quaternion, frame, 0.01)


# ------------------------------------------------------------------ planning
def test_trapezoid_respects_rate_and_acceleration_and_reaches_one():
    for rate, accel in ((0.5, 2.0), (5.0, 1.0)):  # cruising, and a triangle
        prof = TrapezoidProfile.unit(rate, accel)
        t = np.linspace(0, prof.duration, 20001)
        s = prof(t)
        dt = t[1] - t[0]
        v = np.diff(s) / dt
        a = np.diff(v) / dt
        assert s[0] == 0 and s[-1] == pytest.approx(1, abs=1e-12)
        assert v.max() <= rate * (1 + 1e-3) and v.min() >= -1e-9
        assert np.abs(a).max() <= accel * (1 + 1e-2)


def test_move_respects_linear_and_angular_limits_and_is_straight():
    limits = MotionLimits(0.005, 0.02, 0.02, 0.08)
    start = HOME
    target = HOME + [0.01, -0.004, 0.002, 0.01, -0.02, 0.03]
    move = plan_straight_move(start, target, limits)
    t = np.linspace(0, move.duration, 20001)
    poses = move.at(t)
    dt = t[1] - t[0]
    vel = np.diff(poses, axis=0) / dt
    assert np.linalg.norm(vel[:, :3], axis=1).max() <= 0.005 * (1 + 1e-3)
    assert np.linalg.norm(vel[:, 3:], axis=1).max() <= 0.02 * (1 + 1e-3)
    acc = np.diff(vel, axis=0) / dt
    assert np.linalg.norm(acc[:, :3], axis=1).max() <= 0.02 * (1 + 1e-2)
    assert np.linalg.norm(acc[:, 3:], axis=1).max() <= 0.08 * (1 + 1e-2)
    # every pose on the segment start -> target
    direction = (target - start) / np.linalg.norm(target - start)
    offsets = poses - start
    np.testing.assert_allclose(offsets - np.outer(offsets @ direction, direction), 0, atol=1e-15)
    np.testing.assert_allclose(poses[-1], target, atol=1e-15)
    # the rotation (0.0374 rad at 0.02 rad/s) is slower than the translation (10.9 mm at 5 mm/s)
    assert move.duration >= np.linalg.norm((target - start)[3:]) / 0.02


# ------------------------------------------------------------------ the state machine
def ready(at=None) -> PoseCommander:
    """A commander whose driver executes motion and whose platform was measured at `at` (home)."""
    c = PoseCommander(HX, CFG)
    c.driver_changed("ready", True, "", False)
    pose = HOME if at is None else np.asarray(at, dtype=float)
    c.measured(HX.inverse(pose), 0.0)
    c.accept_estimate(pose)
    return c


def run_to_end(commander, start, dt=0.02):
    """Tick until the stream ends; return the streamed lengths."""
    sent, now = [], start
    while commander.move is not None:
        now += dt
        out = commander.tick(now)
        if out is not None:
            sent.append(out)
        if commander.state == PoseStatus.MOVING and commander.move is not None:
            commander.last_measurement = now  # a driver that reports, at the lengths last reported
    return np.array(sent), now


def test_stream_ends_on_the_target_lengths_and_every_sample_was_checked():
    c = ready()
    target = HOME + [0.01, 0, 0, 0, 0, 0]
    move = c.command(target, now=0.0)
    assert c.state == PoseStatus.MOVING
    sent, now = run_to_end(c, 0.0)
    assert len(sent) == pytest.approx(move.duration / CFG.control_period, abs=2)
    np.testing.assert_allclose(sent[-1], HX.inverse(target), atol=1e-15)
    assert HX.within_limits(HX.forward(sent)).all()
    # measured one step short on one actuator: still moving; on the nearest steps: idle
    nearest = HX.home_lengths + np.rint((HX.inverse(target) - HX.home_lengths) / 2e-6) * 2e-6
    c.measured(nearest - [0, 0, 0, 2e-6, 0, 0], now)
    assert c.state == PoseStatus.MOVING
    c.measured(nearest, now)
    assert c.state == PoseStatus.IDLE


def test_out_of_workspace_target_is_rejected_and_nothing_is_streamed():
    c = ready()
    with pytest.raises(CommandRejected, match=r"v1 vertical_stroke: \+30.0000 mm beyond \+-25.0000 mm by 5.0000 mm"):
        c.command(HOME + [0, 0, 0.030, 0, 0, 0], 0.0)
    assert c.move is None and c.tick(0.1) is None


def _path_leaving_workspace():
    """Two in-limit poses whose straight segment leaves the workspace (it is not convex: the
    lower arm stroke |S_1 - B_1| >= l0 - 30 mm bounds a non-convex set). Found by a random search."""
    a = HOME + [0.02164776, 0.02117083, -0.01633163, -0.01995618, 0.00313716, -0.05740025]
    b = HOME + [0.02789598, -0.01187049, -0.00694972, -0.09268518, 0.04160278, -0.00283461]
    assert HX.check(a) == [] and HX.check(b) == []
    assert [(v.item, v.limit) for v in HX.check((a + b) / 2)] == [("h1", "horizontal_stroke")]
    return a, b


def test_a_path_that_leaves_the_workspace_on_the_way_is_rejected():
    a, b = _path_leaving_workspace()
    c = ready(at=a)
    with pytest.raises(CommandRejected, match="path leaves the workspace .* s into the move"):
        c.command(b, 0.0)
    assert c.move is None


def test_many_commands_planned_in_one_batch_are_exactly_those_planned_one_by_one():
    """A sector plans the pose_cmds of a control step together: each gets the move or the
    rejection (with its reason) it would get alone, and streams the very same lengths."""
    a, b = _path_leaving_workspace()

    def cases():
        faulted = ready()
        faulted.fault("stall")
        unmeasured = PoseCommander(HX, CFG)
        unmeasured.driver_changed("ready", True, "", False)
        out = [(ready(), HOME + np.r_[rng.uniform(-3e-3, 3e-3, 3), rng.uniform(-0.01, 0.01, 3)]) for _ in range(5)]
        return out + [(faulted, HOME), (ready(), HOME + [0, 0, 0.030, 0, 0, 0]), (unmeasured, HOME),
                      (ready(at=a), b), (ready(), HOME + [0.004, 0, 0, 0, 0, 0.02])]

    rng = np.random.default_rng(7)
    batch = cases()
    results = plan_moves(batch, 0.5)
    rng = np.random.default_rng(7)
    alone = []
    for c, target in cases():
        try:
            alone.append(c.command(target, 0.5))
        except CommandRejected as exc:
            alone.append(exc)
        alone[-1] = (alone[-1], c)
    kinds = [type(r).__name__ for r in results]
    assert kinds == [type(r).__name__ for r, _ in alone]
    assert kinds.count("CommandRejected") == 4 and kinds.count("StraightMove") == 6
    for (c, _), result, (expected, c_alone) in zip(batch, results, alone):
        if isinstance(result, CommandRejected):
            assert str(result) == str(expected) and c.move is None
        else:
            assert result.duration == expected.duration and c.state == PoseStatus.MOVING
            assert np.array_equal(run_to_end(c, 0.5)[0], run_to_end(c_alone, 0.5)[0])


def test_new_command_while_moving_replans_from_the_pose_being_streamed():
    c = ready()
    c.command(HOME + [0.01, 0, 0, 0, 0, 0], 0.0)
    for k in range(1, 26):
        c.tick(k * 0.02)
        c.measured(c._move_lengths[min(k, len(c._move_lengths) - 1)], k * 0.02)
    where = c.start_pose(0.5)
    assert 0 < where[0] < 0.01
    move = c.command(HOME + [0, 0.005, 0, 0, 0, 0], 0.5)
    np.testing.assert_allclose(move.start, where, atol=1e-15)
    sent, _ = run_to_end(c, 0.5)
    np.testing.assert_allclose(sent[-1], HX.inverse(HOME + [0, 0.005, 0, 0, 0, 0]), atol=1e-15)


def test_a_move_starts_from_the_measured_pose_never_from_an_unexecuted_setpoint():
    """The re-enable jump: a stream the driver did not execute must not become the start of the
    next move; once the driver executes again the plan starts where the platform really is."""
    c = ready(at=HOME + [0.005, 0, 0, 0, 0, 0])
    c.command(HOME, 0.0)
    c.tick(0.02)
    assert c.driver_changed("disabled", False, "driver disabled: call its ~/enable true", False)
    assert c.state == PoseStatus.UNAVAILABLE and c.move is None and c.tick(0.04) is None
    with pytest.raises(CommandRejected, match="driver disabled"):
        c.command(HOME, 0.1)
    c.reject("driver disabled: call its ~/enable true")
    assert c.state == PoseStatus.UNAVAILABLE  # the rejection keeps the reason of the state
    assert c.driver_changed("ready", True, "", False)
    assert c.state == PoseStatus.IDLE and c.tick(0.2) is None  # nothing moves until a new command
    move = c.command(HOME, 0.3)  # the platform never left +5 mm: the plan starts there
    np.testing.assert_allclose(move.start, HOME + [0.005, 0, 0, 0, 0, 0], atol=1e-12)
    first = c.tick(0.3 + CFG.control_period)
    assert np.abs(first - HX.inverse(HOME + [0.005, 0, 0, 0, 0, 0])).max() < 1e-4  # no jump


@pytest.mark.parametrize("state, latched, expected", [
    ("inactive", False, PoseStatus.UNAVAILABLE), ("not_homed", False, PoseStatus.UNAVAILABLE),
    ("stopped", True, PoseStatus.FAULT), ("fault", True, PoseStatus.FAULT)])
def test_a_driver_that_does_not_execute_motion_abandons_the_move_and_refuses_commands(state, latched, expected):
    c = ready()
    c.command(HOME + [0.002, 0, 0, 0, 0, 0], 0.0)
    c.driver_changed(state, False, f"driver {state}", latched)
    assert c.state == expected and c.reason == f"driver {state}" and c.tick(0.1) is None
    with pytest.raises(CommandRejected):
        c.command(HOME, 0.2)


def test_no_command_before_the_first_measurement_and_the_state_says_so_beforehand():
    """A driver that executes but no measured pose yet: UNAVAILABLE with that reason (a command
    could only be refused, and a surface manager must not take it for idle); the first pose
    estimate makes it IDLE."""
    c = PoseCommander(HX, CFG)
    c.driver_changed("ready", True, "", False)
    assert c.state == PoseStatus.UNAVAILABLE and "no measured pose yet" in c.reason
    with pytest.raises(CommandRejected, match="no measured pose yet"):
        c.command(HOME, 0.0)
    c.measured(HX.inverse(HOME), 0.1)
    c.accept_estimate(HOME)
    assert c.state == PoseStatus.IDLE
    c.command(HOME, 0.2)


def test_after_a_lost_bus_the_next_move_starts_from_a_pose_measured_after_its_return():
    """The bus came back to other controllers (restarted, at home): the pose measured before the
    loss (+1 mm) is forgotten, so a recovery leaves the hexapod unavailable until a new pose is
    measured, and the next move is planned from there, not from +1 mm."""
    c = ready(at=HOME + [0.001, 0, 0, 0, 0, 0])
    c.driver_changed("fault", False, "bus link down", True, link_up=False)
    assert c.state == PoseStatus.FAULT and c.estimate is None and c.last_lengths is None
    c.driver_changed("ready", True, "", False)  # the link is back and the driver recovered
    c.recover()
    assert c.state == PoseStatus.UNAVAILABLE and "no measured pose yet" in c.reason
    with pytest.raises(CommandRejected, match="no measured pose yet"):
        c.command(HOME + [0.001, 0, 0, 0, 0, 0], 0.0)
    c.measured(HX.inverse(HOME), 0.1)
    c.accept_estimate(HOME)
    assert c.state == PoseStatus.IDLE
    move = c.command(HOME + [0.001, 0, 0, 0, 0, 0], 0.2)
    np.testing.assert_allclose(move.start, HOME, atol=1e-12)


def test_a_fault_with_the_bus_up_keeps_the_measured_pose():
    """A stall or a stop says nothing against where the axes were measured: after the recovery
    the hexapod is idle at once, and a move starts from that pose."""
    c = ready(at=HOME + [0.001, 0, 0, 0, 0, 0])
    c.driver_changed("fault", False, "fault latched (v1: stall): call ~/recover", True)
    c.driver_changed("ready", True, "", False)
    c.recover()
    assert c.state == PoseStatus.IDLE
    np.testing.assert_allclose(c.command(HOME, 0.0).start, HOME + [0.001, 0, 0, 0, 0, 0], atol=1e-12)


def test_stop_halts_the_stream_at_once():
    c = ready()
    c.command(HOME + [0.01, 0, 0, 0, 0, 0], 0.0)
    c.tick(0.2)
    c.stop(0.3)
    assert c.state == PoseStatus.STOPPED and c.tick(0.32) is None and c.tick(5.0) is None


def test_driver_silence_mid_move_faults_and_blocks_commands_until_recovered():
    c = ready()
    c.command(HOME + [0.01, 0, 0, 0, 0, 0], 0.0)
    assert c.tick(0.02) is not None
    assert c.tick(0.02 + CFG.driver_timeout + 0.01) is None
    assert c.state == PoseStatus.FAULT and "no joint_states" in c.reason
    with pytest.raises(CommandRejected, match="in fault"):
        c.command(HOME, 1.0)
    c.recover()
    assert c.state == PoseStatus.IDLE
    c.measured(HX.home_lengths, 2.0)
    c.command(HOME + [0.001, 0, 0, 0, 0, 0], 2.0)
    assert c.state == PoseStatus.MOVING


def test_silence_is_judged_up_to_what_the_driver_has_delivered():
    """A process that stalled: its timer runs before the driver's reader has handed over what
    arrived meanwhile. Silence counts only up to the driver's delivery bound."""
    c = ready()
    last = c.last_measurement
    c.command(HOME + [0.01, 0, 0, 0, 0, 0], last)
    late = last + 3 * CFG.driver_timeout
    assert c.tick(late, observed=last + 0.1) is not None and c.state == PoseStatus.MOVING
    assert c.tick(late + 0.01, observed=last + CFG.driver_timeout + 0.01) is None
    assert c.state == PoseStatus.FAULT and "no joint_states" in c.reason


def test_a_late_control_step_resumes_the_path_where_the_stream_was():
    """A control step that comes 0.5 s late (a starved process) streams the sample two control
    periods further along the path, not the one 0.5 s further: no jump the axes cannot follow."""
    c = ready()
    t0 = c.last_measurement
    c.command(HOME + [0.01, 0, 0, 0, 0, 0], t0)
    period = CFG.control_period
    before = c.tick(t0 + period)
    after = c.tick(t0 + period + 0.5)
    expected = HX.inverse(c.move.at([3 * period])[0])
    assert np.abs(after - expected).max() < 1e-9
    assert np.abs(after - before).max() <= 2 * period * CFG.max_linear_speed + 1e-9
    # and the stream then follows real time again from there
    nxt = c.tick(t0 + 2 * period + 0.5)
    assert np.abs(nxt - HX.inverse(c.move.at([4 * period])[0])).max() < 1e-9


def test_target_never_reached_faults_after_the_settle_timeout():
    c = ready()
    c.command(HOME + [0.002, 0, 0, 0, 0, 0], 0.0)
    _, now = run_to_end(c, 0.0)
    c.measured(HX.home_lengths, now)  # the platform never moved
    c.tick(now + 0.1)
    assert c.state == PoseStatus.MOVING
    c.measured(HX.home_lengths, now + CFG.settle_timeout + 0.1)
    assert c.state == PoseStatus.FAULT and "not reached" in c.reason


def test_estimate_is_warm_started_and_survives_bad_lengths():
    c = ready()
    pose = HOME + [0.003, -0.002, 0.001, 0.01, 0.0, -0.02]
    c.measured(HX.inverse(pose), 0.0)
    np.testing.assert_allclose(c.estimate_now(), pose, atol=1e-12)
    c.measured(HX.home_lengths * [1, 1, 1, 3, 0.1, 0.1], 0.1)
    assert c.estimate_now() is None
    np.testing.assert_allclose(c.estimate, pose, atol=1e-12)
    assert "pose estimate failed" in c.last_rejection


def test_rejections_in_fault_keep_the_fault_reason():
    c = ready()
    c.fault("driver fault: v1 stalled")
    for _ in range(3):
        try:
            c.command(HOME, 0.0)
        except CommandRejected as exc:
            c.reject(str(exc))
    assert c.state == PoseStatus.FAULT and c.reason == "driver fault: v1 stalled"
    assert c.last_rejection.startswith("in fault")
