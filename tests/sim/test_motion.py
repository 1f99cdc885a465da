"""The characteristic motions: inverse-kinematics wheel speeds move the simulated robot as the
reference model predicts (sign convention, speed, heading)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from omnizen.sim.simulator import Simulator
from omnizen.sim.world import load_world
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics

SETTLE, DURATION = 0.5, 5.0


@pytest.fixture(scope="module")
def sim() -> Simulator:
    return Simulator("empty", seed=0)


def run(sim: Simulator, phi: np.ndarray) -> tuple[np.ndarray, float]:
    """Mean world velocity (x, y) and total heading change over DURATION, after settling."""
    sim.reset()
    sim.set_wheel_speeds(phi)
    sim.step(SETTLE)
    x0, y0, yaw0 = sim.truth()
    yaw_total = 0.0
    for _ in range(50):
        prev = sim.truth()[2]
        sim.step(DURATION / 50)
        yaw_total += wrap_angle(sim.truth()[2] - prev)
    x1, y1, _ = sim.truth()
    return np.array([x1 - x0, y1 - y0]) / DURATION, yaw_total


@pytest.mark.parametrize("heading_deg", range(0, 360, 30))
def test_translation_matches_the_command(sim: Simulator, kin: OmniKinematics, heading_deg: int) -> None:
    h = math.radians(heading_deg)
    cmd = np.array([0.1 * math.cos(h), 0.1 * math.sin(h), 0.0])
    v, dyaw = run(sim, kin.inverse_body(cmd))
    assert np.linalg.norm(v - cmd[:2]) / 0.1 < 0.02
    assert abs(math.degrees(dyaw)) < 1.0


@pytest.mark.parametrize("wz", [0.5, -0.5])
def test_pure_rotation_matches_the_command(sim: Simulator, kin: OmniKinematics, wz: float) -> None:
    v, dyaw = run(sim, kin.inverse_body([0.0, 0.0, wz]))
    assert abs(dyaw / DURATION - wz) / abs(wz) < 0.02
    assert np.linalg.norm(v) * DURATION < 0.01  # spins in place


def test_positive_wheel_speeds_turn_clockwise(sim: Simulator) -> None:
    _, dyaw = run(sim, np.array([2.0, 2.0, 2.0]))
    assert dyaw < 0


def test_world_frame_command_at_a_heading() -> None:
    world = dataclasses.replace(load_world("empty"), start=(3.0, 3.0, 2.0))
    sim = Simulator(world, seed=0)
    kin = OmniKinematics.from_robot(sim.robot)
    xi = np.array([0.1, -0.05, 0.0])
    v, dyaw = run(sim, kin.inverse(xi, sim.truth()[2]))
    assert np.linalg.norm(v - xi[:2]) / np.linalg.norm(xi[:2]) < 0.02 and abs(math.degrees(dyaw)) < 1.0


def test_truth_twist_and_wheel_speeds_follow_the_setpoints(sim: Simulator, kin: OmniKinematics) -> None:
    cmd = np.array([0.15, 0.05, 0.3])
    phi = kin.inverse_body(cmd)
    sim.reset()
    sim.set_wheel_speeds(phi)
    sim.step(1.0)
    assert np.allclose(sim.truth_twist(), cmd, atol=0.005)
    assert np.allclose(sim.wheel_speeds(), phi, rtol=0.01, atol=0.02)


def test_setpoints_are_clipped_to_the_motor_limit(sim: Simulator) -> None:
    sim.set_wheel_speeds([100.0, -100.0, 0.0])
    lim = sim.robot.max_wheel_speed
    assert np.array_equal(sim.wheel_setpoints(), [lim, -lim, 0.0])
    with pytest.raises(ValueError, match="3 finite wheel speeds"):
        sim.set_wheel_speeds([1.0, float("nan"), 0.0])


@pytest.mark.parametrize("cmd", [[0.1, 0.0, 0.0], [0.0, -0.1, 0.0], [0.0, 0.0, 0.5]])
def test_roller_wheels_also_follow_the_kinematics(kin: OmniKinematics, cmd: list[float]) -> None:
    sim = Simulator("empty", seed=0, wheel_model="rollers")
    v, dyaw = run(sim, kin.inverse_body(cmd))
    if cmd[2] == 0.0:
        assert np.linalg.norm(v - cmd[:2]) / 0.1 < 0.02 and abs(math.degrees(dyaw)) < 1.0
    else:
        assert abs(dyaw / DURATION - cmd[2]) / cmd[2] < 0.02
