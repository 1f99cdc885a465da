"""The main jobs through real processes, beside the same behaviour in-process, in one run.

For each shipped world: Bug2 (and the wall follower where it has a job) run twice,
1. in-process: the behaviour core on a PoseEKF in the same Python process as the simulator
   (`omnizen.stack.evaluation.closed_loop`), zero latency, and
2. through the supervisor: `ScenarioRunner` at `--speed max` (sim, kinematics, fusion and the
   behaviour node as separate processes, a private router port and namespace),
so the table shows whether the peer-to-peer stack drives the course the in-process loop
does, and how fast the whole chain runs against real time on this machine.

Run: .venv/bin/python benchmarks/bench_scenarios.py
Writes benchmarks/results/scenarios.md and scenarios.json.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from omnizen.sim.simulator import Simulator
from omnizen.stack.behaviours.bug2 import REACHED, Bug2
from omnizen.stack.behaviours.wallfollow import WallFollower, WallFollowParams
from omnizen.stack.core.robot import load_robot
from omnizen.stack.evaluation.closed_loop import run_closed_loop
from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioRunner
from omnizen.stack.runtime.testing import private_network

RESULTS = Path(__file__).resolve().parent / "results"
ROBOT = load_robot()
# (world, behaviour, sim-time limit)
CASES = [
    ("empty", "bug2", 200.0), ("room", "bug2", 400.0), ("maze", "bug2", 400.0),
    ("obstacles", "bug2", 400.0), ("moving", "bug2", 400.0), ("enclosed", "bug2", 600.0),
    ("maze", "wallfollow", 600.0),
]


def in_process(world: str, behaviour: str, max_time: float) -> dict[str, Any]:
    sim = Simulator(world=world, seed=0)
    goal = np.asarray(sim.world.goal)
    if behaviour == "bug2":
        core: Any = Bug2(ROBOT)
        core.set_goal(tuple(goal), sim.truth(), 0.0)
        res = run_closed_loop(sim, core, max_time=max_time, stop_when=lambda t, p: not core.active)
        outcome = core.status.outcome or "timed_out"
    else:
        core = WallFollower(ROBOT, WallFollowParams(side="right"))
        res = run_closed_loop(sim, core, max_time=max_time,
                              stop_when=lambda t, p: bool(np.hypot(*(p[:2] - goal)) < 0.3))
        outcome = REACHED if np.hypot(*(res.truth[-1, :2] - goal)) < 0.3 else "timed_out"
    return {"outcome": outcome, "sim_time_s": round(res.sim_time, 1), "wall_time_s": round(res.wall_time, 1),
            "path_length_m": round(res.path_length, 2), "collisions": res.collisions}


def through_processes(world: str, behaviour: str, max_time: float) -> dict[str, Any]:
    transport, ns = private_network()
    opts = ScenarioOptions(world=world, behaviour=behaviour, speed="max", max_sim_time=max_time)
    with open(os.devnull, "w") as quiet:
        result = ScenarioRunner(opts, transport=transport, namespace=ns, log=quiet).run()
    return {"outcome": result.outcome, "sim_time_s": round(result.sim_time_s, 1),
            "wall_time_s": round(result.wall_time_s, 1), "path_length_m": round(result.path_length_m, 2),
            "collisions": result.collisions, "min_clearance_m": round(result.min_clearance_m, 3),
            "pose_rmse_m": round(result.pose_rmse_m, 3),
            "realtime_factor": round(result.sim_time_s / max(result.wall_time_s, 1e-9), 1)}


def correct(world: str, outcome: str) -> bool:
    return outcome == ("unreachable" if world == "enclosed" else REACHED)


def main() -> int:
    RESULTS.mkdir(exist_ok=True)
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    rows = []
    for k, (world, behaviour, max_time) in enumerate(CASES, 1):
        print(f"[{k}/{len(CASES)}] {behaviour} in {world}: in-process ...", file=sys.stderr, flush=True)
        local = in_process(world, behaviour, max_time)
        print(f"[{k}/{len(CASES)}] {behaviour} in {world}: through processes ...", file=sys.stderr, flush=True)
        peers = through_processes(world, behaviour, max_time)
        rows.append({"world": world, "behaviour": behaviour, "in_process": local, "processes": peers})
        print(json.dumps(rows[-1]), flush=True)
    elapsed = time.monotonic() - t0
    ok = sum(correct(r["world"], r["processes"]["outcome"]) for r in rows)
    same = sum(r["in_process"]["outcome"] == r["processes"]["outcome"] for r in rows)
    path_ratio = [r["processes"]["path_length_m"] / r["in_process"]["path_length_m"]
                  for r in rows if r["in_process"]["path_length_m"] > 0]
    summary = {"cases": len(rows), "correct_through_processes": ok, "same_outcome": same,
               "path_ratio_median": round(float(np.median(path_ratio)), 3),
               "collisions": sum(r["processes"]["collisions"] for r in rows),
               "realtime_factor_median": float(np.median([r["processes"]["realtime_factor"] for r in rows])),
               "load_start": round(load0, 1), "load_end": round(os.getloadavg()[0], 1),
               "wall_time_s": round(elapsed)}
    (RESULTS / "scenarios.json").write_text(json.dumps({"summary": summary, "runs": rows}, indent=1))
    lines = [
        "# Scenarios through real processes vs in-process",
        "",
        "`benchmarks/bench_scenarios.py` (see its docstring). Seed 0, shipped worlds; through processes",
        "= `ScenarioRunner` at `--speed max` (sim, kinematics, fusion, behaviour as separate processes,",
        "navigating on the fused pose; the in-process loop on a PoseEKF without GPS).",
        f"Run took {elapsed:.0f} s; load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (2 cores).",
        "",
        f"Correct outcome through processes: {ok}/{len(rows)}; same outcome as in-process: {same}/{len(rows)}; "
        f"path length through processes / in-process: median {summary['path_ratio_median']}; "
        f"collisions {summary['collisions']}; real-time factor (sim s per wall s) median {summary['realtime_factor_median']}.",
        "",
        "| world | behaviour | in-process | sim s | path m | processes | sim s | wall s | × real time | path m | collisions | min clear m | pose RMSE m |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        a, b = r["in_process"], r["processes"]
        lines.append(f"| {r['world']} | {r['behaviour']} | {a['outcome']} | {a['sim_time_s']} | {a['path_length_m']} | "
                     f"{b['outcome']} | {b['sim_time_s']} | {b['wall_time_s']} | {b['realtime_factor']} | "
                     f"{b['path_length_m']} | {b['collisions']} | {b['min_clearance_m']} | {b['pose_rmse_m']} |")
    (RESULTS / "scenarios.md").write_text("\n".join(lines) + "\n")
    print(json.dumps(summary))
    return 0 if ok == len(rows) and not math.isnan(summary["path_ratio_median"]) else 1


if __name__ == "__main__":
    sys.exit(main())
