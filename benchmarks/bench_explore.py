"""Exploration benchmark: frontier exploration in the simulator, map accuracy vs the world.

The explore group (configs/explore.toml: simulator, kinematics, fusion on encoders + GPS +
compass, mapper, A* planner, path follower, explore node) run in-process by
`ScenarioRunner(in_process=True)`: the group's node classes on the in-memory bus, in
lockstep, navigating and mapping on the fused pose. Shipped worlds and seeds, with the
robot's own range sensors (3 sonars + 6 IR) and with the optional lidar. Per run: outcome
(`reached`: no reachable frontier left), sim/wall time, distance driven, collisions, and the
map against the world's occupancy raster:
- free coverage: fraction of the *reachable free space* (cells the inflated robot can reach
  from the start in the true world) mapped free (≤ 25);
- false obstacles: fraction of that space mapped occupied (≥ 65);
- walls: fraction of obstacle cells bordering the free space connected to the start with an
  occupied cell in the map within one cell;
- free (all): fraction of all the free space connected to the start mapped free, but for a
  10 cm band along the walls.
The scores are `omnizen.stack.evaluation.scenario.map_agreement`'s (`free_centre`,
`false_obstacles`, `walls`, `free`), as the scenario runner reports them.

Run: .venv/bin/python benchmarks/bench_explore.py [--quick]
Writes benchmarks/results/explore.md and explore.json (--quick: the room, seed 0, with the
lidar only; explore_quick.*).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioRunner

RESULTS = Path(__file__).resolve().parent / "results"
MAX_SIM_TIME = 900.0
POSE = "fused: encoders+GPS+compass"


def run(world: str, seed: int, lidar: bool) -> dict[str, object]:
    opts = ScenarioOptions(world=world, behaviour="explore", seed=seed, lidar=lidar, in_process=True,
                           max_sim_time=MAX_SIM_TIME)
    res = ScenarioRunner(opts).run()
    out: dict[str, object] = {
        "world": world,
        "seed": seed,
        "sensors": "sonar+ir+lidar" if lidar else "sonar+ir",
        "outcome": res.outcome,
        "sim_time": round(res.sim_time_s, 1),
        "wall_time": round(res.wall_time_s, 1),
        "distance": round(res.path_length_m, 1),
        "collisions": res.collisions,
        "min_clearance": round(res.min_clearance_m, 3),
        "pose_rmse": round(res.pose_rmse_m, 3),
    }
    scores = res.map_agreement or {k: float("nan") for k in ("free_centre", "false_obstacles", "walls", "free")}
    out.update(
        free_coverage=round(scores["free_centre"], 4), false_obstacles=round(scores["false_obstacles"], 4),
        walls=round(scores["walls"], 4), free_all=round(scores["free"], 4),
    )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the room, seed 0, with the lidar")
    args = ap.parse_args(argv)
    worlds = ["room"] if args.quick else ["room", "obstacles", "maze"]
    seeds = [0] if args.quick else [0, 1]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    rows = []
    for lidar in (True,) if args.quick else (False, True):
        for world in worlds:
            for seed in seeds:
                row = run(world, seed, lidar)
                rows.append(row)
                print(json.dumps(row), flush=True)
    wall = time.perf_counter() - t0
    lines = [
        "# Exploration benchmark",
        "",
        "`benchmarks/bench_explore.py` (see its docstring): the explore group (configs/explore.toml)",
        f"in-process on the in-memory bus, lockstep; pose {POSE}; map scored against the world's",
        "raster. Outcome `reached`: no reachable frontier left. Target: ≥ 95 % of the reachable",
        "free space mapped free.",
        f"Run took {wall:.0f} s wall; load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (2 cores, shared).",
        "",
        "| world | seed | sensors | outcome | sim s | wall s | driven m | collisions | pose RMSE m | free coverage | false obstacles | walls | free (all) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['world']} | {r['seed']} | {r['sensors']} | {r['outcome']} | {r['sim_time']} | {r['wall_time']} | "
            f"{r['distance']} | {r['collisions']} | {r['pose_rmse']} | {r['free_coverage']:.3f} | {r['false_obstacles']:.4f} | {r['walls']:.3f} | {r['free_all']:.3f} |"
        )
    for sensors in ("sonar+ir", "sonar+ir+lidar"):
        sel = [r for r in rows if r["sensors"] == sensors]
        if sel:
            cov = [float(r["free_coverage"]) for r in sel]  # type: ignore[arg-type]
            lines.append(
                f"\n{sensors}: free coverage mean {statistics.fmean(cov):.3f}, min {min(cov):.3f}; "
                f"explored {sum(r['outcome'] == 'reached' for r in sel)}/{len(sel)}; "
                f"collisions {sum(int(r['collisions']) for r in sel)}."  # type: ignore[call-overload]
            )
    RESULTS.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (RESULTS / f"explore{suffix}.md").write_text("\n".join(lines) + "\n")
    (RESULTS / f"explore{suffix}.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
