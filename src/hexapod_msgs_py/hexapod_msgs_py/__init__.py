"""Message conventions of the hexapod_ros suite.

`names` (topic, actuator and frame names) is pure Python and safe to import anywhere, the core
included. `qos` and `conversions` import rclpy and the message packages: import them only from
nodes and tools that run with ROS.
"""
from hexapod_msgs_py.names import ACTUATOR_NAMES, Topics  # noqa: F401
