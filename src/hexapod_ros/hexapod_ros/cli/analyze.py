"""`hexapod-ros analyze`: the integrated-modelling report (HTML, PNG figures, JSON of every number)."""
from __future__ import annotations

import argparse
import dataclasses
import sys


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "analyze",
        help="reproduce the paper's analyses as one HTML/PNG/JSON report",
        description=("Run the nine studies of docs/analysis.md (mobility, inverse and forward kinematics, linearity, "
                     "Monte Carlo error analysis, workspace, beam FE modal analysis, active surface, cable mesh) and "
                     "write index.html, the figures and analysis.json into --out."),
    )
    parser.add_argument("--config", help="analysis YAML (default: the packaged config/analysis.yaml)")
    parser.add_argument("--hexapod-config", help="hexapod YAML overriding the analysis YAML's hexapod_config")
    parser.add_argument("--out", required=True, help="output directory (created if missing)")
    parser.add_argument("--seed", type=int, help="override the configured seed")
    parser.add_argument("--no-figures", action="store_true", help="numbers and HTML only (no PNGs)")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hexapod_ros.analysis.report import run_analysis
    from hexapod_ros.analysis.settings import AnalysisSettings
    from hexapod_ros.config_loading import ConfigError

    try:
        settings = AnalysisSettings.from_yaml(args.config)
    except ConfigError as exc:
        print(f"hexapod-ros analyze: {exc}", file=sys.stderr)
        return 2
    if args.hexapod_config:
        settings = dataclasses.replace(settings, hexapod_config=args.hexapod_config)
    if args.seed is not None:
        settings = dataclasses.replace(settings, seed=args.seed)
    try:
        run, timing = run_analysis(settings, args.out, figures=not args.no_figures)
    except ConfigError as exc:
        print(f"hexapod-ros analyze: {exc}", file=sys.stderr)
        return 2
    for sec in run.sections:
        print(f"{sec.title}  ({run.compute_seconds[sec.key]:.2f} s)")
        for c in sec.comparisons:
            print(f"    {c.quantity}: paper {c.paper} | project {c.project}")
    print(f"report: {args.out}/index.html, numbers: {args.out}/analysis.json, total {timing['total_seconds']:.1f} s")
    return 0
