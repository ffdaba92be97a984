# hexapod_ros on the official ROS 2 Jazzy image: the workspace built with colcon, then the
# simulated one-hexapod bringup. Every RUN step below is a command that CI also runs on the
# development machines (scripts/setup via scripts/test, scripts/colcon_build via
# tests/test_colcon_install.py); only `docker build` itself has not run here (no Docker engine).
#
#   docker build -f docker/Dockerfile -t hexapod_ros .
#   docker run --rm -it --network host --ipc host hexapod_ros
FROM ros:jazzy

SHELL ["/bin/bash", "-c"]
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-venv python3-pip python3-colcon-common-extensions \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/hexapod_ros
COPY . /opt/hexapod_ros

# With /opt/ros/jazzy sourced, scripts/env.sh makes a venv that sees the system rclpy and installs
# only the non-ROS Python dependencies (requirements.txt) into it.
RUN source /opt/ros/jazzy/setup.bash && bash scripts/setup
RUN source /opt/ros/jazzy/setup.bash && source .venv/bin/activate && bash scripts/colcon_build /opt/hexapod_ros/colcon_ws

ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["hexapod-ros", "bringup", "--sim"]
