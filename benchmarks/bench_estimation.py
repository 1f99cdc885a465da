"""State estimation in the simulated maze, against the simulator's ground truth.

    .venv/bin/python benchmarks/bench_estimation.py [--duration 120] [--seed 0] [--quick]

1. Record: the in-process Simulator (world `maze`, lidar on; each sensor has its own noise
   stream, so the lidar changes nothing else) drives for `duration` s of sim time along a
   depth-first tour of the maze's cells, steered by the project's PathFollower on the true
   pose (the driver is part of the test rig: no estimator sees the truth).
2. Replay the recording, as the simulator node's messages (`clock`, then `sensors/*`), on an
   in-memory bus (omnizen.stack.runtime.bus.MemoryNetwork) to the node classes the groups
   launch, sampling each one's newest output at the truth's 50 Hz: the kinematics node's
   wheel odometry (`odom/wheel`), the fusion node's EKF (`state/pose`) on encoders + compass
   and on encoders + compass + GPS, the localization node's MCL (`state/pose_map`, odometry
   from a kinematics node on the same bus, updates at 10 Hz) with sonar + IR and with the
   lidar (both tracking from the known start pose), and its global localization from a
   uniform prior (lidar; sonar + IR).
3. Time per MCL update (the localization node's updates that ran, timed around its own
   TimedLocalizer) at 500 and 2000 particles, fixed size.

Writes benchmarks/results/estimation.md, estimation.json and estimation.png.
Targets: EKF RMSE < ½ raw odometry's; MCL + lidar RMSE ≤ 5 cm; global localization
converges within 30 s of motion.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402

from omnizen.sim.plot import plot_trajectory, plot_world  # noqa: E402
from omnizen.sim.sim_node import TOPICS, to_message  # noqa: E402
from omnizen.sim.simulator import Simulator  # noqa: E402
from omnizen.stack.core.geometry import compose, wrap_angle  # noqa: E402
from omnizen.stack.core.gridmap import GridMap  # noqa: E402
from omnizen.stack.core.kinematics import OmniKinematics  # noqa: E402
from omnizen.stack.core.robot import RobotSpec, load_robot  # noqa: E402
from omnizen.stack.estimation.fusion_node import FusionNode  # noqa: E402
from omnizen.stack.estimation.localization import TimedLocalizer  # noqa: E402
from omnizen.stack.estimation.localization_node import LocalizationNode  # noqa: E402
from omnizen.stack.mapping.map_server_node import world_map  # noqa: E402
from omnizen.stack.motion.follower import FollowerConfig, PathFollower  # noqa: E402
from omnizen.stack.motion.kinematics_node import KinematicsNode  # noqa: E402
from omnizen.stack.runtime import msgs  # noqa: E402
from omnizen.stack.runtime.bus import MemoryNetwork  # noqa: E402
from omnizen.stack.runtime.node import Node  # noqa: E402

RESULTS = Path(__file__).parent / "results"
WORLD = "maze"
CELL = 1.0  # the shipped maze's cell size
CONTROL_DT = 0.02
UPDATE_RATE = 10.0  # Hz, as the localization node's default
CONVERGED_ERROR = 0.2  # m: global localization has converged once the error stays below
GLOBAL_SEEDS = 5  # global localization runs (different particle draws) per scenario


# -- the drive ---------------------------------------------------------------------------------


def maze_tour(
    grid: GridMap, start_xy: tuple[float, float], size: tuple[float, float]
) -> np.ndarray:
    """Cell centres of a depth-first walk through every reachable maze cell (with the walks
    back out of dead ends), from the start cell to the last cell discovered. Two neighbouring cells connect when
    the segment between their centres crosses no occupied map cell."""
    cols, rows = int(round(size[0] / CELL)), int(round(size[1] / CELL))

    def centre(c: tuple[int, int]) -> np.ndarray:
        return (np.array(c, dtype=float) + 0.5) * CELL

    def open_between(a: tuple[int, int], b: tuple[int, int]) -> bool:
        s = np.linspace(0.0, 1.0, 50)[:, None]
        pts = centre(a) + s * (centre(b) - centre(a))
        return not np.any(grid.value_at(pts[:, 0], pts[:, 1], outside=100) >= 65)

    start = (int(start_xy[0] // CELL), int(start_xy[1] // CELL))
    seen, walk, stack = {start}, [start], [start]
    last_new = 0
    while stack:
        c = stack[-1]
        nxt = [
            (c[0] + dx, c[1] + dy)
            for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1))
            if 0 <= c[0] + dx < cols and 0 <= c[1] + dy < rows
        ]
        fresh = [n for n in nxt if n not in seen and open_between(c, n)]
        if fresh:
            seen.add(fresh[0])
            stack.append(fresh[0])
            last_new = len(walk)
        else:
            stack.pop()
        if stack:
            walk.append(stack[-1])
    return np.array([centre(c) for c in walk[: last_new + 1]])


@dataclass
class Recording:
    readings: list[tuple[str, Any]]  # time-ordered
    truth_t: np.ndarray
    truth: np.ndarray  # (T, 3)
    contact_events: int
    wall_seconds: float
    start: np.ndarray


def record(duration: float, seed: int, robot: RobotSpec, controller: RobotSpec) -> Recording:
    """Drive the simulated `robot`; commands come from the `controller`'s kinematics."""
    sim = Simulator(world=WORLD, robot=robot, seed=seed, lidar=True)
    kin = OmniKinematics.from_robot(controller)
    grid = world_map(WORLD, 0.05)
    tour = maze_tour(grid, sim.world.start[:2], sim.world.size)
    path = np.column_stack([tour, np.zeros(len(tour))])
    follower = PathFollower(FollowerConfig(max_speed=0.3, lookahead=0.3, stop_distance=0.0))
    follower.set_path(path)
    readings: list[tuple[str, Any]] = []
    t0 = time.perf_counter()
    while sim.time < duration - 1e-9:
        out = follower.step(sim.truth(), sim.time)
        sim.set_wheel_speeds(kin.inverse_body([out.vx, out.vy, out.wz]))
        readings.extend(sim.step(CONTROL_DT))
    wall = time.perf_counter() - t0
    truth = [(r.stamp, r.pose) for name, r in readings if name == "truth"]
    return Recording(
        readings=readings,
        truth_t=np.array([t for t, _ in truth]),
        truth=np.array([p for _, p in truth]),
        contact_events=int(sim.contacts().events),
        wall_seconds=wall,
        start=np.asarray(sim.world.start, dtype=float),
    )


# -- estimators ------------------------------------------------------------------------------


@dataclass
class Track:
    name: str
    poses: np.ndarray  # (T, 3) at the truth stamps (nan before the first estimate)
    update_ms: list[float] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


class Replay(Node):
    """Plays a recording onto an in-memory bus: `clock`, then the readings of that stamp as
    the simulator node publishes them (`sim_node.to_message`), the map latched on `map`;
    keeps the newest message of each topic it is asked to watch."""

    def __init__(self, network: MemoryNetwork, grid: GridMap, watch: tuple[str, ...]) -> None:
        super().__init__("replay", bus=network.bus(), use_sim_time=True)
        self.clock_pub = self.publisher("clock", msgs.Clock)
        self.pubs = {name: self.publisher(topic, frame=frame) for name, (topic, frame) in TOPICS.items()
                     if topic.startswith("sensors/")}
        self.map_pub = self.publisher("map", msgs.OccupancyGrid, frame="map", latched=True)
        self.map_pub.publish(grid.to_msg())
        self.latest: dict[str, Any] = {}
        for topic in watch:
            self.subscribe(topic, lambda m, topic=topic: self.latest.__setitem__(topic, m))

    def play(self, rec: Recording, sample: Callable[[], None]) -> None:
        """Publish every reading; call `sample()` at each truth stamp."""
        last = -math.inf
        for sensor, r in rec.readings:
            if r.stamp > last:
                last = r.stamp
                self.clock_pub.publish(msgs.Clock(time=r.stamp), stamp=r.stamp)
            if sensor == "truth":
                sample()
            elif sensor in self.pubs:
                self.pubs[sensor].publish(to_message(r), stamp=r.stamp)


def play(rec: Recording, grid: GridMap, net: MemoryNetwork, topic: str,
         to_world: Callable[[np.ndarray], np.ndarray] = lambda p: p,
         on_map: Callable[[], None] | None = None) -> np.ndarray:
    """Replay the recording to the nodes on `net`, sampling the newest `topic` output at every
    truth stamp (mapped into the world frame by `to_world`); `on_map()` runs once the map is
    out, before the first reading."""
    player = Replay(net, grid, (topic,))
    if on_map is not None:
        on_map()
    out = np.full((len(rec.truth_t), 3), np.nan)
    k = [0]

    def sample() -> None:
        msg = player.latest.get(topic)
        if msg is not None:
            out[k[0]] = to_world(np.asarray(msg.pose, dtype=float))
        k[0] += 1

    try:
        player.play(rec, sample)
    finally:
        player.close()
    return out


def run_odometry(rec: Recording, grid: GridMap) -> Track:
    """The kinematics node's `odom/wheel` (wheel odometry from the odom origin), placed on the
    known start pose."""
    net = MemoryNetwork()
    with KinematicsNode(bus=net.bus(), use_sim_time=True):
        poses = play(rec, grid, net, "odom/wheel", lambda p: compose(rec.start, p))
    return Track("wheel odometry", poses)


EKF_RUNS = {  # the run's sensor set -> the track's name
    "robot": "EKF odom (the robot's own sensors)",
    "compass": "EKF odom+compass",  # the HMC5883L add-on
    "webots": "EKF odom+compass+GPS",  # the seed's simulator-only sensors
}


def run_ekf(rec: Recording, grid: GridMap, sensors: str) -> Track:
    """The fusion node's `state/pose` in a run with `sensors`: heading from the first compass
    reading (if any), position from the first fix with GPS, otherwise the odom origin (placed
    here on the known start, as an initial pose would)."""
    fused = load_robot().resolve_sensors(sensors)

    def place(p: np.ndarray) -> np.ndarray:
        if "gps" in fused:  # the pose is in the world frame already
            return p
        if "compass" in fused:  # world heading, position from the odom origin
            return p + np.array([rec.start[0], rec.start[1], 0.0])
        return compose(rec.start, p)  # odom starts at (0, 0, 0): the start pose carries it over
    net = MemoryNetwork()
    with FusionNode(bus=net.bus(), use_sim_time=True, sensors=sensors) as node:
        poses = play(rec, grid, net, "state/pose", place)
        extra = {s: vars(st).copy() for s, st in node.ekf.stats.items()}
    return Track(EKF_RUNS[sensors], poses, extra=extra)


class TimedUpdates:
    """The localization node's own TimedLocalizer, each filter update that ran timed (ms)."""

    def __init__(self, inner: TimedLocalizer, times: list[float]) -> None:
        self.inner, self.times = inner, times

    def step(self) -> bool:
        t0 = time.perf_counter()
        ran = self.inner.step()
        if ran:
            self.times.append(1e3 * (time.perf_counter() - t0))
        return bool(ran)

    def __getattr__(self, attr: str) -> Any:
        return getattr(self.inner, attr)


def run_mcl(
    rec: Recording,
    grid: GridMap,
    name: str,
    sensors: tuple[str, ...],
    params: dict[str, Any],
    init_pose: np.ndarray | None,
) -> Track:
    """The localization node's `state/pose_map` (map on `map`, odom/wheel from a kinematics
    node on the same bus, updates at UPDATE_RATE), tracking from `init_pose` or global."""
    net = MemoryNetwork()
    p = dict(params, use_sonar="sonar" in sensors, use_ir="ir" in sensors, use_lidar="scan" in sensors,
             update_rate=UPDATE_RATE)
    if init_pose is not None:
        p.update(init="pose", initial_pose=[float(v) for v in init_pose], initial_std=[0.1, 0.1, 0.1])
    times: list[float] = []
    with KinematicsNode(bus=net.bus(), use_sim_time=True), \
            LocalizationNode(bus=net.bus(), use_sim_time=True, params=p, sensors="all") as loc:

        def time_updates() -> None:  # the node made its localizer on the map: time its updates
            assert loc.timed is not None
            loc.timed = TimedUpdates(loc.timed, times)  # type: ignore[assignment]

        poses = play(rec, grid, net, "state/pose_map", on_map=time_updates)
        timed = loc.timed.inner  # type: ignore[union-attr]
    mcl = timed.mcl
    return Track(name, poses, update_ms=times, extra={
        "updates": mcl.updates,
        "resamples": mcl.resamples,
        "injected": mcl.injected,
        "final_particles": len(mcl.particles),
        "stale": timed.stale,
    })


# -- metrics ---------------------------------------------------------------------------------


def metrics(track: Track, rec: Recording) -> dict[str, Any]:
    ok = np.all(np.isfinite(track.poses), axis=1)
    err = np.hypot(*(track.poses[:, :2] - rec.truth[:, :2]).T)
    yaw = np.abs(wrap_angle(track.poses[:, 2] - rec.truth[:, 2]))
    e = err[ok]
    out: dict[str, Any] = {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "final": float(err[-1]),
        "max": float(e.max()),
        "yaw_rmse_deg": float(np.degrees(np.sqrt(np.mean(yaw[ok] ** 2)))),
    }
    bad = np.flatnonzero(~ok | (err >= CONVERGED_ERROR))
    if len(bad) == 0:
        out["converged_at"] = float(rec.truth_t[0])
    elif bad[-1] + 1 < len(err):
        out["converged_at"] = float(rec.truth_t[bad[-1] + 1])
    else:
        out["converged_at"] = None
    if out["converged_at"] is not None:
        after = rec.truth_t >= out["converged_at"]
        out["rmse_after_convergence"] = float(np.sqrt(np.mean(err[after] ** 2)))
    return out


def distance_driven(rec: Recording) -> float:
    return float(np.sum(np.hypot(*np.diff(rec.truth[:, :2], axis=0).T)))


# -- report ----------------------------------------------------------------------------------


def plot(panels: list[tuple[str, Recording, list[Track]]], out: Path) -> None:
    import matplotlib.pyplot as plt

    from omnizen.sim.world import load_world

    world = load_world(WORLD)
    fig, axes = plt.subplots(1, len(panels), figsize=(7.5 * len(panels), 7.8), layout="constrained")
    colours = ["#d62728", "#ff7f0e", "#2ca02c", "#9467bd", "#1f77b4", "#8c564b", "#e377c2"]
    for ax, (name, rec, tracks) in zip(np.atleast_1d(axes), panels, strict=True):
        plot_world(world, ax, title=False)
        plot_trajectory(ax, rec.truth, label="truth", color="black", lw=2.4)
        for track, colour in zip(tracks, colours, strict=False):
            ok = np.all(np.isfinite(track.poses), axis=1)
            plot_trajectory(ax, track.poses[ok], label=track.name, color=colour, lw=1.1)
        ax.legend(loc="upper left", fontsize=7, framealpha=0.85)
        ax.set_title(f"{name}: '{WORLD}', {rec.truth_t[-1]:.0f} s sim time")
    fig.savefig(out, dpi=110)


def miscalibrated(spec: RobotSpec) -> RobotSpec:
    """The simulated robot of the second scenario: wheels 1.5 % larger and wheel base 2 %
    smaller than the description the estimators use (worn tyres, a mis-measured base):
    odometry then overshoots by 1.5 % and turns 3.5 % too little."""
    return replace(
        spec, wheel_radius=spec.wheel_radius * 1.015, base_radius=spec.base_radius * 0.98
    )


def evaluate(
    rec: Recording, spec: RobotSpec, grid: GridMap, seed: int
) -> tuple[dict[str, Any], list[Track]]:
    p: dict[str, Any] = {"clearance": 0.8 * spec.chassis_radius, "seed": seed}
    tracks = [
        run_odometry(rec, grid),
        *(run_ekf(rec, grid, sensors) for sensors in EKF_RUNS),
        run_mcl(rec, grid, "MCL sonar+IR", ("sonar", "ir"), p, rec.start),
        run_mcl(rec, grid, "MCL lidar", ("scan",), p, rec.start),
    ]
    rows = {t.name: metrics(t, rec) | {"extra": t.extra} for t in tracks}
    for label, sensors in (("lidar", ("scan",)), ("sonar+IR", ("sonar", "ir"))):
        runs = []
        for s in range(GLOBAL_SEEDS):
            t = run_mcl(rec, grid, f"MCL {label}, global", sensors, dict(p, seed=seed + s), None)
            runs.append(metrics(t, rec) | {"extra": t.extra})
            if s == 0:
                tracks.append(t)
        rows[f"MCL {label}, global"] = {"runs": runs}
    return rows, tracks


def time_updates(
    rec: Recording, spec: RobotSpec, grid: GridMap, seed: int
) -> dict[str, dict[str, float]]:
    timing: dict[str, dict[str, float]] = {}
    for n in (500, 2000):
        for label, sensors in (("lidar", ("scan",)), ("sonar+IR", ("sonar", "ir"))):
            p = {"particles": n, "max_particles": n, "adaptive": False,
                 "clearance": 0.8 * spec.chassis_radius, "seed": seed}
            t = run_mcl(rec, grid, f"{label} {n}", sensors, p, rec.start)
            timing[f"{label}, {n} particles"] = {
                "mean_ms": float(np.mean(t.update_ms)),
                "p95_ms": float(np.percentile(t.update_ms, 95)),
                "updates": len(t.update_ms),
                "rmse": metrics(t, rec)["rmse"],
            }
    return timing


def targets_of(rows: dict[str, Any]) -> dict[str, bool]:
    raw = rows["wheel odometry"]["rmse"]
    return {
        "EKF odom+compass RMSE < 1/2 odometry": rows["EKF odom+compass"]["rmse"] < 0.5 * raw,
        "EKF odom+compass+GPS RMSE < 1/2 odometry": rows["EKF odom+compass+GPS"]["rmse"]
        < 0.5 * raw,
        "MCL lidar RMSE <= 5 cm": rows["MCL lidar"]["rmse"] <= 0.05,
        "global (lidar) converged within 30 s, every run": all(
            (r["converged_at"] or 1e9) <= 30.0 for r in rows["MCL lidar, global"]["runs"]
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=120.0, help="sim seconds")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="30 s, for a smoke run")
    args = ap.parse_args()
    duration = 30.0 if args.quick else args.duration

    spec = load_robot()
    grid = world_map(WORLD, 0.05)
    scenarios = {"nominal": spec, "miscalibrated": miscalibrated(spec)}
    results: dict[str, Any] = {}
    plots = []
    for name, robot in scenarios.items():
        rec = record(duration, args.seed, robot, spec)
        rows, tracks = evaluate(rec, spec, grid, args.seed)
        results[name] = {
            "run": {
                "duration_s": float(rec.truth_t[-1]),
                "distance_m": distance_driven(rec),
                "contact_events": rec.contact_events,
                "record_wall_s": rec.wall_seconds,
                "sim_wheel_radius": robot.wheel_radius,
                "sim_base_radius": robot.base_radius,
            },
            "estimators": rows,
            "targets": targets_of(rows),
        }
        plots.append((name, rec, tracks[:6]))  # the first global (lidar) run included
        if name == "nominal":
            results["mcl_update_time"] = time_updates(rec, spec, grid, args.seed)
    info = {
        "world": WORLD,
        "seed": args.seed,
        "map_resolution": grid.resolution,
        "load_average": os.getloadavg()[0],
        "python": platform.python_version(),
    }
    RESULTS.mkdir(exist_ok=True)
    plot(plots, RESULTS / "estimation.png")
    (RESULTS / "estimation.json").write_text(json.dumps({"info": info} | results, indent=2))
    write_markdown(info, results, RESULTS / "estimation.md")
    print((RESULTS / "estimation.md").read_text())


def write_markdown(info: dict[str, Any], results: dict[str, Any], out: Path) -> None:
    lines = [
        "# State estimation benchmark",
        "",
        f"`benchmarks/bench_estimation.py`: world `{info['world']}`, seed {info['seed']}, map "
        f"{info['map_resolution']} m/cell (the world rasterised as the map server does). The robot "
        "drives a depth-first tour of the maze cells (PathFollower on the true pose); every "
        "estimator replays the same recording and is sampled at 50 Hz against `sim/truth`. "
        f"Load average {info['load_average']:.1f} on a shared 2-core machine.",
        "",
        "Two scenarios: **nominal** (the simulated robot is exactly the robot description the "
        "estimators use) and **miscalibrated** (the simulated wheels are 1.5 % larger and the "
        "wheel base 2 % smaller than described: odometry overshoots and under-turns, as a real "
        "robot's does).",
        "",
        "MCL tracking starts from the known start pose (σ = 0.1 m, 0.1 rad) with odom/wheel as "
        "odometry; the EKFs take their heading from the first compass reading (and their "
        "position from the first GPS fix when GPS is fused), the odometry the known start pose.",
    ]
    for name in ("nominal", "miscalibrated"):
        r = results[name]
        run = r["run"]
        lines += [
            "",
            f"## {name}: {run['duration_s']:.0f} s, {run['distance_m']:.1f} m driven, "
            f"{run['contact_events']} wall contacts",
            "",
            "| estimator | position RMSE (m) | final error (m) | max error (m) | yaw RMSE (°) |",
            "| --- | --- | --- | --- | --- |",
        ]
        for est, m in r["estimators"].items():
            if "global" not in est:
                lines.append(
                    f"| {est} | {m['rmse']:.3f} | {m['final']:.3f} | {m['max']:.3f} | "
                    f"{m['yaw_rmse_deg']:.2f} |"
                )
        lines += [
            "",
            f"Global localization from a uniform prior, {GLOBAL_SEEDS} runs with different particle "
            f"draws (converged = error < {CONVERGED_ERROR} m from then on):",
            "",
            "| sensors | converged | time to converge per run (s) | RMSE after (m, worst run) | "
            "injected (total) |",
            "| --- | --- | --- | --- | --- |",
        ]
        for est, m in r["estimators"].items():
            if "global" in est:
                runs = m["runs"]
                times = ", ".join(
                    "never" if x["converged_at"] is None else f"{x['converged_at']:.1f}"
                    for x in runs
                )
                n_ok = sum(x["converged_at"] is not None for x in runs)
                after = [x["rmse_after_convergence"] for x in runs if "rmse_after_convergence" in x]
                worst = f"{max(after):.3f}" if after else "-"
                injected = sum(x["extra"]["injected"] for x in runs)
                lines.append(f"| {est} | {n_ok}/{len(runs)} | {times} | {worst} | {injected} |")
        lines += ["", "Targets:", ""]
        lines += [f"- {'PASS' if ok else 'FAIL'}: {t}" for t, ok in r["targets"].items()]
    lines += [
        "",
        "## Time per MCL update (nominal run, fixed particle count, updates that ran)",
        "",
        "| sensors, particles | mean (ms) | p95 (ms) | updates | RMSE (m) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, t in results["mcl_update_time"].items():
        lines.append(
            f"| {name} | {t['mean_ms']:.2f} | {t['p95_ms']:.2f} | {t['updates']} | {t['rmse']:.3f} |"
        )
    lines += ["", "Plot: `estimation.png` (trajectories on the map, one panel per scenario).", ""]
    out.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
