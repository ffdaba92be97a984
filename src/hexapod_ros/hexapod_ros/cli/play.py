"""`hexapod-ros play BAG`: republish a bag (ours or rosbag2's) with its original timing; rate,
loop, start offset, topic selection, remapping and QoS overrides as `ros2 bag play` has them."""
from __future__ import annotations


def _run(args) -> int:
    from hexapod_ros.nodes.player_node import run_player

    return run_player(args)


def register(subparsers) -> None:
    from hexapod_ros.bag.arguments import add_play_arguments

    parser = subparsers.add_parser("play", help="play a rosbag2 MCAP bag", description=__doc__)
    add_play_arguments(parser)
    parser.set_defaults(func=_run)
