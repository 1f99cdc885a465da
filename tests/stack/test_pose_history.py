"""Pose look-up at a reading's stamp: interpolation, bounded extrapolation, resets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omnizen.stack.core.geometry import se2_exp, se2_log
from omnizen.stack.core.kinematics import integrate_twist
from omnizen.stack.estimation.pose_history import PoseHistory
from omnizen.stack.runtime.clock import DataRate

finite = st.floats(-3.0, 3.0, allow_nan=False)


@given(finite, finite, st.floats(-3.1, 3.1))
def test_se2_log_inverts_se2_exp(dx: float, dy: float, dth: float) -> None:
    d = np.array([dx, dy, dth])
    assert se2_log(se2_exp(d)) == pytest.approx(d, abs=1e-9)


def test_a_spinning_robot_is_found_where_it_was_at_the_stamp() -> None:
    twist = np.array([0.3, 0.1, 2.0])  # a spin of 2 rad/s while translating
    hist = PoseHistory()
    for k in range(11):
        hist.add(0.02 * k, integrate_twist([1.0, 2.0, 3.0], twist, 0.02 * k), twist)
    truth = integrate_twist([1.0, 2.0, 3.0], twist, 0.113)
    got = hist.at(0.113)
    assert got is not None
    assert got[:2] == pytest.approx(truth[:2], abs=2e-4)
    assert got[2] == pytest.approx(truth[2], abs=1e-9)  # yaw interpolated across the ±π seam
    assert -math.pi < got[2] <= math.pi


def test_after_the_newest_pose_it_is_carried_forward_with_the_twist_but_not_too_far() -> None:
    twist = np.array([0.2, 0.0, 1.0])
    hist = PoseHistory(max_extrapolation=0.1)
    hist.add(1.0, [0.0, 0.0, 0.0], twist)
    assert hist.at(1.05) == pytest.approx(integrate_twist([0, 0, 0], twist, 0.05))
    assert hist.at(5.0) == pytest.approx(integrate_twist([0, 0, 0], twist, 0.1))


def test_without_a_twist_the_motion_between_the_last_two_poses_is_used() -> None:
    twist = np.array([0.1, -0.2, 0.5])
    hist = PoseHistory()
    hist.add(0.0, [0.0, 0.0, 0.0])
    hist.add(0.1, integrate_twist([0, 0, 0], twist, 0.1))
    assert hist.at(0.15) == pytest.approx(integrate_twist([0, 0, 0], twist, 0.15), abs=1e-9)


def test_old_stamps_are_unknown_and_a_clock_that_goes_back_starts_afresh() -> None:
    hist = PoseHistory(horizon=1.0)
    for k in range(30):
        hist.add(0.1 * k, [0.1 * k, 0.0, 0.0])
    assert hist.at(0.5) is None  # forgotten: older than the horizon
    assert hist.at(2.5) == pytest.approx([2.5, 0.0, 0.0])
    hist.add(0.0, [9.0, 9.0, 0.0])  # simulator reset
    assert len(hist) == 1 and hist.at(0.0) == pytest.approx([9.0, 9.0, 0.0])


def test_data_rate_acts_once_per_period_of_stamps_and_restarts_after_a_reset() -> None:
    rate = DataRate(20.0)
    stamps = np.round(np.arange(0.0, 1.0, 0.01), 10)
    acted = [t for t in stamps if rate.due(float(t))]
    assert len(acted) == 20
    assert np.allclose(np.diff(acted), 0.05)
    assert rate.due(0.0)  # the clock went back: act at once
