"""EKF pose fusion on synthetic runs with known noise: accuracy, gating, wrapping, dropouts."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics, WheelOdometry, integrate_twist
from omnizen.stack.core.robot import load_robot
from omnizen.stack.estimation.fusion import EKFParams, PoseEKF
from omnizen.stack.runtime.errors import ConfigError

SPEC = load_robot()
KIN = OmniKinematics.from_robot(SPEC)
DT = SPEC.encoder_period
COUNT = 2 * math.pi / SPEC.counts_per_wheel_rev  # one encoder count, rad at the wheel


@dataclass
class Run:
    """A synthetic drive: truth, measured wheel angles, compass and GPS streams."""

    t: np.ndarray  # (T,) encoder stamps
    truth: np.ndarray  # (T, 3) pose at each stamp
    angles: np.ndarray  # (T, 3) measured cumulative wheel angles (quantised)
    compass: dict[int, float]  # step -> heading reading
    gps: dict[int, np.ndarray]  # step -> xy reading


def drive(
    duration: float,
    twist_of_t,
    seed: int = 0,
    wheel_scale=(1.02, 0.985, 1.0),
    slip_std: float = 0.02,
    start=(0.0, 0.0, 0.0),
) -> Run:
    """Integrate a body-twist schedule; encoders see per-wheel scale errors (uneven wear or
    load, which bend odometry's heading) plus white slip noise, quantised to counts."""
    rng = np.random.default_rng(seed)
    n = int(round(duration / DT))
    t = np.arange(n + 1) * DT
    truth = np.zeros((n + 1, 3))
    truth[0] = start
    angles = np.zeros((n + 1, 3))
    true_angle = np.zeros(3)
    compass, gps = {}, {}
    every_compass = int(round(SPEC.compass_period / DT))
    every_gps = int(round(SPEC.gps_period / DT))
    for k in range(1, n + 1):
        tw = np.asarray(twist_of_t(t[k - 1]), dtype=float)
        truth[k] = integrate_twist(truth[k - 1], tw, DT)
        dphi = KIN.inverse_body(tw) * DT
        true_angle += dphi * np.asarray(wheel_scale) + rng.normal(
            0, slip_std * np.sqrt(np.abs(dphi))
        )
        angles[k] = np.round(true_angle / COUNT) * COUNT
        if k % every_compass == 0:
            compass[k] = wrap_angle(truth[k, 2] + rng.normal(0, SPEC.compass_noise_std))
        if k % every_gps == 0:
            gps[k] = truth[k, :2] + rng.normal(0, SPEC.gps_noise_std, 2)
    return Run(t, truth, angles, compass, gps)


def wander(t: float) -> tuple[float, float, float]:
    return (0.25 + 0.1 * math.sin(0.3 * t), 0.15 * math.sin(0.17 * t), 0.4 * math.sin(0.11 * t))


def filter_run(
    run: Run,
    ekf: PoseEKF,
    use_compass: bool = True,
    use_gps: bool = False,
    dropout: tuple[float, float] | None = None,
    hook=None,
) -> np.ndarray:
    """Feed a run to the filter; returns the (T, 3) estimated poses."""
    ekf.reset(run.truth[0])
    est = np.zeros_like(run.truth)
    est[0] = ekf.pose
    for k in range(1, len(run.t)):
        ekf.predict_wheels(run.angles[k] - run.angles[k - 1], DT)
        out = dropout is not None and dropout[0] <= run.t[k] < dropout[1]
        if use_compass and k in run.compass and not out:
            ekf.update_compass(run.compass[k], SPEC.compass_noise_std**2)
        if use_gps and k in run.gps and not out:
            ekf.update_gps(run.gps[k], np.eye(2) * SPEC.gps_noise_std**2)
        if hook is not None:
            hook(k, ekf)
        est[k] = ekf.pose
    return est


def odometry_run(run: Run) -> np.ndarray:
    odo = WheelOdometry(KIN, pose=run.truth[0])
    est = np.zeros_like(run.truth)
    for k in range(len(run.t)):
        odo.update(run.t[k], run.angles[k])
        est[k] = odo.pose
    return est


def rmse(est: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est[:, :2] - truth[:, :2]) ** 2, axis=1))))


@pytest.fixture(scope="module")
def wander_run() -> Run:
    return drive(90.0, wander, seed=1)


def test_defaults_match_the_simulator_sensor_models() -> None:
    p = EKFParams.from_robot(SPEC)
    assert p.compass_variance == pytest.approx(SPEC.compass_noise_std**2)
    assert p.gps_variance == pytest.approx(SPEC.gps_noise_std**2)
    # the floor is the quantisation of two readings of one count, spread over a period
    assert p.floor_variance_rate * SPEC.encoder_period == pytest.approx(COUNT**2 / 6)
    assert EKFParams.from_robot(SPEC, gate_probability=0.99).gate_probability == 0.99


@pytest.mark.parametrize(
    "bad",
    [
        {"compass_variance": 0.0},
        {"gate_probability": 1.0},
        {"slip_variance": -1.0},
        {"gate_reset_after": 0},
    ],
)
def test_bad_parameters_raise_config_error(bad) -> None:
    with pytest.raises(ConfigError):
        EKFParams(**bad)


def test_prediction_alone_follows_an_exact_arc_and_reports_the_twist() -> None:
    ekf = PoseEKF.from_robot(SPEC)
    twist = np.array([0.3, -0.1, 0.8])
    for _ in range(200):  # 2 s on a circle
        ekf.predict_wheels(KIN.inverse_body(twist) * DT, DT)
    expected = integrate_twist(np.zeros(3), twist, 2.0)
    assert np.allclose(ekf.pose, expected, atol=1e-9)
    assert np.allclose(ekf.twist, twist, atol=1e-9)
    # covariance grows with motion and stays a valid covariance
    assert np.all(np.linalg.eigvalsh(ekf.covariance) > 0)
    assert ekf.covariance[0, 0] > EKFParams().initial_pose_std[0] ** 2


def test_compass_halves_the_odometry_error(wander_run: Run) -> None:
    odo = odometry_run(wander_run)
    ekf = PoseEKF.from_robot(SPEC)
    est = filter_run(wander_run, ekf, use_compass=True)
    e_odo, e_ekf = rmse(odo, wander_run.truth), rmse(est, wander_run.truth)
    assert e_odo > 0.3  # the scenario has a real heading drift to correct
    assert e_ekf < 0.5 * e_odo
    yaw_err = np.abs(wrap_angle(est[:, 2] - wander_run.truth[:, 2]))
    assert yaw_err.max() < 0.05
    assert ekf.stats["compass"].rejected <= 0.01 * ekf.stats["compass"].accepted


def test_gps_bounds_the_position_error_and_the_covariance_is_honest(wander_run: Run) -> None:
    # The drive's 2 % wheel-scale errors are larger than the simulator's, so the filter is
    # told about them: with matching noise its covariance must cover the real error.
    ekf = PoseEKF.from_robot(SPEC, slip_variance=4e-3)
    inside = []

    def check(k: int, f: PoseEKF) -> None:
        e = f.pose[:2] - wander_run.truth[k, :2]
        inside.append(e @ np.linalg.solve(f.covariance[:2, :2], e) < 9.21)  # χ²₂ 99 %

    est = filter_run(wander_run, ekf, use_compass=True, use_gps=True, hook=check)
    assert rmse(est, wander_run.truth) < 0.05
    assert np.linalg.norm(est[-1, :2] - wander_run.truth[-1, :2]) < 0.1
    assert np.mean(inside) > 0.9


def test_outliers_are_gated_out_and_counted(wander_run: Run) -> None:
    ekf = PoseEKF.from_robot(SPEC)
    filter_run(wander_run, ekf, use_compass=True, use_gps=True)
    before, cov = ekf.pose, ekf.covariance
    n_c, n_g = ekf.stats["compass"].rejected, ekf.stats["gps"].rejected
    assert not ekf.update_compass(wrap_angle(before[2] + 1.0), SPEC.compass_noise_std**2)
    assert not ekf.update_gps(before[:2] + [3.0, -2.0], np.eye(2) * SPEC.gps_noise_std**2)
    assert np.array_equal(ekf.pose, before) and np.array_equal(ekf.covariance, cov)
    assert ekf.stats["compass"].rejected == n_c + 1
    assert ekf.stats["gps"].rejected == n_g + 1
    assert ekf.stats["gps"].last_mahalanobis2 > 100
    # a reading consistent with the state is still taken
    assert ekf.update_compass(before[2], SPEC.compass_noise_std**2)


def test_an_outlier_in_a_stream_does_not_move_the_estimate(wander_run: Run) -> None:
    spoiled = drive(90.0, wander, seed=1)
    spoiled.compass[4000] = wrap_angle(spoiled.compass[4000] + 2.5)  # a magnetic disturbance
    missing = drive(90.0, wander, seed=1)
    del missing.compass[4000]
    clean = filter_run(missing, PoseEKF.from_robot(SPEC), use_compass=True)
    ekf = PoseEKF.from_robot(SPEC)
    est = filter_run(spoiled, ekf, use_compass=True)
    assert np.max(np.abs(est - clean)) < 1e-9
    assert ekf.stats["compass"].rejected >= 1


def test_yaw_wraps_across_pi_without_jumps() -> None:
    run = drive(30.0, lambda t: (0.1, 0.0, 1.2), seed=3)  # several turns through ±π
    ekf = PoseEKF.from_robot(SPEC)
    est = filter_run(run, ekf, use_compass=True)
    assert np.all((est[:, 2] > -math.pi) & (est[:, 2] <= math.pi))
    assert np.abs(wrap_angle(est[:, 2] - run.truth[:, 2])).max() < 0.05
    assert ekf.stats["compass"].rejected == 0  # no reading looked 2π off

    # the innovation across the cut is the short way round
    ekf.reset((0.0, 0.0, math.pi - 0.01), np.diag([1e-4, 1e-4, 1e-2]))
    assert ekf.update_compass(-math.pi + 0.01, 1e-2)
    assert abs(wrap_angle(ekf.pose[2] - math.pi)) < 0.011


def test_dropouts_keep_predicting_and_recover(wander_run: Run) -> None:
    ekf = PoseEKF.from_robot(SPEC)
    trace = {}

    def record(k: int, f: PoseEKF) -> None:
        trace[k] = np.trace(f.covariance)

    est = filter_run(
        wander_run, ekf, use_compass=True, use_gps=True, dropout=(30.0, 50.0), hook=record
    )
    k0, k1, k2 = (int(round(s / DT)) for s in (30.0, 50.0, 60.0))
    # prediction alone: the uncertainty grows through the dropout ...
    assert trace[k1 - 1] > 5 * trace[k0 - 1]
    assert np.all(np.diff([trace[k] for k in range(k0, k1)]) >= -1e-12)
    # ... the estimate keeps moving with the robot (dead reckoning) ...
    assert np.linalg.norm(est[k1 - 1, :2] - wander_run.truth[k1 - 1, :2]) < 0.5
    # ... and the fixes after it are accepted and pull it back
    assert trace[k2] < 0.5 * trace[k1 - 1]
    assert np.linalg.norm(est[k2, :2] - wander_run.truth[k2, :2]) < 0.1
    assert ekf.stats["gps"].rejected <= 2


def test_a_diverged_filter_opens_its_gate_and_reconverges() -> None:
    run = drive(20.0, wander, seed=4)
    ekf = PoseEKF.from_robot(SPEC)
    ekf.reset(run.truth[0])
    ekf.reset((*run.truth[0, :2], wrap_angle(run.truth[0, 2] + 1.5)), np.diag([1e-6, 1e-6, 1e-6]))
    for k in range(1, len(run.t)):
        ekf.predict_wheels(run.angles[k] - run.angles[k - 1], DT)
        if k in run.compass:
            ekf.update_compass(run.compass[k])
    st = ekf.stats["compass"]
    assert st.rejected >= ekf.params.gate_reset_after
    assert st.forced >= 1
    assert abs(wrap_angle(ekf.pose[2] - run.truth[-1, 2])) < 0.05


def test_bad_input_is_refused_without_touching_the_state() -> None:
    ekf = PoseEKF.from_robot(SPEC)
    assert not ekf.predict_wheels([0.1, 0.1, 0.1], 0.0)
    assert not ekf.predict_wheels([math.nan, 0.1, 0.1], DT)
    assert not ekf.update_compass(math.nan)
    assert not ekf.update_gps([math.inf, 0.0])
    assert np.array_equal(ekf.pose, np.zeros(3))
    assert ekf.rejected_predictions == 2
    # a GPS covariance that is not positive definite falls back to the default
    assert ekf.update_gps([0.01, 0.0], np.zeros((2, 2)))
