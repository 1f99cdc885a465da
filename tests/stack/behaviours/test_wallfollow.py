"""Wall follower on synthetic range data: distance and angle control, corners, gaps, noise."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.stack.behaviours.limits import Twist
from omnizen.stack.behaviours.wallfollow import WallFollower, WallFollowParams
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.runtime.errors import ConfigError
from tests.stack.mcl_world import ring_reading

from .synthetic import ROBOT, Arena, drive, world

WALL_Y = 2.0
FACE = WALL_Y + 0.025  # the wall is 5 cm thick


def straight(length: float = 12.0) -> Arena:
    return Arena.of(world(walls=[((0.0, WALL_Y), (length, WALL_Y))], outer=False, size=(length, 4.0)))


def travel_direction(run, last: int = 5) -> float:
    """Direction of motion (world, rad) over the last steps."""
    d = run.poses[-1, :2] - run.poses[-1 - last, :2]
    return math.atan2(d[1], d[0])


@pytest.mark.parametrize("scan_rate", [0.0, 1.0], ids=["facing", "spinning"])
@pytest.mark.parametrize("side", ["right", "left"])
def test_keeps_the_set_gap_and_runs_parallel_to_a_straight_wall(side: str, scan_rate: float) -> None:
    # Start 0.6 m from the wall at 20° to it: the gap and the angle both have to converge.
    y0, yaw0, direction = (FACE + 0.25 + 0.6, -0.35, 0.0) if side == "right" else (FACE + 0.85, 0.35, math.pi)
    x0 = 1.0 if side == "right" else 11.0
    wf = WallFollower(ROBOT, WallFollowParams(side=side, clearance=0.2, scan_rate=scan_rate))
    run = drive(wf, straight(), (x0, y0, yaw0 + direction), 25.0)
    settled = run.times > 15.0
    gap = run.poses[settled, 1] - FACE - ROBOT.chassis_radius
    assert gap.mean() == pytest.approx(0.2, abs=0.02)
    assert np.abs(gap - 0.2).max() < 0.04
    assert abs(wrap_angle(travel_direction(run) - direction)) < math.radians(3)
    if scan_rate == 0.0:  # the body faces along the wall: the side IR pair sits at ±30° of its normal
        heading_error = wrap_angle(run.poses[settled, 2] - direction)
        assert np.abs(heading_error).max() < math.radians(5)
    else:  # the body spins at the scan rate
        assert run.commands[settled, 2] == pytest.approx(scan_rate)
    speed = np.hypot(run.commands[settled, 0], run.commands[settled, 1])
    assert speed.mean() == pytest.approx(0.3, abs=0.02)
    assert wf.wall.mode == "line"


def test_noisy_and_missing_echoes_still_hold_the_wall() -> None:
    wf = WallFollower(ROBOT)
    run = drive(wf, straight(), (1.0, FACE + 0.45, 0.0), 25.0, dropout=0.4, seed=3)
    gap = run.poses[run.times > 8.0, 1] - FACE - ROBOT.chassis_radius
    assert np.abs(gap - 0.2).max() < 0.06
    assert run.poses[-1, 0] > 7.0  # and it kept moving


def test_goes_round_the_end_of_a_thin_wall_and_back_along_its_other_face() -> None:
    arena = Arena.of(world(walls=[((0.0, WALL_Y), (4.0, WALL_Y))], outer=False, size=(8.0, 4.0)))
    wf = WallFollower(ROBOT)
    run = drive(wf, arena, (1.0, FACE + 0.45, 0.0), 40.0, until=lambda t, p: p[1] < WALL_Y and p[0] < 2.0)
    end = run.poses[-1]
    assert end[1] == pytest.approx(WALL_Y - 0.025 - 0.45, abs=0.03)  # on the other face
    assert end[0] < 2.0  # coming back
    assert abs(wrap_angle(travel_direction(run) - math.pi)) < math.radians(5)
    assert run.clearance.min() > 0.12
    # Round the end, not through the wall: the path passes beyond x = 4.
    assert run.poses[:, 0].max() > 4.3


def test_turns_along_the_new_wall_at_a_concave_corner() -> None:
    arena = Arena.of(
        world(walls=[((0.0, WALL_Y), (4.0, WALL_Y)), ((4.0, WALL_Y), (4.0, 7.0))], outer=False)
    )
    wf = WallFollower(ROBOT)
    run = drive(wf, arena, (1.0, FACE + 0.45, 0.0), 25.0, until=lambda t, p: p[1] > 4.5)
    end = run.poses[-1]
    assert abs(wrap_angle(travel_direction(run) - math.pi / 2)) < math.radians(5)
    assert end[0] == pytest.approx(4.0 - 0.025 - 0.45, abs=0.04)
    assert end[1] > 4.0
    assert run.clearance.min() > 0.1


@pytest.mark.parametrize("gap", [0.35, 0.6])
def test_a_gap_narrower_than_the_robot_is_passed_by_and_a_wide_one_is_entered(gap: float) -> None:
    # 0.6 m: the 0.5 m chassis would fit with 5 cm each side, but a passage needs
    # passage_gap (0.1 m) each side: the gap closes the boundary.
    narrow = Arena.of(
        world(walls=[((0.0, WALL_Y), (3.0, WALL_Y)), ((3.05 + gap, WALL_Y), (10.0, WALL_Y))], outer=False)
    )
    run = drive(WallFollower(ROBOT), narrow, (1.0, FACE + 0.45, 0.0), 25.0)
    assert run.poses[:, 1].min() > WALL_Y + 0.2
    assert run.poses[-1, 0] > 6.5
    wide = Arena.of(
        world(walls=[((0.0, WALL_Y), (3.0, WALL_Y)), ((4.2, WALL_Y), (10.0, WALL_Y))], outer=False)
    )
    run = drive(WallFollower(ROBOT), wide, (1.0, FACE + 0.45, 0.0), 25.0)
    assert run.poses[-1, 1] < WALL_Y - 0.3  # the right-hand rule took it through
    assert run.clearance.min() > 0.1


DOOR_X = 5.0  # centre of the doorway in the wall along y = WALL_Y


def doorway(width: float) -> Arena:
    """The wall along y = WALL_Y with a doorway `width` wide (clear) centred on x = DOOR_X."""
    lo, hi = DOOR_X - 0.5 * width - 0.025, DOOR_X + 0.5 * width + 0.025
    return Arena.of(world(walls=[((0.0, WALL_Y), (lo, WALL_Y)), ((hi, WALL_Y), (10.0, WALL_Y))],
                          outer=False, size=(10.0, 4.0)))


def through(p: np.ndarray) -> bool:
    return bool(p[1] < WALL_Y - 0.3)


@pytest.mark.parametrize("scan_rate", [0.0, 1.0], ids=["facing", "spinning"])
@pytest.mark.parametrize("width", [0.8, 0.9])
@pytest.mark.parametrize("side", ["right", "left"])
def test_goes_through_a_doorway_narrower_than_twice_the_set_distance(side: str, width: float, scan_rate: float) -> None:
    # clearance 0.3 m: d_ref = 0.55 m, so across these doorways both jambs are within
    # d_ref. The wall follower used to take the far jamb for the next stretch of wall and go
    # past; now the far jamb lies a passage away (>= 0.7 m) from the followed one, so it only
    # pushes back, and the robot crosses the line between the jambs, centred.
    params = WallFollowParams(side=side, clearance=0.3, scan_rate=scan_rate)
    wf = WallFollower(ROBOT, params)
    y0 = FACE + wf.d_ref
    start = (3.0, y0, 0.0) if side == "right" else (7.0, y0, math.pi)
    run = drive(wf, doorway(width), start, 40.0, until=lambda t, p: through(p))
    assert through(run.poses[-1]), f"went past the doorway to x = {run.poses[-1, 0]:.2f}"
    spare = 0.5 * (width - 2 * ROBOT.chassis_radius)  # each side, when centred
    assert run.clearance.min() > spare - 0.04
    in_door = np.abs(run.poses[:, 1] - WALL_Y) < 0.03
    assert np.abs(run.poses[in_door, 0] - DOOR_X).max() < 0.04  # centred between the jambs
    assert run.times[-1] < 12.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_off_centre_in_a_doorway_it_keeps_the_near_jamb(seed: int) -> None:
    # What the simulator showed (issue 15): orbiting the near jamb of a 0.8 m doorway the
    # robot came within 0.12 m of the far jamb, which then "closed the passage" (an
    # open-side point ahead within block_gap), became the wall and turned the robot back.
    arena = doorway(0.8)
    wf = WallFollower(ROBOT)
    rng = np.random.default_rng(seed)
    for x in np.arange(3.0, 4.6, 0.1):  # the memory of the approach along the wall
        approach = np.array([x, FACE + wf.d_ref, 0.0])
        for name, spec in (("sonar", ROBOT.sonar), ("ir", ROBOT.ir)):
            wf.observe(name, *ring_reading(arena.grid, approach, spec, rng), approach, 0.0)
    # Entering the doorway heading down, 0.09 m from the far jamb's end face (x = DOOR_X + 0.4)
    # and 0.21 m from the near one's (x = DOOR_X - 0.4), following the near jamb on the right.
    start = np.array([DOOR_X + 0.4 - ROBOT.chassis_radius - 0.09, WALL_Y + 0.1, -math.pi / 2])
    wf.engage(start, (DOOR_X - 0.41, WALL_Y))
    followed = []
    run = drive(wf, arena, start, 20.0, seed=seed, until=lambda t, p: through(p),
                before_step=lambda t, p: followed.append(wf.followed[0]))
    assert through(run.poses[-1]), run.poses[-1]
    assert max(followed) < DOOR_X - 0.35  # the wall point stayed on the near jamb
    assert run.clearance.min() > 0.06


def test_seeks_the_nearest_wall_with_the_sonars_when_no_ir_sees_one() -> None:
    # Open floor; the only wall is 2 m behind the robot, beyond the IR's 0.8 m.
    arena = Arena.of(world(walls=[((1.0, 0.0), (1.0, 8.0))], outer=False))
    wf = WallFollower(ROBOT)
    run = drive(wf, arena, (3.5, 4.0, 0.0), 30.0, until=lambda t, p: p[1] < 2.5)
    assert run.poses[:, 0].max() < 3.6  # it did not wander off forwards
    assert wf.state == "follow"
    assert run.clearance[-20:] == pytest.approx(0.2, abs=0.04)
    assert run.times[-1] < 20.0


def test_stops_when_the_ir_readings_stop() -> None:
    wf = WallFollower(ROBOT)
    drive(wf, straight(), (1.0, FACE + 0.45, 0.0), 5.0)
    t, cmd = 5.0, Twist(1.0, 1.0, 1.0)
    for _ in range(40):  # no observe(): the sensors went quiet
        cmd = wf.step((2.5, FACE + 0.45, 0.0), t)
        t += 0.05
    assert wf.state == "blind"
    assert cmd == Twist(0.0, 0.0, 0.0)


def test_bad_parameters_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="side"):
        WallFollowParams(side="up")
    with pytest.raises(ConfigError, match="stop_gap"):
        WallFollowParams(clearance=0.1, stop_gap=0.2)
