"""Helpers of the bringup tests: the bringup as a subprocess and the operator's rclpy node.
Not a test module (no test_ prefix): test_bringup.py and test_bringup_isolated.py share it."""

from __future__ import annotations

import math
import os
import queue
import re
import signal
import threading
import time

import numpy as np
from helpers import Processes, wait_for
from scipy.spatial.transform import Rotation

from hexapod_ros.sim.server import send_control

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
        from sensor_msgs.msg import JointState

        self.rounds = 0  # joint_states received: one per status round of the controllers
        self.driver_statuses: list = []
        self.node.create_subscription(JointState, "/hexapod/joint_states", self._count_round, STATE_QOS)
        self.node.create_subscription(DiagnosticStatus, "/hexapod/driver_status", self.driver_statuses.append,
                                      STATUS_QOS)
        assert self.until(lambda: self.pub.get_subscription_count() > 0 and self.statuses, 30)

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.05)

    def until(self, predicate, timeout: float) -> bool:
        return wait_for(predicate, timeout, spin=self.spin)

    def _count_round(self, msg) -> None:
        self.rounds += 1

    def wait_rounds(self, n: int, timeout: float = 30.0) -> None:
        """Let the system run for `n` more status rounds of the controllers (joint_states): what
        "later" means for an assertion that something did not happen, however loaded the machine."""
        target = self.rounds + n
        assert self.until(lambda: self.rounds >= target, timeout), f"only {self.rounds} of {target} status rounds"

    def driver_state(self) -> str:
        if not self.driver_statuses:
            return ""
        return {kv.key: kv.value for kv in self.driver_statuses[-1].values}.get("state", "")

    def set_enabled(self, on: bool, timeout: float = 10.0):
        from std_srvs.srv import SetBool

        client = self.node.create_client(SetBool, "/hexapod/driver/enable")
        try:
            assert self.until(client.service_is_ready, timeout), "/hexapod/driver/enable not available"
            future = client.call_async(SetBool.Request(data=on))
            assert self.until(future.done, timeout), "enable did not answer"
            return future.result()
        finally:
            self.node.destroy_client(client)

    def lifecycle(self, transition: int, timeout: float = 10.0) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        client = self.node.create_client(ChangeState, "/hexapod/driver/change_state")
        try:
            assert self.until(client.service_is_ready, timeout), "/hexapod/driver/change_state not available"
            future = client.call_async(ChangeState.Request(transition=Transition(id=transition)))
            assert self.until(future.done, timeout), "change_state did not answer"
            return future.result().success
        finally:
            self.node.destroy_client(client)

    def publish(self, position, rpy=(0.0, 0.0, 0.0), frame="hexapod_home", quaternion=None) -> int:
        from geometry_msgs.msg import PoseStamped

        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position)
        q = quaternion if quaternion is not None else Rotation.from_euler("xyz", rpy).as_quat()
        msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = (float(v) for v in q)
        # volatile: published before discovery matched the pose-command node, it would reach nobody
        assert self.until(lambda: self.pub.get_subscription_count() > 0, 60), "no pose_cmd subscriber"
        mark = len(self.statuses)
        self.pub.publish(msg)
        return mark

    def state(self) -> str:
        return self.statuses[-1].message.split(":")[0] if self.statuses else ""

    def reason(self) -> str:
        values = {kv.key: kv.value for kv in self.statuses[-1].values}
        return values.get("reason", "")

    def last_rejection(self) -> str:
        values = {kv.key: kv.value for kv in self.statuses[-1].values}
        return values.get("last_rejection", "")

    def driver_value(self, key: str) -> str:
        if not self.driver_statuses:
            return ""
        return {kv.key: kv.value for kv in self.driver_statuses[-1].values}.get(key, "")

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


HOME = np.array([0, 0, 0.25, 0, 0, 0])


def move_and_wait(operator, position, rpy=(0, 0, 0), timeout=30.0):
    mark = operator.publish(position, rpy)
    assert operator.until(lambda: operator.seen_since(mark, "moving"), 10), operator.reason()
    assert operator.until(lambda: operator.seen_since(mark, "idle") and operator.state() == "idle", timeout), \
        f"state {operator.state()}: {operator.reason()}"


def publish_readme_pose(operator, timeout: float = 30.0) -> list[float]:
    """Publish the README's exact `ros2 topic pub --once /hexapod/pose_cmd` line as ros2 topic
    pub would (its YAML, its default QoS), wait until the move ran to idle, and return the
    commanded offset from home [x, y, z] (the line's frame is hexapod_home)."""
    import re

    import yaml
    from geometry_msgs.msg import PoseStamped
    from helpers import REPO_ROOT
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    readme = (REPO_ROOT / "README.md").read_text()
    # the line's options (-w N, --keep-alive S) are ros2 topic pub's business: the message is the test's
    match = re.search(r'^ros2 topic pub --once /hexapod/pose_cmd (?:(?:-w \d+|--keep-alive [\d.]+) )*'
                      r'geometry_msgs/msg/PoseStamped "(\{.*\})"$', readme, re.M)
    assert match, "the README shows no ros2 topic pub line for /hexapod/pose_cmd"
    fields = yaml.safe_load(match.group(1))
    assert fields["header"]["frame_id"] == "hexapod_home"
    msg = PoseStamped()
    msg.header.frame_id = fields["header"]["frame_id"]
    for part in ("position", "orientation"):
        for key, value in fields["pose"][part].items():
            setattr(getattr(msg.pose, part), key, float(value))
    # ros2 topic pub's default QoS: reliable, volatile, keep last
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    pub = operator.node.create_publisher(PoseStamped, "/hexapod/pose_cmd", qos)
    try:
        assert operator.until(lambda: pub.get_subscription_count() > 0, 20)
        assert operator.until(lambda: operator.state() == "idle", 30), operator.reason()
        mark = len(operator.statuses)
        pub.publish(msg)
        assert operator.until(lambda: operator.seen_since(mark, "idle") and operator.state() == "idle"
                              and operator.seen_since(mark, "moving"), timeout), operator.reason()
    finally:
        operator.node.destroy_publisher(pub)
    p = fields["pose"]["position"]
    return [p["x"], p["y"], p["z"]]
