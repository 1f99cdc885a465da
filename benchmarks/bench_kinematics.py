"""Kinematics and wheel-odometry speed: batch throughput and per-call latency.

Run: .venv/bin/python benchmarks/bench_kinematics.py  → benchmarks/results/kinematics.md
"""

from __future__ import annotations

import platform
import timeit
from pathlib import Path

import numpy as np

from omnizen.stack.core.kinematics import OmniKinematics, WheelOdometry, integrate_twist
from omnizen.stack.core.robot import load_robot


def per_call_us(fn, number: int) -> float:
    """Best of 5 repeats, microseconds per call."""
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def main() -> None:
    kin = OmniKinematics.from_robot(load_robot())
    rng = np.random.default_rng(0)
    n = 100_000
    xi = rng.uniform(-1, 1, (n, 3))
    th = rng.uniform(-np.pi, np.pi, n)
    phi = kin.inverse(xi, th)
    one = np.array([0.3, 0.1, 0.5])

    odo = WheelOdometry(kin)
    wheel_speed = kin.inverse_body(one)
    state = {"t": 0.0}
    odo.update(0.0, np.zeros(3))

    def odo_step() -> None:
        state["t"] += 0.01
        odo.update(state["t"], wheel_speed * state["t"])

    rows = [
        ("inverse, batch of 1e5 (world frame)", per_call_us(lambda: kin.inverse(xi, th), 20), n),
        ("forward, batch of 1e5 (world frame)", per_call_us(lambda: kin.forward(phi, th), 20), n),
        ("saturate, batch of 1e5", per_call_us(lambda: kin.saturate(phi), 20), n),
        ("integrate_twist, batch of 1e5", per_call_us(lambda: integrate_twist(xi, xi, 0.1), 20), n),
        (
            "inverse_body + saturate, one twist",
            per_call_us(lambda: kin.saturate(kin.inverse_body(one)), 20_000),
            1,
        ),
        ("WheelOdometry.update, one reading", per_call_us(odo_step, 20_000), 1),
    ]
    lines = [
        "# Kinematics benchmark",
        "",
        f"Python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}; "
        "best of 5 repeats, on a shared 2-core machine.",
        "",
        "| operation | µs per call | ns per item |",
        "| --- | ---: | ---: |",
    ]
    lines += [f"| {name} | {us:.1f} | {us * 1e3 / items:.1f} |" for name, us, items in rows]
    text = "\n".join(lines) + "\n"
    out = Path(__file__).parent / "results" / "kinematics.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
