"""One seed, one run: the maze with seed 3, three ways, for Bug2, planning and exploration.

Issue 14's acceptance: `omnizen scenario maze --behaviour B --seed 3` run
1. through processes with a CPU-bound process beside it (twice), and
2. once with `--in-process`,
gives the same outcome, path length within 1 mm, sim time within 0.05 s (and, exploring,
map agreement within 0.001). The runs are the groups as configs/<behaviour>.toml launches
them, in lockstep (the scenario default): fusion on encoders + GPS + compass, the behaviour
on sonar + IR; the planner seeded from the run (RRT*: a fixed iteration count).

Run: .venv/bin/python benchmarks/bench_determinism.py [--behaviours bug2,plan,explore]
Writes benchmarks/results/determinism.md and determinism.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioRunner
from omnizen.stack.runtime.supervisor import dies_with_this_process
from omnizen.stack.runtime.testing import private_network

RESULTS = Path(__file__).resolve().parent / "results"
SENSORS = "encoders+GPS+compass (fusion), sonar+IR (behaviour, mapper)"
WAYS = ("processes, CPU hog beside", "processes, CPU hog beside (again)", "in-process")
PATH_TOLERANCE_M = 0.001
SIM_TIME_TOLERANCE_S = 0.05
MAP_TOLERANCE = 0.001


def run(behaviour: str, in_process: bool, seed: int) -> dict[str, Any]:
    opts = ScenarioOptions(world="maze", behaviour=behaviour, seed=seed, in_process=in_process)
    transport, ns = (None, None) if in_process else private_network()
    hog = None if in_process else subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                                   preexec_fn=dies_with_this_process())
    try:
        with open(os.devnull, "w") as quiet:
            r = ScenarioRunner(opts, transport=transport, namespace=ns, log=quiet).run()
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    return {"outcome": r.outcome, "sim_time_s": r.sim_time_s, "wall_time_s": r.wall_time_s,
            "path_length_m": r.path_length_m, "collisions": r.collisions,
            "map_agreement": r.map_agreement}


def agree(a: dict[str, Any], b: dict[str, Any]) -> bool:
    same = (a["outcome"] == b["outcome"] and abs(a["path_length_m"] - b["path_length_m"]) <= PATH_TOLERANCE_M
            and abs(a["sim_time_s"] - b["sim_time_s"]) <= SIM_TIME_TOLERANCE_S)
    if a["map_agreement"] or b["map_agreement"]:
        ma, mb = a["map_agreement"] or {}, b["map_agreement"] or {}
        same = same and ma.keys() == mb.keys() and all(abs(ma[k] - mb[k]) <= MAP_TOLERANCE for k in ma)
    return same


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--behaviours", default="bug2,plan,explore")
    p.add_argument("--seed", type=int, default=3)
    args = p.parse_args(argv)
    rows: dict[str, list[dict[str, Any]]] = {}
    for behaviour in args.behaviours.split(","):
        rows[behaviour] = []
        for way in WAYS:
            t0 = time.monotonic()
            result = run(behaviour, in_process=way == "in-process", seed=args.seed)
            rows[behaviour].append({"way": way, **result})
            print(f"{behaviour:<8} {way:<34} {result['outcome']:<10} {result['sim_time_s']:8.2f} s sim "
                  f"{result['path_length_m']:8.3f} m  {time.monotonic() - t0:6.1f} s wall", flush=True)
    lines = [f"# One seed, one run (maze, seed {args.seed})", "",
             f"Run {time.strftime('%Y-%m-%d %H:%M')} by `benchmarks/bench_determinism.py`; sensors: {SENSORS}. "
             "The process runs had a CPU-bound process beside them (2 cores).", "",
             "| behaviour | run | outcome | sim time (s) | path (m) | collisions | free_centre | wall (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    verdicts = {}
    for behaviour, runs in rows.items():
        for r in runs:
            fc = (r["map_agreement"] or {}).get("free_centre")
            lines.append(f"| {behaviour} | {r['way']} | {r['outcome']} | {r['sim_time_s']:.3f} | "
                         f"{r['path_length_m']:.3f} | {r['collisions']} | {'' if fc is None else f'{fc:.4f}'} | "
                         f"{r['wall_time_s']:.1f} |")
        verdicts[behaviour] = all(agree(runs[0], r) for r in runs[1:])
    lines += ["", "Agreement (same outcome, path within 1 mm, sim time within 0.05 s, map scores within "
              "0.001): " + ", ".join(f"{b} {'yes' if v else '**no**'}" for b, v in verdicts.items()), ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "determinism.md").write_text("\n".join(lines))
    (RESULTS / "determinism.json").write_text(json.dumps({"runs": rows, "agree": verdicts}, indent=1))
    print("\n".join(lines))
    return 0 if all(verdicts.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
