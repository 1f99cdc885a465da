"""Chaos: Bug2 through the maze while a random node is SIGKILLed every 20 s of sim time.

Issue 18's acceptance: `omnizen scenario maze --behaviour bug2 --chaos 20 --json` reaches the
goal with 0 collisions and `restarts` >= 3, for three seeds. Each run is that command, as a
user types it (through processes, lockstep, the robot's own sensors), on a private router
port and namespace; the kills (node, when, when it was back, how long the robot took to
stand still, from truth) come from the result's `kills`.

Run: .venv/bin/python benchmarks/bench_chaos.py [--seeds 0,1,2] [--period 20]
Writes benchmarks/results/chaos.md and chaos.json.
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

from omnizen.stack.runtime.supervisor import dies_with_this_process
from omnizen.stack.runtime.testing import private_network

RESULTS = Path(__file__).resolve().parent / "results"
REPO = RESULTS.parents[1]
MIN_RESTARTS = 3
WALL_TIMEOUT_S = 1800  # per run: a maze run at load average 17 on 2 vCPUs took ~1000 s


def run(seed: int, period: float, wall_timeout: float = WALL_TIMEOUT_S) -> dict[str, Any]:
    """One `omnizen scenario maze --behaviour bug2 --chaos PERIOD --seed SEED --json`."""
    transport, ns = private_network()
    env = {**os.environ, **transport.to_env(), "OMNIZEN_NS": ns}
    cmd = [sys.executable, "-m", "omnizen.stack.cli.main", "scenario", "maze", "--behaviour", "bug2",
           "--chaos", f"{period:g}", "--seed", str(seed), "--json", "--wall-timeout", f"{wall_timeout - 60:g}"]
    t0 = time.monotonic()
    r = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=wall_timeout,
                       preexec_fn=dies_with_this_process())
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"seed {seed}: no result (exit {r.returncode}):\n{r.stderr[-3000:]}")
    result = json.loads(lines[-1])
    result["exit_code"], result["command_wall_s"] = r.returncode, round(time.monotonic() - t0, 1)
    result["load_average_1m"] = round(os.getloadavg()[0], 1)  # as the run ended: wall times depend on it
    return result


def kill_list(result: dict[str, Any]) -> str:
    """`node@at→back (stopped after s)` per kill."""
    def fmt(k: dict[str, Any]) -> str:
        back = "-" if k["back_s"] is None else f"{k['back_s']:.1f}"
        stop = "-" if k["stopped_s"] is None else f"{k['stopped_s']:.2f}"
        return f"{k['node']} {k['at_s']:.1f}→{back} ({stop})"
    return "; ".join(fmt(k) for k in result["kills"])


def kills_per_node(result: dict[str, Any]) -> str:
    counts: dict[str, int] = {}
    for k in result["kills"]:
        counts[k["node"]] = counts.get(k["node"], 0) + 1
    return ", ".join(f"{n} {c}" for n, c in sorted(counts.items()))


def loads(rows: list[dict[str, Any]]) -> str:
    """The machine's load average as each run ended, if recorded."""
    got = [f"{r['load_average_1m']:g}" for r in rows if "load_average_1m" in r]
    return f" (load average as each run ended: {', '.join(got)})" if got else ""


def report(rows: list[dict[str, Any]], period: float) -> str:
    """The markdown page of a set of runs."""
    ok = [r["reached"] and r["collisions"] == 0 and r["restarts"] >= MIN_RESTARTS for r in rows]
    stops = [k["stopped_s"] for r in rows for k in r["kills"] if k["stopped_s"] is not None]
    lines = [
        f"# Chaos: Bug2 through the maze, a random node SIGKILLed every {period:g} s of sim time", "",
        f"`omnizen scenario maze --behaviour bug2 --chaos {period:g} --seed S --json` "
        "(through processes, lockstep, encoders + sonar + IR), one private router and namespace per run; "
        f"written by benchmarks/bench_chaos.py on {time.strftime('%Y-%m-%d %H:%M')}"
        f"{loads(rows)}. Without chaos the same run reaches the goal after 253.5 s of sim time (README).", "",
        f"Target: goal reached, 0 collisions, restarts >= {MIN_RESTARTS}, for every seed: "
        f"**{'met' if all(ok) else 'missed'}** ({sum(ok)}/{len(ok)}).", "",
        "| seed | outcome | collisions | restarts | kills | sim time | wall time | path | pose RMSE | "
        "true final distance to goal |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *(f"| {r['seed']} | {r['outcome']} | {r['collisions']} | {r['restarts']} | {kills_per_node(r)} | "
          f"{r['sim_time_s']:.1f} s | {r['wall_time_s']:.1f} s | {r['path_length_m']:.2f} m | "
          f"{r['pose_rmse_m']:.3f} m | "
          f"{((r['final_pose'][0] - r['goal'][0]) ** 2 + (r['final_pose'][1] - r['goal'][1]) ** 2) ** 0.5:.2f} m |"
          for r in rows),
        "", "Kills, per seed: node, run time of the kill → when it took part again (sim s), and in brackets "
        "the sim s from the kill until the robot stood still (truth: < 0.01 m/s and < 0.05 rad/s; '-': the "
        "node was back before the robot stopped):", "",
        *(f"- seed {r['seed']}: {kill_list(r)}" for r in rows), "",
        f"Time to stand still after a kill, all seeds: max {max(stops):.2f} s, over {len(stops)} kills "
        "(the simulator's deadman is 0.5 s; the kinematics node's twist timeout and the behaviours' pose "
        "timeout 0.5 s)." if stops else "No kill stopped the robot.", "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--period", type=float, default=20.0)
    p.add_argument("--wall-timeout", type=float, default=WALL_TIMEOUT_S, help="per run, s")
    p.add_argument("--report", action="store_true", help="only write chaos.md again from chaos.json")
    args = p.parse_args(argv)
    if args.report:
        saved = json.loads((RESULTS / "chaos.json").read_text())
        rows, period = saved["runs"], saved["period_s"]
    else:
        rows, period = [], args.period
        for seed in (int(s) for s in args.seeds.split(",")):
            r = run(seed, period, args.wall_timeout)
            rows.append(r)
            print(f"seed {seed}: {r['outcome']}, {r['collisions']} collisions, {r['restarts']} restarts, "
                  f"{r['sim_time_s']:.1f} s sim, {r['wall_time_s']:.1f} s wall; {kill_list(r)}", flush=True)
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / "chaos.json").write_text(json.dumps({"period_s": period, "runs": rows}, indent=1))
    page = report(rows, period)
    (RESULTS / "chaos.md").write_text(page)
    print(page)
    ok = [r["reached"] and r["collisions"] == 0 and r["restarts"] >= MIN_RESTARTS for r in rows]
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
