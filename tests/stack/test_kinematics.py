"""Omni-wheel kinematics (the reference model), saturation and wheel odometry."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from omnizen.stack.core.geometry import compose, rotate_xy, se2_exp, wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics, WheelOdometry, integrate_twist
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime.errors import ConfigError

SPEC = load_robot()
KIN = OmniKinematics.from_robot(SPEC)
R, L = SPEC.wheel_radius, SPEC.base_radius

speeds = st.floats(-3.0, 3.0, allow_nan=False)
twists = st.tuples(speeds, speeds, speeds).map(np.array)
headings = st.floats(-10.0, 10.0, allow_nan=False)


def test_from_robot_takes_the_geometry_from_the_robot_description() -> None:
    assert KIN.wheel_radius == SPEC.wheel_radius
    assert KIN.base_radius == SPEC.base_radius
    assert KIN.wheel_angles == SPEC.wheel_angles
    assert KIN.max_wheel_speed == SPEC.max_wheel_speed


def test_J1_has_the_values_of_the_design_notes() -> None:
    s3 = math.sqrt(3) / 2
    expected = [[0.0, -1.0, -L], [-s3, 0.5, -L], [s3, 0.5, -L]]
    assert np.allclose(KIN.J1, expected, atol=1e-12)


def test_inverse_is_exactly_the_reference_formula() -> None:
    xi = np.array([0.3, -0.2, 0.5])
    theta = 0.8
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    assert np.allclose(KIN.inverse(xi, theta), (1 / R) * KIN.J1 @ rot @ xi, atol=1e-12)
    phi = np.array([3.0, -1.0, 7.0])
    assert np.allclose(KIN.forward(phi, theta), R * rot.T @ np.linalg.inv(KIN.J1) @ phi, atol=1e-12)


def test_all_wheels_positive_turns_clockwise() -> None:
    xi = KIN.forward_body([1.0, 1.0, 1.0])
    assert xi[0] == pytest.approx(0.0, abs=1e-12)
    assert xi[1] == pytest.approx(0.0, abs=1e-12)
    assert xi[2] == pytest.approx(-R / L)
    assert xi[2] < 0


def test_driving_forward_leaves_wheel_one_still() -> None:
    # Wheel 1 sits on +x and rolls along y, so pure forward motion does not turn it.
    phi = KIN.inverse_body([1.0, 0.0, 0.0])
    assert phi[0] == pytest.approx(0.0, abs=1e-12)
    assert phi[1] == pytest.approx(-phi[2])
    assert phi[2] == pytest.approx(math.sqrt(3) / 2 / R)


@given(twists, headings)
def test_forward_inverts_inverse(v: np.ndarray, theta: float) -> None:
    assert np.allclose(KIN.forward(KIN.inverse(v, theta), theta), v, atol=1e-9)
    assert np.allclose(KIN.inverse(KIN.forward(v * 10, theta), theta), v * 10, atol=1e-9)


@given(twists, headings)
def test_world_frame_is_the_body_frame_rotated(v: np.ndarray, theta: float) -> None:
    body = rotate_xy(v, -theta)
    assert np.allclose(KIN.inverse(v, theta), KIN.inverse_body(body), atol=1e-9)


def test_batches_match_single_calls() -> None:
    rng = np.random.default_rng(1)
    xi = rng.uniform(-1, 1, (20, 3))
    th = rng.uniform(-4, 4, 20)
    batch = KIN.inverse(xi, th)
    assert batch.shape == (20, 3)
    assert np.allclose(batch, [KIN.inverse(xi[i], th[i]) for i in range(20)])
    assert np.allclose(KIN.forward(batch, th), xi)
    # A single heading for the whole batch.
    assert np.allclose(KIN.inverse(xi, 0.5), [KIN.inverse(x, 0.5) for x in xi])


@given(twists.map(lambda v: v * 5), st.floats(0.5, 30.0))
def test_saturation_keeps_direction_and_respects_the_limit(v: np.ndarray, limit: float) -> None:
    phi = KIN.inverse_body(v)
    out, scale = KIN.saturate(phi, limit)
    assert 0 < scale <= 1
    assert np.max(np.abs(out)) <= limit * (1 + 1e-12)
    assert np.allclose(out, phi * scale)
    # The body twist is the commanded one, only slower.
    assert np.allclose(KIN.forward_body(out), v * scale, atol=1e-9)
    if np.max(np.abs(phi)) <= limit:
        assert scale == 1 and np.array_equal(out, phi)
    else:
        assert np.max(np.abs(out)) == pytest.approx(limit)


def test_saturation_uses_the_robot_limit_and_batches() -> None:
    phi = np.array([[0.0, -40.0, 40.0], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    out, scale = KIN.saturate(phi)
    assert np.allclose(scale, [SPEC.max_wheel_speed / 40.0, 1.0, 1.0])
    assert np.allclose(out[0], [0.0, -SPEC.max_wheel_speed, SPEC.max_wheel_speed])
    unlimited = OmniKinematics(R, L, SPEC.wheel_angles)
    out2, scale2 = unlimited.saturate(phi)
    assert np.array_equal(out2, phi) and np.all(scale2 == 1)


def test_saturation_of_tiny_speeds_is_exact_and_silent() -> None:
    phi = np.array([5e-324, -1e-310, 0.0])  # limit / peak would overflow to inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out, scale = KIN.saturate(phi, 10.0)
    assert scale == 1 and np.array_equal(out, phi)


@pytest.mark.parametrize("limit", [0.0, -1.0, float("nan")])
def test_saturation_refuses_a_limit_that_is_not_positive(limit: float) -> None:
    with pytest.raises(ValueError, match="positive"):
        KIN.saturate(np.ones(3), limit)


@pytest.mark.parametrize(
    "args",
    [
        (0.0, 0.2, (0, 1, 2)),
        (0.03, -1.0, (0, 1, 2)),
        (0.03, 0.2, (0, 1)),
        (0.03, 0.2, (0.0, 0.0, 2.0)),
    ],
)
def test_bad_geometry_is_rejected(args: tuple) -> None:
    with pytest.raises(ConfigError):
        OmniKinematics(*args)


# -- integration ---------------------------------------------------------------------------


def _rk4(pose: np.ndarray, twist: np.ndarray, dt: float, steps: int = 2000) -> np.ndarray:
    def f(p: np.ndarray) -> np.ndarray:
        return rotate_xy(twist, p[2])

    h = dt / steps
    p = pose.astype(float).copy()
    for _ in range(steps):
        k1 = f(p)
        k2 = f(p + h / 2 * k1)
        k3 = f(p + h / 2 * k2)
        k4 = f(p + h * k3)
        p = p + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return p


@pytest.mark.parametrize(
    "twist",
    [(0.5, 0.0, 0.0), (0.3, -0.4, 0.9), (0.0, 0.0, -2.0), (0.2, 0.1, 1e-10), (-0.1, 0.6, 3.5)],
)
def test_integrate_twist_matches_a_fine_numerical_integration(twist: tuple) -> None:
    pose = np.array([1.0, -2.0, 2.5])
    tw = np.array(twist)
    exact = integrate_twist(pose, tw, 1.3)
    ref = _rk4(pose, tw, 1.3)
    assert np.allclose(exact[:2], ref[:2], atol=1e-9)
    assert wrap_angle(exact[2] - ref[2]) == pytest.approx(0.0, abs=1e-9)


def test_integrate_twist_on_an_analytic_circle() -> None:
    # v = 0.5 m/s, w = 0.25 rad/s: radius 2 m, centre at (0, 2); a quarter turn after 2π s.
    p = integrate_twist([0.0, 0.0, 0.0], [0.5, 0.0, 0.25], 2 * math.pi)
    assert p == pytest.approx([2.0, 2.0, math.pi / 2], abs=1e-12)
    # Splitting the interval changes nothing: integration is exact, not Euler.
    q = np.zeros(3)
    for _ in range(1000):
        q = integrate_twist(q, [0.5, 0.0, 0.25], 2 * math.pi / 1000)
    assert q == pytest.approx(p, abs=1e-9)


def test_integrate_twist_vectorises() -> None:
    poses = np.zeros((4, 3))
    tw = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 0, 1.0]])
    out = integrate_twist(poses, tw, np.array([1.0, 2.0, 0.5, math.pi]))
    assert out == pytest.approx(
        np.array([[1, 0, 0], [0, 2, 0], [0, 0, 0.5], [0, 2, math.pi]]), abs=1e-12
    )


# -- wheel odometry ------------------------------------------------------------------------


def _drive(
    odo: WheelOdometry, twist: np.ndarray, t_end: float, rate: float, t0: float = 0.0
) -> None:
    """Feed the encoder readings of a robot following a constant body twist."""
    wheel_speed = KIN.inverse_body(twist)
    n = round((t_end - t0) * rate)
    for k in range(n + 1):
        t = t0 + k / rate
        odo.update(t, wheel_speed * t)


def test_first_reading_is_only_a_baseline() -> None:
    odo = WheelOdometry(KIN)
    assert not odo.initialized
    assert odo.update(5.0, [10.0, -3.0, 2.0]) is False
    assert odo.initialized and odo.stamp == 5.0
    assert np.array_equal(odo.pose, np.zeros(3))


@pytest.mark.parametrize("rate", [1.0, 10.0, 200.0])
def test_odometry_follows_a_constant_twist_exactly_at_any_rate(rate: float) -> None:
    twist = np.array([0.4, -0.1, 0.8])
    odo = WheelOdometry(KIN, pose=(1.0, 2.0, -0.5))
    _drive(odo, twist, 3.0, rate)
    expected = integrate_twist(np.array([1.0, 2.0, -0.5]), twist, 3.0)
    assert np.allclose(odo.pose, expected, atol=1e-9)
    assert np.allclose(odo.twist, twist, atol=1e-9)
    assert -math.pi < odo.pose[2] <= math.pi


def test_odometry_drops_bad_readings_and_survives_a_clock_reset() -> None:
    odo = WheelOdometry(KIN)
    odo.update(1.0, [0.0, 0.0, 0.0])
    assert odo.update(1.0, [5.0, 5.0, 5.0]) is False  # same stamp
    assert odo.update(1.1, [math.nan, 0.0, 0.0]) is False
    assert odo.rejected == 2
    assert np.array_equal(odo.pose, np.zeros(3))
    step = KIN.inverse_body([0.5, 0.0, 0.0]) * 0.1
    assert odo.update(1.1, step) is True
    assert odo.pose == pytest.approx([0.05, 0.0, 0.0])
    # The clock jumps back (a restarted simulation, encoders back at zero): re-baseline.
    assert odo.update(0.0, [0.0, 0.0, 0.0]) is False
    assert odo.rebaselines == 1
    assert odo.update(0.1, step) is True
    assert odo.pose == pytest.approx([0.10, 0.0, 0.0])


def test_covariance_grows_is_symmetric_and_positive() -> None:
    odo = WheelOdometry(KIN)
    _drive(odo, np.array([0.3, 0.2, 0.5]), 1.0, 50.0)
    c1 = odo.covariance
    _drive(odo, np.array([0.3, 0.2, 0.5]), 2.0, 50.0, t0=1.0)
    c2 = odo.covariance
    for c in (c1, c2):
        assert np.allclose(c, c.T)
        assert np.all(np.linalg.eigvalsh(c) > 0)
    assert np.all(np.linalg.eigvalsh(c2 - c1) > 0)


def test_covariance_grows_with_distance_and_does_not_depend_on_the_encoder_rate() -> None:
    still_fast, still_slow = WheelOdometry(KIN), WheelOdometry(KIN)
    _drive(still_fast, np.zeros(3), 10.0, 100.0)
    _drive(still_slow, np.zeros(3), 10.0, 5.0)
    assert np.allclose(still_fast.covariance, still_slow.covariance, rtol=1e-9)
    assert np.all(np.diag(still_fast.covariance) > 0)  # the floor

    moving = WheelOdometry(KIN)
    _drive(moving, np.array([0.5, 0.0, 0.0]), 10.0, 100.0)
    assert moving.covariance[0, 0] > 10 * still_fast.covariance[0, 0]
    coarse = WheelOdometry(KIN)
    _drive(coarse, np.array([0.5, 0.0, 0.0]), 10.0, 10.0)
    assert np.allclose(coarse.covariance, moving.covariance, rtol=0.05)


@pytest.mark.parametrize("source", ["start", "wheels", "both"])
def test_covariance_propagation_matches_monte_carlo(source: str) -> None:
    """One update with an uncertain start pose and/or noisy wheels, against sampled truth."""
    rng = np.random.default_rng(7)
    cov0 = np.array([[4e-4, 1e-4, 0.0], [1e-4, 9e-4, 2e-4], [0.0, 2e-4, 2.5e-3]])
    if source == "wheels":
        cov0 = np.zeros((3, 3))
    slip, floor = (0.0, 0.0) if source == "start" else (2e-3, 1e-4)
    pose0 = np.array([0.5, -1.0, 0.7])
    odo = WheelOdometry(
        KIN, pose=pose0, covariance=cov0, slip_variance=slip, floor_variance_rate=floor
    )
    dphi = KIN.inverse_body([0.5, 0.2, 1.5]) * 0.8
    odo.update(0.0, [0.0, 0.0, 0.0])
    odo.update(0.8, dphi)

    n = 200_000
    q = slip * np.abs(dphi) + floor * 0.8
    noisy = dphi + rng.standard_normal((n, 3)) * np.sqrt(q)
    starts = pose0 + rng.multivariate_normal(np.zeros(3), cov0, n)
    ends = compose(starts, se2_exp(KIN.forward_body(noisy)))
    err = ends - odo.pose
    err[:, 2] = wrap_angle(err[:, 2])
    sampled = np.cov(err.T)
    assert np.linalg.norm(sampled - odo.covariance) / np.linalg.norm(sampled) < 0.03
    assert np.abs(err.mean(axis=0)).max() < 0.01


def test_twist_covariance_scales_with_the_interval() -> None:
    odo = WheelOdometry(KIN, slip_variance=0.0, floor_variance_rate=1e-4)
    odo.update(0.0, np.zeros(3))
    odo.update(0.1, np.zeros(3))
    m = KIN.forward_matrix
    assert np.allclose(odo.twist_covariance, m @ m.T * 1e-4 * 0.1 / 0.01)
