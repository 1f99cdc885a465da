"""Trajectory error against ground truth: SE(2) alignment, ATE, relative error per metre, and
loop closures judged on truth.

Trajectories are arrays of rows `t, x, y, yaw` (truth: `sim/truth`; an estimate: the stack's
pose topic). An estimate is associated with truth by interpolating the truth at the
estimate's stamps (yaw unwrapped first); estimate rows outside the truth's time span are
left out.

- `align_se2`: the rotation and translation that carry the estimate's positions onto the
  truth's in the least-squares sense (Horn's / Umeyama's closed form in 2D, no scale).
- `ate_rmse`: the absolute trajectory error: RMS position error after that alignment.
- `relative_error`: the relative pose error of Kümmerle et al., "On measuring the accuracy of
  SLAM algorithms" (2009): for every pose, the pose at least `delta` metres of *true* path
  later; the error of the estimated relative motion against the true one, per metre of the
  true path between them (translation m/m, rotation deg/m), averaged over the pairs. It does
  not depend on any alignment.
- `judge_loop`: a `LoopClosure`'s measured relative pose against the true relative pose of
  its two stamps; false when off by more than `LOOP_MAX_TRANSLATION_ERROR` or
  `LOOP_MAX_ROTATION_ERROR`.

Ground truth is read only by evaluation code (the scenario runner, the benchmarks); no stack
node may use these functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray, compose, relative, rot2, wrap_angle
from omnizen.stack.runtime import msgs

# A loop closure is false when its measured relative pose is further than these from the
# true relative pose of its two keyframe stamps.
LOOP_MAX_TRANSLATION_ERROR = 0.2  # m
LOOP_MAX_ROTATION_ERROR = math.radians(10.0)  # rad
RPE_DELTA = 1.0  # m of true path between the two poses of a relative-error pair


def _rows(a: npt.ArrayLike, what: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 4:
        raise ValueError(f"{what}: expected rows t, x, y, yaw; got shape {arr.shape}")
    return arr[:, :4]


def truth_at(truth: npt.ArrayLike, stamps: npt.ArrayLike) -> FloatArray:
    """The true poses (x, y, yaw) at `stamps`, interpolated linearly (yaw unwrapped, then
    wrapped again). Stamps must lie within the truth's time span."""
    tr = _rows(truth, "truth")
    t = np.asarray(stamps, dtype=np.float64)
    yaw = np.interp(t, tr[:, 0], np.unwrap(tr[:, 3]))
    return np.stack([np.interp(t, tr[:, 0], tr[:, 1]), np.interp(t, tr[:, 0], tr[:, 2]), wrap_angle(yaw)], axis=-1)


def associate(truth: npt.ArrayLike, estimate: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(true poses, estimated poses), both (N, 3), at the estimate's stamps inside the truth's
    time span (truth interpolated there)."""
    tr, est = _rows(truth, "truth"), _rows(estimate, "estimate")
    if len(tr) < 2 or len(est) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    inside = (est[:, 0] >= tr[0, 0]) & (est[:, 0] <= tr[-1, 0])
    est = est[inside]
    return truth_at(tr, est[:, 0]), est[:, 1:4].copy()


def align_se2(truth_xy: npt.ArrayLike, estimate_xy: npt.ArrayLike) -> FloatArray:
    """The SE(2) transform (x, y, yaw) that best carries the estimated positions onto the true
    ones (least squares over the pairs: Horn's closed form in the plane). Applying it,
    `compose(T, pose)`, gives the aligned estimate. Fewer than 2 pairs: identity rotation."""
    g = np.asarray(truth_xy, dtype=np.float64)[:, :2]
    e = np.asarray(estimate_xy, dtype=np.float64)[:, :2]
    if len(g) == 0:
        return np.zeros(3)
    gc, ec = g.mean(axis=0), e.mean(axis=0)
    dg, de = g - gc, e - ec
    # argmin_θ Σ |dg - R(θ) de|²: tan θ = Σ de × dg / Σ de · dg
    cross = float(np.sum(de[:, 0] * dg[:, 1] - de[:, 1] * dg[:, 0]))
    dot = float(np.sum(de[:, 0] * dg[:, 0] + de[:, 1] * dg[:, 1]))
    theta = math.atan2(cross, dot) if len(g) >= 2 and (cross or dot) else 0.0
    shift = gc - rot2(theta) @ ec
    return np.array([shift[0], shift[1], theta])


def ate_rmse(truth: npt.ArrayLike, estimate: npt.ArrayLike) -> float:
    """Absolute trajectory error: RMS position error (m) of the estimate after the SE(2)
    alignment that minimises it (NaN with no estimate inside the truth's span)."""
    g, e = associate(truth, estimate)
    if len(g) == 0:
        return math.nan
    aligned = compose(align_se2(g, e), e)
    return float(np.sqrt(np.mean(np.sum((aligned[:, :2] - g[:, :2]) ** 2, axis=1))))


@dataclass(frozen=True)
class RelativeError:
    """Relative pose error per metre of true path (Kümmerle et al. 2009)."""

    translation_per_m: float  # m of relative translation error per m travelled (mean over pairs)
    rotation_deg_per_m: float  # deg of relative rotation error per m travelled (mean over pairs)
    pairs: int  # how many pose pairs were compared


def relative_error(truth: npt.ArrayLike, estimate: npt.ArrayLike, delta: float = RPE_DELTA) -> RelativeError:
    """For each estimated pose i, the first later pose j with at least `delta` m of true path
    between them: the error ε = δ_true⁻¹ ⊕ δ_est of the relative motion δ = p_i⁻¹ ⊕ p_j,
    |ε_xy| and |ε_yaw| divided by that path length; the means over all such pairs (NaN: no
    pair, the run drove less than `delta`)."""
    if delta <= 0:
        raise ValueError(f"delta = {delta}: expected > 0")
    g, e = associate(truth, estimate)
    if len(g) < 2:
        return RelativeError(math.nan, math.nan, 0)
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(g[:, :2], axis=0).T))])
    i = np.arange(len(g))
    j = np.searchsorted(travelled, travelled + delta, side="left")
    keep = j < len(g)
    i, j = i[keep], j[keep]
    if len(i) == 0:
        return RelativeError(math.nan, math.nan, 0)
    dist = travelled[j] - travelled[i]
    err = relative(relative(g[i], g[j]), relative(e[i], e[j]))
    trans = np.hypot(err[:, 0], err[:, 1]) / dist
    rot = np.degrees(np.abs(err[:, 2])) / dist
    return RelativeError(float(np.mean(trans)), float(np.mean(rot)), int(len(i)))


@dataclass(frozen=True)
class LoopVerdict:
    """A loop closure judged on truth."""

    translation_error: float  # m between the measured and the true relative position
    rotation_error: float  # rad, |measured - true relative yaw|
    false: bool  # off by more than LOOP_MAX_TRANSLATION_ERROR or LOOP_MAX_ROTATION_ERROR


def judge_loop(truth: npt.ArrayLike, closure: msgs.LoopClosure,
               max_translation: float = LOOP_MAX_TRANSLATION_ERROR,
               max_rotation: float = LOOP_MAX_ROTATION_ERROR) -> LoopVerdict | None:
    """Compare a loop closure's measured pose of `current` in `match`'s frame with the true
    relative pose of the two stamps (truth interpolated there). None when a stamp lies outside
    the truth's time span (it cannot be judged)."""
    tr = _rows(truth, "truth")
    stamps = np.array([closure.match_stamp, closure.current_stamp])
    if len(tr) < 2 or stamps.min() < tr[0, 0] or stamps.max() > tr[-1, 0]:
        return None
    match, current = truth_at(tr, stamps)
    err = relative(relative(match, current), np.asarray(closure.relative, dtype=np.float64))
    dxy, dyaw = float(math.hypot(err[0], err[1])), abs(float(err[2]))
    return LoopVerdict(dxy, dyaw, dxy > max_translation or dyaw > max_rotation)
