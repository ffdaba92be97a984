"""`hexapod-ros geometry`: the loaded configuration's derived geometry."""
from __future__ import annotations

import json

from hexapod_ros.cli.common import add_config_argument, load_hexapod


def register(subparsers) -> None:
    p = subparsers.add_parser("geometry", help="print the hexapod's base and platform points, home pose and lengths")
    add_config_argument(p)
    p.add_argument("--json", action="store_true", help="one JSON object (the default is a readable table)")
    p.set_defaults(func=run)


def run(args) -> int:
    hexapod = load_hexapod(args)
    g = hexapod.geometry
    data = {
        "base_points": g.base_points.tolist(),
        "platform_points": g.platform_points.tolist(),
        "home_pose": g.home_pose.tolist(),
        "home_lengths": g.home_lengths.tolist(),
        "step": hexapod.step,
    }
    if args.json:
        print(json.dumps(data))
        return 0
    for name in ("base_points", "platform_points"):
        print(f"{name} [m]:")
        for i, row in enumerate(data[name], start=1):
            print(f"  {i}: " + "  ".join(f"{v:+.6f}" for v in row))
    print("home_pose [m, rad]: " + "  ".join(f"{v:+.6f}" for v in data["home_pose"]))
    print("home_lengths [m] (v1 v2 v3 h1 h2 h3): " + "  ".join(f"{v:.6f}" for v in data["home_lengths"]))
    print(f"step [m]: {hexapod.step:g}")
    return 0
