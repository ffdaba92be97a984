"""Hexapod markers node: one hexapod as visualization_msgs markers for RViz and Foxglove.

Thin over `hexapod_ros.visual.hexapod_view`. Topics (relative to the namespace, default `/hexapod`;
a surface master is `/surface/mNNN`):
  sub  joint_states  sensor_msgs/JointState       measured actuator lengths [m]
  sub  pose          geometry_msgs/PoseStamped    estimated platform pose
  sub  target        geometry_msgs/PoseStamped    the accepted target (transient local); no ghost without it
  pub  markers       visualization_msgs/MarkerArray  latched (MARKERS_QOS), in the base frame: base, the six
                     actuators coloured by stroke used, the arms' swing against the swivel limit, the
                     spherical joints, the platform at its measured pose, a ghost at the target;
                     only what changed, with a key frame first and regularly
Parameters: rate [Hz], hexapod_config, keyframe_period [s].
"""
from __future__ import annotations

import sys
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from hexapod_msgs_py.conversions import MessageError, joint_state_to_lengths, pose_msg_values
from hexapod_msgs_py.names import DEFAULT_HEXAPOD_NAMESPACE, Topics
from hexapod_msgs_py.qos import MARKERS_QOS, STATE_QOS, STATUS_QOS
from hexapod_ros.kinematics import Hexapod
from hexapod_ros.motion.pose_commander import CommandRejected, target_from_message
from hexapod_ros.nodes.surface_markers_node import add_matched_keyframes, marker_array, prune_cache
from hexapod_ros.rotations import pose_from_quaternion
from hexapod_ros.visual.hexapod_view import HexapodMarkerBuilder
from hexapod_ros.visual.markers import MarkerStream


def _ro(text: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=True)


class HexapodMarkersNode(Node):
    """See the module doc."""

    def __init__(self, node_name: str = "hexapod_markers", namespace: str = DEFAULT_HEXAPOD_NAMESPACE, **kwargs):
        super().__init__(node_name, namespace=namespace, **kwargs)
        rate = float(self.declare_parameter("rate", 5.0, _ro("[Hz] at most this many marker publications per second")).value)
        hexapod_path = self.declare_parameter("hexapod_config", "", _ro("hexapod YAML ('' = packaged default)")).value
        keyframe = float(self.declare_parameter("keyframe_period", 60.0, _ro("[s] between full snapshots at most")).value)
        if not rate > 0:
            raise ValueError(f"rate must be > 0 Hz, got {rate}")
        self.hexapod = Hexapod.from_config(hexapod_path or None)
        self.builder = HexapodMarkerBuilder(self.hexapod)
        self.stream = MarkerStream(self.builder.frame_id, history_depth=MARKERS_QOS.depth, keyframe_period=keyframe)
        self._pub = add_matched_keyframes(self, MarkerArray, Topics.MARKERS, MARKERS_QOS, self.stream)
        self.create_subscription(JointState, Topics.JOINT_STATES, self._on_joints, STATE_QOS)
        self.create_subscription(PoseStamped, Topics.POSE, self._on_pose, STATE_QOS)
        self.create_subscription(PoseStamped, Topics.TARGET, self._on_target, STATUS_QOS)
        self.create_timer(1.0 / rate, self._on_timer)
        self.lengths = self.pose = self.target = None
        self._cache: dict = {}
        self.published = 0
        self._warned = ""

    def _warn_once(self, text: str) -> None:
        if text != self._warned:
            self._warned = text
            self.get_logger().warning(text)

    def _on_joints(self, msg: JointState) -> None:
        try:
            q = joint_state_to_lengths(msg)
        except MessageError as exc:
            self._warn_once(f"joint_states ignored: {exc}")
            return
        if np.isfinite(q).all():
            self.lengths = q

    def _on_pose(self, msg: PoseStamped) -> None:
        self.pose = pose_from_quaternion(*pose_msg_values(msg.pose))

    def _on_target(self, msg: PoseStamped) -> None:
        position, quaternion = pose_msg_values(msg.pose)
        try:  # base or home frame, as a pose command: the pose-command core's own reading
            self.target = target_from_message(self.hexapod, position, quaternion, msg.header.frame_id, 0.01)
        except CommandRejected as exc:
            self.target = None
            self._warn_once(f"target ignored: {exc}")

    def _on_timer(self) -> None:
        items = self.stream.update(self.builder.specs(self.lengths, self.pose, self.target), time.monotonic())
        if items:
            self._pub.publish(marker_array(items, self.get_clock().now().to_msg(), self._cache))
            prune_cache(self._cache, self.stream)
            self.published += 1


def main(args: list[str] | None = None) -> int:
    from hexapod_ros.nodes.spinning import spin_node

    return spin_node(HexapodMarkersNode, args)


if __name__ == "__main__":
    sys.exit(main())
