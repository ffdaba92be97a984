"""Conversions between the core's arrays and standard ROS 2 messages (SI units throughout)."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped
from sensor_msgs.msg import JointState

from hexapod_msgs_py.names import ACTUATOR_NAMES

_ORDER = list(ACTUATOR_NAMES)


class MessageError(ValueError):
    """A message does not have the form the suite expects; the text says what is wrong."""


def time_to_seconds(stamp: Time) -> float:
    """builtin_interfaces/Time -> seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def seconds_to_time(seconds: float) -> Time:
    """Seconds -> builtin_interfaces/Time."""
    sec = int(np.floor(seconds))
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(sec=sec, nanosec=nanosec)


def pose_to_msg(position: Sequence[float], quaternion: Sequence[float]) -> Pose:
    """position (3,) [m] and unit quaternion (4,) (x, y, z, w) -> geometry_msgs/Pose.

    Roll-pitch-yaw to quaternion is the core's job (hexapod_ros.rotations), not the message layer's.
    """
    msg = Pose()
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in position)
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in quaternion)
    return msg


def pose_to_stamped(position: Sequence[float], quaternion: Sequence[float], frame_id: str, stamp: Time) -> PoseStamped:
    """position (3,) [m], quaternion (4,) -> geometry_msgs/PoseStamped in `frame_id` at `stamp`."""
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.pose = pose_to_msg(position, quaternion)
    return msg


def pose_msg_values(msg: Pose) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """geometry_msgs/Pose -> position (x, y, z) [m] and quaternion (x, y, z, w), unchecked, as
    Python floats: the one-pose readers (a pose command, a master's feedback) compute in floats."""
    p, o = msg.position, msg.orientation
    return (p.x, p.y, p.z), (o.x, o.y, o.z, o.w)


def lengths_to_joint_state(lengths: Sequence[float], stamp: Time, frame_id: str = "",
                           velocities: Sequence[float] | None = None) -> JointState:
    """(6,) actuator lengths [m] -> sensor_msgs/JointState with the suite's actuator names."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.name = list(ACTUATOR_NAMES)
    msg.position = [float(v) for v in lengths]
    if velocities is not None:
        msg.velocity = [float(v) for v in velocities]
    return msg


def joint_state_to_lengths(msg: JointState) -> np.ndarray:
    """sensor_msgs/JointState -> (6,) lengths [m] in ACTUATOR_NAMES order.

    The names may come in any order but must be exactly the six actuators, once each, with one
    position per name; anything else raises MessageError naming the problem.
    """
    names = list(msg.name)
    positions = list(msg.position)
    if names == _ORDER and len(positions) == 6:  # the suite's own order: the common case, checked first
        return np.array(positions, dtype=float)
    if len(names) != len(positions):
        raise MessageError(f"JointState has {len(names)} names but {len(positions)} positions")
    if len(set(names)) != len(names):
        raise MessageError(f"JointState repeats a name: {names}")
    unknown = sorted(set(names) - set(ACTUATOR_NAMES))
    missing = [n for n in ACTUATOR_NAMES if n not in names]
    if unknown or missing:
        parts = []
        if unknown:
            parts.append(f"unknown name(s) {unknown}")
        if missing:
            parts.append(f"missing {missing}")
        raise MessageError(f"JointState names must be {list(ACTUATOR_NAMES)}: " + ", ".join(parts))
    index = {n: i for i, n in enumerate(names)}
    return np.array([positions[index[n]] for n in ACTUATOR_NAMES], dtype=float)


def pose_array_msg_arrays(msg) -> tuple[np.ndarray, np.ndarray]:
    """geometry_msgs/PoseArray -> positions (N,3) [m] and quaternions (N,4) (x, y, z, w), unchecked."""
    n = len(msg.poses)
    positions, quaternions = np.zeros((n, 3)), np.zeros((n, 4))
    for i, pose in enumerate(msg.poses):
        positions[i], quaternions[i] = pose_msg_values(pose)
    return positions, quaternions
