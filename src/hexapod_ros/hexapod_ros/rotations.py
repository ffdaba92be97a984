"""Rotations, vectorised: fixed-axis roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll), REP 103)
and unit quaternions (x, y, z, w, the ROS order). Angles in radians; arrays (..., 3) / (..., 4)."""
from __future__ import annotations

import math

import numpy as np


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw [rad] -> (..., 3, 3) rotation matrices."""
    rpy = np.asarray(rpy, dtype=float)
    c = np.cos(rpy)
    s = np.sin(rpy)
    cr, cp, cy = c[..., 0], c[..., 1], c[..., 2]
    sr, sp, sy = s[..., 0], s[..., 1], s[..., 2]
    out = np.empty(rpy.shape[:-1] + (3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def matrix_to_rpy(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 3) roll, pitch, yaw [rad], pitch in [-pi/2, pi/2]."""
    m = np.asarray(matrix, dtype=float)
    roll = np.arctan2(m[..., 2, 1], m[..., 2, 2])
    pitch = np.arctan2(-m[..., 2, 0], np.hypot(m[..., 2, 1], m[..., 2, 2]))
    yaw = np.arctan2(m[..., 1, 0], m[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def rpy_to_quaternion(rpy: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw [rad] -> (..., 4) unit quaternions (x, y, z, w)."""
    half = 0.5 * np.asarray(rpy, dtype=float)
    c = np.cos(half)
    s = np.sin(half)
    cr, cp, cy = c[..., 0], c[..., 1], c[..., 2]
    sr, sp, sy = s[..., 0], s[..., 1], s[..., 2]
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w), normalised here -> (..., 3, 3) rotation matrices."""
    q = np.asarray(quaternion, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quaternion_to_rpy(quaternion: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w) -> (..., 3) roll, pitch, yaw [rad]."""
    return matrix_to_rpy(quaternion_to_matrix(quaternion))


def unit_quaternion_to_rpy(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """One unit quaternion -> (roll, pitch, yaw) [rad], in Python floats: the matrix entries and
    arctangents of `quaternion_to_rpy` (tested equal), without its ~25 array operations. It is on
    the pose_cmd -> first step frame path, where an array call costs microseconds each, several
    times more when the path runs cold a few times a second (`benchmarks/bench_pose_path.py`)."""
    m21, m22 = 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    return (math.atan2(m21, m22), math.atan2(-2 * (x * z - y * w), math.hypot(m21, m22)),
            math.atan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z)))


def pose_values(position, quaternion) -> tuple[tuple[float, float, float], tuple[float, float, float, float], float]:
    """position (3,) and a quaternion (x, y, z, w) -> their values as Python floats and the
    quaternion's norm, or ValueError naming the part that is not finite. The first step of every
    reading of a ROS pose (a command, a feedback pose): Python floats, because it runs per message
    on paths where a dozen small numpy calls cost more than the arithmetic."""
    px, py, pz = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion)
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        raise ValueError(f"non-finite position {[px, py, pz]}")
    if not (math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz) and math.isfinite(qw)):
        raise ValueError(f"non-finite orientation quaternion {[qx, qy, qz, qw]}")
    return (px, py, pz), (qx, qy, qz, qw), math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)


def rpy_of(quaternion: tuple[float, float, float, float], norm: float) -> tuple[float, float, float]:
    """A quaternion (x, y, z, w) of norm `norm` (> 0) -> roll, pitch, yaw [rad] of its rotation."""
    qx, qy, qz, qw = quaternion
    return unit_quaternion_to_rpy(qx / norm, qy / norm, qz / norm, qw / norm)


def pose_from_quaternion(position, quaternion) -> np.ndarray | None:
    """position (3,) [m] and a quaternion (x, y, z, w) of any norm -> (6,) pose [m, rad] (roll,
    pitch, yaw after normalising), or None when a value is not finite or the norm is under 0.5
    (not a rotation). Feedback readers use it (a master's pose and target in the surface manager,
    162 of each at the status rate, and the markers); a command is checked more strictly by the
    pose commander, from the same `pose_values`."""
    try:
        p, q, norm = pose_values(position, quaternion)
    except ValueError:
        return None
    if norm < 0.5:
        return None
    return np.array([*p, *rpy_of(q, norm)])
