"""Shared helpers of the studies: the paper's pose box and random poses in it."""
from __future__ import annotations

import math

import numpy as np

from hexapod_msgs_py.names import ACTUATOR_NAMES, POSE_AXES
from hexapod_ros.analysis.settings import InverseSettings
from hexapod_ros.kinematics import Hexapod

__all__ = ["ACTUATOR_NAMES", "POSE_AXES", "pose_box", "random_poses"]


def pose_box(settings: InverseSettings) -> np.ndarray:
    """(6,2) [low, high] offsets from home of the paper's ranges (section 3.4.1) [m, rad]."""
    rot = [math.radians(v) for v in settings.rotation_deg]
    return np.array([settings.translation_xy, settings.translation_xy, settings.translation_z, rot, rot, rot])


def random_poses(hexapod: Hexapod, box: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count,6) poses, every coordinate uniform in its box range about home at once [m, rad]."""
    return hexapod.home_pose + rng.uniform(box[:, 0], box[:, 1], size=(count, 6))
