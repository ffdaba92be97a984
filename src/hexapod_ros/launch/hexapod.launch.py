"""One hexapod on a real Jazzy install: driver (lifecycle, brought to active) + pose-command node.

    ros2 launch hexapod_ros hexapod.launch.py [namespace:=/hexapod] [driver_config:=...] [hexapod_config:=...]

For the simulated steppers, start `hexapod-ros sim-driver --link /tmp/hexapod-sim` first and
point the driver's slcan channel at /tmp/hexapod-sim (config/driver.yaml), or use
`hexapod-ros bringup --sim`, which does all of this in one process.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition


def generate_launch_description():
    namespace = LaunchConfiguration("namespace")
    hexapod_config = LaunchConfiguration("hexapod_config")
    driver_config = LaunchConfiguration("driver_config")
    pose_command_config = LaunchConfiguration("pose_command_config")
    driver = LifecycleNode(
        package="hexapod_ros", executable="driver_node", name="driver", namespace=namespace,
        parameters=[{"config_file": driver_config, "hexapod_config": hexapod_config}], output="screen",
    )
    pose_command = Node(
        package="hexapod_ros", executable="pose_command_node", name="pose_command", namespace=namespace,
        parameters=[{"hexapod_config": hexapod_config, "pose_command_config": pose_command_config}],
        output="screen",
    )
    configure = EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(driver),
                                            transition_id=Transition.TRANSITION_CONFIGURE))
    activate_when_inactive = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=driver, goal_state="inactive",
        entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(driver),
                                              transition_id=Transition.TRANSITION_ACTIVATE))],
    ))
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="/hexapod"),
        DeclareLaunchArgument("hexapod_config", default_value="", description="'' = packaged default"),
        DeclareLaunchArgument("driver_config", default_value="", description="'' = packaged default"),
        DeclareLaunchArgument("pose_command_config", default_value="", description="'' = packaged default"),
        driver, pose_command, activate_when_inactive, configure,
    ])
