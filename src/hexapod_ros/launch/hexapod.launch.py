"""One hexapod on a real Jazzy install: driver (a lifecycle node that brings itself to active) +
pose-command node.

    ros2 launch hexapod_ros hexapod.launch.py [namespace:=/hexapod] [driver_config:=...] [hexapod_config:=...]

For the simulated steppers, start `hexapod-ros sim-driver --link /tmp/hexapod-sim` first and
point the driver's slcan channel at /tmp/hexapod-sim (config/driver.yaml), or use
`hexapod-ros bringup --sim`, which does all of this in one process.

The driver stays a managed lifecycle node (`ros2 lifecycle get/set /hexapod/driver` work as
always); its `autostart` parameter makes it configure and activate itself. The launch file's own
lifecycle events (launch_ros `LifecycleNode` + `ChangeState`) would do the same from the launch
process, but they start an rclpy node and executor inside `ros2 launch`, and that process then
aborted now and then on its own shutdown ("terminate called without an active exception", 3 of
10 SIGTERM stops on a loaded machine) although both nodes had exited cleanly. Without them the
launch process holds no ROS entity.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    namespace = LaunchConfiguration("namespace")
    hexapod_config = LaunchConfiguration("hexapod_config")
    driver_config = LaunchConfiguration("driver_config")
    pose_command_config = LaunchConfiguration("pose_command_config")
    driver = Node(
        package="hexapod_ros", executable="driver_node", name="driver", namespace=namespace,
        parameters=[{"config_file": driver_config, "hexapod_config": hexapod_config, "autostart": True}],
        output="screen",
    )
    pose_command = Node(
        package="hexapod_ros", executable="pose_command_node", name="pose_command", namespace=namespace,
        parameters=[{"hexapod_config": hexapod_config, "pose_command_config": pose_command_config}],
        output="screen",
    )
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="/hexapod"),
        DeclareLaunchArgument("hexapod_config", default_value="", description="'' = packaged default"),
        DeclareLaunchArgument("driver_config", default_value="", description="'' = packaged default"),
        DeclareLaunchArgument("pose_command_config", default_value="", description="'' = packaged default"),
        driver, pose_command,
    ])
