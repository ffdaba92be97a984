# The simulated hexapod and a recorder beside it. Host network and IPC so that Fast DDS's
# loopback and shared-memory transports work between the two containers; discovery stays on
# localhost (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and both use the same ROS_DOMAIN_ID.
#   docker compose -f docker/compose.yaml up
services:
  hexapod:
    build: {context: .., dockerfile: docker/Dockerfile}
    image: hexapod_ros
    network_mode: host
    ipc: host
    environment: {ROS_DOMAIN_ID: "42", ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST}
    command: ["hexapod-ros", "bringup", "--sim", "--no-record"]
  recorder:
    image: hexapod_ros
    depends_on: [hexapod]
    network_mode: host
    ipc: host
    environment: {ROS_DOMAIN_ID: "42", ROS_AUTOMATIC_DISCOVERY_RANGE: LOCALHOST}
    volumes: ["./bags:/bags"]
    command: ["hexapod-ros", "record", "-o", "/bags/hexapod", "--regex", "^/(hexapod|diagnostics)"]
