"""Shared plumbing of the JSON-lines subcommands: `--config`, and one JSON object per line in
(from the arguments, else stdin) and one per line out. A malformed line gets an error object for
that line and the command exits 1 at the end; the other lines are still answered."""
from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from hexapod_ros.config_loading import ConfigError
from hexapod_ros.errors import HexapodError
from hexapod_ros.kinematics import Hexapod


class RequestError(ValueError):
    """A request object is malformed; the message says which key and why."""


def add_config_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="PATH", default=None,
                        help="hexapod YAML (default: the packaged config/hexapod.yaml)")


def load_hexapod(args: argparse.Namespace) -> Hexapod:
    return Hexapod.from_config(args.config)


def add_requests_argument(parser: argparse.ArgumentParser, example: str) -> None:
    parser.add_argument("requests", nargs="*", metavar="JSON",
                        help=f"request objects, e.g. '{example}' (default: one per line on stdin)")


def vector(request: dict, key: str, length: int, required: bool = True) -> np.ndarray | None:
    """request[key] as a finite float vector of `length`, or RequestError naming the key."""
    if key not in request:
        if required:
            raise RequestError(f"missing key {key!r}")
        return None
    value = request[key]
    if not isinstance(value, list) or len(value) != length:
        raise RequestError(f"{key!r} must be a list of {length} numbers, got {json.dumps(value)}")
    out = []
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise RequestError(f"{key!r}[{i}] must be a finite number, got {json.dumps(v)}")
        out.append(float(v))
    return np.array(out)


def _json_safe(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _lines(args: argparse.Namespace) -> Iterable[str]:
    if args.requests:
        yield from args.requests
    else:
        yield from sys.stdin


def serve_json_lines(args: argparse.Namespace, answer: Callable[[Hexapod, dict], dict]) -> int:
    """Answer every request line with `answer(hexapod, request)`; returns the exit code."""
    try:
        hexapod = load_hexapod(args)
    except (ConfigError, HexapodError) as exc:
        print(json.dumps({"error": f"configuration: {exc}"}), flush=True)
        return 2
    failures = 0
    for number, line in enumerate(_lines(args), start=1):
        text = line.strip()
        if not text:
            continue
        try:
            request = json.loads(text)
            if not isinstance(request, dict):
                raise RequestError(f"expected a JSON object, got {type(request).__name__}")
            reply = answer(hexapod, request)
        except json.JSONDecodeError as exc:
            reply = {"error": f"line {number}: not valid JSON: {exc.msg} at column {exc.colno}"}
        except (RequestError, HexapodError) as exc:
            reply = {"error": f"line {number}: {exc}"}
        if "error" in reply:
            failures += 1
        print(json.dumps(reply, default=_json_safe), flush=True)
    return 1 if failures else 0
