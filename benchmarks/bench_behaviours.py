"""Bug2 (and the right-hand rule in the mazes) over seeded generated worlds: success, path
length against A*, collisions, wall time.

Each run is the behaviour's group (configs/bug2.toml, configs/wallfollow.toml: simulator,
kinematics, fusion on the robot's own sensors, encoders + sonar + IR, told the start pose;
the behaviour node on sonar + IR) run
in-process by `ScenarioRunner(in_process=True)`: the group's node classes on the in-memory
bus, in lockstep; ground truth only for scoring. Worlds: perfect mazes from
`omnizen.sim.maze` and random obstacle fields (boxes at random angles, cylinders, short
walls) generated here, kept only when A* finds a way with the follower's preferred clearance.
The reference length is grid A* (planners.astar, 8-connected, 5 cm cells) on the world
occupancy inflated by the chassis radius.

Run: .venv/bin/python benchmarks/bench_behaviours.py [--mazes N] [--fields N] [--quick]
     → benchmarks/results/behaviours.md and behaviours.json (--quick: behaviours_quick.*,
     one 4x4 maze and one 6 m x 5 m field of 5 obstacles)
     .venv/bin/python benchmarks/bench_behaviours.py --generated N [--first K]
     → behaviours_generated.*: Bug2 on N worlds of `omnizen.sim.worldgen.benchmark_worlds`
     (rooms joined by 0.8-1.0 m doors off the M-line, 0.8-0.9 m corridors, clutter; 4 in 24
     with an unreachable goal, where success is reporting it unreachable); --first K runs
     only the first K of them. --wheel-scale 1.015: the simulated wheels 1.5 % larger than
     robot.toml says (the stack keeps robot.toml), results *_wheel1.015.*
Reached means the true final position within 0.25 m of the goal (ScenarioResult.reached).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
from pathlib import Path

import numpy as np

from omnizen.planners.astar import astar_grid
from omnizen.sim.maze import maze_world
from omnizen.sim.shapes import Box
from omnizen.sim.world import Cylinder, Wall, World, dump_world
from omnizen.sim.worldgen import benchmark_worlds
from omnizen.stack.behaviours.bug2 import UNREACHABLE
from omnizen.stack.behaviours.wallfollow import WallFollowParams
from omnizen.stack.core.robot import load_robot
from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioResult, ScenarioRunner

ROBOT = load_robot()
RESULTS = Path(__file__).parent / "results"
GRID = 0.05


def shortest_path(world: World, inflate: float) -> float:
    """A* length (m) from the start to the goal on the occupancy inflated by `inflate`."""
    occ = world.occupancy(GRID)
    free = ~occ.inflated(inflate).grid
    start = tuple(int(v) for v in occ.cell_of(world.start[:2]))
    goal = tuple(int(v) for v in occ.cell_of(world.goal))
    cells = astar_grid(free, start, goal)  # type: ignore[arg-type]
    if cells is None:
        return math.inf
    steps = np.diff(np.asarray(cells, dtype=float), axis=0)
    return float(np.sum(np.hypot(steps[:, 0], steps[:, 1]))) * GRID


def obstacle_field(seed: int, size: tuple[float, float] = (10.0, 8.0), count: int = 12) -> World:
    """A walled arena with random boxes, cylinders and short walls, 40% of them on the
    start–goal line; start and goal in opposite corners. Redrawn until A* passes with the
    wall follower's set clearance."""
    rng = np.random.default_rng(seed)
    w, h = size
    start, goal = (1.0, 1.0), (w - 1.0, h - 1.0)
    clearance = ROBOT.chassis_radius + WallFollowParams().clearance
    for attempt in range(100):
        boxes, cylinders, walls = [], [], []
        line = np.subtract(goal, start)
        normal = np.array([-line[1], line[0]]) / np.hypot(*line)
        while len(boxes) + len(cylinders) + len(walls) < count:
            if rng.random() < 0.4:
                c = np.add(start, rng.uniform(0.15, 0.85) * line) + rng.uniform(-0.6, 0.6) * normal
            else:
                c = rng.uniform([1.0, 0.8], [w - 1.0, h - 0.8])
            if min(math.dist(c, start), math.dist(c, goal)) < 1.4:
                continue
            kind = rng.choice(["box", "cylinder", "wall"], p=[0.45, 0.3, 0.25])
            if kind == "box":
                boxes.append(Box((c[0], c[1]), tuple(rng.uniform([0.3, 0.3], [1.4, 0.9])), float(rng.uniform(0, math.pi))))
            elif kind == "cylinder":
                cylinders.append(Cylinder((c[0], c[1]), float(rng.uniform(0.15, 0.45))))
            else:
                a = rng.uniform(0, math.pi)
                half = 0.5 * rng.uniform(1.0, 2.5)
                d = half * np.array([math.cos(a), math.sin(a)])
                walls.append(Wall(tuple(c - d), tuple(c + d)))
        world = World(
            name=f"field_seed{seed}",
            size=size,
            start=(start[0], start[1], 0.0),
            goal=goal,
            walls=tuple(walls),
            boxes=tuple(boxes),
            cylinders=tuple(cylinders),
        )
        if math.isfinite(shortest_path(world, clearance)):
            return world
        rng = np.random.default_rng([seed, attempt + 1])
    raise RuntimeError(f"no passable field for seed {seed}")


WHEEL_SCALE = 1.0  # the simulated wheels' radius / robot.toml's (--wheel-scale)


def run_group(world: World, behaviour: str, seed: int, max_time: float, folder: Path,
              extra: dict | None = None) -> ScenarioResult:
    """The behaviour's group (configs/<behaviour>.toml) in-process on `world`, to its goal."""
    path = folder / f"{world.name}.toml"
    path.write_text(dump_world(world))
    params = {k: dict(v) for k, v in (extra or {}).items()}
    params.setdefault("sim", {})["wheel_radius_scale"] = WHEEL_SCALE
    opts = ScenarioOptions(world=str(path), behaviour=behaviour, seed=seed, in_process=True,
                           max_sim_time=max_time, extra_params=params)
    return ScenarioRunner(opts).run()


def row_of(world: World, res: ScenarioResult) -> dict:
    best = shortest_path(world, ROBOT.chassis_radius)
    reached = res.reached  # judged on truth: within 0.25 m of the goal
    return {
        "world": world.name,
        "outcome": res.outcome or "running",
        "reached": reached,
        "true_miss_m": round(float(math.dist(res.final_pose[:2], world.goal)), 3),
        "sim_time_s": round(res.sim_time_s, 2),
        "wall_time_s": round(res.wall_time_s, 2),
        "path_length_m": round(res.path_length_m, 2),
        "shortest_m": round(best, 2),
        "ratio": round(res.path_length_m / best, 3) if reached else None,
        "collisions": res.collisions,
        "min_clearance_m": round(res.min_clearance_m, 3),
        "pose_rmse_m": round(res.pose_rmse_m, 3),
        "sensors": "+".join(res.sensors),
        "hits": len(res.hit_points),
        "leaves": len(res.leave_points),
    }


def run(world: World, seed: int, folder: Path) -> dict:
    """Bug2 to the world's goal (its per-goal timeout raised to 900 s)."""
    res = run_group(world, "bug2", seed, 910.0, folder, {"bug2": {"timeout": 900.0}})
    return row_of(world, res)


def run_wallfollow(world: World, seed: int, folder: Path, max_time: float = 900.0) -> dict:
    """The right-hand rule from the start until the node's estimate is within its
    goal_tolerance (0.3 m) of the goal (the maze's exit cell)."""
    return row_of(world, run_group(world, "wallfollow", seed, max_time, folder))


def summary(rows: list[dict]) -> dict:
    ratios = [r["ratio"] for r in rows if r["ratio"] is not None]
    return {
        "runs": len(rows),
        "success_rate": sum(r.get("correct", r["reached"]) for r in rows) / len(rows),
        "collisions": sum(r["collisions"] for r in rows),
        "min_clearance_m": min(r["min_clearance_m"] for r in rows),
        "ratio_median": float(np.median(ratios)) if ratios else None,
        "ratio_max": max(ratios) if ratios else None,
        "wall_time_mean_s": float(np.mean([r["wall_time_s"] for r in rows])),
        "wall_time_max_s": max(r["wall_time_s"] for r in rows),
        "sim_time_mean_s": float(np.mean([r["sim_time_s"] for r in rows])),
        "pose_rmse_median_m": float(np.median([r["pose_rmse_m"] for r in rows])),
        "pose_rmse_max_m": max(r["pose_rmse_m"] for r in rows),
    }


def summary_rows(groups: dict[str, dict]) -> list[str]:
    """The per-set summary table (header and one row per set) of a results file."""
    lines = [
        "| set | runs | success | collisions | min clearance (m) | ratio median | ratio max | pose RMSE median / max (m) | wall s mean | wall s max |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name, s in groups.items():
        lines.append(
            f"| {name} | {s['runs']} | {100 * s['success_rate']:.0f}% | {s['collisions']} | "
            f"{s['min_clearance_m']:.3f} | {s['ratio_median'] or float('nan'):.2f} | "
            f"{s['ratio_max'] or float('nan'):.2f} | {s['pose_rmse_median_m']:.3f} / {s['pose_rmse_max_m']:.3f} | "
            f"{s['wall_time_mean_s']:.1f} | {s['wall_time_max_s']:.1f} |"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mazes", type=int, default=10)
    ap.add_argument("--fields", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="one 4x4 maze, one small field")
    ap.add_argument("--generated", type=int, metavar="N",
                    help="instead: Bug2 on N worlds of omnizen.sim.worldgen.benchmark_worlds")
    ap.add_argument("--first", type=int, metavar="K", help="with --generated: only the first K")
    ap.add_argument("--behaviour", choices=("bug2", "plan"), default="bug2",
                    help="with --generated: the behaviour to run (plan: on the world's map)")
    ap.add_argument("--wheel-scale", type=float, default=1.0,
                    help="simulated wheel radius / robot.toml's (1.015: a +1.5 %% wheel)")
    args = ap.parse_args()
    global WHEEL_SCALE
    WHEEL_SCALE = args.wheel_scale
    if args.generated:
        generated(args.generated, args.first, args.behaviour)
        return
    if args.quick:
        worlds = [maze_world(4, 4, 0, cell=1.0), obstacle_field(0, size=(6.0, 5.0), count=5)]
        args.mazes = args.fields = 1
    else:
        worlds = [maze_world(5 + k % 2, 5 + k % 2, k, cell=1.0) for k in range(args.mazes)]
        worlds += [obstacle_field(k) for k in range(args.fields)]
    folder = Path(tempfile.mkdtemp(prefix="bench_behaviours_"))
    rows = []
    for i, world in enumerate(worlds):
        row = run(world, seed=i, folder=folder)
        rows.append(row)
        print(f"{row['world']:22s} {row['outcome']:11s} {row['sim_time_s']:7.1f} s sim "
              f"{row['wall_time_s']:6.1f} s wall  ratio {row['ratio']}  collisions {row['collisions']}",
              flush=True)
    mazes = [w for w in worlds if w.name.startswith("maze")]
    wf_rows = []
    for i, world in enumerate(mazes):
        row = run_wallfollow(world, seed=i, folder=folder)
        wf_rows.append(row)
        print(f"wallfollow {row['world']:22s} {row['outcome']:11s} {row['sim_time_s']:7.1f} s sim "
              f"{row['wall_time_s']:6.1f} s wall  ratio {row['ratio']}  collisions {row['collisions']}",
              flush=True)
    groups = {
        "all": summary(rows),
        "mazes": summary([r for r in rows if r["world"].startswith("maze")]) if args.mazes else None,
        "fields": summary([r for r in rows if r["world"].startswith("field")]) if args.fields else None,
        "wallfollow mazes": summary(wf_rows) if wf_rows else None,
    }
    RESULTS.mkdir(exist_ok=True)
    suffix = "_quick" if args.quick else ""
    machine = f"{platform.machine()}, Python {platform.python_version()}"
    (RESULTS / f"behaviours{suffix}.json").write_text(
        json.dumps({"machine": machine, "summary": groups, "runs": rows, "wallfollow_runs": wf_rows}, indent=1)
    )
    lines = [
        "# Behaviours benchmark: Bug2 and the right-hand rule in generated worlds",
        "",
        f"`benchmarks/bench_behaviours.py` on {machine}. The groups configs/bug2.toml and",
        "configs/wallfollow.toml in-process (`ScenarioRunner(in_process=True)`: the node classes on",
        "the in-memory bus, lockstep): MuJoCo simulator, fusion on encoders + GPS + compass, the",
        "behaviour node on sonar + IR and the fused pose, default parameters (right-hand",
        "boundary following, 0.3 m/s, 0.2 m clearance, body spinning at 1 rad/s; Bug2's per-goal",
        "timeout raised to 900 s). Shortest = grid",
        "A* (5 cm cells) on the occupancy inflated by the chassis radius; ratio = true path length /",
        "shortest. Rows `all`, `mazes`, `fields`: Bug2 to the world's goal; `wallfollow mazes`: the",
        "wall-follow node from the start until its estimate is within 0.3 m of the exit cell's centre.",
        "Wall time is on a shared 2-core machine (other jobs were running).",
        "",
    ]
    lines += summary_rows({k: v for k, v in groups.items() if v is not None})
    lines += [
        "",
        "| world | outcome | sim s | wall s | path m | A* m | ratio | hits | leaves | collisions | min clear m | pose RMSE m |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows + [dict(r, world=f"wallfollow {r['world']}", hits="", leaves="") for r in wf_rows]:
        lines.append(
            f"| {r['world']} | {r['outcome']} | {r['sim_time_s']} | {r['wall_time_s']} | {r['path_length_m']} | "
            f"{r['shortest_m']} | {r['ratio']} | {r['hits']} | {r['leaves']} | {r['collisions']} | "
            f"{r['min_clearance_m']} | {r['pose_rmse_m']} |"
        )
    (RESULTS / f"behaviours{suffix}.md").write_text("\n".join(lines) + "\n")
    print(json.dumps(groups["all"], indent=1))


def generated(count: int, first: int | None, behaviour: str = "bug2") -> None:
    """Bug2 (or `plan`, on the world's map, its reachable goals only) on the seeded world
    families: reached where the goal is reachable, reported unreachable where it is not (which
    `reference_path`, the planner's A*, confirms)."""
    folder = Path(tempfile.mkdtemp(prefix="bench_behaviours_"))
    rows = []
    for i, (world, reachable) in enumerate(benchmark_worlds(count)[:first]):
        if behaviour == "plan" and not reachable:
            continue
        row = run(world, seed=i, folder=folder) if behaviour == "bug2" else \
            row_of(world, run_group(world, "plan", i, 300.0, folder))
        row["goal_reachable"] = reachable
        row["correct"] = row["reached"] if reachable else row["outcome"] == UNREACHABLE
        rows.append(row)
        print(f"{row['world']:22s} {row['outcome']:11s} {row['sim_time_s']:7.1f} s sim "
              f"{row['wall_time_s']:6.1f} s wall  ratio {row['ratio']}  collisions {row['collisions']}",
              flush=True)
    groups = {
        "reachable": summary([r for r in rows if r["goal_reachable"]]),
        "unreachable": summary([r for r in rows if not r["goal_reachable"]]),
    }
    for family in ("two_rooms", "three_rooms", "corridor", "clutter"):
        sel = [r for r in rows if r["world"].startswith(family + "_seed")]
        if sel:
            groups[family] = summary(sel)
    groups = {k: v for k, v in groups.items() if v["runs"]}
    machine = f"{platform.machine()}, Python {platform.python_version()}"
    RESULTS.mkdir(exist_ok=True)
    tag = ("" if behaviour == "bug2" else f"_{behaviour}") + ("" if WHEEL_SCALE == 1.0 else f"_wheel{WHEEL_SCALE:g}")
    (RESULTS / f"behaviours_generated{tag}.json").write_text(
        json.dumps({"machine": machine, "summary": groups, "runs": rows}, indent=1))
    lines = [
        f"# Behaviours benchmark: {behaviour} in the generated world families",
        "",
        f"Sensors: {rows[0]['sensors'] if rows else '?'} (the robot's own; fusion told the start pose). "
        f"Simulated wheel radius x {WHEEL_SCALE:g} of robot.toml's.",
        "",
        f"`benchmarks/bench_behaviours.py --generated {count} --behaviour {behaviour}` on {machine}: "
        f"the group configs/{behaviour}.toml",
        "in-process, as for behaviours.md, on `omnizen.sim.worldgen.benchmark_worlds` (doors 0.8-1.0 m",
        "and corridors 0.8-0.9 m off the M-line, clutter). Success: reached where the goal is reachable,",
        "reported `unreachable` where it is not (a 0.3-0.45 m opening, or a pen round the goal).",
        "",
    ]
    lines += summary_rows(groups)
    lines += [
        "",
        "| world | goal reachable | outcome | true miss m | sim s | wall s | path m | A* m | ratio | pose RMSE m | hits | leaves | collisions | min clear m |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['world']} | {r['goal_reachable']} | {r['outcome']} | {r['true_miss_m']} | {r['sim_time_s']} | "
            f"{r['wall_time_s']} | {r['path_length_m']} | {r['shortest_m']} | {r['ratio']} | {r['pose_rmse_m']} | "
            f"{r['hits']} | {r['leaves']} | "
            f"{r['collisions']} | {r['min_clearance_m']} |"
        )
    (RESULTS / f"behaviours_generated{tag}.md").write_text("\n".join(lines) + "\n")
    print(json.dumps(groups, indent=1))


if __name__ == "__main__":
    main()
