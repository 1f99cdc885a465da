"""Pose fusion: an extended Kalman filter over wheel odometry, compass and GPS (pure core).

State (6): x, y, θ of base_link in `odom`, and the body twist vx, vy, ω. One filter step:

- `predict_wheels(Δφ, dt)`: the wheel-angle increments map through the forward kinematics to
  a body displacement d = r·J1⁻¹·Δφ, the pose moves along the exact constant-twist arc
  (pose ⊕ exp(d)) and the twist becomes d / dt. The encoders are the control input, so the
  twist is *replaced* each step (its Jacobian block is zero) and its covariance is the
  odometry's. Wheel noise per increment: var_i = slip_variance·|Δφ_i| + floor_variance_rate·dt,
  which adds up the same whatever the encoder rate.
- `update_compass(yaw, var)`: a direct yaw measurement; the innovation is wrapped.
- `update_gps(xy, cov)`: a direct x, y measurement. Fusing it anchors `odom` to the GPS
  frame, as robot_localization does when it fuses absolute positions in its odom instance.

Every update is gated on the Mahalanobis distance of its innovation against the χ² quantile
`gate_probability` for its dimension; a rejected measurement leaves the state untouched and is
counted. After `gate_reset_after` consecutive rejections of one sensor the filter is taken to
have diverged and that sensor's updates bypass the gate until one passes it again. Sensor
dropouts need nothing special: prediction alone continues and the covariance grows.

The filter equations are the textbook EKF's (covariance update in Joseph form), written out
here: a general EKF class costs more per call than this filter's maths at 100 Hz, and its
package pulled in scipy.stats (seconds of start-up) for the χ² quantiles, which for one and
two degrees of freedom have closed forms.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from statistics import NormalDist
from typing import Any

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray, arc_step, compose_one, wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import RobotSpec
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.params import param

_YAW = 2
_H_YAW = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])
_H_XY = np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]])


@dataclass(frozen=True)
class EKFParams:
    """Noise and gating parameters of PoseEKF. `from_robot` gives simulator-matched defaults."""

    slip_variance: float = param(1e-3, "rad² of wheel-angle variance per rad turned (slip, scrub)")
    floor_variance_rate: float = param(4e-4, "rad²/s wheel-angle variance floor, even at standstill")
    compass_variance: float = param(4e-4, "rad², for compass readings without a variance")
    gps_variance: float = param(2.5e-3, "m² per axis, for GPS fixes without a covariance")
    gate_probability: float = param(0.999, "χ² quantile of the innovation gate")
    gate_reset_after: int = param(20, "rejections in a row that open the gate")
    initial_pose_std: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)  # m, m, rad
    initial_twist_std: float = 0.1  # m/s and rad/s

    def __post_init__(self) -> None:
        for name in ("slip_variance", "floor_variance_rate", "initial_twist_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"fusion: {name} = {value!r}: expected a finite value >= 0")
        for name in ("compass_variance", "gps_variance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"fusion: {name} = {value!r}: expected a positive finite value")
        if not 0 < self.gate_probability < 1:
            raise ConfigError(
                f"fusion: gate_probability = {self.gate_probability!r}: expected 0 < p < 1"
            )
        if self.gate_reset_after < 1:
            raise ConfigError(
                f"fusion: gate_reset_after = {self.gate_reset_after!r}: expected >= 1"
            )
        if len(self.initial_pose_std) != 3 or min(self.initial_pose_std) < 0:
            raise ConfigError("fusion: initial_pose_std needs three values >= 0")

    @classmethod
    def from_robot(cls, spec: RobotSpec, **overrides: Any) -> EKFParams:
        """Defaults matching the simulator's sensor models in the robot description.

        The floor term is the variance of an increment between two readings quantised to
        one encoder count q (2·q²/12), spread over one encoder period.
        """
        q = 2.0 * math.pi / spec.counts_per_wheel_rev
        base = cls(
            floor_variance_rate=(q * q / 6.0) / spec.encoder_period,
            compass_variance=spec.compass_noise_std**2,
            gps_variance=spec.gps_noise_std**2,
        )
        return replace(base, **overrides)


@dataclass
class GateStats:
    """Per-sensor update counters."""

    accepted: int = 0
    rejected: int = 0
    forced: int = 0  # accepted with the gate open after a run of rejections
    consecutive_rejected: int = 0
    last_mahalanobis2: float = math.nan


def chi2_quantile(p: float, dof: int) -> float:
    """The χ² distribution's p-quantile for 1 or 2 degrees of freedom (closed forms)."""
    if dof == 1:  # the square of a standard normal: P(|z| < q) = p
        return NormalDist().inv_cdf(0.5 * (1.0 + p)) ** 2
    if dof == 2:  # an exponential with mean 2
        return -2.0 * math.log1p(-p)
    raise ValueError(f"chi2_quantile: dof = {dof!r}: only 1 and 2 are supported")


@dataclass
class PoseEKF:
    """EKF fusing wheel odometry with compass yaw and GPS x, y. See the module docstring.

    All angles are rad, wrapped to (-π, π]; the pose is in `odom`, the twist in base_link.
    """

    params: EKFParams
    kinematics: OmniKinematics
    stats: dict[str, GateStats] = field(init=False)

    def __post_init__(self) -> None:
        self._x: FloatArray = np.zeros(6)
        self._P: FloatArray = np.eye(6)
        self._thresholds = {dof: chi2_quantile(self.params.gate_probability, dof) for dof in (1, 2)}
        self.stats = {"compass": GateStats(), "gps": GateStats()}
        self.predictions = 0
        self.rejected_predictions = 0
        self.reset()

    @classmethod
    def from_robot(cls, spec: RobotSpec, **overrides: Any) -> PoseEKF:
        """A filter for the robot in `spec`, with its simulator-matched noise defaults."""
        return cls(EKFParams.from_robot(spec, **overrides), OmniKinematics.from_robot(spec))

    # -- state ----------------------------------------------------------------------------

    def reset(
        self, pose: npt.ArrayLike = (0.0, 0.0, 0.0), covariance: npt.ArrayLike | None = None
    ) -> None:
        """Restart at `pose` with its 3×3 covariance (default from params); twist zero."""
        x = np.zeros(6)
        x[:3] = np.asarray(pose, dtype=np.float64).reshape(3)
        x[_YAW] = wrap_angle(x[_YAW])
        p = self.params
        P = np.diag(np.r_[np.square(p.initial_pose_std), np.full(3, p.initial_twist_std**2)])
        if covariance is not None:
            P[:3, :3] = np.asarray(covariance, dtype=np.float64).reshape(3, 3)
        self._x = x
        self._P = P

    @property
    def pose(self) -> FloatArray:
        """(x, y, θ) in odom."""
        return np.array(self._x[:3], dtype=np.float64)

    @property
    def twist(self) -> FloatArray:
        """(vx, vy, ω) in base_link, over the last odometry interval."""
        return np.array(self._x[3:], dtype=np.float64)

    @property
    def covariance(self) -> FloatArray:
        """3×3 covariance of (x, y, θ)."""
        return np.array(self._P[:3, :3], dtype=np.float64)

    @property
    def twist_covariance(self) -> FloatArray:
        return np.array(self._P[3:, 3:], dtype=np.float64)

    @property
    def state_covariance(self) -> FloatArray:
        """Full 6×6 covariance of (x, y, θ, vx, vy, ω)."""
        return np.array(self._P, dtype=np.float64)

    # -- prediction -----------------------------------------------------------------------

    def predict_wheels(self, dphi: npt.ArrayLike, dt: float) -> bool:
        """Advance by wheel-angle increments Δφ (rad, 3) measured over dt (s).

        Returns False (and changes nothing) for non-finite input or dt <= 0.
        """
        dphi = np.asarray(dphi, dtype=np.float64).reshape(3)
        if not (math.isfinite(dt) and dt > 0 and np.isfinite(dphi).all()):
            self.rejected_predictions += 1
            return False
        m = self.kinematics.forward_matrix
        dx, dy, dw = (m @ dphi).tolist()
        x, y, yaw = self._x[:3].tolist()
        step, F3, G3 = arc_step(yaw, dx, dy, dw)  # ∂(pose ⊕ exp d) / ∂pose and / ∂d

        # The twist is replaced by d / dt, so its rows of F are zero and of G are I / dt.
        F = np.zeros((6, 6))
        F[:3, :3] = F3
        G = np.empty((6, 3))  # ∂(new state) / ∂d
        G[:3] = G3
        G[3:] = np.eye(3) / dt
        p = self.params
        wheel_var = p.slip_variance * np.abs(dphi) + p.floor_variance_rate * dt
        Q = G @ (m * wheel_var @ m.T) @ G.T  # m * wheel_var is m · diag(wheel_var)
        self._x = np.array([*compose_one((x, y, yaw), step), dx / dt, dy / dt, dw / dt])
        self._P = F @ self._P @ F.T + Q
        self._symmetrise()
        self.predictions += 1
        return True

    # -- updates --------------------------------------------------------------------------

    def update_compass(self, yaw: float, variance: float | None = None) -> bool:
        """Fuse a heading (rad, in the odom frame's yaw reference). Returns True if accepted.

        `variance` (rad²) comes from the message; None or ≤ 0 means params.compass_variance.
        """
        var = variance if variance is not None and variance > 0 else self.params.compass_variance
        z = np.array([float(yaw)])
        return self._update("compass", z, _H_YAW, np.array([[var]]), _wrapped_residual)

    def update_gps(self, xy: npt.ArrayLike, covariance: npt.ArrayLike | None = None) -> bool:
        """Fuse a position fix (m, 2). Returns True if accepted.

        `covariance` is 2×2 from the message; None (or not positive definite) means
        params.gps_variance on each axis.
        """
        z = np.asarray(xy, dtype=np.float64).reshape(2)
        R = np.eye(2) * self.params.gps_variance
        if covariance is not None:
            given = np.asarray(covariance, dtype=np.float64).reshape(2, 2)
            sym = 0.5 * (given + given.T)
            if np.all(np.isfinite(sym)) and np.all(np.linalg.eigvalsh(sym) > 0):
                R = sym
        return self._update("gps", z, _H_XY, R, np.subtract)

    def _update(
        self,
        sensor: str,
        z: FloatArray,
        H: FloatArray,
        R: FloatArray,
        residual: Callable[[FloatArray, FloatArray], FloatArray],
    ) -> bool:
        st = self.stats[sensor]
        if not np.all(np.isfinite(z)):
            st.rejected += 1
            return False
        x, P = self._x, self._P
        y = residual(z, H @ x)
        S = H @ P @ H.T + R
        d2 = float(y @ np.linalg.solve(S, y))
        st.last_mahalanobis2 = d2
        gate_open = st.consecutive_rejected >= self.params.gate_reset_after
        if d2 > self._thresholds[len(z)] and not gate_open:
            st.rejected += 1
            st.consecutive_rejected += 1
            return False
        if d2 > self._thresholds[len(z)]:
            st.forced += 1
        else:
            st.consecutive_rejected = 0
        K = np.linalg.solve(S, H @ P).T  # P Hᵀ S⁻¹, S being symmetric
        self._x = x + K @ y
        I_KH = np.eye(x.shape[0]) - K @ H
        self._P = I_KH @ P @ I_KH.T + K @ R @ K.T  # Joseph form: stays positive definite
        self._x[_YAW] = wrap_angle(float(self._x[_YAW]))
        self._symmetrise()
        st.accepted += 1
        return True

    def _symmetrise(self) -> None:
        self._P = 0.5 * (self._P + self._P.T)


def _wrapped_residual(z: FloatArray, hx: FloatArray) -> FloatArray:
    return np.asarray(wrap_angle(np.asarray(z) - np.asarray(hx)), dtype=np.float64).reshape(-1)
