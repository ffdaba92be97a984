"""`hexapod-ros bag info|report|recover BAG`: offline tools for rosbag2 MCAP bags (no ROS needed).

- info: files, size, duration, topics, types and counts (like `ros2 bag info`); --json for JSON.
- report: PNG plots and index.html (actuators, pose error, surface, faults) into --output.
- recover: make a killed or truncated recording readable; every complete chunk is kept, the
  damaged original stays next to it as <file>.damaged, metadata.yaml is rebuilt.
A bag that cannot be read gives one line naming the problem and exit code 2, never a traceback.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def _fail(command: str, exc: Exception) -> int:
    print(f"hexapod-ros bag {command}: {exc}", file=sys.stderr)
    return 2


def _errors():
    from hexapod_ros.bag.mcap_format import McapFormatError
    from hexapod_ros.bag.rosbag2_bag import BagError
    from hexapod_ros.bag.rosbag2_metadata import MetadataError
    from hexapod_ros.config_loading import ConfigError

    return (BagError, McapFormatError, MetadataError, ConfigError, OSError)


def _info(args) -> int:
    from hexapod_ros.bag.info import bag_info, format_info
    from hexapod_ros.bag.rosbag2_bag import Bag

    try:
        info = bag_info(Bag(args.bag))
    except _errors() as exc:
        return _fail("info", exc)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def _report(args) -> int:
    from hexapod_ros.bag.report import write_report

    bag = Path(args.bag)
    output = Path(args.output) if args.output else (bag if bag.is_dir() else bag.parent) / "report"
    try:
        result = write_report(bag, output, args.hexapod_config)
    except _errors() as exc:
        return _fail("report", exc)
    for image in result.images:
        print(f"wrote {image}")
    print(f"wrote {result.html}")
    for note in result.notes:
        print(f"note: {note}")
    return 0


def _recover(args) -> int:
    from hexapod_ros.bag.rosbag2_bag import recover_bag

    try:
        report = recover_bag(args.bag)
    except _errors() as exc:
        return _fail("recover", exc)
    exit_code = 0
    for f in report.files:
        if f.complete:
            print(f"{f.path}: complete, nothing to recover")
        elif f.damaged_copy:
            print(f"{f.path}: recovered {f.messages_kept} messages from {f.chunks_kept} complete chunk(s); "
                  f"{f.bytes_dropped} trailing byte(s) could not be used ({f.problem}); original kept as {f.damaged_copy}")
        else:
            print(f"{f.path}: cannot recover: {f.problem}", file=sys.stderr)
            exit_code = 2
    if report.metadata_written:
        print(f"rewrote metadata.yaml ({report.messages_kept} messages recovered in total)")
    return exit_code


def register(subparsers) -> None:
    parser = subparsers.add_parser("bag", help="offline tools for bags: info, report, recover", description=__doc__)
    sub = parser.add_subparsers(dest="bag_command", metavar="BAG_COMMAND", required=True)
    info = sub.add_parser("info", help="topics, types, counts and duration of a bag")
    info.add_argument("bag", help="bag directory or .mcap file")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=_info)
    report = sub.add_parser("report", help="PNG plots and an HTML page from a bag")
    report.add_argument("bag", help="bag directory or .mcap file")
    report.add_argument("-o", "--output", help="directory for the report (default: <bag>/report)")
    report.add_argument("--hexapod-config", help="hexapod YAML whose home pose places commands given in the home "
                                                 "frame (default: the shipped config/hexapod.yaml)")
    report.set_defaults(func=_report)
    recover = sub.add_parser("recover", help="recover a killed or truncated recording")
    recover.add_argument("bag", help="bag directory or .mcap file")
    recover.set_defaults(func=_recover)
