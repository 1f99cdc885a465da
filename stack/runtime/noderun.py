"""Run one node class as a process: `python -m omnizen.stack.runtime.noderun pkg.module:Class [options]`.

This is what the supervisor starts for each `[nodes.X]` entry (and what a user can run by
hand). It builds the node from its parameters, spins it, and shuts it down cleanly on
SIGINT/SIGTERM; a shutdown that takes more than SHUTDOWN_DEADLINE_S is ended by SIGALRM.
A configuration error exits with code 2 and one clear line.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from typing import Any

from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.lifecycle import SUPERVISOR_PID_ENV, DeadlineShutdown, watch_parent
from omnizen.stack.runtime.node import DEFAULT_NAMESPACE, Node
from omnizen.stack.runtime.params import parse_overrides
from omnizen.stack.runtime.transport import TransportConfig

EXIT_CONFIG = 2


def load_class(spec: str) -> type[Node]:
    """'omnizen.sim.sim_node:SimNode' -> the class; ConfigError if it cannot be found."""
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ConfigError(f"node class {spec!r}: expected 'package.module:ClassName'")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"node class {spec!r}: cannot import {module_name}: {exc}") from exc
    cls = getattr(module, attr, None)
    if not (isinstance(cls, type) and issubclass(cls, Node)):
        raise ConfigError(f"node class {spec!r}: {module_name} has no Node subclass '{attr}'")
    return cls


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnizen node run", description=__doc__)
    p.add_argument("cls", help="package.module:ClassName of the node")
    p.add_argument("--name", help="node name (default: the class's default)")
    p.add_argument("--ns", default=os.environ.get("OMNIZEN_NS", DEFAULT_NAMESPACE), help="namespace")
    p.add_argument("--params-json", default="{}", help="parameters as one JSON object")
    p.add_argument("--param", "-p", action="append", default=[], metavar="KEY=VALUE",
                   help="parameter override (TOML value syntax), repeatable")
    p.add_argument("--use-sim-time", action="store_true",
                   default=os.environ.get("OMNIZEN_USE_SIM_TIME") == "1",
                   help="follow {ns}/clock instead of wall time")
    p.add_argument("--lockstep", action="store_true",
                   help="run in the simulator's lockstep rounds (needs --use-sim-time)")
    p.add_argument("--sensors", default=os.environ.get("OMNIZEN_SENSORS", ""),
                   help="the run's sensors: a set of robot.toml [sensors.sets] or a '+' sum (default: its default)")
    p.add_argument("--connect", action="append", help="Zenoh endpoint to connect to, repeatable")
    p.add_argument("--listen", action="append", help="Zenoh endpoint to listen on, repeatable")
    p.add_argument("--zenoh-config", help="a Zenoh JSON5 config file")
    return p


def make_node(args: argparse.Namespace) -> Node:
    cls = load_class(args.cls)
    try:
        params: dict[str, Any] = json.loads(args.params_json)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"--params-json: invalid JSON: {exc}") from exc
    params.update(parse_overrides(args.param))
    transport = TransportConfig.from_env().with_overrides(args.connect, args.listen, args.zenoh_config)
    kwargs: dict[str, Any] = {"ns": args.ns, "params": params, "transport": transport,
                              "use_sim_time": args.use_sim_time, "lockstep": args.lockstep,
                              "sensors": args.sensors}
    if args.name:
        kwargs["name"] = args.name
    if args.lockstep and not args.use_sim_time:
        raise ConfigError("--lockstep needs --use-sim-time")
    return cls(**kwargs)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        node = make_node(args)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG

    shutdown = DeadlineShutdown(node.request_shutdown, node.log.warning)
    shutdown.install()
    supervisor = os.environ.get(SUPERVISOR_PID_ENV, "")
    if supervisor.isdigit() and int(supervisor) == os.getppid():
        watch_parent(int(supervisor), shutdown.supervisor_gone)
    try:
        node.spin()
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    finally:
        node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
