"""The one-hexapod bringup end to end: real rclpy over DDS (loopback), the driver on python-can's
slcan interface, the simulated steppers in their own process on a pseudo-terminal."""
from __future__ import annotations

import math
import os
import queue
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from conftest import REPO_ROOT, Processes, wait_for
from hexapod_ros.sim.server import send_control

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# mechanism.md's defaults, computed here independently of the package
PHI = math.radians(90) + np.arange(3) * 2 * math.pi / 3
B = 0.2 * np.stack([np.cos(PHI), np.sin(PHI), np.zeros(3)], axis=1)
P = B + 0.15 * np.stack([np.cos(PHI + math.pi / 2), np.sin(PHI + math.pi / 2), np.zeros(3)], axis=1)
Q0 = np.array([0.25] * 3 + [0.15] * 3)
STEP = 2e-6


def expected_steps(pose_in_base) -> list[int]:
    pose = np.asarray(pose_in_base, dtype=float)
    s = pose[:3] + P @ Rotation.from_euler("xyz", pose[3:]).as_matrix().T
    q = np.concatenate([s[:, 2], np.hypot(s[:, 0] - B[:, 0], s[:, 1] - B[:, 1])])
    return [int(round(v)) for v in (q - Q0) / STEP]


class Bringup:
    """`hexapod-ros bringup --sim` as a subprocess, with what its ready banner says."""

    def __init__(self, processes: Processes, *extra: str):
        self.proc = processes.hexapod_ros("bringup", "--sim", "--no-record", *extra)
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        threading.Thread(target=self._pump, args=(self.proc.stdout,), daemon=True).start()
        threading.Thread(target=self._pump, args=(self.proc.stderr,), daemon=True).start()
        banner = self.wait_line(r"simulator: pid (\d+), channel (\S+), control (\S+)", 60)
        self.sim_pid = int(banner.group(1))
        self.channel = banner.group(2)
        self.control = banner.group(3)
        self.wait_line(r"Ctrl-C stops everything", 10)

    def _pump(self, stream) -> None:
        for line in stream:
            self.output.append(line)
            self.lines.put(line)

    def wait_line(self, pattern: str, timeout: float):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            match = re.search(pattern, line)
            if match:
                return match
        raise AssertionError(f"no line matching {pattern!r}; output:\n{''.join(self.output)[-4000:]}")

    def sim_state(self) -> dict:
        import json
        reply = send_control(self.control, "state hexapod=1")
        assert reply.startswith("ok "), reply
        return json.loads(reply[3:])

    def steps(self) -> list[int]:
        axes = self.sim_state()["axes"]
        return [axes[n]["steps"] for n in ("v1", "v2", "v3", "h1", "h2", "h3")]

    def moves_started(self) -> int:
        return sum(a["moves_started"] for a in self.sim_state()["axes"].values())

    def kill_simulator(self) -> None:
        try:
            os.kill(self.sim_pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


class Operator:
    """The user's side: a real rclpy node publishing pose_cmd and watching status and pose."""

    def __init__(self, context):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PoseStamped

        from hexapod_msgs_py.qos import COMMAND_QOS, STATE_QOS, STATUS_QOS

        self.rclpy = rclpy
        self.node = rclpy.create_node("operator", context=context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.pub = self.node.create_publisher(PoseStamped, "/hexapod/pose_cmd", COMMAND_QOS)
        self.statuses: list = []
        self.poses: list = []
        self.node.create_subscription(DiagnosticStatus, "/hexapod/status", self.statuses.append, STATUS_QOS)
        self.node.create_subscription(PoseStamped, "/hexapod/pose", self.poses.append, STATE_QOS)
        assert self.until(lambda: self.pub.get_subscription_count() > 0 and self.statuses, 30)

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.05)

    def until(self, predicate, timeout: float) -> bool:
        return wait_for(predicate, timeout, spin=self.spin)

    def pause(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin()

    def publish(self, position, rpy=(0.0, 0.0, 0.0), frame="hexapod_home", quaternion=None) -> int:
        from geometry_msgs.msg import PoseStamped

        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position)
        q = quaternion if quaternion is not None else Rotation.from_euler("xyz", rpy).as_quat()
        msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = (float(v) for v in q)
        mark = len(self.statuses)
        self.pub.publish(msg)
        return mark

    def state(self) -> str:
        return self.statuses[-1].message.split(":")[0] if self.statuses else ""

    def reason(self) -> str:
        values = {kv.key: kv.value for kv in self.statuses[-1].values}
        return values.get("reason", "")

    def seen_since(self, mark: int, state: str) -> bool:
        return any(s.message.split(":")[0] == state for s in self.statuses[mark:])

    def call(self, service: str, timeout: float = 10.0):
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, service)
        try:
            assert self.until(client.service_is_ready, timeout), f"{service} not available"
            future = client.call_async(Trigger.Request())
            assert self.until(future.done, timeout), f"{service} did not answer"
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture(scope="module")
def ros_context():
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


@pytest.fixture(scope="module")
def running(ros_context):
    processes = Processes()
    try:
        bringup = Bringup(processes)
        operator = Operator(ros_context)
        try:
            yield bringup, operator
        finally:
            operator.close()
    finally:
        processes.stop_all()


HOME = np.array([0, 0, 0.25, 0, 0, 0])


def move_and_wait(operator, position, rpy=(0, 0, 0), timeout=30.0):
    mark = operator.publish(position, rpy)
    assert operator.until(lambda: operator.seen_since(mark, "moving"), 10), operator.reason()
    assert operator.until(lambda: operator.seen_since(mark, "idle") and operator.state() == "idle", timeout), \
        f"state {operator.state()}: {operator.reason()}"


def test_a_published_pose_ends_at_the_inverse_kinematics_step_counts(running):
    bringup, operator = running
    offset = np.array([0.005, -0.003, 0.002, 0.0, 0.0, math.radians(0.5)])
    move_and_wait(operator, offset[:3], offset[3:])
    assert bringup.steps() == expected_steps(HOME + offset)  # no step off
    # the estimated pose agrees with the command to within what one step allows
    operator.pause(0.3)
    last = operator.poses[-1]
    assert last.header.frame_id == "hexapod_base"
    pos = np.array([last.pose.position.x, last.pose.position.y, last.pose.position.z])
    np.testing.assert_allclose(pos, (HOME + offset)[:3], atol=2 * STEP)
    q = last.pose.orientation
    rpy = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_euler("xyz")
    np.testing.assert_allclose(rpy, offset[3:], atol=2 * STEP / 0.25)


def test_bad_commands_are_rejected_with_their_reason_and_nothing_moves(running):
    bringup, operator = running
    move_and_wait(operator, [0.0, 0.0, 0.0])
    before, moves = bringup.steps(), bringup.moves_started()
    a = [0.02164776, 0.02117083, -0.01633163, -0.01995618, 0.00313716, -0.05740025]
    cases = [
        (dict(position=[float("nan"), 0, 0]), "non-finite position"),
        (dict(position=[0, 0, 0], quaternion=[0, 0, 0, 0.5]), "quaternion norm 0.5 is far from 1"),
        (dict(position=[0, 0, 0], frame="map"), "frame_id 'map' is neither"),
        (dict(position=[0, 0, 0.030]), "v1 vertical_stroke"),
    ]
    for kwargs, needle in cases:
        mark = operator.publish(**kwargs)
        assert operator.until(lambda: operator.seen_since(mark, "rejected") and needle in operator.reason(), 10), \
            (needle, operator.state(), operator.reason())
    operator.pause(0.5)
    assert bringup.steps() == before and bringup.moves_started() == moves
    # a path that leaves the workspace on the way: go to one end first, then ask for the other
    move_and_wait(operator, a[:3], a[3:])
    at_a, moves = bringup.steps(), bringup.moves_started()
    b = [0.02789598, -0.01187049, -0.00694972, -0.09268518, 0.04160278, -0.00283461]
    mark = operator.publish(b[:3], b[3:])
    assert operator.until(lambda: operator.seen_since(mark, "rejected") and "path leaves the workspace" in operator.reason(), 10)
    operator.pause(0.5)
    assert bringup.steps() == at_a and bringup.moves_started() == moves


def test_stop_during_a_move_halts_it(running):
    bringup, operator = running
    move_and_wait(operator, [0.0, 0.0, 0.0])
    mark = operator.publish([0.0, 0.0, 0.020])  # 20 mm at 5 mm/s: four seconds
    assert operator.until(lambda: operator.seen_since(mark, "moving"), 10)
    operator.pause(1.0)
    result = operator.call("/hexapod/pose_command/stop")
    assert result.success
    operator.pause(0.6)
    halted = bringup.steps()
    operator.pause(1.0)
    assert bringup.steps() == halted
    target = expected_steps(HOME + [0, 0, 0.020, 0, 0, 0])
    assert 0 < halted[0] < target[0]
    assert operator.state() == "stopped"


def test_a_new_command_while_moving_replans_and_ends_on_it(running):
    bringup, operator = running
    move_and_wait(operator, [0.0, 0.0, 0.0])
    mark = operator.publish([0.015, 0.0, 0.0])
    assert operator.until(lambda: operator.seen_since(mark, "moving"), 10)
    operator.pause(0.8)
    middle = bringup.steps()
    assert middle != expected_steps(HOME)
    move_and_wait(operator, [0.0, 0.008, 0.004])
    assert bringup.steps() == expected_steps(HOME + [0.0, 0.008, 0.004, 0, 0, 0])


def test_the_readme_ros2_topic_pub_line_moves_the_hexapod(running):
    """The README's exact `ros2 topic pub` line: its YAML, published as ros2 topic pub would."""
    bringup, operator = running
    move_and_wait(operator, [0.0, 0.0, 0.0])
    readme = (REPO_ROOT / "README.md").read_text()
    match = re.search(r'ros2 topic pub --once /hexapod/pose_cmd geometry_msgs/msg/PoseStamped "(\{.*\})"', readme)
    assert match, "the README shows no ros2 topic pub line for /hexapod/pose_cmd"
    fields = yaml.safe_load(match.group(1))
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy

    msg = PoseStamped()
    msg.header.frame_id = fields["header"]["frame_id"]
    for part in ("position", "orientation"):
        for key, value in fields["pose"][part].items():
            setattr(getattr(msg.pose, part), key, float(value))
    # ros2 topic pub's default QoS: reliable, volatile, keep last
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    pub = operator.node.create_publisher(PoseStamped, "/hexapod/pose_cmd", qos)
    try:
        assert operator.until(lambda: pub.get_subscription_count() > 0, 10)
        mark = len(operator.statuses)
        pub.publish(msg)
        assert operator.until(lambda: operator.seen_since(mark, "idle") and operator.state() == "idle"
                              and operator.seen_since(mark, "moving"), 30), operator.reason()
    finally:
        operator.node.destroy_publisher(pub)
    p = fields["pose"]["position"]
    assert fields["header"]["frame_id"] == "hexapod_home"
    assert bringup.steps() == expected_steps(HOME + [p["x"], p["y"], p["z"], 0, 0, 0])


def test_simulator_death_mid_move_faults_and_nothing_moves_until_recovered(processes, rclpy_context):
    bringup = Bringup(processes)
    operator = Operator(rclpy_context)
    try:
        link = bringup.channel
        workdir = Path(bringup.control).parent
        mark = operator.publish([0.0, 0.0, 0.015])
        assert operator.until(lambda: operator.seen_since(mark, "moving"), 10)
        operator.pause(0.7)
        bringup.kill_simulator()
        assert operator.until(lambda: operator.state() == "fault", 10), operator.state()
        # the simulator comes back on the same link
        processes.hexapod_ros("sim-driver", "--hexapod-ids", "1", "--link", link,
                              "--channel-file", str(workdir / "channel2"), "--control", str(workdir / "control2.sock"))
        assert wait_for(lambda: (workdir / "control2.sock").exists(), 20)
        control = str(workdir / "control2.sock")

        def sim_moves():
            import json
            state = json.loads(send_control(control, "state hexapod=1")[3:])
            return sum(a["moves_started"] for a in state["axes"].values()), [a["steps"] for a in state["axes"].values()]

        operator.pause(2.0)  # time for the driver to reconnect
        mark = operator.publish([0.0, 0.0, 0.005])
        # refused: still in fault, and the reason says so
        assert operator.until(lambda: "in fault" in operator.reason(), 10), operator.reason()
        assert operator.state() == "fault"
        operator.pause(1.0)
        assert sim_moves() == (0, [0] * 6)  # nothing moved behind the user's back
        result = operator.call("/hexapod/pose_command/recover")
        assert result.success, result.message
        assert operator.until(lambda: operator.state() == "idle", 10), (operator.state(), operator.reason())
        move_and_wait(operator, [0.0, 0.0, 0.004])
        moves, steps = sim_moves()
        assert moves > 0
    finally:
        operator.close()


def test_the_bringup_records_a_one_shot_pose_command(processes, tmp_path):
    """Recording is on by default; a pose_cmd from a publisher that lives for one message (as
    `ros2 topic pub --once` or pub-pose) is in the bag, with its values, beside the motion."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / "bag"
    proc = processes.hexapod_ros("bringup", "--sim", "--record-dir", str(bag))
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    assert wait_for(lambda: any("Ctrl-C stops everything" in line for line in lines), 60), "".join(lines)
    pub = processes.hexapod_ros("pub-pose", "0.002", "0", "0.001", "--frame", "hexapod_home")
    assert pub.wait(60) == 0
    time.sleep(3.0)  # the move (2 mm) and its joint states
    processes.stop(proc)
    assert proc.returncode == 0
    poses, joint_states = [], 0
    for path in sorted(bag.glob("*.mcap")):
        with open(path, "rb") as stream:
            for _, channel, _, msg in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                if channel.topic == "/hexapod/pose_cmd":
                    poses.append(msg)
                elif channel.topic == "/hexapod/joint_states":
                    joint_states += 1
    assert len(poses) == 1
    assert poses[0].header.frame_id == "hexapod_home"
    assert (poses[0].pose.position.x, poses[0].pose.position.z) == (0.002, 0.001)
    assert joint_states > 10
