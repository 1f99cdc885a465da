"""The navigate core: the look-around (spin, then wall following) on synthetic range data, and
the goal's life (held, released once the localizer has stayed converged, ended by the
follower, a timeout, an ambiguous map or a stop)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.stack.behaviours.navigate import (
    ABORTED,
    DONE,
    IDLE,
    NAVIGATING,
    NOT_LOCALIZED,
    SPIN,
    WANDER,
    NavigateParams,
    Navigator,
)
from omnizen.stack.behaviours.wallfollow import WallFollower
from omnizen.stack.runtime.errors import ConfigError

from .synthetic import ROBOT, Arena, drive, world


class Driven:
    """A Navigator as `drive` wants it: range readings go to its look-around's memory, and
    a localizer report can be injected before each step."""

    def __init__(self, nav: Navigator, converged_from: float = math.inf) -> None:
        self.nav = nav
        self.converged_from = converged_from
        self.phases: list[str] = []

    def observe(self, ring, ranges, valid, pose, t, fresh=None) -> None:
        self.nav.look.observe(ring, ranges, valid, pose, t, fresh)

    def step(self, pose, t):
        self.nav.localized(t >= self.converged_from, t)
        cmd = self.nav.step(pose, t)
        self.phases.append(self.nav.phase)
        return cmd


def navigator(**params) -> Navigator:
    return Navigator(NavigateParams(**params), WallFollower(ROBOT))


def furnished_room() -> Arena:
    return Arena.of(world(size=(6.0, 4.0), boxes=[((3.0, 2.0), (1.0, 0.6), 0.0)],
                          cylinders=[((4.8, 3.0), 0.25)]))


def test_looks_around_by_turning_on_the_spot_then_following_walls_without_touching() -> None:
    nav = navigator(localize_timeout=60.0)
    nav.start(goal_id=4, t=0.0)
    d = Driven(nav)
    run = drive(d, furnished_room(), (1.5, 1.0, 0.3), 70.0)
    phases = np.array(d.phases)
    spin = phases == SPIN
    # the turn: on the spot, one full turn, then the walk
    assert spin[0] and not spin[-1]
    assert np.ptp(run.poses[spin, 0]) < 1e-9 and np.ptp(run.poses[spin, 1]) < 1e-9
    turned = np.abs(np.diff(np.unwrap(run.poses[: spin.sum() + 1, 2]))).sum()
    assert turned == pytest.approx(2.0 * math.pi, abs=0.1)
    assert run.times[spin][-1] == pytest.approx(2.0 * math.pi / 0.8, abs=1.5)  # at 0.8 rad/s, ramp included
    walk = phases == WANDER
    moved = np.hypot(*(run.poses[walk, :2] - run.poses[walk][0, :2]).T)
    assert moved.max() > 1.0  # it went somewhere
    assert run.clearance.min() > 0.05  # and touched nothing
    # bounded: it gives up after localize_timeout and stands still
    assert nav.phase == DONE and nav.outcome == NOT_LOCALIZED and "60" in nav.reason
    done = phases == DONE
    assert run.times[done][0] == pytest.approx(60.0, abs=0.06)
    assert np.all(run.commands[done] == 0.0)


def test_the_goal_is_released_once_the_localizer_stayed_converged_for_the_settle_time() -> None:
    nav = navigator(settle_time=2.0, settle_distance=0.0)
    nav.start(goal_id=1, t=10.0)
    assert nav.phase == SPIN and nav.driving
    pose = np.zeros(3)
    nav.localized(True, 11.0)
    nav.step(pose, 12.5)
    assert not nav.released() and nav.phase == SPIN
    nav.localized(False, 12.6)  # a break: the wait starts again
    nav.localized(True, 12.7)
    nav.step(pose, 14.0)
    assert not nav.released() and nav.converged_for(14.0) == pytest.approx(1.3)
    assert nav.step(pose, 14.7) == (0.0, 0.0, 0.0)
    assert nav.released() and not nav.released()  # once
    assert nav.phase == NAVIGATING and not nav.driving and nav.localized_at == 14.7
    # from now on the follower's outcome is the navigation's
    nav.follower("")
    assert nav.phase == NAVIGATING
    nav.follower("reached")
    assert (nav.phase, nav.outcome) == (DONE, "reached")


def test_the_convergence_must_also_last_over_the_settle_distance() -> None:
    nav = navigator(settle_time=1.0, settle_distance=0.5, spin_angle=0.0)
    nav.start(goal_id=1, t=0.0)
    nav.localized(True, 0.0)
    x = 0.0
    for k in range(300):  # 5 s on the spot, then 0.1 m/s along x (as if wall following)
        t = 0.05 * k
        if t >= 5.0:
            x += 0.005
        nav.step((x, 0.0, 0.0), t)
        if nav.released():
            break
    assert nav.phase == NAVIGATING and x == pytest.approx(0.5, abs=0.006)
    nav2 = navigator(settle_time=1.0, settle_distance=0.5, spin_angle=0.0)
    nav2.start(goal_id=1, t=0.0)
    for k in range(200):  # converged only from 0.4 m on: the 0.5 m count from there
        x = 0.005 * k
        if x >= 0.4:
            nav2.localized(True, 0.05 * k)
        nav2.step((x, 0.0, 0.0), 0.05 * k)
        if nav2.released():
            break
    assert x == pytest.approx(0.9, abs=0.006) and nav2.travelled_converged() == pytest.approx(0.5, abs=0.006)


def test_a_lost_localizer_takes_the_goal_back_and_the_look_around_resumes() -> None:
    nav = navigator(settle_time=0.0, settle_distance=0.0, lost_time=1.0)
    nav.start(goal_id=3, t=0.0)
    nav.localized(True, 0.0)
    nav.step(np.zeros(3), 0.0)
    assert nav.released() and nav.phase == NAVIGATING
    nav.localized(False, 5.0)
    nav.localized(True, 5.5)  # a flicker shorter than lost_time: nothing happens
    nav.localized(False, 6.0)
    assert nav.phase == NAVIGATING and not nav.withdrawn()
    nav.localized(False, 7.0)
    assert nav.withdrawn() and not nav.withdrawn()  # once
    assert nav.phase == WANDER and nav.driving and nav.relocalizations == 1
    nav.follower("aborted")  # the follower's answer to the withdrawal is not the outcome
    assert nav.phase == WANDER and nav.outcome == ""
    nav.localized(True, 8.0)
    nav.step(np.zeros(3), 8.0)
    assert nav.released() and nav.phase == NAVIGATING and nav.localized_at == 8.0


def test_a_jump_to_another_hypothesis_restarts_the_wait_and_withdraws_a_released_goal() -> None:
    nav = navigator(settle_time=2.0, settle_distance=0.0)
    nav.start(goal_id=1, t=0.0)
    nav.localized(True, 0.0, jumps=4)  # (the count so far is the baseline)
    nav.step(np.zeros(3), 1.5)
    nav.localized(True, 1.5, jumps=5)  # still converged, but somewhere else
    nav.step(np.zeros(3), 2.5)
    assert not nav.released() and nav.converged_for(2.5) == pytest.approx(1.0)
    nav.step(np.zeros(3), 3.5)
    assert nav.released()
    nav.localized(True, 9.0, jumps=6)  # while navigating: the path was planned from the wrong place
    assert nav.withdrawn() and nav.phase == WANDER and nav.relocalizations == 1


def test_a_new_goal_while_localized_is_released_at_once() -> None:
    nav = navigator(settle_time=2.0, settle_distance=0.0)
    nav.start(goal_id=1, t=0.0)
    nav.localized(True, 0.5)
    nav.step(np.zeros(3), 3.0)
    assert nav.released()
    nav.follower("reached")
    nav.start(goal_id=2, t=20.0)
    nav.localized(True, 20.5)  # still converged: the wait is not restarted by a report
    nav.step(np.zeros(3), 20.5)
    assert nav.released() and nav.phase == NAVIGATING and nav.goal_id == 2


def test_an_ambiguous_map_ends_the_look_around_at_once() -> None:
    nav = navigator()
    nav.start(goal_id=1, t=0.0)
    nav.localized(False, 1.0, ambiguous=True)
    assert (nav.phase, nav.outcome) == (DONE, NOT_LOCALIZED) and "same" in nav.reason
    assert not nav.driving and nav.step(np.zeros(3), 1.1) == (0.0, 0.0, 0.0)


def test_stop_aborts_a_goal_being_looked_for_or_followed() -> None:
    nav = navigator()
    nav.stop()
    assert nav.phase == IDLE  # nothing to stop
    nav.start(goal_id=1, t=0.0)
    nav.stop()
    assert (nav.phase, nav.outcome) == (DONE, ABORTED)
    nav.start(goal_id=2, t=5.0)
    assert nav.outcome == "" and nav.phase == SPIN


@pytest.mark.parametrize("bad", [{"spin_rate": 0.0}, {"localize_timeout": -1.0}, {"settle_time": math.nan},
                                 {"spin_angle": -0.1}, {"settle_distance": -1.0}, {"lost_time": math.inf}])
def test_bad_parameters_are_refused(bad) -> None:
    with pytest.raises(ConfigError, match=next(iter(bad))):
        NavigateParams(**bad)
