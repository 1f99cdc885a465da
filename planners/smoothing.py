"""Path post-processing against the distance field: shortcutting, tightening, headings.

`shortcut` removes vertices (greedy: from each kept vertex jump to the furthest one in straight
line of sight). `tighten` then pulls each interior vertex toward the chord of its neighbours as
far as the clearance allows, subdividing between rounds so the polyline can wrap the rounded
(inflated) corners. Both only ever accept collision-free segments, so a valid path stays valid
and never gets longer.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from omnizen.planners.clearance import ClearanceMap

FloatArray = npt.NDArray[np.float64]


def path_length(xy: npt.ArrayLike) -> float:
    p = np.asarray(xy, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def shortcut(xy: npt.ArrayLike, cmap: ClearanceMap, block: int = 8) -> FloatArray:
    """Greedy line-of-sight shortcutting: keep a vertex only where the straight line breaks.

    From each kept vertex, later vertices are tested in blocks of growing size (8, 16, 32 ...)
    while the far end of the block is still in sight, and the furthest visible one is kept.
    That bounds the work on long, winding paths (a maze) without missing local shortcuts.
    """
    p = np.asarray(xy, dtype=np.float64)
    n = len(p)
    if n <= 2:
        return p.copy()
    keep = [0]
    i = 0
    while i < n - 1:
        best = i + 1  # the original segment: valid by assumption (keeps progress on bad input)
        lo, size = i + 1, block
        while lo < n:
            cand = np.arange(lo, min(lo + size, n))
            ok = cmap.segments_valid(np.repeat(p[i : i + 1], len(cand), axis=0), p[cand])
            if ok.any():
                best = max(best, int(cand[np.flatnonzero(ok)[-1]]))
            if not ok[-1]:
                break
            lo, size = lo + size, 2 * size
        i = best
        keep.append(i)
    return p[keep]


def _pull(p: FloatArray, idx: npt.NDArray[np.intp], cmap: ClearanceMap, steps: int) -> None:
    """Move vertices p[idx] toward their neighbours' chord midpoint, in place, as far as valid."""
    a, b, v = p[idx - 1], p[idx + 1], p[idx]
    delta = 0.5 * (a + b) - v

    def valid(sel: npt.NDArray[np.intp], lam: FloatArray) -> npt.NDArray[np.bool_]:
        cand = v[sel] + lam[:, None] * delta[sel]
        return cmap.segments_valid(a[sel], cand) & cmap.segments_valid(cand, b[sel])

    everything = np.arange(len(idx))
    lo = np.where(valid(everything, np.ones(len(idx))), 1.0, 0.0)
    hi = np.ones(len(idx))
    todo = np.flatnonzero(lo < 1.0)  # bisection only where the full move is blocked
    for _ in range(steps if todo.size else 0):
        mid = 0.5 * (lo[todo] + hi[todo])
        good = valid(todo, mid)
        lo[todo] = np.where(good, mid, lo[todo])
        hi[todo] = np.where(good, hi[todo], mid)
    p[idx] = v + lo[:, None] * delta


def tighten(
    xy: npt.ArrayLike,
    cmap: ClearanceMap,
    rounds: int = 4,
    sweeps: int = 6,
    max_segment: float | None = None,
) -> FloatArray:
    """Shorten a valid polyline by pulling interior vertices straight, keeping it valid.

    Each round subdivides segments longer than `max_segment` (default: 4 cells) and then runs
    `sweeps` passes that move odd and even interior vertices alternately (neighbours fixed, so
    each move is checked against its final neighbours), then drops vertices that became
    redundant.
    """
    p = np.asarray(xy, dtype=np.float64).copy()
    if len(p) <= 2:
        return p
    seg_max = max_segment if max_segment is not None else 4.0 * cmap.resolution
    for _ in range(rounds):
        p = _subdivide(p, seg_max, cmap)
        for _ in range(sweeps):
            for parity in (1, 2):
                idx = np.arange(parity, len(p) - 1, 2)
                if idx.size:
                    _pull(p, idx, cmap, steps=5)
        p = shortcut(p, cmap)
        if len(p) <= 2:
            break
    return p


def _subdivide(p: FloatArray, max_len: float, cmap: ClearanceMap) -> FloatArray:
    """Split segments longer than max_len; a segment whose pieces fail the check stays whole.

    (Validity is judged at samples, so pieces of a valid segment are sampled elsewhere and can,
    rarely, graze the inflation radius: such a segment is simply not split.)
    """
    seg = np.diff(p, axis=0)
    n = np.maximum(np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / max_len).astype(np.intp), 1)
    owner = np.repeat(np.arange(len(seg)), n)
    t = np.concatenate([np.arange(k) / k for k in n])
    pts = np.vstack([p[owner] + t[:, None] * seg[owner], p[-1:]])
    piece_ok = cmap.segments_valid(pts[:-1], pts[1:])
    bad = np.zeros(len(seg), dtype=bool)
    np.logical_or.at(bad, owner, ~piece_ok)
    keep = ~bad[owner] | (t == 0.0)  # a bad owner keeps only its original first vertex
    return np.vstack([pts[:-1][keep], p[-1:]])


def smooth_path(xy: npt.ArrayLike, cmap: ClearanceMap, tighten_rounds: int = 4) -> FloatArray:
    """Shortcut, then tighten: the standard post-processing of every planner's raw path."""
    p = shortcut(xy, cmap)
    if tighten_rounds > 0 and len(p) > 2:
        p = tighten(p, cmap, rounds=tighten_rounds)
    return p


def headings(
    xy: npt.ArrayLike,
    goal_yaw: float | None = None,
    start_yaw: float | None = None,
) -> FloatArray:
    """Heading per vertex: the tangent of the segment leaving it; the goal heading at the end.

    The robot is holonomic, so heading is planned apart from the path: the follower turns to
    the tangent while driving and to `goal_yaw` (if given and finite) on arrival.
    """
    p = np.asarray(xy, dtype=np.float64)
    n = len(p)
    if n == 0:
        return np.zeros(0)
    if n == 1:
        fallback = goal_yaw if goal_yaw is not None and math.isfinite(goal_yaw) else start_yaw
        return np.array([fallback if fallback is not None else 0.0])
    d = np.diff(p, axis=0)
    tangent = np.arctan2(d[:, 1], d[:, 0])
    yaw = np.concatenate((tangent, tangent[-1:]))
    if goal_yaw is not None and math.isfinite(goal_yaw):
        yaw[-1] = goal_yaw
    return yaw
