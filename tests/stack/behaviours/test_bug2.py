"""Bug2 on synthetic range data: the state machine, its outcomes and pre-emption."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.sim.worldgen import rooms_layout
from omnizen.stack.behaviours.bug2 import (
    ABORTED,
    BOUNDARY_FOLLOWING,
    DONE,
    IDLE,
    MOTION_TO_GOAL,
    REACHED,
    TIMED_OUT,
    UNREACHABLE,
    Bug2,
    Bug2Params,
)
from omnizen.stack.behaviours.limits import Twist
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.runtime.errors import ConfigError

from .synthetic import ROBOT, Arena, drive, world

START = (1.0, 3.0, 0.0)
GOAL = (7.0, 3.0)


def run_to_end(bug: Bug2, arena: Arena, duration: float = 200.0):
    return drive(bug, arena, START, duration, until=lambda t, p: not bug.active)


def started(params: Bug2Params | None = None, goal=GOAL) -> Bug2:
    bug = Bug2(ROBOT, params)
    bug.set_goal(goal, START, 0.0)
    return bug


def test_free_floor_goes_straight_to_the_goal() -> None:
    bug = started()
    run = run_to_end(bug, Arena.of(world(size=(8.0, 6.0))))
    st = bug.status
    assert (st.state, st.outcome) == (DONE, REACHED)
    assert st.hit_points == [] and st.leave_points == []
    assert np.hypot(*(run.poses[-1, :2] - GOAL)) <= bug.params.goal_tolerance
    assert np.abs(run.poses[:, 1] - 3.0).max() < 0.05  # on the M-line all the way


@pytest.mark.parametrize("side", ["right", "left"])
def test_goes_round_a_wall_across_the_m_line_and_leaves_it_closer_to_the_goal(side: str) -> None:
    from omnizen.stack.behaviours.wallfollow import WallFollowParams

    arena = Arena.of(world(walls=[((4.0, 1.5), (4.0, 4.5))], size=(8.0, 6.0)))
    bug = Bug2(ROBOT, follow=WallFollowParams(side=side))
    bug.set_goal(GOAL, START, 0.0)
    states = []
    run = drive(bug, arena, START, 200.0, until=lambda t, p: not bug.active,
                before_step=lambda t, p: states.append(bug.status.state))
    st = bug.status
    assert st.outcome == REACHED
    assert len(st.hit_points) == 1 and len(st.leave_points) == 1
    hit, leave = np.array(st.hit_points[0]), np.array(st.leave_points[0])
    assert hit[0] < 4.0 < leave[0]  # hit before the wall, left beyond it
    assert abs(leave[1] - 3.0) < 0.1  # on the M-line
    assert np.hypot(*(leave - GOAL)) < np.hypot(*(hit - GOAL)) - bug.params.leave_margin
    # Right-hand following turns left at the wall (up, +y), left-hand turns right.
    detour = run.poses[:, 1].max() if side == "right" else -run.poses[:, 1].min()
    assert detour > (4.5 if side == "right" else -1.5)
    assert run.clearance.min() > 0.1
    assert states[0] == MOTION_TO_GOAL and BOUNDARY_FOLLOWING in states


@pytest.mark.parametrize(("wall", "below"), [(((4.0, 2.6), (4.0, 5.8)), True), (((4.0, 0.2), (4.0, 3.4)), False)])
def test_auto_side_goes_round_the_near_end_of_a_wall_across_the_m_line(wall, below: bool) -> None:
    arena = Arena.of(world(walls=[wall], size=(8.0, 6.0)))
    runs = {}
    for choice in ("auto", "fixed"):
        bug = Bug2(ROBOT, Bug2Params(side_choice=choice))  # the follower's side: right
        bug.set_goal(GOAL, START, 0.0)
        runs[choice] = (bug, drive(bug, arena, START, 300.0, until=lambda t, p, b=bug: not b.active))
    bug, run = runs["auto"]
    assert bug.status.outcome == REACHED and len(bug.status.hit_points) == 1
    # the wall reaches 0.4 m past the M-line on one side and 2.8 m on the other: round the short end
    assert (run.poses[:, 1].min() < 2.5) if below else (run.poses[:, 1].max() > 3.5)
    assert (run.poses[:, 1].max() < 4.0) if below else (run.poses[:, 1].min() > 2.0)
    fixed_bug, fixed_run = runs["fixed"]
    assert fixed_bug.status.outcome == REACHED
    length = np.hypot(*np.diff(run.poses[:, :2], axis=0).T).sum()
    fixed = np.hypot(*np.diff(fixed_run.poses[:, :2], axis=0).T).sum()
    assert length <= fixed + 0.05  # never longer than the fixed right-hand walk; shorter when it goes the other way
    if below:
        assert length < fixed - 2.0
    assert run.clearance.min() > 0.1


def test_a_goal_inside_a_closed_pen_is_reported_unreachable_after_one_lap() -> None:
    pen = [((5.0, 2.0), (7.5, 2.0)), ((7.5, 2.0), (7.5, 4.0)), ((7.5, 4.0), (5.0, 4.0)), ((5.0, 4.0), (5.0, 2.0))]
    arena = Arena.of(world(walls=pen, size=(9.0, 6.0)))
    bug = started(goal=(6.2, 3.0))
    run = drive(bug, arena, START, 300.0, until=lambda t, p: not bug.active)
    st = bug.status
    assert st.outcome == UNREACHABLE
    assert len(st.hit_points) == 1 and st.leave_points == []
    assert np.hypot(*(run.poses[-1, :2] - st.hit_points[0])) < bug.params.return_radius
    # It went all the way round the pen: past its far side.
    assert run.poses[:, 0].max() > 7.5
    assert run.clearance.min() > 0.1


ROOMS_START, ROOMS_GOAL = (1.0, 2.5, 0.0), (7.0, 2.5)


def two_rooms(door: tuple[float, float]) -> Arena:
    """8 m x 5 m, the wall x = 4 between two rooms with a door whose faces are at y = door;
    the M-line ROOMS_START -> ROOMS_GOAL meets that wall at y = 2.5."""
    return Arena.of(rooms_layout((4.0, 4.0), 5.0, [door], ROOMS_START, ROOMS_GOAL))


@pytest.mark.parametrize(("side", "door", "clearance"), [
    ("right", (3.3, 4.1), 0.2),  # the right-hand rule turns up: the door 0.8 m above the M-line
    ("right", (3.3, 4.3), 0.2),  # 1.0 m
    ("left", (0.9, 1.7), 0.2),   # the left-hand rule turns down: the door below
    ("left", (0.7, 1.7), 0.2),
    ("right", (3.3, 4.1), 0.3),  # d_ref = 0.55 m: the door is narrower than 2 d_ref
    ("left", (0.9, 1.7), 0.3),
])
def test_goes_through_a_door_off_the_m_line(side: str, door: tuple[float, float], clearance: float) -> None:
    from omnizen.stack.behaviours.wallfollow import WallFollowParams

    bug = Bug2(ROBOT, follow=WallFollowParams(side=side, clearance=clearance))
    bug.set_goal(ROOMS_GOAL, ROOMS_START, 0.0)
    run = drive(bug, two_rooms(door), ROOMS_START, 200.0, until=lambda t, p: not bug.active)
    st = bug.status
    assert st.outcome == REACHED, st.message
    assert len(st.hit_points) == 1 and len(st.leave_points) == 1
    assert st.leave_points[0][0] > 4.0  # left the wall on the goal's side of it
    # through the door: between its jambs where it crossed x = 4
    at_wall = run.poses[np.abs(run.poses[:, 0] - 4.0) < 0.02, 1]
    assert at_wall.size and door[0] + 0.25 < at_wall.min() and at_wall.max() < door[1] - 0.25
    assert run.clearance.min() > 0.1


def test_a_door_narrower_than_the_robot_leaves_the_goal_unreachable() -> None:
    # 0.4 m: the 0.5 m chassis does not fit. The boundary walk passes the gap by both ways
    # and closes its loop round the left room.
    bug = Bug2(ROBOT)
    bug.set_goal(ROOMS_GOAL, ROOMS_START, 0.0)
    run = drive(bug, two_rooms((3.3, 3.7)), ROOMS_START, 300.0, until=lambda t, p: not bug.active)
    assert bug.status.outcome == UNREACHABLE, bug.status.message
    assert run.poses[:, 0].max() < 4.0
    assert run.clearance.min() > 0.1


def test_the_timeout_ends_the_run_and_stops_the_robot() -> None:
    bug = started(Bug2Params(timeout=3.0))
    run = run_to_end(bug, Arena.of(world(size=(8.0, 6.0))), duration=10.0)
    assert bug.status.outcome == TIMED_OUT
    assert 3.0 <= run.times[-1] <= 3.2
    assert bug.step(run.poses[-1], 20.0) == Twist(0.0, 0.0, 0.0)  # stopped once decelerated


def test_stop_aborts_and_a_new_goal_pre_empts_the_running_one() -> None:
    arena = Arena.of(world(size=(8.0, 6.0)))
    bug = started()
    run = drive(bug, arena, START, 2.0)
    bug.stop(2.0)
    assert (bug.status.state, bug.status.outcome) == (DONE, ABORTED)
    pose = run.poses[-1]
    speeds = [Twist(*bug.step(pose, 2.0 + 0.05 * k)).speed for k in range(1, 20)]
    assert speeds[-1] == 0.0 and all(a >= b for a, b in zip(speeds, speeds[1:], strict=False))

    bug.set_goal((7.0, 5.0), pose, 3.0, goal_id=7)
    first = bug.status
    bug.set_goal((7.0, 1.0), pose, 3.5, goal_id=8)
    assert (first.outcome, bug.status.state, bug.status.goal_id) == (ABORTED, MOTION_TO_GOAL, 8)
    assert bug.status.goal == (7.0, 1.0) and bug.status.outcome == ""


def test_waits_for_an_obstacle_to_stand_still_before_calling_it_a_hit() -> None:
    arena = Arena.of(world(walls=[((3.0, 2.0), (3.0, 4.0))], size=(8.0, 6.0)))
    bug = started(Bug2Params(static_time=1.0))
    first_follow = []
    drive(bug, arena, START, 20.0, until=lambda t, p: bug.status.state == BOUNDARY_FOLLOWING,
          before_step=lambda t, p: first_follow.append((t, bug.status.message)))
    waits = [t for t, m in first_follow if m.startswith("obstacle ahead")]
    assert waits, "it should have stopped to watch the wall"
    assert first_follow[-1][0] - waits[0] >= 1.0 - 0.05 - 1e-9  # one step of slack: seen before a step


def test_idle_bug2_commands_nothing() -> None:
    bug = Bug2(ROBOT)
    assert bug.status.state == IDLE
    assert bug.step((0.0, 0.0, 0.0), 0.0) == Twist(0.0, 0.0, 0.0)
    bug.stop(0.0)
    assert bug.status.state == IDLE and bug.status.outcome == ""
    with pytest.raises(ValueError):
        bug.set_goal((math.nan, 0.0), (0.0, 0.0, 0.0), 0.0)


def test_bad_parameters_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="leave_angle"):
        Bug2Params(leave_angle=-1.0)
    with pytest.raises(ConfigError, match="goal_tolerance"):
        Bug2Params(goal_tolerance=0.0)


def test_a_hit_with_no_fresh_echo_in_the_way_walks_on_the_followers_side() -> None:
    # After hit_wait the hit is declared with no point to look at: the configured side, no error.
    bug = started()
    assert bug._choose_side(np.array(START[:2]), None) == bug.follower.params.side


def test_a_resumed_run_keeps_its_m_line_hit_point_and_wall_side() -> None:
    """Snapshot a run in its boundary walk, resume it in a new Bug2 (a restarted node): it
    leaves on the first run's M-line and reaches the goal, with the first hit point kept."""
    from omnizen.stack.behaviours.wallfollow import WallFollowParams

    arena = Arena.of(world(walls=[((4.0, 1.5), (4.0, 4.5))], size=(8.0, 6.0)))
    first = Bug2(ROBOT, follow=WallFollowParams(side="left"))
    first.set_goal(GOAL, START, 0.0, goal_id=7)
    walked: list[float] = []
    run = drive(first, arena, START, 200.0, before_step=lambda t, p: walked.append(t),
                until=lambda t, p: first.status.state == BOUNDARY_FOLLOWING and t - first.hit_t > 2.0)
    snap = first.snapshot()
    assert snap is not None and snap["state"] == BOUNDARY_FOLLOWING and snap["side"] == "left"
    pose = run.poses[-1]
    assert abs(snap["followed"][0] - 4.0) < 0.1  # the wall it walks along
    again = Bug2(ROBOT)  # the configured side is "right": the snapshot's wins
    again.resume(snap, pose, walked[-1])
    # with an empty obstacle memory it still knows which wall, and which way along it
    assert np.allclose(again.follower.followed, snap["followed"])
    assert abs(wrap_angle(again.follower.travel - first.follower.travel)) < 0.3
    st = again.status
    assert (st.state, st.goal_id, st.hit_points) == (BOUNDARY_FOLLOWING, 7, first.status.hit_points)
    assert again.follower.params.side == "left" and np.allclose(again.start, START[:2])
    drive(again, arena, pose, 200.0, until=lambda t, p: not again.active)
    assert again.status.outcome == REACHED and len(again.status.hit_points) == 1
    leave = np.array(again.status.leave_points[0])
    assert leave[0] > 4.0 and abs(leave[1] - START[1]) < 0.1  # on the first run's M-line
    assert again.snapshot() is None  # nothing left to resume


def test_resume_refuses_what_is_not_a_snapshot() -> None:
    bug = Bug2(ROBOT)
    with pytest.raises(ValueError, match="not a Bug2 snapshot"):
        bug.resume({"goal": [1.0, 2.0]}, START, 0.0)
    assert bug.status.state == IDLE
