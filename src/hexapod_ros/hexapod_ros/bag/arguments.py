"""Command-line options of `hexapod-ros play` (pure: building the parser imports no rclpy)."""
from __future__ import annotations

import argparse

from hexapod_ros.bag.recorder_config import add_record_arguments

__all__ = ["add_play_arguments", "add_record_arguments"]


def add_play_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag directory (with metadata.yaml) or an .mcap file")
    parser.add_argument("-r", "--rate", type=float, default=1.0, help="playback rate factor (2 = twice as fast)")
    parser.add_argument("-l", "--loop", action="store_true", help="repeat until stopped")
    parser.add_argument("--start-offset", type=float, default=0.0, help="start this many seconds into the bag")
    parser.add_argument("--topics", nargs="+", help="play only these topics")
    parser.add_argument("-e", "--regex", help="play only topics matching this regular expression")
    parser.add_argument("-x", "--exclude-regex", help="do not play topics matching this regular expression")
    parser.add_argument("-m", "--remap", nargs="+", metavar="OLD:=NEW", help="publish topic OLD on NEW")
    parser.add_argument("--qos-profile-overrides-path", help="YAML of QoS policies per topic (as ros2 bag play)")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SECONDS",
                        help="before playing, wait up to this long for a subscriber on every played topic")
    parser.add_argument("--delay", type=float, default=0.0, help="sleep this many seconds before playing")
