"""Correlative scan matching: where does a set of range beams fit an occupancy grid best?

The beams (sonar cones, IR rays, lidar rays, placed in one body frame) are scored with the
localizer's likelihood field (`omnizen.stack.estimation.likelihood`) at every pose of a
grid around a guess, coarse first and then fine round the best coarse pose (Olson's
real-time correlative matching, as in Karto and Cartographer). The score grid is also a
posterior: p(pose) ∝ exp(log-likelihood), so its spread is the match's covariance. A
corridor leaves it long along the corridor, a place that looks like another one leaves two
lumps: both show up as a large covariance, which is what the loop-closure checks reject.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray, wrap_angle
from omnizen.stack.estimation.likelihood import Beams, LikelihoodField


@dataclass(frozen=True)
class SearchWindow:
    """Half-widths and steps of the coarse pose grid (the fine grid spans one coarse step,
    centred on the best coarse pose)."""

    xy: float = 0.3  # m
    yaw: float = math.radians(8.0)  # rad
    xy_step: float = 0.05  # m
    yaw_step: float = math.radians(2.0)  # rad
    fine_divisions: int = 4  # fine steps per coarse step

    def __post_init__(self) -> None:
        if not (self.xy >= 0 and self.yaw >= 0 and self.xy_step > 0 and self.yaw_step > 0):
            raise ValueError(f"search window: half-widths must be ≥ 0 and steps > 0, got {self}")
        if self.fine_divisions < 1:
            raise ValueError("search window: fine_divisions must be ≥ 1")


@dataclass(frozen=True)
class Match:
    """The best pose, its covariance (x, y, yaw), and how well the beams fit there."""

    pose: FloatArray
    covariance: FloatArray
    log_likelihood: float
    fit: float  # share of the echoes whose end point lies within `fit_distance` of an obstacle
    hits: int  # echoes scored
    at_edge: bool  # the best coarse pose lies on the window's edge: the true one may lie beyond


def _offsets(half: float, step: float) -> FloatArray:
    n = int(math.floor(half / step + 1e-9))
    return step * np.arange(-n, n + 1, dtype=np.float64)


def _grid(centre: FloatArray, xy: FloatArray, yaw: FloatArray) -> FloatArray:
    dx, dy, dth = np.meshgrid(xy, xy, yaw, indexing="ij")
    poses = np.column_stack([dx.ravel(), dy.ravel(), dth.ravel()]) + centre
    poses[:, 2] = wrap_angle(poses[:, 2])
    return poses


def score(field: LikelihoodField, beams: list[Beams], poses: npt.ArrayLike,
          sigma_scale: float = 1.0) -> FloatArray:
    """Σ of the beams' log-likelihoods at each of `poses` (N, 3); `sigma_scale` > 1 blurs
    the field (a coarse grid must not step over a narrow peak)."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    total = np.zeros(len(p))
    for b in beams:
        total += field.log_likelihood(p, b, sigma_scale)
    return total


def _posterior(poses: FloatArray, ll: FloatArray, best: FloatArray) -> tuple[FloatArray, FloatArray]:
    w = np.exp(ll - ll.max())
    w /= w.sum()
    d = poses - best
    d[:, 2] = wrap_angle(d[:, 2])
    mean = w @ d
    centred = d - mean
    return best + mean, (centred * w[:, None]).T @ centred


def fit_share(field: LikelihoodField, beams: list[Beams], pose: FloatArray,
              fit_distance: float) -> tuple[float, int]:
    """Share of the echo end points at `pose` within `fit_distance` of the map's obstacles
    (for a cone, its best ray), and how many echoes there were."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    good = n = 0
    for b in beams:
        if not b.hit.any():
            continue
        fan = np.linspace(-0.5 * b.cone, 0.5 * b.cone, b.model.cone_rays) if b.cone > 0 else np.zeros(1)
        o = b.origin[b.hit]
        ang = pose[2] + b.yaw[b.hit][:, None] + fan[None, :]
        ox = pose[0] + c * o[:, 0] - s * o[:, 1]
        oy = pose[1] + s * o[:, 0] + c * o[:, 1]
        r = b.ranges[b.hit][:, None]
        d = field.distance_at(ox[:, None] + r * np.cos(ang), oy[:, None] + r * np.sin(ang)).min(axis=1)
        good += int((d <= fit_distance).sum())
        n += len(d)
    return (good / n if n else 0.0), n


def match(field: LikelihoodField, beams: list[Beams], guess: npt.ArrayLike, window: SearchWindow,
          fit_distance: float = 0.1, final_xy_step: float = 0.0125) -> Match:
    """Best pose of `beams` (all in one body frame) on the field, searched round `guess`:
    the coarse grid of `window`, then finer grids (± one step, halving it) round the best
    pose until the position step is `final_xy_step`."""
    g = np.asarray(guess, dtype=np.float64).reshape(3)
    xy, yaw = _offsets(window.xy, window.xy_step), _offsets(window.yaw, window.yaw_step)
    coarse = _grid(g, xy, yaw)
    blur = max(1.0, window.xy_step / (2.0 * min(b.model.sigma for b in beams))) if beams else 1.0
    ll = score(field, beams, coarse, blur)
    i = int(np.argmax(ll))
    best = coarse[i]
    off = coarse[i] - g
    at_edge = bool(
        (len(xy) > 1 and max(abs(off[0]), abs(off[1])) >= xy[-1] - 1e-9)
        or (len(yaw) > 1 and abs(wrap_angle(off[2])) >= yaw[-1] - 1e-9)
    )
    _, coarse_cov = _posterior(coarse, ll, best)
    step_xy, step_yaw = window.xy_step, window.yaw_step
    k = window.fine_divisions
    fine_cov = np.zeros((3, 3))
    best_ll = float(ll[i])
    while True:
        fine = _grid(best, _offsets(0.5 * step_xy, step_xy / k), _offsets(0.5 * step_yaw, step_yaw / k))
        fll = score(field, beams, fine)
        j = int(np.argmax(fll))
        best, best_ll = fine[j], float(fll[j])
        step_xy, step_yaw = step_xy / k, step_yaw / k
        if step_xy <= final_xy_step + 1e-12:
            _, fine_cov = _posterior(fine, fll, best)
            break
    pose = best.copy()
    pose[2] = wrap_angle(pose[2])
    # The coarse grid sees other lumps and long ridges, the fine one the peak's width; a
    # covariance no smaller than a fine step's quantisation either way.
    floor = np.diag([step_xy**2 / 12.0] * 2 + [step_yaw**2 / 12.0])
    cov = coarse_cov + fine_cov + floor
    fit, hits = fit_share(field, beams, pose, fit_distance)
    return Match(pose, cov, best_ll, fit, hits, at_edge)
