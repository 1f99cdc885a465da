"""`omnizen map save NAME` and `omnizen map serve FILE.yaml`: occupancy maps on disk.

save  waits for the latched `map` topic and writes NAME.yaml + NAME.pgm (or .png), the ROS
      map_server format, so ROS tools read the files unchanged.
serve publishes a saved map on `map` (latched) until interrupted.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path
from types import FrameType

from omnizen.stack.cli.transport_args import add_transport_args, transport_from_args
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.mapio import MODES, save_map
from omnizen.stack.mapping.map_server_node import MapServerNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import OmnizenError
from omnizen.stack.runtime.keys import OPERATOR, ROBOT
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.transport import TransportConfig


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnizen map", description=__doc__)
    sub = p.add_subparsers(dest="verb", required=True)
    for name, help_ in (
        ("save", "save the current `map` to files"),
        ("serve", "publish a saved map"),
    ):
        s = sub.add_parser(name, help=help_)
        # a map server publishes as a node of the robot; saving only reads
        add_transport_args(s, identity=ROBOT if name == "serve" else OPERATOR)
        if name == "save":
            s.add_argument("name", help="output path without extension (NAME.yaml + NAME.pgm)")
            s.add_argument("--format", choices=("pgm", "png"), default="pgm", help="image format")
            s.add_argument("--mode", choices=MODES, default="trinary", help="map_server mode")
            s.add_argument("--timeout", type=float, default=5.0, help="s to wait for a map")
        else:
            s.add_argument("file", help="map YAML file")
            s.add_argument(
                "--republish", type=float, default=0.0, help="s between re-sends (0: latch only)"
            )
    return p


def save(args: argparse.Namespace, transport: TransportConfig) -> int:
    got: list[msgs.OccupancyGrid] = []
    with Node("map_saver", ns=args.ns, transport=transport) as node:
        node.subscribe("map", got.append)
        deadline = time.monotonic() + args.timeout
        node.spin(until=lambda: bool(got) or time.monotonic() > deadline)
    if not got:
        print(
            f"error: no map on {args.ns}/map within {args.timeout:g} s (is a mapper or map server running?)",
            file=sys.stderr,
        )
        return 1
    grid = GridMap.from_msg(got[-1])
    yaml_file, image_file = save_map(
        grid, Path(args.name), image_format=args.format, mode=args.mode
    )
    print(
        f"saved {grid.cols}x{grid.rows} map at {grid.resolution:g} m to {yaml_file} and {image_file}"
    )
    return 0


def serve(args: argparse.Namespace, transport: TransportConfig) -> int:
    node = MapServerNode(
        ns=args.ns,
        transport=transport,
        params={"file": args.file, "republish_period": args.republish},
    )

    def stop(_sig: int, _frame: FrameType | None) -> None:
        node.request_shutdown()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    try:
        node.spin()
    finally:
        node.close()
    return 0


def main_map(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        transport = transport_from_args(args)
        return save(args, transport) if args.verb == "save" else serve(args, transport)
    except OmnizenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main_map())
