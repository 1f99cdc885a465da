"""Simulator speed and wheel-model fidelity.

    .venv/bin/python benchmarks/bench_sim.py [--quick]

1. Real-time factor (sim seconds per wall second) of `Simulator.step(0.01)` with every
   sensor on, in `maze` (and `empty`), without and with the lidar, for both wheel models.
   Single-threaded; each figure is the best of several repeats because the machine is
   shared (the load average is recorded next to the numbers). Physics-only cost per step
   (`mj_step` alone) is reported too, to separate MuJoCo from the Python sensor layer.
2. Tracking of the characteristic motions (headings every 30° at 0.1 m/s, rotation at
   ±0.5 rad/s, 5 s each): velocity error vs the reference kinematics and heading drift.

Writes benchmarks/results/sim.md and sim.json. Targets: ≥ 50× without lidar, ≥ 20× with.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import mujoco
import numpy as np

from omnizen.sim.simulator import Simulator
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics

RESULTS = Path(__file__).parent / "results"
TARGET = {False: 50.0, True: 20.0}


def drive_pattern(kin: OmniKinematics, t: float) -> np.ndarray:
    """Spin in place while shuffling ±0.1 m/s every 2 s: keeps the robot inside its cell."""
    vx = 0.1 if int(t / 2.0) % 2 == 0 else -0.1
    return kin.inverse_body([vx, 0.0, 0.5])


def rtf(world: str, lidar: bool, wheel_model: str, sim_seconds: float, repeats: int) -> dict[str, float]:
    sim = Simulator(world, seed=0, lidar=lidar, wheel_model=wheel_model)
    kin = OmniKinematics.from_robot(sim.robot)
    best_wall, best_cpu, best_phys = math.inf, math.inf, math.inf
    readings = 0
    for _ in range(repeats):
        sim.reset()
        w0, c0 = time.perf_counter(), time.process_time()
        readings = 0
        while sim.time < sim_seconds - 1e-9:
            sim.set_wheel_speeds(drive_pattern(kin, sim.time))
            readings += len(sim.step(0.01))
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
        # physics alone (CPU time), same state and controls
        n = 2000
        p0 = time.process_time()
        mujoco.mj_step(sim.model, sim.data, nstep=n)
        best_phys = min(best_phys, (time.process_time() - p0) / n)
    steps = sim_seconds / sim.timestep
    return {
        "rtf_wall": sim_seconds / best_wall,
        "rtf_cpu": sim_seconds / best_cpu,
        "us_per_step": best_wall / steps * 1e6,
        "cpu_us_per_step": best_cpu / steps * 1e6,
        "physics_us_per_step": best_phys * 1e6,
        "physics_only_rtf": sim.timestep / best_phys,
        "readings_per_sim_s": readings / sim_seconds,
    }


def tracking(wheel_model: str, duration: float = 5.0) -> dict[str, float]:
    sim = Simulator("empty", seed=0, wheel_model=wheel_model)
    kin = OmniKinematics.from_robot(sim.robot)
    trans_err, drift, rot_err = [], [], []
    cases: list[np.ndarray] = [np.array([0.1 * math.cos(h), 0.1 * math.sin(h), 0.0])
                               for h in np.radians(np.arange(0, 360, 30))]
    cases += [np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, -0.5])]
    for cmd in cases:
        sim.reset()
        sim.set_wheel_speeds(kin.inverse_body(cmd))
        sim.step(0.5)
        x0, y0, _ = sim.truth()
        dyaw = 0.0
        for _ in range(50):
            prev = sim.truth()[2]
            sim.step(duration / 50)
            dyaw += wrap_angle(sim.truth()[2] - prev)
        x1, y1, _ = sim.truth()
        if cmd[2] == 0.0:
            v = np.array([x1 - x0, y1 - y0]) / duration
            trans_err.append(float(np.linalg.norm(v - cmd[:2]) / 0.1))
            drift.append(abs(math.degrees(dyaw)))
        else:
            rot_err.append(abs(dyaw / duration - cmd[2]) / abs(cmd[2]))
    return {
        "translation_error_max_pct": 100 * max(trans_err),
        "translation_error_mean_pct": 100 * float(np.mean(trans_err)),
        "heading_drift_max_deg": max(drift),
        "rotation_rate_error_max_pct": 100 * max(rot_err),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter runs (smoke test)")
    args = ap.parse_args()
    sim_seconds, repeats = (4.0, 2) if args.quick else (20.0, 5)
    load_before = os.getloadavg()[0]
    speed = []
    for wheel_model in ("capsule", "rollers"):
        for world in ("maze", "empty"):
            for lidar in (False, True):
                if wheel_model == "rollers" and world == "empty":
                    continue
                r = rtf(world, lidar, wheel_model, sim_seconds if wheel_model == "capsule" else sim_seconds / 2,
                        repeats if wheel_model == "capsule" else 2)
                speed.append({"world": world, "lidar": lidar, "wheel_model": wheel_model, **r})
                print(f"{wheel_model:8s} {world:6s} lidar={lidar!s:5s} RTF {r['rtf_wall']:6.1f}x "
                      f"(cpu {r['rtf_cpu']:6.1f}x, physics only {r['physics_only_rtf']:6.1f}x)")
    fidelity = {wm: tracking(wm) for wm in ("capsule", "rollers")}
    for wm, f in fidelity.items():
        print(wm, {k: round(v, 3) for k, v in f.items()})
    load_after = os.getloadavg()[0]
    meta = {"machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "mujoco": mujoco.__version__, "load_avg_1min": [load_before, load_after],
            "sim_seconds": sim_seconds, "repeats": repeats}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "sim.json").write_text(json.dumps({"meta": meta, "speed": speed, "fidelity": fidelity}, indent=2))
    lines = [
        "# Simulator benchmark",
        "",
        f"`benchmarks/bench_sim.py`: mujoco {meta['mujoco']}, {meta['cpus']} shared cores, single thread, "
        f"1-min load average {load_before:.1f} → {load_after:.1f} during the run (other engineers' jobs). "
        f"Best of {repeats} runs of {sim_seconds:.0f} s sim time; `step(0.01)` with every sensor on "
        "(3 sonars, 6 IR, encoders, compass, GPS, truth, contacts; lidar where marked). Motion: spin at "
        "0.5 rad/s while shuffling ±0.1 m/s.",
        "",
        "RTF (wall) is sim time over elapsed time; RTF (CPU) over this process's CPU time, i.e. what one "
        "dedicated core gives (on this shared machine the process got about half a core). 'physics alone' "
        "is `mj_step` without the sensor layer, CPU time.",
        "",
        "| wheel model | world | lidar | RTF (wall) | RTF (CPU) | CPU µs per physics step, all in | physics alone | target (wall / CPU) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in speed:
        target = TARGET[bool(r["lidar"])]
        def verdict(x: float, target: float = target) -> str:
            return "met" if x >= target else "missed"

        ok = f"{verdict(r['rtf_wall'])} / {verdict(r['rtf_cpu'])}" if r["wheel_model"] == "capsule" else "n/a"
        lines.append(
            f"| {r['wheel_model']} | {r['world']} | {'yes' if r['lidar'] else 'no'} | {r['rtf_wall']:.0f}× | "
            f"{r['rtf_cpu']:.0f}× | {r['cpu_us_per_step']:.1f} | {r['physics_us_per_step']:.1f} µs "
            f"({r['physics_only_rtf']:.0f}×) | ≥ {target:.0f}×: {ok} |"
        )
    lines += [
        "",
        "## Wheel-model fidelity (empty world, 5 s per motion after 0.5 s settling)",
        "",
        "| wheel model | translation error max / mean | heading drift max (translating) | rotation-rate error max |",
        "| --- | --- | --- | --- |",
    ]
    for wm, f in fidelity.items():
        lines.append(
            f"| {wm} | {f['translation_error_max_pct']:.2f}% / {f['translation_error_mean_pct']:.2f}% | "
            f"{f['heading_drift_max_deg']:.3f}° | {f['rotation_rate_error_max_pct']:.2f}% |"
        )
    lines.append("")
    (RESULTS / "sim.md").write_text("\n".join(lines))
    print(f"wrote {RESULTS / 'sim.md'}")


if __name__ == "__main__":
    main()
