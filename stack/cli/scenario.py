"""`omnizen scenario WORLD --behaviour bug2|wallfollow|plan|explore|navigate ...`: the main job.

`--slam` (explore, plan, navigate): the behaviour on the SLAM node's map and pose instead of
the mapper's, the map server's or the localizer's (configs/slam_<behaviour>.toml); the result
adds the trajectory error, the loop closures judged on truth and fusion's odometry beside
them (`--odometry-map`: and the map built on that odometry alone).

`--chaos PERIOD`: every PERIOD s of sim time, SIGKILL a random node (not the simulator, not
an observer; seeded by `--seed`, or one of `--chaos-nodes`); the supervisor restarts it and
the result counts the restarts and lists the kills (omnizen.stack.evaluation.chaos)."""

from __future__ import annotations

import argparse
import json
import os
import sys

from omnizen.stack.evaluation.scenario import BEHAVIOURS, ScenarioOptions, ScenarioRunner
from omnizen.stack.runtime.params import parse_node_overrides


def _goal(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--goal {text!r}: expected X,Y in metres") from None
    return (x, y)


def _speed(text: str) -> float | str:
    if text == "max":
        return "max"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speed {text!r}: expected a number or 'max'") from None
    if value <= 0:
        raise argparse.ArgumentTypeError("--speed must be > 0")
    return value


def _period(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--chaos {text!r}: expected a period in sim seconds") from None
    if not value > 0:
        raise argparse.ArgumentTypeError("--chaos must be > 0 (sim seconds between kills)")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="omnizen scenario", description=__doc__)
    p.add_argument("world", help="a shipped world name (maze, room, ...) or a world file path")
    p.add_argument("--behaviour", "-b", choices=BEHAVIOURS, default="bug2")
    p.add_argument("--goal", type=_goal, help="X,Y in metres (default: the world's [goal])")
    p.add_argument("--speed", type=_speed, default="max", help="N x real time, or max (default)")
    p.add_argument("--max-sim-time", type=float, default=ScenarioOptions.max_sim_time,
                   help="give up after S sim seconds (default %(default)g)")
    p.add_argument("--wall-timeout", type=float, default=ScenarioOptions.wall_timeout,
                   help="give up after S wall seconds (default %(default)g)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--map", dest="map_file", help="a map_server YAML for --behaviour plan or navigate")
    p.add_argument("--sensors", default="",
                   help="the sensors the robot has: a set of robot.toml [sensors.sets] (robot, lidar, compass, "
                        "webots, all) or a '+' sum; default: the robot's own (encoders, sonar, IR)")
    p.add_argument("--lidar", action="store_true", help="add the optional lidar (same as --sensors robot+lidar)")
    p.add_argument("--no-initial-pose", action="store_true",
                   help="do not tell the estimators the world's start pose (odom starts at 0, 0, 0; "
                        "navigate never tells it: it localizes globally)")
    p.add_argument("--laps", type=int, default=0,
                   help="wallfollow: follow the first wall round N times instead of seeking a goal")
    p.add_argument("--save-map", help="write the final map as map_server files PATH.yaml + PATH.pgm")
    p.add_argument("--slam", action="store_true",
                   help="explore, plan or navigate on the SLAM node's map and pose (configs/slam_<behaviour>.toml)")
    p.add_argument("--odometry-map", action="store_true",
                   help="with --slam: also map on the odometry alone, scored beside the SLAM map")
    p.add_argument("--group", help="group file to run instead of configs/<behaviour>.toml")
    p.add_argument("--in-process", action="store_true",
                   help="run the group's node classes in this process, on the in-memory bus (lockstep)")
    p.add_argument("--free-run", action="store_true",
                   help="let the simulator run ahead of the nodes (no lockstep): results vary with load")
    p.add_argument("--view", action="store_true",
                   help=f"serve the live view for Foxglove on ws://127.0.0.1:{ScenarioOptions.view_port} "
                        "(docs/viewer.md)")
    p.add_argument("--view-port", type=int, default=None, metavar="PORT",
                   help=f"the live view's port (default {ScenarioOptions.view_port}; 0: any free port); implies --view")
    p.add_argument("--chaos", type=_period, metavar="PERIOD",
                   help="SIGKILL a random node (not the simulator) every PERIOD s of sim time, seeded by --seed; "
                        "the supervisor restarts it (through processes only)")
    p.add_argument("--chaos-nodes", default="", metavar="A,B",
                   help="with --chaos: the nodes it may kill (default: every node but the simulator and observers)")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NODE.KEY=VALUE")
    p.add_argument("--ns", help="namespace for this run's group (default: the group's, sbu)")
    p.add_argument("--json", action="store_true", help="print one JSON object as the result")
    p.add_argument("--plot", help="write a top-down PNG of the run")
    p.add_argument("--log", help="write the nodes' log lines to this file")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record every topic of the run, truth included, into a bag (see docs/recording.md)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    extra = parse_node_overrides(args.param)
    opts = ScenarioOptions(
        world=args.world, behaviour=args.behaviour, goal=args.goal, speed=args.speed,
        max_sim_time=args.max_sim_time, seed=args.seed, map_file=args.map_file,
        wall_timeout=args.wall_timeout, sensors=args.sensors, lidar=args.lidar,
        initial_pose=False if args.no_initial_pose else None, laps=args.laps, save_map=args.save_map, group_file=args.group,
        extra_params=extra, in_process=args.in_process, lockstep=not args.free_run, slam=args.slam,
        odometry_map=args.odometry_map, record=args.record, view=args.view or args.view_port is not None,
        view_port=ScenarioOptions.view_port if args.view_port is None else args.view_port,
        chaos=args.chaos, chaos_nodes=tuple(n.strip() for n in args.chaos_nodes.split(",") if n.strip()),
    )
    if opts.chaos_nodes and opts.chaos is None:
        print("error: --chaos-nodes goes with --chaos PERIOD", file=sys.stderr)
        return 2
    log = open(args.log, "w") if args.log else None  # noqa: SIM115 - lives for the whole run
    runner = ScenarioRunner(opts, namespace=args.ns or os.environ.get("OMNIZEN_NS"), progress=sys.stderr, log=log)
    print(f"scenario: {args.behaviour} in {runner.world.name} ({runner.world_path}), goal {runner.goal}, "
          f"speed {args.speed}, {'in-process' if args.in_process else 'processes'}, "
          f"{'free-running' if args.free_run else 'lockstep'}, sensors {runner.group.sensors}"
          f"{', SLAM' if args.slam else ''}"
          f"{f', chaos every {args.chaos:g} s of sim time among {runner.chaos_victims}' if args.chaos else ''}",
          file=sys.stderr)
    if opts.view:
        url = f"ws://127.0.0.1:{opts.view_port or '<the port the viz node logs>'}"
        print(f"live view: open Foxglove on {url} (docs/viewer.md)", file=sys.stderr)
    try:
        result = runner.run()
    except RuntimeError as exc:  # the group could not run: say why, no traceback
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.plot:
        out = runner.plot(result, args.plot)
        print(f"picture: {out}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(result.summary())
    return 0 if result.success else 1
