"""The behaviour groups three ways: in-process, through processes in lockstep, free-running.

For each shipped world, Bug2 (and the wall follower where it has a job) run with seed 0 as
the group configs/<behaviour>.toml launches them (sim, kinematics, fusion on
encoders + GPS + compass, the behaviour node on sonar + IR), three times:

1. in-process: `ScenarioRunner(in_process=True)`, the group's node classes in this process
   on the in-memory bus, in lockstep (omnizen.stack.runtime.inprocess);
2. through processes, lockstep: `ScenarioRunner` launching the group through the supervisor
   (one process per node, a private router port and namespace), sim time waiting for every
   node (omnizen.stack.runtime.lockstep);
3. through processes, free-running: the same at `--speed max` with `lockstep=False` (the
   simulator does not wait for the nodes).

It reports whether 1 and 2 agree (the same outcome, path length within 1 mm, sim time within
0.05 s), and the wall time per sim second of each: medians, and the ratios lockstep /
free-running and in-process / through processes.

Run: .venv/bin/python benchmarks/bench_scenarios.py [--quick]
Writes benchmarks/results/scenarios.md and scenarios.json (--quick: scenarios_quick.*).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioResult, ScenarioRunner
from omnizen.stack.runtime.testing import private_network

RESULTS = Path(__file__).resolve().parent / "results"
SENSORS = "encoders+GPS+compass (fusion), sonar+IR (behaviour)"
# (world, behaviour, sim-time limit)
CASES = [
    ("empty", "bug2", 200.0), ("room", "bug2", 400.0), ("maze", "bug2", 600.0),
    ("obstacles", "bug2", 400.0), ("moving", "bug2", 400.0), ("enclosed", "bug2", 600.0),
    ("maze", "wallfollow", 600.0),
]
QUICK_CASES = [("empty", "bug2", 200.0), ("moving", "bug2", 400.0)]
MODES = ("in_process", "lockstep", "free_running")
PATH_TOLERANCE_M = 0.001
SIM_TIME_TOLERANCE_S = 0.05


def run(world: str, behaviour: str, max_time: float, mode: str) -> dict[str, Any]:
    opts = ScenarioOptions(world=world, behaviour=behaviour, speed="max", max_sim_time=max_time, seed=0,
                           in_process=mode == "in_process", lockstep=mode != "free_running")
    transport, ns = (None, None) if mode == "in_process" else private_network()
    with open(os.devnull, "w") as quiet:
        result: ScenarioResult = ScenarioRunner(opts, transport=transport, namespace=ns, log=quiet).run()
    sim = result.sim_time_s
    return {"outcome": result.outcome, "sim_time_s": result.sim_time_s, "wall_time_s": result.wall_time_s,
            "path_length_m": result.path_length_m, "collisions": result.collisions,
            "min_clearance_m": result.min_clearance_m, "pose_rmse_m": result.pose_rmse_m,
            "wall_per_sim_s": round(result.wall_time_s / sim, 3) if sim > 0 else None,
            "realtime_factor": round(sim / max(result.wall_time_s, 1e-9), 2)}


def agree(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return (a["outcome"] == b["outcome"] and abs(a["path_length_m"] - b["path_length_m"]) <= PATH_TOLERANCE_M
            and abs(a["sim_time_s"] - b["sim_time_s"]) <= SIM_TIME_TOLERANCE_S)


def correct(world: str, outcome: str) -> bool:
    return outcome == ("unreachable" if world == "enclosed" else "reached")


def median(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return round(statistics.median(vals), 3) if vals else None


def ratio(a: float | None, b: float | None) -> float | None:
    return round(a / b, 2) if a is not None and b else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"only {[c[:2] for c in QUICK_CASES]}")
    ap.add_argument("--cases", help="only these, e.g. maze:bug2,room:bug2 (results in scenarios_cases.*)")
    args = ap.parse_args(argv)
    cases = QUICK_CASES if args.quick else CASES
    if args.cases:
        wanted = [tuple(c.split(":")) for c in args.cases.split(",")]
        cases = [c for c in CASES if c[:2] in wanted]
        if len(cases) != len(wanted):
            ap.error(f"--cases: expected some of {[':'.join(c[:2]) for c in CASES]}")
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    rows = []
    for k, (world, behaviour, max_time) in enumerate(cases, 1):
        row: dict[str, Any] = {"world": world, "behaviour": behaviour}
        for mode in MODES:
            print(f"[{k}/{len(cases)}] {behaviour} in {world}: {mode} ...", file=sys.stderr, flush=True)
            row[mode] = run(world, behaviour, max_time, mode)
        row["agree"] = agree(row["in_process"], row["lockstep"])
        row["lockstep_over_free"] = ratio(row["lockstep"]["wall_per_sim_s"], row["free_running"]["wall_per_sim_s"])
        row["in_process_over_lockstep"] = ratio(row["in_process"]["wall_per_sim_s"], row["lockstep"]["wall_per_sim_s"])
        rows.append(row)
        print(json.dumps(row), flush=True)
    elapsed = time.monotonic() - t0
    wall_per_sim = {m: median([r[m]["wall_per_sim_s"] for r in rows]) for m in MODES}
    summary = {
        "cases": len(rows), "sensors": SENSORS,
        "agree_in_process_vs_processes": sum(r["agree"] for r in rows),
        "correct": {m: sum(correct(r["world"], r[m]["outcome"]) for r in rows) for m in MODES},
        "collisions": {m: sum(r[m]["collisions"] for r in rows) for m in MODES},
        "wall_per_sim_s_median": wall_per_sim,
        "realtime_factor_median": {m: median([r[m]["realtime_factor"] for r in rows]) for m in MODES},
        "lockstep_over_free_median": median([r["lockstep_over_free"] for r in rows]),
        "in_process_over_lockstep_median": median([r["in_process_over_lockstep"] for r in rows]),
        "load_start": round(load0, 1), "load_end": round(os.getloadavg()[0], 1), "wall_time_s": round(elapsed),
    }
    RESULTS.mkdir(exist_ok=True)
    suffix = "_cases" if args.cases else "_quick" if args.quick else ""
    (RESULTS / f"scenarios{suffix}.json").write_text(json.dumps({"summary": summary, "runs": rows}, indent=1))
    s = summary
    lines = [
        "# Scenarios: in-process, through processes in lockstep, free-running",
        "",
        "`benchmarks/bench_scenarios.py` (see its docstring). Seed 0, shipped worlds, the groups",
        f"configs/<behaviour>.toml as launched; sensors: {SENSORS}. in-process = the group's node",
        "classes in one process on the in-memory bus, lockstep; lockstep = through processes",
        "(supervisor, one process per node), sim time waiting for every node; free = through",
        "processes at `--speed max` without lockstep.",
        f"Run took {elapsed:.0f} s; load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end (2 cores, shared).",
        "",
        f"In-process and through processes (lockstep) agree (same outcome, path within "
        f"{1000 * PATH_TOLERANCE_M:.0f} mm, sim time within {SIM_TIME_TOLERANCE_S} s): "
        f"{s['agree_in_process_vs_processes']}/{len(rows)}. Correct outcome: "
        + ", ".join(f"{m} {s['correct'][m]}/{len(rows)}" for m in MODES) + "; collisions: "
        + ", ".join(f"{m} {s['collisions'][m]}" for m in MODES) + ".",
        "",
        "Wall time per sim second, median: " + ", ".join(f"{m} {wall_per_sim[m]} s" for m in MODES)
        + f"; lockstep / free-running {s['lockstep_over_free_median']}, "
        f"in-process / through processes (lockstep) {s['in_process_over_lockstep_median']} (medians of the per-case ratios).",
        "",
        "| world | behaviour | mode | outcome | sim s | wall s | wall s per sim s | × real time | path m | collisions | min clear m | pose RMSE m |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        for m in MODES:
            a = r[m]
            lines.append(f"| {r['world']} | {r['behaviour']} | {m} | {a['outcome']} | {a['sim_time_s']} | "
                         f"{a['wall_time_s']} | {a['wall_per_sim_s']} | {a['realtime_factor']} | {a['path_length_m']} | "
                         f"{a['collisions']} | {a['min_clearance_m']} | {a['pose_rmse_m']} |")
    lines += ["", "| world | behaviour | in-process = lockstep | lockstep / free (wall per sim s) | in-process / lockstep |",
              "| --- | --- | --- | --- | --- |"]
    lines += [f"| {r['world']} | {r['behaviour']} | {'yes' if r['agree'] else 'NO'} | {r['lockstep_over_free']} | "
              f"{r['in_process_over_lockstep']} |" for r in rows]
    (RESULTS / f"scenarios{suffix}.md").write_text("\n".join(lines) + "\n")
    print(json.dumps(summary))
    return 0 if s["agree_in_process_vs_processes"] == len(rows) and s["correct"]["in_process"] == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
