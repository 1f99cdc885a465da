"""Exploration benchmark: frontier exploration in the simulator, map accuracy vs the world.

In-process (omnizen.stack.evaluation.navigation_loop: mapper + frontier explorer + A* + path follower on
the MuJoCo simulator, ground-truth pose), for shipped worlds and seeds, with the robot's own
sensors (3 sonars + 6 IR) and with the optional lidar. Per run: outcome, sim/wall time,
distance driven, collisions, and the map against the world's occupancy raster:
- free coverage: fraction of the *reachable free space* (cells the inflated robot can reach
  from the start in the true world) mapped free (≤ 25);
- false obstacles: fraction of that space mapped occupied (≥ 65);
- walls: fraction of obstacle cells bordering the free space connected to the start with an
  occupied cell in the map within one cell;
- free (all): fraction of all the free space connected to the start mapped free, but for a
  10 cm band along the walls (what the multi-process scenarios report as `free`).
The scores are `omnizen.stack.evaluation.scenario.map_agreement`'s (`free_centre`, `false_obstacles`,
`walls`, `free`), the same the scenario runner reports for multi-process explorations.

Run: .venv/bin/python benchmarks/bench_explore.py [--quick]
Writes benchmarks/results/explore.md and explore.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

from omnizen.planners.clearance import NODE_PREFERRED_MARGIN, InflationConfig
from omnizen.planners.planner import PlannerConfig
from omnizen.sim.simulator import Simulator
from omnizen.stack.evaluation.navigation_loop import NavigationLoop
from omnizen.stack.evaluation.scenario import map_agreement
from omnizen.stack.mapping.mapping import MapperConfig, OccupancyMapper

RESULTS = Path(__file__).resolve().parent / "results"
MAX_SIM_TIME = 900.0


def run(world: str, seed: int, lidar: bool) -> dict[str, object]:
    sim = Simulator(world, seed=seed, lidar=lidar)
    truth = sim.world.occupancy(0.05).to_gridmap()
    # Planning through unknown space with the preferred margin, as the explore group's nodes do.
    inflation = InflationConfig(robot_radius=sim.robot.chassis_radius, safety_margin=0.05,
                                preferred_margin=NODE_PREFERRED_MARGIN, unknown_is_free=True)
    mapper = OccupancyMapper(
        MapperConfig(width=truth.width, height=truth.height, origin=truth.origin)
    )
    loop = NavigationLoop(sim, PlannerConfig(algorithm="astar", inflation=inflation), mapper=mapper)
    res = loop.explore(MAX_SIM_TIME)
    out: dict[str, object] = {
        "world": world,
        "seed": seed,
        "sensors": "sonar+ir+lidar" if lidar else "sonar+ir",
        "outcome": res.outcome,
        "sim_time": round(res.sim_time, 1),
        "wall_time": round(res.wall_time, 1),
        "distance": round(res.distance, 1),
        "targets": res.targets,
        "collisions": res.collisions,
        "min_clearance": round(res.min_clearance, 3),
    }
    scores = map_agreement(sim.world, mapper.to_gridmap().to_msg(), inflation=inflation)
    out.update(
        free_coverage=round(scores["free_centre"], 4), false_obstacles=round(scores["false_obstacles"], 4),
        walls=round(scores["walls"], 4), free_all=round(scores["free"], 4),
    )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one world, one seed")
    args = ap.parse_args(argv)
    worlds = ["room"] if args.quick else ["room", "obstacles", "maze"]
    seeds = [0] if args.quick else [0, 1]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    rows = []
    for lidar in (False, True):
        for world in worlds:
            for seed in seeds:
                row = run(world, seed, lidar)
                rows.append(row)
                print(json.dumps(row), flush=True)
    wall = time.perf_counter() - t0
    lines = [
        "# Exploration benchmark",
        "",
        "`benchmarks/bench_explore.py` (see its docstring): frontier exploration in the simulator,",
        "ground-truth pose, map scored against the world's raster. Target: ≥ 95 % of the reachable",
        "free space mapped free.",
        f"Run took {wall:.0f} s wall; load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (2 cores, shared).",
        "",
        "| world | seed | sensors | outcome | sim s | wall s | driven m | collisions | free coverage | false obstacles | walls | free (all) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['world']} | {r['seed']} | {r['sensors']} | {r['outcome']} | {r['sim_time']} | {r['wall_time']} | "
            f"{r['distance']} | {r['collisions']} | {r['free_coverage']:.3f} | {r['false_obstacles']:.4f} | {r['walls']:.3f} | {r['free_all']:.3f} |"
        )
    for sensors in ("sonar+ir", "sonar+ir+lidar"):
        sel = [r for r in rows if r["sensors"] == sensors]
        if sel:
            cov = [float(r["free_coverage"]) for r in sel]  # type: ignore[arg-type]
            lines.append(
                f"\n{sensors}: free coverage mean {statistics.fmean(cov):.3f}, min {min(cov):.3f}; "
                f"explored {sum(r['outcome'] == 'explored' for r in sel)}/{len(sel)}; "
                f"collisions {sum(int(r['collisions']) for r in sel)}."  # type: ignore[call-overload]
            )
    RESULTS.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (RESULTS / f"explore{suffix}.md").write_text("\n".join(lines) + "\n")
    (RESULTS / f"explore{suffix}.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
