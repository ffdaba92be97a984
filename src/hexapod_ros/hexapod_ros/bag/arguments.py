"""Command-line options of `hexapod-ros play` and `record`, and the checks that refuse
meaningless values (NaN, infinities, negative sizes or times) as one line naming the option
(pure: building the parser imports no rclpy). argparse parses the numbers; the checks run in
the command, so that the refusal is the project's one-line error, not argparse's usage text."""
from __future__ import annotations

import argparse
import math

from hexapod_ros.scheduling import add_realtime_argument

__all__ = ["add_play_arguments", "add_record_arguments", "check_play_arguments", "check_record_arguments"]


def _require(value, option: str, *, positive: bool = False) -> None:
    """ValueError unless `value` (None: not given) is a finite number >= 0 (> 0 if `positive`)."""
    if value is None:
        return
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise ValueError(f"{option} must be a finite number {'>' if positive else '>='} 0, got {value}")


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


def check_play_arguments(args: argparse.Namespace) -> None:
    """ValueError naming the first meaningless value among the play options."""
    _require(args.rate, "--rate", positive=True)
    _require(args.start_offset, "--start-offset")
    _require(args.wait_for_subscribers, "--wait-for-subscribers")
    _require(args.delay, "--delay")


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of `hexapod-ros record` (shared with the node's own main())."""
    parser.add_argument("topics", nargs="*", help="topics to record (default: all, see --regex)")
    parser.add_argument("-o", "--output", help="bag directory to create (default: <root>/record_<timestamp>)")
    parser.add_argument("-e", "--regex", help="record topics matching this regular expression (re.search)")
    parser.add_argument("-x", "--exclude-regex", help="do not record topics matching this regular expression")
    parser.add_argument("-b", "--max-bag-size", type=int, help="split files past this size [bytes] (0: never)")
    parser.add_argument("-d", "--max-bag-duration", type=float, help="split files past this duration [s] (0: never)")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), help="chunk compression")
    parser.add_argument("--include-hidden-topics", action="store_true", help="also record hidden topics (/_...)")
    parser.add_argument("--config", help="recorder YAML (default: the shipped config/recorder.yaml)")
    add_realtime_argument(parser)


def check_record_arguments(args: argparse.Namespace) -> None:
    """ValueError naming the first meaningless value among the record options (topic names are
    checked by the recorder, against rclpy's rules)."""
    _require(args.max_bag_size, "--max-bag-size")
    _require(args.max_bag_duration, "--max-bag-duration")
