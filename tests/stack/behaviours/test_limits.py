"""The twist limiter: velocity bounds, acceleration bounds, wheel-speed bound."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omnizen.stack.behaviours.limits import Twist, TwistLimiter, TwistLimits
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime.errors import ConfigError

ROBOT = load_robot()
speeds = st.floats(-5.0, 5.0, allow_nan=False, allow_subnormal=False)


def test_speed_and_turn_rate_are_capped_keeping_direction() -> None:
    lim = TwistLimiter(TwistLimits(max_speed=0.3, max_wz=1.0))
    out = lim.saturate(Twist(3.0, 4.0, -7.0))
    assert out.speed == pytest.approx(0.3)
    assert math.atan2(out.vy, out.vx) == pytest.approx(math.atan2(4.0, 3.0))
    assert out.wz == -1.0


def test_acceleration_is_bounded_as_a_vector_so_direction_changes_take_time() -> None:
    limits = TwistLimits(max_speed=0.3, max_accel=0.6, max_alpha=2.0)
    lim = TwistLimiter(limits)
    lim.reset(Twist(0.3, 0.0, 0.0))
    out = lim(Twist(0.0, 0.3, 0.0), 0.05)  # a 90° turn of the velocity vector
    assert math.hypot(out.vx - 0.3, out.vy) == pytest.approx(0.6 * 0.05)
    steps = 1
    while lim.last != Twist(0.0, 0.3, 0.0) and steps < 100:
        lim(Twist(0.0, 0.3, 0.0), 0.05)
        steps += 1
    # |Δv| = 0.3·√2 at 0.6 m/s² → 0.71 s → 15 steps of 50 ms.
    assert steps == 15
    lim.reset()
    assert lim(Twist(0.0, 0.0, 1.0), 0.05).wz == pytest.approx(2.0 * 0.05)


def test_spinning_under_a_constant_world_velocity_is_not_an_acceleration() -> None:
    lim = TwistLimiter(TwistLimits(max_speed=0.3, max_wz=1.0, max_accel=0.1))
    lim.reset(Twist(0.3, 0.0, 1.0))
    dt = 0.05
    # After turning by wz·dt the same world velocity reads rotated back in the body frame.
    same = Twist(0.3 * math.cos(dt), -0.3 * math.sin(dt), 1.0)
    assert np.allclose(lim(same, dt), same)


@given(speeds, speeds, speeds)
def test_no_wheel_exceeds_its_limit_and_the_twist_keeps_its_direction(vx, vy, wz) -> None:
    kin = OmniKinematics.from_robot(ROBOT)
    lim = TwistLimiter(TwistLimits(max_speed=10.0, max_wz=10.0), kin)
    out = lim.saturate(Twist(vx, vy, wz))
    wheels = kin.inverse_body(np.array(out))
    assert np.max(np.abs(wheels)) <= ROBOT.max_wheel_speed * (1 + 1e-9)
    given_ = np.array([vx, vy, wz])
    big = np.abs(given_) > 1e-6
    if big.any():
        ratio = np.array(out)[big] / given_[big]
        assert np.allclose(ratio, ratio[0])


def test_stopping_distance_and_speed_for_distance_are_inverse() -> None:
    limits = TwistLimits(max_accel=0.5)
    assert limits.stopping_distance(0.3) == pytest.approx(0.09)
    assert limits.speed_for_distance(0.09) == pytest.approx(0.3)
    assert limits.speed_for_distance(-1.0) == 0.0


@pytest.mark.parametrize("field", ["max_speed", "max_wz", "max_accel", "max_alpha"])
def test_non_positive_limits_are_config_errors(field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        TwistLimits(**{field: 0.0})
