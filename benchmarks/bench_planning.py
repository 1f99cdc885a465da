"""Planning benchmark: RRT* (OMPL) vs A* vs a near-shortest reference, same maps, same run.

Maps: 20 seeded random obstacle fields (omnizen.planners.synthetic, 10 m × 10 m, start (1, 1),
goal (9, 9)), 8 seeded mazes from the simulator's generator (omnizen.sim.maze.maze_world) and
the shipped worlds that have a goal. Resolution 5 cm; inflation = chassis radius (RobotSpec)
+ 5 cm margin.

Per map and planner: success, path length, planning time (including building the clearance
field). Planners:
- `astar`:  Planner facade, A* (8-connected) then shortcut + tighten smoothing;
- `rrtstar`: Planner facade, A* reference first, RRT* with early stop at 1.02 × A* raw length
             within the 1 s query budget, then the same smoothing; A* fallback if RRT* finds
             nothing, and the shorter smoothed path of the two is returned ("RRT* own" is
             RRT*'s smoothed path either way: the number the 5 % target is about);
- `rrt_only`: RRT* alone (no A* reference: stop within 2 % of the straight line, else at the
             1 s budget), smoothed — what OMPL achieves by itself;
- `astar_roomy`: `astar` with the planner node's preferred margin (0.15 m): first planned at
             that margin, at the safety margin when no path keeps it or it is > 1.2 × longer.
             Reported: its length against `astar`'s and both paths' smallest clearance.
"Shortest" reference: Dijkstra on the 16-connected lattice of traversable cells (every edge
checked with the continuous motion check), then the same smoothing with more rounds. It is an
upper bound on the true shortest path at this inflation (a 16-connected lattice is within
2.6 % of Euclidean before smoothing; smoothing pulls it taut in its homotopy class), and the
best path any planner found is reported as well.

Run: .venv/bin/python benchmarks/bench_planning.py [--quick]
Writes benchmarks/results/planning.md and planning.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from ompl import util as ou
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from omnizen.planners.clearance import NODE_PREFERRED_MARGIN, ClearanceMap, InflationConfig
from omnizen.planners.planner import Planner, PlannerConfig
from omnizen.planners.rrtstar import RRTStarConfig
from omnizen.planners.smoothing import path_length, smooth_path
from omnizen.planners.synthetic import random_obstacle_map
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import load_robot

RESULTS = Path(__file__).resolve().parent / "results"
RESOLUTION = 0.05
MARGIN = 0.05


@dataclass
class Case:
    name: str
    grid: GridMap
    start: tuple[float, float]
    goal: tuple[float, float]


@dataclass
class Row:
    case: str
    straight: float
    reference: float
    results: dict[str, dict[str, float | str | bool]] = field(default_factory=dict)


def cases(quick: bool) -> list[Case]:
    out = [
        Case(
            f"random_{seed:02d}",
            random_obstacle_map(seed, resolution=RESOLUTION),
            (1.0, 1.0),
            (9.0, 9.0),
        )
        for seed in range(6 if quick else 20)
    ]
    try:
        from omnizen.sim.maze import maze_world
        from omnizen.sim.world import load_world, shipped_worlds
    except ImportError:  # the simulator is optional for this benchmark
        return out
    for seed in range(2 if quick else 8):
        w = maze_world(7, 7, seed, cell=1.2)
        out.append(
            Case(f"maze7x7_{seed}", w.occupancy(RESOLUTION).to_gridmap(), w.start[:2], w.goal)
        )  # type: ignore[arg-type]
    for name in shipped_worlds():
        w = load_world(name)
        if w.goal is not None and not w.movers:
            out.append(
                Case(f"world_{name}", w.occupancy(RESOLUTION).to_gridmap(), w.start[:2], w.goal)
            )
    return out


_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, -2), (2, -1))


def reference_path(cmap: ClearanceMap, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """Near-shortest path: 16-connected lattice Dijkstra with continuous edge checks, smoothed."""
    grid = cmap.grid
    trav = cmap.traversable
    rows, cols = trav.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    src, dst, w = [], [], []
    for dr, dc in _OFFSETS:
        r0, r1 = 0, rows - dr
        c0, c1 = max(0, -dc), cols - max(0, dc)
        ok = trav[r0:r1, c0:c1] & trav[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        a = idx[r0:r1, c0:c1][ok]
        b = idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok]
        ax, ay = grid.cell_to_world(a // cols, a % cols)
        bx, by = grid.cell_to_world(b // cols, b % cols)
        valid = cmap.segments_valid(np.column_stack([ax, ay]), np.column_stack([bx, by]))
        src.append(a[valid])
        dst.append(b[valid])
        w.append(np.full(int(valid.sum()), math.hypot(dr, dc)))
    graph = csr_matrix(
        (np.concatenate(w), (np.concatenate(src), np.concatenate(dst))), shape=(rows * cols,) * 2
    )
    sr, sc = (int(v) for v in grid.world_to_cell(start[0], start[1]))
    gr, gc = (int(v) for v in grid.world_to_cell(goal[0], goal[1]))
    s, g = sr * cols + sc, gr * cols + gc
    dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[g]):
        return None
    chain = [g]
    while chain[-1] != s:
        chain.append(int(pred[chain[-1]]))
    chain.reverse()
    cells = np.array(chain)
    cx, cy = grid.cell_to_world(cells // cols, cells % cols)
    pts = np.column_stack([cx, cy])
    pts[0], pts[-1] = start, goal
    if not cmap.path_valid(pts):
        pts = np.vstack([start, np.column_stack([cx, cy]), goal])
    return smooth_path(pts, cmap, tighten_rounds=8)


def run_case(case: Case, inflation: InflationConfig) -> Row:
    start, goal = np.array(case.start, dtype=float), np.array(case.goal, dtype=float)
    planners = {
        "astar": PlannerConfig(algorithm="astar", inflation=inflation),
        "rrtstar": PlannerConfig(
            algorithm="rrtstar", inflation=inflation, rrtstar=RRTStarConfig(time_budget=1.0)
        ),
        "rrt_only": PlannerConfig(
            algorithm="rrtstar",
            inflation=inflation,
            astar_reference=False,
            fallback_to_astar=False,
            rrtstar=RRTStarConfig(time_budget=1.0),
        ),
        "astar_roomy": PlannerConfig(
            algorithm="astar", inflation=replace(inflation, preferred_margin=NODE_PREFERRED_MARGIN)
        ),
    }
    cmap = ClearanceMap(case.grid, inflation)
    ref = reference_path(cmap, start, goal)
    row = Row(
        case.name,
        float(np.hypot(*(goal - start))),
        path_length(ref) if ref is not None else math.inf,
    )
    for name, cfg in planners.items():
        planner = Planner(cfg)
        t0 = time.perf_counter()
        planner.set_map(case.grid)
        res = planner.plan(start, goal)
        elapsed = time.perf_counter() - t0
        row.results[name] = {
            "ok": res.ok,
            "by": res.algorithm,
            "length": res.length if res.ok else math.inf,
            "raw_length": res.raw_length if res.ok else math.inf,
            "time": elapsed,
            "rrt_time": float(res.details.get("rrt_time", 0.0)),
            # RRT*'s own smoothed path, even when the facade kept the shorter A* one
            "rrt_length": float(
                res.details.get(
                    "rrt_length", res.length if res.algorithm == "rrtstar" else math.inf
                )
            ),
            "astar_smoothed_length": float(res.details.get("astar_smoothed_length", math.nan)),
            "astar_time": float(res.details.get("astar_time", 0.0)),
            "valid": bool(res.ok and planner.cmap is not None and planner.cmap.path_valid(res.xy)),
            # chassis edge to the nearest obstacle along the path (m)
            "clearance": float(cmap.segments_min_clearance(res.xy[:-1], res.xy[1:]).min()) - inflation.robot_radius
            if res.ok and len(res.xy) > 1 else math.nan,
            "margin": float(res.details.get("margin", math.nan)),
        }
    return row


def summarise(rows: list[Row]) -> dict[str, object]:
    solvable = [r for r in rows if math.isfinite(r.reference)]
    out: dict[str, object] = {"maps": len(rows), "solvable": len(solvable)}
    for name in ("astar", "rrtstar", "rrt_only"):
        res = [r.results[name] for r in solvable]
        ok = [x for x in res if x["ok"]]
        own = [x for x in ok if x["by"] != "astar (fallback)"] if name != "astar" else ok
        times = [float(x["time"]) for x in res]
        vs_ref = [
            float(x["length"]) / r.reference for r, x in zip(solvable, res, strict=True) if x["ok"]
        ]
        out[name] = {
            "success": len(ok) / max(len(res), 1),
            "own_solution": len(own) / max(len(res), 1),
            "all_valid": all(bool(x["valid"]) for x in ok),
            "time_median": statistics.median(times) if times else math.nan,
            "time_max": max(times) if times else math.nan,
            "length_vs_reference_mean": statistics.fmean(vs_ref) if vs_ref else math.nan,
            "length_vs_reference_max": max(vs_ref) if vs_ref else math.nan,
        }
    # RRT*'s own smoothed path (also when the facade kept the shorter A* one) vs A*'s.
    own_rrt = [
        r
        for r in solvable
        if r.results["astar"]["ok"] and math.isfinite(float(r.results["rrtstar"]["rrt_length"]))
    ]
    ratio = [
        float(r.results["rrtstar"]["rrt_length"]) / float(r.results["astar"]["length"])
        for r in own_rrt
    ]
    out["rrtstar_vs_astar"] = {
        "maps_with_rrt_path": len(own_rrt),
        "mean": statistics.fmean(ratio) if ratio else math.nan,
        "max": max(ratio) if ratio else math.nan,
        "within_5pct_of_those": sum(x <= 1.05 for x in ratio) / max(len(ratio), 1),
        "within_5pct_of_all": sum(x <= 1.05 for x in ratio) / max(len(solvable), 1),
        "facade_vs_astar_max": max(
            (
                float(r.results["rrtstar"]["length"]) / float(r.results["astar"]["length"])
                for r in solvable
                if r.results["astar"]["ok"] and r.results["rrtstar"]["ok"]
            ),
            default=math.nan,
        ),
    }
    pairs = [(r.results["astar"], r.results["astar_roomy"]) for r in solvable
             if r.results["astar"]["ok"] and r.results["astar_roomy"]["ok"]]
    out["preferred_margin"] = {
        "maps": len(pairs),
        "kept_preferred": sum(float(b["margin"]) == NODE_PREFERRED_MARGIN for _, b in pairs) / max(len(pairs), 1),
        "length_ratio_median": statistics.median(float(b["length"]) / float(a["length"]) for a, b in pairs)
        if pairs else math.nan,
        "length_ratio_max": max((float(b["length"]) / float(a["length"]) for a, b in pairs), default=math.nan),
        "clearance_median_astar": statistics.median(float(a["clearance"]) for a, _ in pairs) if pairs else math.nan,
        "clearance_median_roomy": statistics.median(float(b["clearance"]) for _, b in pairs) if pairs else math.nan,
        "time_ratio_median": statistics.median(float(b["time"]) / float(a["time"]) for a, b in pairs)
        if pairs else math.nan,
    }
    return out


def write_markdown(
    rows: list[Row],
    summary: dict[str, object],
    inflation: InflationConfig,
    wall: float,
    load: tuple[float, float],
) -> str:
    s = summary
    lines = [
        "# Planning benchmark",
        "",
        "`benchmarks/bench_planning.py` — see its docstring for the maps, planners and the",
        "definition of the reference (near-shortest) path. Lengths in m, times in s (wall clock,",
        "including the clearance field build; machine shared with other jobs).",
        f"Inflation {inflation.robot_radius:.2f} m robot radius + {inflation.safety_margin:.2f} m margin, "
        f"resolution {RESOLUTION} m. {s['maps']} maps ({s['solvable']} solvable). Run took {wall:.0f} s;",
        f"load average {load[0]:.1f} at the start, {load[1]:.1f} at the end (2 cores shared by other",
        "jobs: times grow with the load, and the 1 s budget is wall clock).",
        "",
        "## Summary",
        "",
        "| planner | success | own solution | median time | max time | length / reference (mean, max) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name in ("astar", "rrtstar", "rrt_only"):
        d = s[name]
        assert isinstance(d, dict)
        lines.append(
            f"| {name} | {d['success']:.0%} | {d['own_solution']:.0%} | {d['time_median']:.3f} | "
            f"{d['time_max']:.3f} | {d['length_vs_reference_mean']:.4f}, {d['length_vs_reference_max']:.4f} |"
        )
    rv = s["rrtstar_vs_astar"]
    pm = s["preferred_margin"]
    assert isinstance(rv, dict) and isinstance(pm, dict)
    lines += [
        "",
        f"RRT*'s own smoothed path / A*'s smoothed path, on the {rv['maps_with_rrt_path']} maps where RRT* "
        f"found one: mean {rv['mean']:.4f}, max {rv['max']:.4f}; within 5 %: {rv['within_5pct_of_those']:.0%} "
        f"of those, {rv['within_5pct_of_all']:.0%} of all solvable maps. The facade (which keeps the shorter "
        f"of the two) is at most {rv['facade_vs_astar_max']:.4f} × A*.",
        "",
        '"own solution": RRT* found a path itself (no A* fallback). All returned paths',
        "re-checked collision free: "
        + ", ".join(f"{n} {s[n]['all_valid']}" for n in ("astar", "rrtstar", "rrt_only"))
        + ".",  # type: ignore[index]
        "",
        "## Preferred margin (`astar_roomy`)",
        "",
        f"A* with the planner node's preferred margin ({NODE_PREFERRED_MARGIN:.2f} m) against plain A* on the same "
        f"{pm['maps']} maps: it kept that margin on {pm['kept_preferred']:.0%} of them (else it fell back to the "
        f"{inflation.safety_margin:.2f} m safety margin). Path length ratio median {pm['length_ratio_median']:.3f}, "
        f"max {pm['length_ratio_max']:.3f}. Smallest chassis-to-obstacle clearance along the path (the conservative "
        f"distance field), median: "
        f"{pm['clearance_median_astar']:.3f} m plain, {pm['clearance_median_roomy']:.3f} m with the preferred margin. Planning time ratio median "
        f"{pm['time_ratio_median']:.2f} (an extra A* search at the safety margin bounds the detour).",
        "",
        "## Per map",
        "",
        "| map | straight | reference | A* raw | A* | A* time | RRT* own | facade | by | facade time | RRT* alone | alone time |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]

    def f(v: object) -> str:
        return f"{v:.3f}" if isinstance(v, float) and math.isfinite(v) else "—"

    for r in rows:
        a, b, c = r.results["astar"], r.results["rrtstar"], r.results["rrt_only"]
        lines.append(
            f"| {r.case} | {f(r.straight)} | {f(r.reference)} | {f(a['raw_length'])} | {f(a['length'])} | "
            f"{f(a['time'])} | {f(b['rrt_length'])} | {f(b['length'])} | {b['by'] or 'none'} | {f(b['time'])} | "
            f"{f(c['length'])} | {f(c['time'])} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer maps (smoke run)")
    args = ap.parse_args(argv)
    ou.RNG.setSeed(1)  # OMPL's sampler: one seed per process, set before any planner exists
    robot = load_robot()
    inflation = InflationConfig(robot_radius=robot.chassis_radius, safety_margin=MARGIN)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    rows = []
    for case in cases(args.quick):
        row = run_case(case, inflation)
        rows.append(row)
        print(
            f"{row.case:22s} ref {row.reference:7.3f}  "
            + "  ".join(f"{k} {v['length']:7.3f} {v['time']:.2f}s" for k, v in row.results.items()),
            flush=True,
        )
    wall = time.perf_counter() - t0
    summary = summarise(rows)
    RESULTS.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (RESULTS / f"planning{suffix}.md").write_text(
        write_markdown(rows, summary, inflation, wall, (load0, os.getloadavg()[0]))
    )
    payload = {
        "summary": summary,
        "rows": [
            {"case": r.case, "straight": r.straight, "reference": r.reference, **r.results}
            for r in rows
        ],
    }
    (RESULTS / f"planning{suffix}.json").write_text(json.dumps(payload, indent=1, default=str))
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
