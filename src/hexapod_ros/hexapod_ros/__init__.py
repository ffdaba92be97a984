"""hexapod_ros: the 3-CPS/RPPS hexapod and its active surface, for ROS 2 Jazzy.

The core modules (kinematics, geometry, rotations, steps, limits, protocol, surface, bag format)
never import rclpy; the nodes under `hexapod_ros.nodes` do.
"""
__version__ = "0.1.0"
