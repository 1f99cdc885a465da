"""The behaviours in the MuJoCo simulator, in-process and faster than real time.

The robot navigates on a PoseEKF fed by the simulated encoders and compass (closed_loop);
ground truth is used only to judge the run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.sim.simulator import Simulator
from omnizen.stack.behaviours.bug2 import REACHED, UNREACHABLE, Bug2
from omnizen.stack.behaviours.wallfollow import WallFollower, WallFollowParams
from omnizen.stack.core.robot import load_robot
from omnizen.stack.evaluation.closed_loop import run_closed_loop

ROBOT = load_robot()


def bug2_run(world: str, max_time: float = 400.0):
    sim = Simulator(world=world, seed=0)
    bug = Bug2(ROBOT)
    bug.set_goal(sim.world.goal, sim.truth(), 0.0)
    result = run_closed_loop(sim, bug, max_time=max_time, stop_when=lambda t, p: not bug.active)
    return sim, bug, result


@pytest.mark.timeout(120)
@pytest.mark.parametrize("world", ["empty", "room", "maze", "obstacles", "moving"])
def test_bug2_reaches_the_goal_of_every_shipped_world_without_touching_anything(world: str) -> None:
    sim, bug, res = bug2_run(world)
    assert bug.status.outcome == REACHED, bug.status.message
    true_miss = math.hypot(*(res.truth[-1, :2] - np.asarray(sim.world.goal)))
    assert true_miss < bug.params.goal_tolerance + 0.1  # judged on truth: the estimate drifts
    assert res.collisions == 0
    assert res.min_clearance > 0.05


@pytest.mark.timeout(120)
def test_bug2_reports_a_goal_inside_a_closed_pen_as_unreachable() -> None:
    _, bug, res = bug2_run("enclosed")
    assert bug.status.outcome == UNREACHABLE, bug.status.message
    assert len(bug.status.hit_points) == 1
    assert res.collisions == 0


@pytest.mark.timeout(120)
def test_wall_following_goes_once_round_the_room() -> None:
    sim = Simulator(world="room", seed=0)
    wf = WallFollower(ROBOT, WallFollowParams(side="right"))
    w, h = sim.world.size
    centre = np.array([0.5 * w, 0.5 * h])
    seen = np.zeros(4, dtype=bool)  # been near the left, right, bottom, top wall
    swept = [0.0, math.nan]  # angle swept round the centre, last bearing

    def lap_done(t: float, p: np.ndarray) -> bool:
        seen[:] |= [p[0] < 1.0, p[0] > w - 1.0, p[1] < 1.0, p[1] > h - 1.0]
        bearing = math.atan2(p[1] - centre[1], p[0] - centre[0])
        if wf.state == "follow" and not math.isnan(swept[1]):
            swept[0] += math.remainder(bearing - swept[1], 2 * math.pi)
        swept[1] = bearing
        return bool(seen.all() and abs(swept[0]) >= 2 * math.pi)

    res = run_closed_loop(sim, wf, max_time=240.0, stop_when=lap_done)
    assert seen.all(), "the walk did not visit all four walls"
    # Right hand on the wall from inside the room: counter-clockwise.
    assert swept[0] >= 2 * math.pi, "no counter-clockwise lap within 4 minutes"
    assert res.collisions == 0
    # Along the room's edge: one lap is about its perimeter (furniture adds a little).
    assert res.path_length < 2 * (w + h) + 6.0


@pytest.mark.timeout(120)
def test_the_right_hand_rule_finds_the_far_corner_of_the_shipped_maze() -> None:
    sim = Simulator(world="maze", seed=0)
    goal = np.asarray(sim.world.goal)
    wf = WallFollower(ROBOT, WallFollowParams(side="right"))
    res = run_closed_loop(sim, wf, max_time=400.0,
                          stop_when=lambda t, p: bool(np.hypot(*(p[:2] - goal)) < 0.3))
    assert np.hypot(*(res.truth[-1, :2] - goal)) < 0.3, "never reached the exit cell"
    assert res.collisions == 0


class StartsLater:
    """Holds the robot still for `t0` s of sim time, then gives Bug2 the world's goal."""

    def __init__(self, bug: Bug2, goal, t0: float) -> None:
        self.bug, self.goal, self.t0, self.started = bug, goal, t0, False

    def observe(self, *args, **kwargs) -> None:
        self.bug.observe(*args, **kwargs)

    def step(self, pose, t):
        if t < self.t0:
            return (0.0, 0.0, 0.0)
        if not self.started:
            self.bug.set_goal(tuple(self.goal), pose, t)
            self.started = True
        return self.bug.step(pose, t)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("t0", [0.0, 12.0, 24.0])
def test_bug2_waits_out_the_patrol_whatever_its_phase(t0: float) -> None:
    # At t0 = 24 s the patrol crosses the M-line just as the robot arrives; points it leaves
    # behind used to "stand still" while it moved on, Bug2 took them for a wall and chased the
    # patrol round its boundary. The static test now looks at fresh echoes only.
    sim = Simulator(world="moving", seed=0)
    bug = Bug2(ROBOT)
    driver = StartsLater(bug, sim.world.goal, t0)
    res = run_closed_loop(sim, driver, max_time=t0 + 120.0, stop_when=lambda t, p: driver.started and not bug.active)
    assert bug.status.outcome == REACHED, bug.status.message
    assert res.collisions == 0


@pytest.mark.timeout(120)
@pytest.mark.parametrize("t0", [round(24.0 * k / 13, 2) for k in range(14)])
def test_bug2_never_takes_the_patrol_for_a_wall(t0: float) -> None:
    # Over one patrol cycle: a static test that lets a face sliding along itself pass for a
    # wall (tried on 2026-12-14) followed the patrol at t0 = 22.15 s and never arrived. The
    # patrol touching the robot as it crosses (2 of these phases) is a known limit.
    sim = Simulator(world="moving", seed=0)
    bug = Bug2(ROBOT)
    driver = StartsLater(bug, sim.world.goal, t0)
    run_closed_loop(sim, driver, max_time=t0 + 90.0, stop_when=lambda t, p: driver.started and not bug.active)
    assert bug.status.outcome == REACHED, bug.status.message
    assert not bug.status.hit_points or all(abs(x - 4.0) > 0.6 for x, _ in bug.status.hit_points), (
        "a hit at the patrol's lane (x = 4 m)")
