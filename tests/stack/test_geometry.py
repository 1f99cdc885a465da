"""Angle wrapping, rotations and SE(2) pose algebra."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from omnizen.stack.core.geometry import (
    compose,
    inverse_pose,
    relative,
    rot2,
    rotate_xy,
    se2_exp,
    se2_exp_jacobian,
    wrap_angle,
)

angles = st.floats(-1e4, 1e4, allow_nan=False)
coords = st.floats(-100.0, 100.0, allow_nan=False)
poses = st.tuples(coords, coords, st.floats(-math.pi, math.pi)).map(np.array)


@given(angles)
def test_wrap_angle_lands_in_half_open_interval_and_keeps_direction(a: float) -> None:
    w = wrap_angle(a)
    assert isinstance(w, float)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)
    assert wrap_angle(w) == w


def test_wrap_angle_known_values_and_edges() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(1.5 * math.pi) == pytest.approx(-0.5 * math.pi)
    assert wrap_angle(-1.5 * math.pi) == pytest.approx(0.5 * math.pi)
    assert wrap_angle(2 * math.pi + 0.1) == pytest.approx(0.1)
    # Tiny negative values must not round onto -π.
    assert wrap_angle(-1e-17) == pytest.approx(0.0)
    assert -math.pi < wrap_angle(-math.pi - 1e-17) <= math.pi


@given(arrays(np.float64, (4, 5), elements=angles))
def test_wrap_angle_vectorised_matches_scalar(a: np.ndarray) -> None:
    w = wrap_angle(a)
    assert w.shape == a.shape
    assert np.array_equal(w, np.vectorize(wrap_angle)(a))


def test_rot2_is_a_ccw_rotation_and_vectorises() -> None:
    assert rot2(math.pi / 2) @ np.array([1.0, 0.0]) == pytest.approx([0.0, 1.0])
    thetas = np.linspace(-4, 4, 9)
    r = rot2(thetas)
    assert r.shape == (9, 2, 2)
    assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(2))
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(r[3], rot2(thetas[3]))


def test_rotate_xy_leaves_third_component_and_matches_rot2() -> None:
    v = np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, -7.0]])
    th = np.array([0.3, -2.0])
    out = rotate_xy(v, th)
    assert np.allclose(out[:, 2], v[:, 2])
    for i in range(2):
        assert np.allclose(out[i, :2], rot2(th[i]) @ v[i, :2])
    # A single vector rotated by a batch of angles broadcasts.
    assert rotate_xy(v[0], th).shape == (2, 3)


def test_compose_known_value() -> None:
    # Robot at (1, 2) facing +y; a point 1 m ahead of it is at (1, 3), facing +y too.
    assert compose([1.0, 2.0, math.pi / 2], [1.0, 0.0, 0.0]) == pytest.approx(
        [1.0, 3.0, math.pi / 2]
    )
    # Yaw wraps.
    assert compose([0, 0, 3.0], [0, 0, 1.0])[2] == pytest.approx(wrap_angle(4.0))


@given(poses, poses, poses)
def test_pose_algebra(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
    ident = compose(a, inverse_pose(a))
    assert np.allclose(ident, 0.0, atol=1e-9)
    assert np.allclose(compose(inverse_pose(a), a), 0.0, atol=1e-9)
    rel = relative(a, compose(a, b))
    assert np.allclose(rel[:2], b[:2], atol=1e-9)
    assert wrap_angle(rel[2] - b[2]) == pytest.approx(0.0, abs=1e-9)
    left = compose(compose(a, b), c)
    right = compose(a, compose(b, c))
    assert np.allclose(left[:2], right[:2], atol=1e-8)
    assert wrap_angle(left[2] - right[2]) == pytest.approx(0.0, abs=1e-9)


def test_pose_functions_vectorise() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(-3, 3, (50, 3))
    b = rng.uniform(-3, 3, (50, 3))
    batch = compose(a, b)
    assert batch.shape == (50, 3)
    assert np.allclose(batch, [compose(a[i], b[i]) for i in range(50)])
    assert np.allclose(inverse_pose(a), [inverse_pose(p) for p in a])
    assert np.allclose(relative(a, b), [relative(a[i], b[i]) for i in range(50)])


def _euler_path(d: np.ndarray, steps: int = 200_000) -> np.ndarray:
    """End pose of a fine Euler integration of the constant twist d over unit time."""
    h = 1.0 / steps
    yaw = np.arange(steps) * h * d[2]
    world = rotate_xy(np.broadcast_to(d, (steps, 3)), yaw)
    return np.array([world[:, 0].sum() * h, world[:, 1].sum() * h, wrap_angle(d[2])])


@pytest.mark.parametrize(
    "d", [(1.0, 0.0, 0.0), (0.3, -0.2, 1.0), (0.0, 1.0, -2.5), (1.0, 0.5, 1e-9)]
)
def test_se2_exp_matches_fine_integration(d: tuple[float, float, float]) -> None:
    dd = np.array(d)
    assert np.allclose(se2_exp(dd), _euler_path(dd), atol=1e-4)


def test_se2_exp_circle_and_straight_line() -> None:
    # Forward at 1 m/s while turning at 1 rad/s for π s: half a unit circle, ending at (0, 2).
    assert se2_exp([math.pi, 0.0, math.pi]) == pytest.approx([0.0, 2.0, math.pi], abs=1e-12)
    assert se2_exp([2.0, -1.0, 0.0]) == pytest.approx([2.0, -1.0, 0.0])
    # Continuous through w = 0 (no branch, no cancellation).
    assert se2_exp([1.0, 1.0, 1e-12]) == pytest.approx([1.0, 1.0, 1e-12], abs=1e-11)


@pytest.mark.parametrize("w", [0.0, 1e-9, 1e-4, 5e-3, 2e-2, 0.7, -2.0, 3.0])
def test_se2_exp_jacobian_matches_finite_differences(w: float) -> None:
    d = np.array([0.4, -0.3, w])
    jac = se2_exp_jacobian(d)
    h = 1e-6
    num = np.empty((3, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        num[:, j] = (se2_exp(d + e) - se2_exp(d - e)) / (2 * h)
    assert np.allclose(jac, num, atol=1e-7)
    assert se2_exp_jacobian(np.stack([d, d])).shape == (2, 3, 3)
