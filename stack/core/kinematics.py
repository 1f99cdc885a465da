"""Kinematics of the three-wheeled omni robot and wheel odometry (pure core, no transport).

The reference model (design notes, beta_i = 0), with ξ̇ = [ẋ, ẏ, θ̇] in the world frame and
φ̇ the wheel angular speeds:

    J1 rows = [sin(a_i), -cos(a_i), -l]
    R(θ)    = [[cos θ, sin θ, 0], [-sin θ, cos θ, 0], [0, 0, 1]]    (world → body)
    inverse:  φ̇ = (1/r) · J1 · R(θ) · ξ̇
    forward:  ξ̇ = r · R(θ)ᵀ · J1⁻¹ · φ̇

With θ = 0 the world frame is base_link, which gives the body-frame variants that take a
twist [vx, vy, wz]. A positive speed on all three wheels turns the robot clockwise.

WheelOdometry turns cumulative wheel angles into a pose in `odom`: each increment Δφ maps
through the forward model to a body displacement, integrated exactly as a constant twist
over the interval (a circular arc), with a first-order covariance propagation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import (
    FloatArray,
    arc_step,
    compose,
    compose_one,
    rotate_xy,
    se2_exp,
    se2_exp_one,
    wrap_angle,
)
from omnizen.stack.core.robot import RobotSpec
from omnizen.stack.runtime.errors import ConfigError


class OmniKinematics:
    """Inverse and forward kinematics for a robot with three omni wheels (beta = 0)."""

    def __init__(
        self,
        wheel_radius: float,
        base_radius: float,
        wheel_angles: Sequence[float],
        max_wheel_speed: float | None = None,
    ) -> None:
        """wheel_radius r (m), base_radius l (m), wheel_angles a_i (rad, from robot +x),
        max_wheel_speed (rad/s) for `saturate`; None means no limit."""
        for name, value in (("wheel_radius", wheel_radius), ("base_radius", base_radius)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(
                    f"kinematics: {name} = {value!r}: expected a positive finite number"
                )
        if len(wheel_angles) != 3 or not all(math.isfinite(a) for a in wheel_angles):
            raise ConfigError(
                f"kinematics: wheel_angles = {wheel_angles!r}: expected 3 finite angles"
            )
        if max_wheel_speed is not None and not (
            math.isfinite(max_wheel_speed) and max_wheel_speed > 0
        ):
            raise ConfigError(
                f"kinematics: max_wheel_speed = {max_wheel_speed!r}: expected a positive finite number"
            )
        self.wheel_radius = float(wheel_radius)
        self.base_radius = float(base_radius)
        self.wheel_angles = tuple(float(a) for a in wheel_angles)
        self.max_wheel_speed = None if max_wheel_speed is None else float(max_wheel_speed)

        a = np.asarray(self.wheel_angles)
        self.J1: FloatArray = np.column_stack(
            [np.sin(a), -np.cos(a), np.full(3, -self.base_radius)]
        )
        if np.linalg.cond(self.J1) > 1e8:
            raise ConfigError(
                f"kinematics: wheel_angles = {wheel_angles!r} make J1 singular: the wheels cannot "
                "produce every body motion"
            )
        # Row-vector forms, so a batch (N, 3) maps with a single matmul: out = in @ M.T.
        self._inverse_t: FloatArray = (self.J1 / self.wheel_radius).T
        self.forward_matrix: FloatArray = self.wheel_radius * np.linalg.inv(self.J1)
        """r · J1⁻¹: body displacement (or twist) per wheel angle (or speed)."""
        self._forward_t: FloatArray = self.forward_matrix.T

    @classmethod
    def from_robot(cls, spec: RobotSpec) -> OmniKinematics:
        """Kinematics of the robot described by `spec` (geometry and wheel speed limit)."""
        return cls(spec.wheel_radius, spec.base_radius, spec.wheel_angles, spec.max_wheel_speed)

    # -- velocity maps -------------------------------------------------------------------

    def inverse_body(self, twist: npt.ArrayLike) -> FloatArray:
        """Body twist [vx, vy, wz], shape (3,) or (N, 3) → wheel speeds φ̇ (rad/s), same shape."""
        return np.asarray(twist, dtype=np.float64) @ self._inverse_t

    def forward_body(self, phi_dot: npt.ArrayLike) -> FloatArray:
        """Wheel speeds φ̇ (or angle increments), (3,) or (N, 3) → body twist (or displacement)."""
        return np.asarray(phi_dot, dtype=np.float64) @ self._forward_t

    def inverse(self, xi_dot: npt.ArrayLike, theta: npt.ArrayLike = 0.0) -> FloatArray:
        """World velocity [ẋ, ẏ, θ̇] at heading θ → wheel speeds: φ̇ = (1/r) J1 R(θ) ξ̇.

        xi_dot has shape (3,) or (N, 3); theta is a scalar or has shape (N,).
        """
        return self.inverse_body(rotate_xy(xi_dot, -np.asarray(theta, dtype=np.float64)))

    def forward(self, phi_dot: npt.ArrayLike, theta: npt.ArrayLike = 0.0) -> FloatArray:
        """Wheel speeds at heading θ → world velocity: ξ̇ = r R(θ)ᵀ J1⁻¹ φ̇ (shapes as `inverse`)."""
        return rotate_xy(self.forward_body(phi_dot), theta)

    def saturate(
        self, phi_dot: npt.ArrayLike, limit: float | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Scale wheel speeds so none exceeds the limit, keeping the direction of motion.

        All three speeds of a row are scaled by the same factor, so the body twist keeps its
        direction and only slows down. `limit` defaults to max_wheel_speed (None: no limit).
        Returns (scaled speeds, scale factor in (0, 1]); the factor has shape () or (N,).
        """
        phi = np.asarray(phi_dot, dtype=np.float64)
        limit = self.max_wheel_speed if limit is None else limit
        if limit is None:
            return phi.copy(), np.ones(phi.shape[:-1])
        if not limit > 0:
            raise ValueError(f"saturate: limit = {limit!r}: expected a positive number")
        # limit / limit is exactly 1, so speeds within the limit pass unchanged.
        scale = limit / np.maximum(np.max(np.abs(phi), axis=-1), limit)
        return phi * scale[..., None], scale


# -- odometry ------------------------------------------------------------------------------


def integrate_twist(
    pose: npt.ArrayLike, twist_body: npt.ArrayLike, dt: npt.ArrayLike
) -> FloatArray:
    """Pose after moving with a constant body twist for dt seconds (exact: a circular arc).

    pose (x, y, yaw) and twist [vx, vy, wz] have shape (3,) or (N, 3); dt a scalar or (N,).
    """
    if isinstance(dt, float | int) and np.shape(pose) == (3,) and np.shape(twist_body) == (3,):
        # One pose (a pose history extrapolating): float maths, no per-call numpy overhead.
        vx, vy, wz = np.asarray(twist_body, dtype=np.float64).tolist()
        x, y, yaw = np.asarray(pose, dtype=np.float64).tolist()
        return np.array(compose_one((x, y, yaw), se2_exp_one(vx * dt, vy * dt, wz * dt)))
    d = np.asarray(twist_body, dtype=np.float64) * np.asarray(dt, dtype=np.float64)[..., None]
    return compose(pose, se2_exp(d))


@dataclass(frozen=True)
class OdometryEstimate:
    """A snapshot of WheelOdometry: pose in `odom`, twist in `base_link`."""

    stamp: float
    pose: FloatArray  # (x, y, yaw)
    covariance: FloatArray  # 3×3, of (x, y, yaw)
    twist: FloatArray  # (vx, vy, wz), mean over the last interval
    twist_covariance: FloatArray  # 3×3


class WheelOdometry:
    """Dead reckoning from cumulative wheel angles, with a growing covariance.

    Noise model: each wheel's angle increment over an interval has variance
    `slip_variance · |Δφ_i| + floor_variance_rate · dt`. Both terms add up linearly over
    sub-intervals, so the covariance does not depend on how often encoders are read.
    """

    def __init__(
        self,
        kinematics: OmniKinematics,
        *,
        slip_variance: float = 1e-3,
        floor_variance_rate: float = 1e-6,
        pose: npt.ArrayLike = (0.0, 0.0, 0.0),
        covariance: npt.ArrayLike | None = None,
    ) -> None:
        """slip_variance: rad² of wheel-angle variance per rad turned; floor_variance_rate:
        rad² per second, the noise present even when the wheels stand still."""
        if not (slip_variance >= 0 and floor_variance_rate >= 0):
            raise ConfigError("odometry: noise variances must be non-negative")
        self.kinematics = kinematics
        self.slip_variance = float(slip_variance)
        self.floor_variance_rate = float(floor_variance_rate)
        self.rejected = 0  # readings dropped: non-finite, or the same stamp again
        self.rebaselines = 0  # times the clock went backwards and integration restarted
        self.reset(pose, covariance)

    def reset(
        self, pose: npt.ArrayLike = (0.0, 0.0, 0.0), covariance: npt.ArrayLike | None = None
    ) -> None:
        """Set the pose (and covariance, default zero); the next reading becomes the baseline."""
        p = np.array(pose, dtype=np.float64).reshape(3)
        p[2] = wrap_angle(p[2])
        self._pose: FloatArray = p
        self._cov: FloatArray = (
            np.zeros((3, 3))
            if covariance is None
            else np.array(covariance, dtype=np.float64).reshape(3, 3)
        )
        self._twist: FloatArray = np.zeros(3)
        self._twist_cov: FloatArray = np.zeros((3, 3))
        self._last_angles: FloatArray | None = None
        self._last_stamp = math.nan

    @property
    def initialized(self) -> bool:
        """True once a first reading has set the baseline."""
        return self._last_angles is not None

    @property
    def stamp(self) -> float:
        """Stamp of the last accepted reading (nan before the first)."""
        return self._last_stamp

    @property
    def pose(self) -> FloatArray:
        return self._pose.copy()

    @property
    def covariance(self) -> FloatArray:
        return self._cov.copy()

    @property
    def twist(self) -> FloatArray:
        """Body twist over the last interval (the constant twist that explains it)."""
        return self._twist.copy()

    @property
    def twist_covariance(self) -> FloatArray:
        return self._twist_cov.copy()

    def estimate(self) -> OdometryEstimate:
        return OdometryEstimate(
            self._last_stamp, self.pose, self.covariance, self.twist, self.twist_covariance
        )

    def update(self, stamp: float, wheel_angles: npt.ArrayLike) -> bool:
        """Feed one reading of the three cumulative wheel angles (rad) taken at `stamp` (s).

        Returns True when the pose advanced. The first reading only sets the baseline; a
        non-finite reading or a repeated stamp is dropped; a stamp earlier than the last one
        (the clock was reset) restarts from this reading, keeping the pose.
        """
        phi = np.asarray(wheel_angles, dtype=np.float64).reshape(3)
        if not (math.isfinite(stamp) and np.isfinite(phi).all()):
            self.rejected += 1
            return False
        if self._last_angles is None or stamp < self._last_stamp:
            if self._last_angles is not None:
                self.rebaselines += 1
            self._last_angles, self._last_stamp = phi.copy(), float(stamp)
            return False
        dt = stamp - self._last_stamp
        if dt <= 0:
            self.rejected += 1
            return False

        dphi = phi - self._last_angles
        m = self.kinematics.forward_matrix
        dx, dy, dw = (m @ dphi).tolist()  # body displacement = twist · dt
        x, y, yaw = self._pose.tolist()
        # First-order propagation: pose' = pose ⊕ exp(M Δφ); F and G are its Jacobians in
        # the pose and in the displacement, so G·M is the one in Δφ.
        step, F, G = arc_step(yaw, dx, dy, dw)
        wheel_var = self.slip_variance * np.abs(dphi) + self.floor_variance_rate * dt
        q = m * wheel_var @ m.T  # M · diag(var) · Mᵀ: the displacement's covariance
        cov = F @ self._cov @ F.T + G @ q @ G.T

        self._pose = np.array(compose_one((x, y, yaw), step))
        self._cov = 0.5 * (cov + cov.T)
        self._twist = np.array([dx / dt, dy / dt, dw / dt])
        self._twist_cov = q / (dt * dt)
        self._last_angles, self._last_stamp = phi.copy(), float(stamp)
        return True
