"""Entry point of `hexapod-ros`. Every module of this package that defines
`register(subparsers)` adds its subcommand(s); the subcommand stores its handler as `func`,
which gets the parsed arguments and returns the exit code."""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import hexapod_ros
from hexapod_ros import cli as _cli_package


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hexapod-ros",
        description="The 3-CPS/RPPS hexapod and its active surface: kinematics, drivers, surface, bags, analysis.",
    )
    parser.add_argument("--version", action="version", version=f"hexapod_ros {hexapod_ros.__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(_cli_package.__path__), key=lambda m: m.name):
        if info.name in ("main", "common") or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{_cli_package.__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # the reader went away (`| head`): not an error of ours; keep Python from complaining at exit
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
