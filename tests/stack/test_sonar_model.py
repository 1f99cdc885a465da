"""The shared HC-SR04 model (omnizen.stack.core.sonar): its schedule and its incidence rule."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from omnizen.stack.core.robot import load_robot
from omnizen.stack.core.sonar import fan_offsets, incidence, nearest_echo, sonar_timing

ROBOT = load_robot()


def test_shipped_sonar_timing_is_the_echo_bound_not_the_period() -> None:
    # 4 m and back is 23.3 ms; +2 ms of quiet = 26 ms per slot, above robot.toml's 60 ms / 3
    t = sonar_timing(ROBOT.sonar)
    assert (t.echo_timeout_us, t.slot_ms, t.cycle_ms) == (23324, 26, 78)
    assert t.slot_ms * 1000 > t.echo_timeout_us and t.cycle_ms >= ROBOT.sonar.period * 1000
    assert t.ping_offsets().tolist() == pytest.approx([0.078, 0.052, 0.026])
    assert t.beam_stamps(10.0).tolist() == pytest.approx([9.922, 9.948, 9.974])


def test_a_long_period_stretches_the_slots() -> None:
    slow = replace(ROBOT.sonar, period=0.3, max_range=2.0)
    t = sonar_timing(slow)
    assert (t.slot_ms, t.cycle_ms) == (100, 300)


def test_incidence_ignores_the_normal_sign_and_vector_lengths() -> None:
    dirs = np.array([[1.0, 0.0], [2.0, 2.0], [0.0, 1.0], [1.0, 0.0]])
    normals = np.array([[-1.0, 0.0], [-3.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    assert incidence(dirs, normals) == pytest.approx([0.0, math.pi / 4, math.pi / 2, math.pi / 2])
    with pytest.raises(ValueError, match="same shape"):
        incidence(dirs, normals[:2])


def test_nearest_echo_skips_steep_rays_and_misses() -> None:
    limit = math.radians(22.5)
    d = [-1.0, 0.8, 1.5, 2.0]
    a = np.radians([0.0, 40.0, 10.0, 5.0])
    assert nearest_echo(d, a, limit) == 1.5  # 0.8 m is too steep, the miss is no echo
    assert nearest_echo(d, a, None) == 0.8  # an IR ranger has no such rule
    assert nearest_echo(d, np.radians([0.0, 40.0, 30.0, 23.0]), limit) == math.inf
    assert nearest_echo([0.5], [math.radians(22.5)], limit) == 0.5  # the limit itself echoes
    with pytest.raises(ValueError):
        nearest_echo(d, None, limit)


def test_the_fan_spans_the_cone() -> None:
    fan = fan_offsets(ROBOT.sonar)
    assert len(fan) == ROBOT.sonar.fan_rays
    assert fan[0] == pytest.approx(-0.5 * ROBOT.sonar.cone) and fan[-1] == pytest.approx(0.5 * ROBOT.sonar.cone)
    assert fan_offsets(ROBOT.ir).tolist() == [0.0]


def test_robot_toml_gives_the_sonar_an_incidence_limit_and_the_ir_none() -> None:
    assert ROBOT.sonar.max_incidence == pytest.approx(math.radians(22.5))
    assert ROBOT.ir.max_incidence is None
