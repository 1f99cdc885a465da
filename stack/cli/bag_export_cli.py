"""`omnizen bag export FILE --to ros2 -o OUT`: an omnizen bag as a ROS 2 bag.

Writes OUT/metadata.yaml + OUT/OUT_0.mcap (rosbag2, MCAP storage, CDR messages made by the
bridge's converters; see omnizen.bridge.bag_export), which `ros2 bag info/play`, Foxglove and
PlotJuggler open. Exit status: 0 when every message converted, 1 when the bag was written but
some messages could not be converted (the report names them), 2 on an error.

`add_export_parser(subparsers)` adds the `export` verb to the `omnizen bag` parser;
`cmd_export(args)` runs it.
"""

from __future__ import annotations

import argparse
import json
import sys

from omnizen.bridge.bag_export import export_ros2
from omnizen.stack.runtime.errors import OmnizenError

FORMATS = ("ros2",)


def add_export_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Add `export` to the verbs of `omnizen bag`; the parsed arguments' `func` is `cmd_export`."""
    p = subparsers.add_parser(
        "export", help="write a ROS 2 bag (MCAP, CDR) of an omnizen bag",
        description="Convert an omnizen bag with the ROS 2 bridge's converters into a ROS 2 bag "
                    "directory (metadata.yaml + OUT_0.mcap) for ros2 bag, Foxglove and PlotJuggler.")
    p.add_argument("file", help="the omnizen bag (FILE.mcap, or the NAME.mcap of a split bag)")
    p.add_argument("--to", choices=FORMATS, default="ros2", help="output format (default ros2)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="the ROS 2 bag directory to write")
    p.add_argument("--force", action="store_true", help="replace OUT if it already holds a ROS 2 bag")
    p.add_argument("--topics", nargs="+", metavar="KEY", default=None,
                   help="export only these topics (key expressions relative to the namespace, e.g. 'sensors/**')")
    p.add_argument("--bridge-config", metavar="FILE", default=None,
                   help="bridge TOML naming the routes (default: the shipped configs/bridge.toml)")
    p.add_argument("--robot", metavar="FILE", default=None,
                   help="robot description for frames and sensor counts (default: configs/robot.toml)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_export)
    return p


def _progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def cmd_export(args: argparse.Namespace) -> int:
    """Run `omnizen bag export`; returns the exit status (see the module docstring)."""
    try:
        report = export_ros2(args.file, args.output, bridge_config=args.bridge_config, topics=args.topics,
                             progress=None if args.quiet else _progress, robot=args.robot, overwrite=args.force)
    except OmnizenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report.to_json(), indent=1) if args.json else report.format())
    return 1 if report.failed else 0
