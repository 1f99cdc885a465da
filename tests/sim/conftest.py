"""Shared fixtures for the simulator tests."""

from __future__ import annotations

import pytest

from omnizen.sim.world import Wall, World, parse_world
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import RobotSpec, load_robot


@pytest.fixture(scope="session")
def robot() -> RobotSpec:
    return load_robot()


@pytest.fixture(scope="session")
def kin(robot: RobotSpec) -> OmniKinematics:
    return OmniKinematics.from_robot(robot)


def wall_world(start: tuple[float, float, float], wall_x: float = 3.25, size: float = 10.0) -> World:
    """A square arena with one vertical wall whose left face is at x = wall_x (y in [3, 7])."""
    base = parse_world({"world": {"size": [size, size]}, "start": {"pose": list(start)}}, "wall_world")
    t = 0.05
    wall = Wall((wall_x + t / 2, 3.0), (wall_x + t / 2, 7.0), thickness=t)
    return World(**{**base.__dict__, "walls": (wall,)})
