"""SLAM benchmark: frontier exploration on the SLAM node's map and pose, against truth, with
an odometry-only map of the same run beside it.

Each run is `omnizen scenario WORLD --behaviour explore --slam --odometry-map` in-process
(`ScenarioRunner`, lockstep: configs/slam_explore.toml, the explore group with the slam node
in the mapper's place and the explorer, planner and follower on `state/pose_map`; beside it
the explore group's mapper on fusion's odometry alone, publishing `map_odom`). Per world ×
seed × robot × sensor set it reports, from the scenario result:
- trajectory: ATE RMSE after SE(2) alignment and the relative error per metre (Kümmerle et
  al. 2009; m/m and deg/m), of the SLAM pose and of fusion's odometry
  (`omnizen.stack.evaluation.trajectory`);
- the map against the world (`map_agreement`: free_centre, false_obstacles, walls), of the
  SLAM map and of the odometry-only map;
- loop closures accepted and rejected by the node, and accepted ones that were false on truth
  (off by > 0.2 m or > 10°: `trajectory.judge_loop`);
- sim and wall time (real-time factor of the whole in-process group), collisions.
"SLAM better" in a run: lower ATE than odometry *and* a map score (free_centre −
false_obstacles) at least the odometry map's; both parts are reported.

Robots: `nominal`, and `wheel1.015` (the simulated wheels 1.5 % larger than robot.toml says:
`-p sim.wheel_radius_scale=1.015`; the stack keeps robot.toml's). Sensors: `robot` (encoders,
3 sonars, 6 IR: the SBU robot) and `robot+lidar`. The issue's targets are on the medians per
sensor set over all its runs (TARGETS below), plus, in every run: SLAM better, 0 collisions,
0 false accepted loops.

Run: .venv/bin/python benchmarks/bench_slam.py [--quick] [--worlds room,maze] [--seeds 0,1]
     [--sensors robot,robot+lidar] [--robots nominal,wheel1.015] [--resume]
Writes benchmarks/results/slam.md and slam.json (after every run, so a long run can be
resumed with --resume); --quick (the loop world, seed 0, nominal, both sensor sets) writes
slam_quick.*, any other narrowed selection slam_partial.*: the full results are only written
by a full run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioResult, ScenarioRunner

RESULTS = Path(__file__).resolve().parent / "results"
WORLDS = ("room", "maze", "obstacles", "loop", "loops")
SEEDS = (0, 1, 2)
SENSORS = ("robot", "robot+lidar")
ROBOTS = {"nominal": 1.0, "wheel1.015": 1.015}  # name -> simulated wheel radius / robot.toml's
QUICK = {"worlds": ("loop",), "seeds": (0,), "robots": ("nominal",), "sensors": SENSORS}
MAX_SIM_TIME = 900.0  # s: sonar + IR exploration of the larger worlds takes 300-750 s
WALL_TIMEOUT = 4 * 3600.0  # s: no wall limit in practice (the machine may be loaded)
# The issue's targets, on the medians per sensor set: (metric, "<=" or ">=", value)
TARGETS: dict[str, tuple[tuple[str, str, float], ...]] = {
    "robot+lidar": (("ate_m", "<=", 0.03), ("free_centre", ">=", 0.97), ("false_obstacles", "<=", 0.01)),
    "robot": (("ate_m", "<=", 0.10), ("free_centre", ">=", 0.90), ("false_obstacles", "<=", 0.02)),
}
MAP_KEYS = ("free_centre", "false_obstacles", "walls")


def commit() -> str:
    """The checkout's commit (and "+dirty" with uncommitted changes): what the numbers are of."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=RESULTS.parent, capture_output=True, text=True).stdout.strip()
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def run_key(world: str, seed: int, robot: str, sensors: str) -> str:
    return f"{world}/{seed}/{robot}/{sensors}"


def run_one(world: str, seed: int, robot: str, sensors: str, max_sim_time: float = MAX_SIM_TIME) -> dict[str, Any]:
    """One SLAM exploration with the odometry-only map beside it, as a result row."""
    opts = ScenarioOptions(world=world, behaviour="explore", seed=seed, sensors=sensors, in_process=True,
                           slam=True, odometry_map=True, max_sim_time=max_sim_time, wall_timeout=WALL_TIMEOUT,
                           extra_params={"sim": {"wheel_radius_scale": ROBOTS[robot]}})
    with open(os.devnull, "w") as quiet:
        res = ScenarioRunner(opts, log=quiet).run()
    return row_of(res, world, robot, sensors)


def _map(scores: dict[str, float] | None) -> dict[str, float | None]:
    return {k: (None if scores is None else scores[k]) for k in MAP_KEYS}


def row_of(res: ScenarioResult, world: str, robot: str, sensors: str) -> dict[str, Any]:
    slam, odom = res.slam or {}, res.odometry or {}
    row: dict[str, Any] = {
        "key": run_key(world, res.seed, robot, sensors), "world": world, "seed": res.seed, "robot": robot,
        "sensors": sensors, "outcome": res.outcome, "sim_time_s": res.sim_time_s, "wall_time_s": res.wall_time_s,
        "rtf": round(res.sim_time_s / res.wall_time_s, 2) if res.wall_time_s > 0 else None,
        "driven_m": res.path_length_m, "collisions": res.collisions, "pose_rmse_m": res.pose_rmse_m,
        "slam": {"ate_m": slam.get("ate_m"), "rpe_m_per_m": slam.get("rpe_m_per_m"),
                 "rpe_deg_per_m": slam.get("rpe_deg_per_m"), **_map(res.map_agreement)},
        "odometry": {"ate_m": odom.get("ate_m"), "rpe_m_per_m": odom.get("rpe_m_per_m"),
                     "rpe_deg_per_m": odom.get("rpe_deg_per_m"), **_map(odom.get("map_agreement"))},
        "loops_accepted": slam.get("loops_accepted", 0), "loops_rejected": slam.get("loops_rejected", 0),
        "loops_false": slam.get("loops_false", 0), "loops_rejected_false": slam.get("loops_rejected_false", 0),
        "keyframes": slam.get("keyframes"),
    }
    row["ate_better"], row["map_better"] = better(row["slam"], row["odometry"])
    row["slam_better"] = row["ate_better"] and row["map_better"]
    return row


def map_score(m: dict[str, Any]) -> float | None:
    """free_centre − false_obstacles: the map comparison of `better` (None: no map)."""
    if m["free_centre"] is None or m["false_obstacles"] is None:
        return None
    return float(m["free_centre"]) - float(m["false_obstacles"])


def better(slam: dict[str, Any], odom: dict[str, Any]) -> tuple[bool, bool]:
    """(SLAM's ATE lower than odometry's, SLAM's map score at least the odometry map's)."""
    ate = slam["ate_m"] is not None and odom["ate_m"] is not None and slam["ate_m"] < odom["ate_m"]
    s, o = map_score(slam), map_score(odom)
    return ate, s is not None and (o is None or s >= o)


def median(rows: list[dict[str, Any]], side: str, key: str) -> float | None:
    values = [r[side][key] for r in rows if r[side][key] is not None]
    return float(statistics.median(values)) if values else None


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians per sensor set (all robots; and per robot), the per-run checks, the targets."""
    out: dict[str, Any] = {}
    for sensors in SENSORS:
        sel = [r for r in rows if r["sensors"] == sensors]
        if not sel:
            continue
        groups = {"all": sel, **{robot: [r for r in sel if r["robot"] == robot] for robot in ROBOTS}}
        stats = {}
        for name, g in groups.items():
            if not g:
                continue
            stats[name] = {
                "runs": len(g),
                "slam": {k: median(g, "slam", k) for k in ("ate_m", "rpe_m_per_m", "rpe_deg_per_m", *MAP_KEYS)},
                "odometry": {k: median(g, "odometry", k) for k in ("ate_m", "rpe_m_per_m", "rpe_deg_per_m",
                                                                     *MAP_KEYS)},
                "slam_better": sum(r["slam_better"] for r in g), "ate_better": sum(r["ate_better"] for r in g),
                "map_better": sum(r["map_better"] for r in g), "collisions": sum(r["collisions"] for r in g),
                "runs_with_collisions": sum(r["collisions"] > 0 for r in g),
                "loops_accepted": sum(r["loops_accepted"] for r in g),
                "loops_rejected": sum(r["loops_rejected"] for r in g),
                "loops_false": sum(r["loops_false"] for r in g),
                "explored": sum(r["outcome"] == "reached" for r in g),
                "rtf_median": float(statistics.median(r["rtf"] for r in g if r["rtf"] is not None)),
            }
        medians = stats["all"]["slam"]
        checks = []
        for metric, op, limit in TARGETS[sensors]:
            value = medians[metric]
            ok = value is not None and (value <= limit if op == "<=" else value >= limit)
            checks.append({"target": f"median {metric} {op} {limit:g}", "value": value, "met": ok})
        n = len(sel)
        checks += [
            {"target": "SLAM better than odometry-only in every run", "value": f"{stats['all']['slam_better']}/{n}",
             "met": stats["all"]["slam_better"] == n},
            {"target": "0 collisions", "value": stats["all"]["collisions"], "met": stats["all"]["collisions"] == 0},
            {"target": "0 accepted false loop closures", "value": stats["all"]["loops_false"],
             "met": stats["all"]["loops_false"] == 0},
        ]
        out[sensors] = {"stats": stats, "targets": checks}
    return out


def _f(v: Any, digits: int = 3) -> str:
    return "-" if v is None else (f"{v:.{digits}f}" if isinstance(v, float) else str(v))


def markdown(rows: list[dict[str, Any]], summary: dict[str, Any], meta: dict[str, Any]) -> str:
    sessions = f" in {meta['sessions']} sessions (--resume)" if meta.get("sessions", 1) > 1 else ""
    lines = [
        "# SLAM benchmark: exploration on the SLAM map and pose, against truth",
        "",
        f"`{meta['command']}` at commit {meta.get('commit', '?')} on {meta['machine']}; {meta['runs']} runs"
        f"{'' if meta['complete'] else ' (incomplete: the run is still going or was stopped)'}, "
        f"{meta['wall_s']:.0f} s wall{sessions}, runs of commit(s) "
        f"{', '.join(meta.get('commits', [meta.get('commit', '?')]))}, "
        f"load average {meta['load_start']:.1f} at the start, "
        f"{meta['load_end']:.1f} at the end (2 cores, shared). See the script's docstring for the method.",
        "Each run: `omnizen scenario WORLD --behaviour explore --slam --odometry-map --in-process --seed S "
        "--sensors SET [-p sim.wheel_radius_scale=1.015]`; ATE/RPE of `state/pose_map` (SLAM) and of `state/pose` "
        "(fusion's odometry), maps scored against the world (`map_agreement`), loops judged on truth "
        "(false: > 0.2 m or > 10°).",
        "",
        "## Targets (medians per sensor set over all its runs)",
        "",
        "| sensors | target | value | met |",
        "| --- | --- | --- | --- |",
    ]
    for sensors, s in summary.items():
        for c in s["targets"]:
            lines.append(f"| {sensors} | {c['target']} | {_f(c['value'], 4)} | {'yes' if c['met'] else '**no**'} |")
    lines += [
        "",
        "## Medians",
        "",
        "| sensors | robot | runs | explored | ATE m SLAM / odom | RPE m/m SLAM / odom | RPE deg/m SLAM / odom | "
        "free_centre SLAM / odom | false_obstacles SLAM / odom | walls SLAM / odom | SLAM better (ATE, map) | "
        "collisions (runs) | loops acc / rej / false | RTF |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for sensors, s in summary.items():
        for robot, st in s["stats"].items():
            sl, od = st["slam"], st["odometry"]
            lines.append(
                f"| {sensors} | {robot} | {st['runs']} | {st['explored']} | {_f(sl['ate_m'])} / {_f(od['ate_m'])} | "
                f"{_f(sl['rpe_m_per_m'], 4)} / {_f(od['rpe_m_per_m'], 4)} | {_f(sl['rpe_deg_per_m'], 2)} / "
                f"{_f(od['rpe_deg_per_m'], 2)} | {_f(sl['free_centre'])} / {_f(od['free_centre'])} | "
                f"{_f(sl['false_obstacles'], 4)} / {_f(od['false_obstacles'], 4)} | {_f(sl['walls'])} / "
                f"{_f(od['walls'])} | {st['slam_better']}/{st['runs']} ({st['ate_better']}, {st['map_better']}) | "
                f"{st['collisions']} "
                f"({st['runs_with_collisions']}) | {st['loops_accepted']} / {st['loops_rejected']} / "
                f"{st['loops_false']} | {st['rtf_median']:.2f} |")
    lines += [
        "",
        "## Runs",
        "",
        "| world | seed | robot | sensors | outcome | sim s | wall s | RTF | driven m | collisions | ATE m SLAM / odom "
        "| RPE m/m SLAM / odom | RPE deg/m SLAM / odom | free_centre SLAM / odom | false_obstacles SLAM / odom | "
        "walls SLAM / odom | loops acc / rej / false | keyframes | SLAM better (ATE, map) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- "
        "| --- |",
    ]
    for r in rows:
        sl, od = r["slam"], r["odometry"]
        lines.append(
            f"| {r['world']} | {r['seed']} | {r['robot']} | {r['sensors']} | {r['outcome']} | {r['sim_time_s']:.0f} | "
            f"{r['wall_time_s']:.0f} | {_f(r['rtf'], 2)} | {r['driven_m']:.1f} | {r['collisions']} | "
            f"{_f(sl['ate_m'])} / {_f(od['ate_m'])} | {_f(sl['rpe_m_per_m'], 4)} / {_f(od['rpe_m_per_m'], 4)} | "
            f"{_f(sl['rpe_deg_per_m'], 2)} / {_f(od['rpe_deg_per_m'], 2)} | {_f(sl['free_centre'])} / "
            f"{_f(od['free_centre'])} | {_f(sl['false_obstacles'], 4)} / {_f(od['false_obstacles'], 4)} | "
            f"{_f(sl['walls'])} / {_f(od['walls'])} | {r['loops_accepted']} / {r['loops_rejected']} / "
            f"{r['loops_false']} | {_f(r['keyframes'])} | {'yes' if r['slam_better'] else 'no'} "
            f"({'yes' if r['ate_better'] else 'no'}, {'yes' if r['map_better'] else 'no'}) |")
    return "\n".join(lines) + "\n"


def _names(text: str, known: tuple[str, ...] | None, what: str) -> tuple[str, ...]:
    names = tuple(n for n in text.split(",") if n)
    if known is not None:
        bad = [n for n in names if n not in known]
        if bad:
            raise SystemExit(f"--{what} {','.join(bad)}: expected some of {','.join(known)}")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the loop world, seed 0, nominal robot (slam_quick.*)")
    ap.add_argument("--worlds", default=",".join(WORLDS), help="shipped worlds or world files (default %(default)s)")
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="default %(default)s")
    ap.add_argument("--sensors", default=",".join(SENSORS), help="default %(default)s")
    ap.add_argument("--robots", default=",".join(ROBOTS), help="default %(default)s")
    ap.add_argument("--resume", action="store_true", help="keep the runs already in the results file")
    ap.add_argument("--max-sim-time", type=float, default=MAX_SIM_TIME, help="s per run (default %(default)s)")
    ap.add_argument("--name", default="", help="results file stem for a narrowed selection (default slam_partial)")
    args = ap.parse_args(argv)
    if args.quick:
        worlds, seeds, robots, sensors = QUICK["worlds"], QUICK["seeds"], QUICK["robots"], QUICK["sensors"]
    else:
        worlds = _names(args.worlds, None, "worlds")
        seeds = tuple(int(s) for s in _names(args.seeds, None, "seeds"))
        sensors = _names(args.sensors, SENSORS, "sensors")
        robots = _names(args.robots, tuple(ROBOTS), "robots")
    full = (worlds, seeds, robots, sensors) == (WORLDS, SEEDS, tuple(ROBOTS), SENSORS) \
        and args.max_sim_time == MAX_SIM_TIME
    name = "slam" if full else ("slam_quick" if args.quick else (args.name or "slam_partial"))
    if name == "slam" and not full:
        raise SystemExit("--name slam is for the full run only")
    json_path, md_path = RESULTS / f"{name}.json", RESULTS / f"{name}.md"
    plan = [(w, s, r, z) for z in sensors for r in robots for w in worlds for s in seeds]
    rows: list[dict[str, Any]] = []
    previous: dict[str, Any] = {}  # the resumed file's meta: its sessions' wall time and start load
    if args.resume and json_path.exists():
        wanted = {run_key(*p) for p in plan}
        old = json.loads(json_path.read_text())
        rows, previous = [r for r in old["runs"] if r["key"] in wanted], old["meta"]
    done = {r["key"] for r in rows}
    command = "benchmarks/bench_slam.py" + ("" if full else " " + " ".join(a for a in (argv or sys.argv[1:])
                                                                              if a != "--resume"))
    meta: dict[str, Any] = {"command": command.strip(), "machine": f"{platform.machine()}, Python "
                            f"{platform.python_version()}, {os.cpu_count()} CPUs", "load_start": previous.get("load_start", os.getloadavg()[0]),
                            "commit": commit(), "sessions": previous.get("sessions", 1) + bool(previous)}
    t0 = time.monotonic()
    RESULTS.mkdir(parents=True, exist_ok=True)

    def write(complete: bool) -> None:
        order = {run_key(*p): i for i, p in enumerate(plan)}
        rows.sort(key=lambda r: order[r["key"]])
        meta.update(runs=len(rows), complete=complete, wall_s=previous.get("wall_s", 0.0) + time.monotonic() - t0,
                    load_end=os.getloadavg()[0], commits=sorted({r.get("commit", "?") for r in rows}))
        summary = summarise(rows)
        json_path.write_text(json.dumps({"meta": meta, "summary": summary, "runs": rows}, indent=1))
        md_path.write_text(markdown(rows, summary, meta))

    todo = [p for p in plan if run_key(*p) not in done]
    for i, (world, seed, robot, sens) in enumerate(todo, 1):
        print(f"[{i}/{len(todo)}] {world} seed {seed} {robot} {sens} ...", flush=True)
        row = run_one(world, seed, robot, sens, args.max_sim_time)
        row["commit"] = meta["commit"]
        rows.append(row)
        sl, od = row["slam"], row["odometry"]
        print(f"[{i}/{len(todo)}] {world} seed {seed} {robot} {sens}: {row['outcome']} {row['sim_time_s']:.0f} s sim "
              f"{row['wall_time_s']:.0f} s wall (RTF {_f(row['rtf'], 2)}), ATE {_f(sl['ate_m'])} m (odom "
              f"{_f(od['ate_m'])}), free_centre {_f(sl['free_centre'])} (odom {_f(od['free_centre'])}), loops "
              f"{row['loops_accepted']}/{row['loops_rejected']}/{row['loops_false']} acc/rej/false, collisions "
              f"{row['collisions']}", flush=True)
        write(complete=False)
    write(complete=True)
    print(f"wrote {md_path} and {json_path}")
    for sensors_name, s in summarise(rows).items():
        for c in s["targets"]:
            print(f"  {sensors_name}: {c['target']}: {_f(c['value'], 4)} {'met' if c['met'] else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
