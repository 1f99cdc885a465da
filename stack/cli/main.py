"""`omnizen <noun> <verb>`: the command-line entry point, in the style of the `ros2` CLI."""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import time
from collections.abc import Callable

import numpy as np

from omnizen.stack.cli.transport_args import add_transport_args, transport_from_args
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.robot import load_robot
from omnizen.stack.estimation.pose_source import GOAL_FRAMES
from omnizen.stack.recording.recorder_node import RECORDER, recorder_config
from omnizen.stack.runtime import msgs, noderun
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError, DecodeError, OmnizenError
from omnizen.stack.runtime.group import GroupConfig, load_group
from omnizen.stack.runtime.introspect import (
    build_message,
    echo,
    format_topics,
    hz,
    list_nodes,
    list_topics,
    open_session,
    publish,
    token_alive,
)
from omnizen.stack.runtime.keys import ROBOT
from omnizen.stack.runtime.node import endpoint_token_key
from omnizen.stack.runtime.params import parse_node_overrides, parse_overrides
from omnizen.stack.runtime.supervisor import Supervisor
from omnizen.stack.viz import DEFAULT_HOST, DEFAULT_PORT, VIZ_NODE_NAME, add_view

# Nouns implemented in other packages: noun -> (module, function taking argv).
DELEGATED: dict[str, tuple[str, str, str]] = {
    "world": ("omnizen.sim.cli", "main_world", "generate and inspect world files"),
    "sim": ("omnizen.sim.cli", "main_sim", "simulator tools (render)"),
    "map": ("omnizen.stack.cli.map_cli", "main_map", "save and serve occupancy maps"),
    "driver": ("omnizen.drivers.cli", "main_driver", "hardware driver tools (probe)"),
    "scenario": ("omnizen.stack.cli.scenario", "main", "run a behaviour in a simulated world"),
    "router": ("omnizen.stack.runtime.router", "main", "run a Zenoh router for this machine"),
    "bag": ("omnizen.stack.cli.bag_cli", "main_bag", "record, inspect, play, replay and export MCAP bags"),
    "keys": ("omnizen.stack.cli.keys_cli", "main_keys", "make the CA and certificates for --secure"),
}


def launch_group(args: argparse.Namespace) -> GroupConfig:
    """The group `omnizen launch` runs: the file with --param, --ns, --sensors, --lockstep and
    --view applied (the viz node's --param values go to the node --view adds)."""
    overrides = parse_node_overrides(args.param)
    view = args.view or args.view_port is not None
    view_params = overrides.pop(VIZ_NODE_NAME, {}) if view else {}
    group = load_group(args.group, overrides)
    namespace = args.ns or os.environ.get("OMNIZEN_NS")
    if namespace:
        group.namespace = namespace
    if args.sensors:
        group.sensors = args.sensors
    if group.sensors:  # an unknown name is an error here, not in every node
        group.sensors = "+".join(load_robot().resolve_sensors(group.sensors))
    if args.record:
        # first in the start order: the bag holds the group's start-up too
        group.nodes = {RECORDER: recorder_config(group, args.record), **group.nodes}
    if args.lockstep:
        if not group.use_sim_time:
            raise ConfigError(f"{args.group}: --lockstep needs a sim group (use_sim_time = true)")
        group.lockstep = True
    if view:
        node = add_view(group, args.view_port, view_params)
        port = node.params.get("port", DEFAULT_PORT)
        if node.params.get("serve", True):
            url = f"ws://{node.params.get('host', DEFAULT_HOST)}:{port or '<the port the viz node logs>'}"
            print(f"live view: open Foxglove on {url} (docs/viewer.md)", file=sys.stderr)
    return group


def cmd_launch(args: argparse.Namespace) -> int:
    group = launch_group(args)
    return Supervisor(group, transport_from_args(args, client=False), grace=args.grace, log_dir=args.log_dir).run()


def cmd_node_list(args: argparse.Namespace) -> int:
    with open_session(transport_from_args(args)) as s:
        names = list_nodes(s, args.ns, args.timeout)
    print("\n".join(names) if names else "(no nodes)")
    return 0


def cmd_node_params(args: argparse.Namespace) -> int:
    """Build the node class on an in-memory bus and list the parameters it declares."""
    cls = noderun.load_class(args.cls)
    node = cls(params=parse_overrides(args.param), bus=MemoryBus())
    try:
        print(node.params.format())
    finally:
        node.close()
    return 0


def cmd_node_run(args: argparse.Namespace) -> int:
    return noderun.main(args.rest)


def cmd_topic_list(args: argparse.Namespace) -> int:
    with open_session(transport_from_args(args)) as s:
        print(format_topics(list_topics(s, args.ns, args.timeout)))
    return 0


def cmd_topic_echo(args: argparse.Namespace) -> int:
    with open_session(transport_from_args(args)) as s:
        n = echo(s, args.ns, args.topic, once=args.once, count=args.count, as_json=args.json,
                 timeout=args.timeout)
    return 0 if n or not (args.once or args.count) else 1


def cmd_topic_hz(args: argparse.Namespace) -> int:
    with open_session(transport_from_args(args)) as s:
        stats = hz(s, args.ns, args.topic, window=args.window, duration=args.duration)
    return 0 if stats else 1


def cmd_topic_pub(args: argparse.Namespace) -> int:
    msg = build_message(args.topic, args.json)
    with open_session(transport_from_args(args)) as s:
        publish(s, args.ns, args.topic, msg, rate=args.rate, count=args.count if args.rate else max(args.count, 1))
    return 0


def cmd_pose_set(args: argparse.Namespace) -> int:
    """Tell the estimators where the robot is (rviz's 2D Pose Estimate, robot_localization's
    set_pose, AMCL's initial pose): fusion restarts its odom pose there, the localizer its
    particles around it."""
    if not all(math.isfinite(v) for v in (args.x, args.y, args.yaw, *args.std)) or min(args.std) <= 0:
        raise ConfigError("pose set: x, y, yaw must be finite and --std positive")
    msg = msgs.PoseEstimate(pose=np.array([args.x, args.y, wrap_angle(math.radians(args.yaw) if args.deg
                                                                        else args.yaw)]),
                            covariance=np.diag(np.square(np.array(args.std, dtype=float))))
    msg.header.frame = args.frame
    with open_session(transport_from_args(args)) as s:
        # Sent once: wait (briefly) until an estimator's subscription is known, so it is heard.
        listener = endpoint_token_key(args.ns, "sub", "*", msgs.PoseEstimate.TYPE, "initialpose")
        if not token_alive(s, listener, timeout=args.timeout):
            print(f"warning: no node subscribes to {args.ns}/initialpose; sent anyway", file=sys.stderr)
        time.sleep(0.2)  # the route to the subscribers, once their tokens are seen
        publish(s, args.ns, "initialpose", msg, rate=0.0, count=1)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnizen", description="omnizen robot stack")
    nouns = p.add_subparsers(dest="noun", metavar="<noun>")

    launch = nouns.add_parser("launch", help="start a process group from a TOML config")
    launch.add_argument("group", help="configs/<group>.toml")
    launch.add_argument("--param", "-p", action="append", default=[], metavar="NODE.KEY=VALUE")
    launch.add_argument("--grace", type=float, default=3.0, help="s between SIGTERM and SIGKILL")
    launch.add_argument("--log-dir", help="folder for per-node log files")
    add_transport_args(launch, identity=ROBOT, ns_default=None)
    launch.add_argument("--lockstep", action="store_true",
                        help="sim time waits for every node (reproducible; see docs/architecture.md)")
    launch.add_argument("--record", metavar="FILE.mcap",
                        help="record every topic of the group into a bag (see docs/recording.md)")
    launch.add_argument("--sensors", default="",
                        help="the sensors the run has: a set of robot.toml [sensors.sets] or a '+' sum "
                             "(default: the group's, else robot.toml's default: the robot's own)")
    launch.add_argument("--view", action="store_true",
                        help=f"serve the live view for Foxglove (the viz node) on ws://{DEFAULT_HOST}:{DEFAULT_PORT}; "
                             "see docs/viewer.md")
    launch.add_argument("--view-port", type=int, default=None, metavar="PORT",
                        help=f"the live view's port (default {DEFAULT_PORT}; 0: any free port, logged); implies --view")
    launch.set_defaults(func=cmd_launch)

    pose = nouns.add_parser("pose", help="tell the estimators where the robot is")
    pose_verbs = pose.add_subparsers(dest="verb", metavar="<verb>", required=True)
    ps = pose_verbs.add_parser("set", help="publish an initial pose (topic initialpose)")
    add_transport_args(ps)
    ps.add_argument("x", type=float, help="m")
    ps.add_argument("y", type=float, help="m")
    ps.add_argument("yaw", type=float, help="rad (degrees with --deg)")
    ps.add_argument("--deg", action="store_true", help="yaw is in degrees")
    ps.add_argument("--frame", choices=GOAL_FRAMES, default="map", help="frame of the pose (default map)")
    ps.add_argument("--std", type=float, nargs=3, default=[0.05, 0.05, 0.05], metavar=("SX", "SY", "SYAW"),
                    help="standard deviations, m m rad (default 0.05 each)")
    ps.add_argument("--timeout", type=float, default=3.0, help="s to wait for a node that takes the pose")
    ps.set_defaults(func=cmd_pose_set)

    node = nouns.add_parser("node", help="list or run nodes")
    node_verbs = node.add_subparsers(dest="verb", metavar="<verb>", required=True)
    nl = node_verbs.add_parser("list", help="nodes alive on the network")
    add_transport_args(nl)
    nl.add_argument("--timeout", type=float, default=3.0)
    nl.set_defaults(func=cmd_node_list)
    np_ = node_verbs.add_parser("params", help="a node class's parameters: type, default, doc")
    np_.add_argument("cls", help="package.module:ClassName of the node")
    np_.add_argument("--param", "-p", action="append", default=[], metavar="KEY=VALUE",
                     help="parameter the node needs to build (e.g. a map file), repeatable")
    np_.set_defaults(func=cmd_node_params)
    nr = node_verbs.add_parser("run", help="run one node class (see omnizen.stack.runtime.noderun)")
    nr.add_argument("rest", nargs=argparse.REMAINDER)
    nr.set_defaults(func=cmd_node_run)

    topic = nouns.add_parser("topic", help="inspect and publish topics")
    tv = topic.add_subparsers(dest="verb", metavar="<verb>", required=True)
    tl = tv.add_parser("list", help="live topics with types, publishers and subscribers")
    add_transport_args(tl)
    tl.add_argument("--timeout", type=float, default=3.0)
    tl.set_defaults(func=cmd_topic_list)
    te = tv.add_parser("echo", help="print decoded messages")
    add_transport_args(te)
    te.add_argument("topic", help="topic under the namespace, wildcards allowed (e.g. 'sensors/**')")
    te.add_argument("--once", action="store_true")
    te.add_argument("--count", type=int, default=0)
    te.add_argument("--json", action="store_true", help="one JSON object per line")
    te.add_argument("--timeout", type=float, default=None, help="give up after S seconds")
    te.set_defaults(func=cmd_topic_echo)
    th = tv.add_parser("hz", help="message rate and period statistics")
    add_transport_args(th)
    th.add_argument("topic")
    th.add_argument("--window", type=int, default=1000)
    th.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    th.set_defaults(func=cmd_topic_hz)
    tp = tv.add_parser("pub", help="publish a message given as JSON (validated)")
    add_transport_args(tp)
    tp.add_argument("topic")
    tp.add_argument("json", nargs="?", default="{}", help="fields, e.g. '{\"vx\": 0.1}'")
    tp.add_argument("--rate", type=float, default=0.0, help="Hz; repeat until Ctrl-C or --count")
    tp.add_argument("--count", type=int, default=0)
    tp.set_defaults(func=cmd_topic_pub)

    for noun, (_, _, helptext) in DELEGATED.items():
        d = nouns.add_parser(noun, help=helptext, add_help=False)
        d.add_argument("rest", nargs=argparse.REMAINDER)
    return p


def _delegate(noun: str, argv: list[str]) -> int:
    module_name, func_name, _ = DELEGATED[noun]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        print(f"error: 'omnizen {noun}' is not available in this build ({exc})", file=sys.stderr)
        return 2
    func: Callable[[list[str]], int] = getattr(module, func_name)
    return int(func(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in DELEGATED:
        try:
            return _delegate(argv[0], argv[1:])
        except OmnizenError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ConfigError, DecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
