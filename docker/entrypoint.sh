#!/usr/bin/env bash
# Source Jazzy, the project's venv and the colcon install space, then run the command.
set -e
source /opt/ros/jazzy/setup.bash
source /opt/hexapod_ros/.venv/bin/activate
source /opt/hexapod_ros/colcon_ws/install/setup.bash
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
exec "$@"
