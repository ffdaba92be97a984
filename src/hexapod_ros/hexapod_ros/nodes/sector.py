"""A sector process of the active surface: the pose-command logic of its masters and the driver of
each of its CAN buses, as nodes in one process over one EventsExecutor.

The nodes are the one-hexapod stack's own: one `PoseCommandNode` (/surface/<sector>/pose_command)
serving every master of the sector in its namespace (/surface/mNNN: pose_cmd, pose, target,
status, leg_cmd; pose_command/stop|home|recover) and one `DriverNode` per bus
(/surface/<bus>/driver, lifecycle; per master joint_states, step_states, driver_status and
driver/stop|home|enable|recover; ~/bus_load). They talk over their topics exactly as a bringup's
two nodes do. Why one process per sector and not one per node: measured, a JointState over DDS
costs ~135 us of CPU between two nodes whatever their processes, while every extra process costs
its own interpreter, executor and DDS participant (docs/surface.md gives the figures).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace

from rclpy.parameter import Parameter

from hexapod_msgs_py.names import master_namespace
from hexapod_ros.config_loading import ConfigError
from hexapod_ros.driver.config import DriverConfig
from hexapod_ros.kinematics import Hexapod
from hexapod_ros.motion.pose_commander import PoseCommandConfig
from hexapod_ros.nodes.driver_node import DriverNode, autostart
from hexapod_ros.nodes.pose_command_node import PoseCommandNode
from hexapod_ros.nodes.spinning import ros_arguments, run_nodes
from hexapod_ros.scheduling import ask_for_fifo
from hexapod_ros.surface.deployment import Deployment

STATUS_PERIOD = 0.5  # [s] longest a master of a sector is silent at rest (status and pose each)
#: Latencies each bus driver of a sector keeps (DriverNode.metrics). Its own 100,000 are for
#: bench_driver.py, which reads the deques of a DriverNode in its own process; nobody reads a
#: sector's. A sector's bus appends one per joint_states published (~2,500 a minute at 10 Hz),
#: 32 bytes each: a soak's sectors grew ~0.3 MB a minute for the first ~40 minutes by these alone.
SECTOR_LATENCIES_KEPT = 1000


def sector_configs(deployment: Deployment, hexapod_config: str = "",
                   pose_command_config: str = "") -> tuple[Hexapod, PoseCommandConfig, DriverConfig]:
    """The hexapod, the pose-command settings at the deployment's control rate (the driver
    timeout spanning a few status periods) and the drivers' base configuration."""
    hexapod = Hexapod.from_config(hexapod_config or None)
    rate = deployment.control_rate
    pose = PoseCommandConfig.from_yaml(pose_command_config or None)
    base = DriverConfig.from_yaml(deployment.driver_config or None)
    rest = base.rest_publish_period or 0.5
    # the pose-command node's silence bound spans a few status rounds and a few rest refreshes; status
    # and pose at least every STATUS_PERIOD, so that the manager's 1.5 s bound spans three of them
    # and a host cut off is `lost` within 2 s (surface/config.py ManagerConfig.status_timeout)
    pose = replace(pose, control_rate_hz=rate, driver_timeout=max(pose.driver_timeout, 5.0 / rate, 4 * rest),
                   status_period=min(pose.status_period, STATUS_PERIOD))
    # timeouts spanning a few status periods; at surface scale the raw counters are not published
    # (joint_states carries the positions), /diagnostics goes at 1 Hz like diagnostic_updater's,
    # and a hexapod at rest republishes its unchanged joint_states twice a second (while it moves,
    # at every status round): most of a surface's masters stand still most of the time
    # (the watchdog: ten status rounds, so that a loaded host's late round is not a silent controller)
    base = replace(base, watchdog_timeout=max(base.watchdog_timeout, 10.0 / rate),
                   ack_timeout=max(base.ack_timeout, 5.0 / rate), publish_step_states=False,
                   diagnostics_period=max(base.diagnostics_period, 1.0),
                   rest_publish_period=rest)
    return hexapod, pose, base


def build_sector(deployment: Deployment, sector: str, context, hexapod_config: str = "",
                 pose_command_config: str = "", stats_period: float = 1.0):
    """The sector's nodes and their start-up step (configure and activate every bus driver)."""
    deployment.sector(sector)  # ConfigError for an unknown sector
    buses = deployment.buses_of(sector)
    if not buses:
        raise ConfigError(f"sector {sector!r} has no bus in the deployment")
    hexapod, pose_config, base = sector_configs(deployment, hexapod_config, pose_command_config)
    root = deployment.namespace.rstrip("/")
    namespaces = [master_namespace(m, root=root) for m in deployment.masters_of(sector)]
    pose = PoseCommandNode(namespace=f"{root}/{sector}", namespaces=namespaces, hexapod=hexapod, config=pose_config,
                           context=context, parameter_overrides=[Parameter("stats_period", value=float(stats_period))])
    drivers = [DriverNode(namespace=f"{root}/{bus.name}", config=deployment.bus_driver_config(bus, base),
                          context=context, latencies_kept=SECTOR_LATENCIES_KEPT, parameter_overrides=[
                              Parameter("planned_update_rate", value=float(deployment.control_rate)),
                              Parameter("hexapod_config", value=str(hexapod_config))])
               for bus in buses]

    def start() -> bool:
        return all(autostart(d) for d in drivers)

    return [pose, *drivers], start


def main(argv: list[str] | None = None) -> int:
    """`hexapod-ros surface sector --deployment FILE --sector NAME` (or this module's main)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros = ros_arguments(argv)
    own = argv[:len(argv) - len(ros)] if ros else argv
    parser = argparse.ArgumentParser(prog="hexapod-ros surface sector", description=__doc__.splitlines()[0])
    parser.add_argument("--deployment", required=True, help="deployment YAML")
    parser.add_argument("--sector", required=True, help="the sector of the deployment this process runs")
    parser.add_argument("--hexapod-config", default="")
    parser.add_argument("--pose-command-config", default="")
    parser.add_argument("--stats-period", type=float, default=1.0)
    args = parser.parse_args(own)
    try:
        deployment = Deployment.from_yaml(args.deployment)
    except ConfigError as exc:
        print(f"surface sector: {exc}", file=sys.stderr)
        return 2
    prog = f"surface sector {args.sector}"
    # before rclpy starts: every thread of the process inherits it (hexapod_ros.scheduling)
    ask_for_fifo(deployment.realtime.sector, prog)
    return run_nodes(lambda context: build_sector(deployment, args.sector, context, args.hexapod_config,
                                                  args.pose_command_config, args.stats_period),
                     ["surface_sector", *ros], prog)


if __name__ == "__main__":
    sys.exit(main())
