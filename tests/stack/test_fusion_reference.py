"""PoseEKF against filterpy's ExtendedKalmanFilter: the same steps give the same filter.

PoseEKF writes the EKF equations out (for speed, and to keep scipy.stats out of start-up).
Here a reference built on `filterpy.kalman.ExtendedKalmanFilter` runs the same sequence:
filterpy does the covariance prediction and every update (gain, Joseph form, the yaw
innovation wrapped through its `residual` hook), fed with F, Q, H, R reconstructed from the
model documented in `omnizen.stack.estimation.fusion`, using the array forms of the geometry
(`compose`, `se2_exp`, `se2_exp_jacobian`), not the float fast path (`arc_step`) the filter
itself uses. The gate is rebuilt on the reference side from scipy's χ² quantiles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from omnizen.stack.core.geometry import compose, rot2, se2_exp, se2_exp_jacobian, wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import load_robot
from omnizen.stack.estimation.fusion import EKFParams, PoseEKF, chi2_quantile

SPEC = load_robot()
KIN = OmniKinematics.from_robot(SPEC)
M = KIN.forward_matrix  # body displacement d = M Δφ
H_YAW = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]])  # the compass measures θ
H_XY = np.eye(6)[:2]  # the GPS measures x, y
STATE_ATOL = 1e-9
COV_RTOL, COV_ATOL = 1e-9, 1e-12


# -- the reference model ----------------------------------------------------------------------


def motion(x: np.ndarray, dphi: np.ndarray, dt: float) -> np.ndarray:
    """f(x, u): the pose moves along the constant-twist arc d = M Δφ; the twist becomes d / dt."""
    d = M @ dphi
    return np.concatenate([compose(x[:3], se2_exp(d)), d / dt])


def motion_jacobians(x: np.ndarray, dphi: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """F = ∂f/∂x and G = ∂f/∂d at (x, Δφ)."""
    d = M @ dphi
    yaw = x[2]
    F = np.zeros((6, 6))  # the twist is replaced: its columns and rows are zero
    F[:3, :3] = np.eye(3)
    F[:2, 2] = rot2(yaw + math.pi / 2) @ se2_exp(d)[:2]  # ∂R(θ)/∂θ = R(θ + π/2)
    rot = np.eye(3)
    rot[:2, :2] = rot2(yaw)
    G = np.zeros((6, 3))
    G[:3] = rot @ se2_exp_jacobian(d)
    G[3:] = np.eye(3) / dt
    return F, G


def process_noise(x: np.ndarray, dphi: np.ndarray, dt: float, p: EKFParams) -> np.ndarray:
    """Q = G M diag(var) Mᵀ Gᵀ, var_i = slip_variance·|Δφ_i| + floor_variance_rate·dt."""
    _, G = motion_jacobians(x, dphi, dt)
    var = p.slip_variance * np.abs(dphi) + p.floor_variance_rate * dt
    return G @ M @ np.diag(var) @ M.T @ G.T


def yaw_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    return np.atleast_1d(wrap_angle(np.subtract(z, hx)))


class ArcEKF(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF with the nonlinear state prediction (its documented override point)."""

    def predict_x(self, u: tuple[np.ndarray, float] = (np.zeros(3), 1.0)) -> None:
        dphi, dt = u
        self.x = motion(self.x, dphi, dt)


@dataclass
class RefGate:
    """The gate of the fusion module's docstring, on the reference filter's innovation."""

    threshold: float
    reset_after: int
    run: int = 0
    decisions: list[str] = field(default_factory=list)

    def admit(self, d2: float) -> bool:
        if d2 <= self.threshold:
            self.run = 0
            self.decisions.append("accepted")
            return True
        if self.run >= self.reset_after:
            self.decisions.append("forced")
            return True
        self.run += 1
        self.decisions.append("rejected")
        return False


class Reference:
    def __init__(self, ekf: PoseEKF) -> None:
        p = ekf.params
        self.params = p
        self.kf = ArcEKF(dim_x=6, dim_z=1)
        self.kf.x = np.concatenate([ekf.pose, ekf.twist])
        self.kf.P = ekf.state_covariance
        self.gates = {
            "compass": RefGate(chi2.ppf(p.gate_probability, 1), p.gate_reset_after),
            "gps": RefGate(chi2.ppf(p.gate_probability, 2), p.gate_reset_after),
        }
        self.wrapped_updates = 0  # accepted compass updates whose raw z − θ crossed ±π

    def predict(self, dphi: np.ndarray, dt: float) -> None:
        self.kf.F, _ = motion_jacobians(self.kf.x, dphi, dt)
        self.kf.Q = process_noise(self.kf.x, dphi, dt, self.params)
        self.kf.predict(u=(dphi, dt))

    def update(self, sensor: str, z: np.ndarray, R: np.ndarray) -> tuple[bool, float]:
        H, residual = (H_YAW, yaw_residual) if sensor == "compass" else (H_XY, np.subtract)
        x, P = self.kf.x, self.kf.P
        y = residual(z, H @ x)
        d2 = float(y @ np.linalg.inv(H @ P @ H.T + R) @ y)
        if not self.gates[sensor].admit(d2):
            return False, d2
        if sensor == "compass" and abs(z[0] - x[2]) > math.pi:
            self.wrapped_updates += 1
        self.kf.update(z, lambda _x: H, lambda s: H @ s, R=R, residual=residual)
        return True, d2


# -- the sequence -----------------------------------------------------------------------------


@dataclass
class Step:
    kind: str  # "predict", "compass" or "gps"
    dphi: np.ndarray | None = None
    dt: float = 0.0
    z: np.ndarray | None = None
    cov: np.ndarray | None = None  # the message's variance / covariance; None for defaults


def sequence(seed: int = 3, n: int = 420) -> list[Step]:
    """Wheel predictions along a chain of arcs (heading through ±π and back), a compass
    reading every 5 and a GPS fix every 20 of them, with outliers and a run of offset fixes."""
    rng = np.random.default_rng(seed)
    arcs = [(0.35, 0.0, 0.9), (0.25, 0.15, -0.6), (0.0, 0.3, 1.4), (0.4, -0.1, -1.1)]
    truth = np.array([1.0, -0.5, 2.7])
    steps: list[Step] = []
    for k in range(n):
        dt = 0.01 * (1.0 + 0.3 * rng.uniform(-1, 1))
        twist = np.asarray(arcs[(k * len(arcs)) // n], dtype=float)
        if 150 <= k < 160:
            twist = np.zeros(3)  # standstill: only the floor noise
        d = twist * dt
        truth = compose(truth, se2_exp(d))
        true_dphi = np.linalg.solve(M, d)
        dphi = true_dphi * (1.0 + 0.02 * rng.normal(size=3)) + 1e-4 * rng.normal(size=3)
        steps.append(Step("predict", dphi=dphi, dt=dt))
        if k % 5 == 4:
            yaw = truth[2] + 0.02 * rng.normal()
            if k in (44, 139, 284):
                yaw += 0.9  # an outlier: gated out
            var = None if k % 10 == 4 else 3e-4
            steps.append(Step("compass", z=np.array([wrap_angle(yaw)]), cov=var))
        if k % 20 == 19:
            xy = truth[:2] + 0.05 * rng.normal(size=2)
            if k in (99, 339):
                xy = xy + np.array([1.5, -1.0])  # a lone outlier
            if 200 <= k < 300:
                xy = xy + np.array([0.6, 0.4])  # a shifted run: rejections, then forced
            cov = None if k % 40 == 19 else np.array([[3e-3, 4e-4], [4e-4, 2e-3]])
            steps.append(Step("gps", z=xy, cov=cov))
    return steps


def run_both(ekf: PoseEKF, steps: list[Step]) -> Reference:
    """Feed `steps` to `ekf` and to the reference, checking they agree after every step."""
    ref = Reference(ekf)
    p = ekf.params
    for i, s in enumerate(steps):
        if s.kind == "predict":
            assert s.dphi is not None
            assert ekf.predict_wheels(s.dphi, s.dt)
            ref.predict(s.dphi, s.dt)
        else:
            assert s.z is not None
            if s.kind == "compass":
                accepted = ekf.update_compass(float(s.z[0]), s.cov)
                R = np.array([[p.compass_variance if s.cov is None else s.cov]])
            else:
                accepted = ekf.update_gps(s.z, s.cov)
                R = np.eye(2) * p.gps_variance if s.cov is None else np.asarray(s.cov)
            ref_accepted, d2 = ref.update(s.kind, s.z, R)
            assert accepted == ref_accepted, f"step {i} ({s.kind}): gate decisions differ"
            assert ekf.stats[s.kind].last_mahalanobis2 == pytest.approx(d2, rel=1e-9)
        x_ref = ref.kf.x
        state = np.concatenate([ekf.pose, ekf.twist])
        diff = state - x_ref
        diff[2] = wrap_angle(diff[2])  # PoseEKF keeps θ wrapped, filterpy's update does not
        assert np.abs(diff).max() <= STATE_ATOL, f"step {i} ({s.kind}): states differ: {diff}"
        np.testing.assert_allclose(
            ekf.state_covariance,
            ref.kf.P,
            rtol=COV_RTOL,
            atol=COV_ATOL,
            err_msg=f"step {i} ({s.kind}): covariances differ",
        )
    return ref


# -- tests ------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [3, 11])
def test_pose_ekf_matches_filterpy_extended_kalman_filter(seed: int) -> None:
    ekf = PoseEKF(EKFParams.from_robot(SPEC, gate_reset_after=3), KIN)
    ekf.reset((1.0, -0.5, 2.7), np.diag([4e-3, 2e-3, 1e-3]))
    steps = sequence(seed)
    ref = run_both(ekf, steps)

    # The sequence exercised what it was built for.
    assert sum(s.kind == "predict" for s in steps) >= 400
    assert ekf.predictions == sum(s.kind == "predict" for s in steps)
    assert abs(ekf.pose[2] - 2.7) > 0.1 and ref.wrapped_updates > 0  # θ crossed ±π
    for sensor in ("compass", "gps"):
        decisions = ref.gates[sensor].decisions
        st = ekf.stats[sensor]
        assert st.rejected == decisions.count("rejected") > 0
        assert st.forced == decisions.count("forced")
        assert st.accepted == decisions.count("accepted") + st.forced
    assert ekf.stats["gps"].forced > 0


def test_the_reference_model_jacobians_match_finite_differences() -> None:
    """The reference's F and G are those of its own f (so it is not merely PoseEKF's copy)."""
    x = np.array([0.3, -1.2, 3.1, 0.2, 0.1, -0.4])
    dphi = np.linalg.solve(M, np.array([0.02, -0.01, 0.05]))
    dt = 0.01
    F, G = motion_jacobians(x, dphi, dt)
    h = 1e-6
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        col = motion(x + e, dphi, dt) - motion(x - e, dphi, dt)
        col[2] = wrap_angle(col[2])
        np.testing.assert_allclose(F[:, j], col / (2 * h), atol=1e-7)
    d = M @ dphi
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        col = motion(x, np.linalg.solve(M, d + e), dt) - motion(x, np.linalg.solve(M, d - e), dt)
        col[2] = wrap_angle(col[2])
        np.testing.assert_allclose(G[:, j], col / (2 * h), atol=1e-6)


@pytest.mark.parametrize("dof", [1, 2])
@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999, 0.99999])
def test_closed_form_chi2_quantiles_match_scipy(p: float, dof: int) -> None:
    assert chi2_quantile(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-10)
