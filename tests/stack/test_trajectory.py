"""Trajectory error against truth (omnizen.stack.evaluation.trajectory) on synthetic paths:
alignment, ATE, relative error per metre, loop closures judged on truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.stack.core.geometry import compose, relative
from omnizen.stack.evaluation.trajectory import (
    LOOP_MAX_ROTATION_ERROR,
    LOOP_MAX_TRANSLATION_ERROR,
    align_se2,
    associate,
    ate_rmse,
    judge_loop,
    relative_error,
    truth_at,
)
from omnizen.stack.runtime import msgs


def loop_path(n: int = 400, radius: float = 2.0, laps: float = 1.5) -> np.ndarray:
    """Rows t, x, y, yaw: a circle driven at 0.2 m/s, heading along the path (wraps ±π)."""
    s = np.linspace(0.0, laps * 2 * math.pi * radius, n)
    phi = s / radius
    t = s / 0.2
    yaw = np.arctan2(np.sin(phi + math.pi / 2), np.cos(phi + math.pi / 2))
    return np.stack([t, radius * np.cos(phi), radius * np.sin(phi), yaw], axis=1)


def moved(traj: np.ndarray, transform: tuple[float, float, float]) -> np.ndarray:
    out = traj.copy()
    out[:, 1:4] = compose(np.asarray(transform), traj[:, 1:4])
    return out


def test_a_rotated_and_shifted_copy_aligns_to_zero() -> None:
    truth = loop_path()
    est = moved(truth, (3.0, -1.5, 0.7))
    t = align_se2(truth[:, 1:3], est[:, 1:3])
    assert compose(t, [3.0, -1.5, 0.7]) == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert ate_rmse(truth, est) == pytest.approx(0.0, abs=1e-9)
    rpe = relative_error(truth, est)
    assert rpe.translation_per_m == pytest.approx(0.0, abs=1e-9)
    assert rpe.rotation_deg_per_m == pytest.approx(0.0, abs=1e-7)
    assert rpe.pairs > 300


def test_ate_is_the_noise_left_after_alignment() -> None:
    truth = loop_path()
    rng = np.random.default_rng(0)
    noisy = truth.copy()
    noisy[:, 1:3] += rng.normal(0.0, 0.05, size=(len(truth), 2))
    est = moved(noisy, (-2.0, 4.0, -2.5))
    assert ate_rmse(truth, est) == pytest.approx(0.05 * math.sqrt(2), rel=0.1)


def test_a_known_scale_drift_gives_its_error_per_metre() -> None:
    # Odometry reading 1.5 % long on a straight line: 0.015 m per metre, no rotation error.
    s = np.linspace(0.0, 10.0, 501)
    truth = np.stack([s / 0.2, s, np.zeros_like(s), np.zeros_like(s)], axis=1)
    est = truth.copy()
    est[:, 1] *= 1.015
    rpe = relative_error(truth, est)
    assert rpe.translation_per_m == pytest.approx(0.015, rel=1e-6)
    assert rpe.rotation_deg_per_m == pytest.approx(0.0, abs=1e-12)
    assert ate_rmse(truth, est) > 0.01  # a scale error does not align away


def test_a_known_heading_drift_gives_its_rotation_per_metre() -> None:
    # Yaw drifting by 2 deg per metre of travel along the true circle.
    truth = loop_path()
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(truth[:, 1:3], axis=0).T))])
    drift = np.radians(2.0) * travelled
    est = truth.copy()
    est[:, 3] += drift
    # dead reckoning with that heading error: each true step turned by the drift so far
    steps = np.diff(truth[:, 1:3], axis=0)
    c, s = np.cos(drift[:-1]), np.sin(drift[:-1])
    turned = np.stack([c * steps[:, 0] - s * steps[:, 1], s * steps[:, 0] + c * steps[:, 1]], axis=1)
    est[1:, 1:3] = truth[0, 1:3] + np.cumsum(turned, axis=0)
    rpe = relative_error(truth, est)
    assert rpe.rotation_deg_per_m == pytest.approx(2.0, rel=0.02)
    # over ~1 m at 2 deg/m, the position error of the relative motion is about 1/2 * 2 deg * 1 m
    assert rpe.translation_per_m == pytest.approx(0.5 * math.radians(2.0), rel=0.1)


def test_truth_is_interpolated_at_the_estimates_stamps_across_the_yaw_wrap() -> None:
    truth = np.array([[0.0, 0.0, 0.0, math.pi - 0.1], [1.0, 1.0, 2.0, -math.pi + 0.1]])
    at = truth_at(truth, [0.5])
    assert at[0, :2] == pytest.approx([0.5, 1.0])
    assert abs(abs(at[0, 2]) - math.pi) < 1e-9  # through ±π, not through 0
    g, e = associate(truth, np.array([[-1.0, 0, 0, 0], [0.5, 0, 0, 0], [2.0, 0, 0, 0]]))
    assert len(g) == len(e) == 1  # outside the truth's span: left out


def test_short_or_empty_runs_give_nan() -> None:
    truth = loop_path()
    assert math.isnan(ate_rmse(truth, np.zeros((0, 4))))
    assert relative_error(truth[:3], truth[:3]).pairs == 0  # less than a metre driven
    with pytest.raises(ValueError, match="rows t, x, y, yaw"):
        ate_rmse(truth, np.zeros((3, 3)))


def closure(match_stamp: float, current_stamp: float, rel: tuple[float, float, float]) -> msgs.LoopClosure:
    return msgs.LoopClosure(current=7, match=2, current_stamp=current_stamp, match_stamp=match_stamp,
                            relative=np.array(rel), accepted=True)


def test_loop_closures_are_judged_against_the_true_relative_pose() -> None:
    truth = loop_path(laps=1.0)
    i, j = 40, 360
    true_rel = relative(truth[i, 1:4], truth[j, 1:4])
    good = judge_loop(truth, closure(truth[i, 0], truth[j, 0], tuple(true_rel)))
    assert good is not None and not good.false
    assert good.translation_error == pytest.approx(0.0, abs=1e-9)
    off = true_rel + np.array([LOOP_MAX_TRANSLATION_ERROR + 0.01, 0.0, 0.0])
    bad = judge_loop(truth, closure(truth[i, 0], truth[j, 0], tuple(off)))
    assert bad is not None and bad.false and bad.translation_error == pytest.approx(0.21)
    turned = true_rel + np.array([0.0, 0.0, LOOP_MAX_ROTATION_ERROR + math.radians(1)])
    bad = judge_loop(truth, closure(truth[i, 0], truth[j, 0], tuple(turned)))
    assert bad is not None and bad.false
    near = true_rel + np.array([0.1, -0.1, math.radians(5)])
    ok = judge_loop(truth, closure(truth[i, 0], truth[j, 0], tuple(near)))
    assert ok is not None and not ok.false
    assert judge_loop(truth, closure(-5.0, truth[j, 0], tuple(true_rel))) is None  # before the truth began
