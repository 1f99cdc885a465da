"""Planar geometry: angle wrapping, rotations and SE(2) poses (x, y, yaw).

Every function is vectorised: a pose or twist is an array whose last axis has length 3
(x, y, yaw) and leading axes broadcast, so one call handles one pose or a batch of N.
Angles are wrapped to (-π, π]. Poses compose in the usual way: `compose(a, b)` is pose `b`,
expressed in frame `a`, carried into the frame `a` is expressed in.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

TWO_PI = 2.0 * np.pi


@overload
def wrap_angle(a: float) -> float: ...


@overload
def wrap_angle(a: npt.ArrayLike) -> FloatArray: ...


def wrap_angle(a: npt.ArrayLike) -> float | FloatArray:
    """Wrap angles (rad) to (-π, π]. A scalar in gives a float out; an array keeps its shape."""
    if isinstance(a, float | int):
        # One angle: Python's float % is np.mod's formula (fmod, then the divisor's sign), so
        # this gives the array branch's exact result, without numpy's per-call overhead.
        w = math.pi - (math.pi - a) % TWO_PI
        return w + TWO_PI if w <= -math.pi else w
    arr = np.asarray(a, dtype=np.float64)
    out = np.pi - np.mod(np.pi - arr, TWO_PI)
    # np.mod can round up to exactly 2π for tiny negative arguments, which lands on -π.
    out = np.where(out <= -np.pi, out + TWO_PI, out)
    return float(out) if out.ndim == 0 else out


def rot2(theta: npt.ArrayLike) -> FloatArray:
    """Counter-clockwise 2×2 rotation matrix; theta of shape (...) gives shape (..., 2, 2)."""
    t = np.asarray(theta, dtype=np.float64)
    c, s = np.cos(t), np.sin(t)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def rotate_xy(v: npt.ArrayLike, theta: npt.ArrayLike) -> FloatArray:
    """Rotate the (x, y) part of (..., 3) vectors by theta (CCW); the third component is kept.

    With a twist or pose increment, `rotate_xy(v_body, yaw)` expresses it in the world frame
    and `rotate_xy(v_world, -yaw)` in the body frame.
    """
    v = np.asarray(v, dtype=np.float64)
    t = np.asarray(theta, dtype=np.float64)
    c, s = np.cos(t), np.sin(t)
    x, y = v[..., 0], v[..., 1]
    z = np.broadcast_to(v[..., 2], np.broadcast_shapes(x.shape, t.shape))
    return np.stack([c * x - s * y, s * x + c * y, z], axis=-1)


def compose(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """a ⊕ b: the pose b (given in frame a) expressed in a's parent frame. Yaw is wrapped."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    moved = rotate_xy(b, a[..., 2])
    return np.stack(
        [a[..., 0] + moved[..., 0], a[..., 1] + moved[..., 1], wrap_angle(a[..., 2] + b[..., 2])],
        axis=-1,
    )


def inverse_pose(p: npt.ArrayLike) -> FloatArray:
    """p⁻¹, so that compose(p, inverse_pose(p)) is the identity (0, 0, 0)."""
    p = np.asarray(p, dtype=np.float64)
    back = rotate_xy(-p, -p[..., 2])
    return np.stack([back[..., 0], back[..., 1], wrap_angle(-p[..., 2])], axis=-1)


def relative(a: npt.ArrayLike, b: npt.ArrayLike) -> FloatArray:
    """a⁻¹ ⊕ b: pose b expressed in the frame of pose a (both given in the same frame)."""
    return compose(inverse_pose(a), b)


def _exp_coefficients(w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """A = sin(w)/w and B = (1 - cos w)/w, in forms that stay accurate as w → 0.

    np.sinc evaluates sin(y)/y without cancellation, and 1 - cos w = 2 sin²(w/2) avoids the
    catastrophic subtraction, so no small-angle branch is needed here.
    """
    a = np.sinc(w / np.pi)
    b = np.sin(0.5 * w) * np.sinc(w / TWO_PI)
    return a, b


_SERIES_BELOW = 1e-2  # |w| below which the derivative coefficients use their Taylor series


def _exp_coefficient_derivatives(w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """dA/dw and dB/dw; their closed forms cancel badly near 0, so a series is used there."""
    a, b = _exp_coefficients(w)
    small = np.abs(w) < _SERIES_BELOW
    safe = np.where(small, 1.0, w)
    w2 = w * w
    da = np.where(small, -w / 3.0 + w * w2 / 30.0, (np.cos(w) - a) / safe)
    db = np.where(small, 0.5 - w2 / 8.0 + w2 * w2 / 144.0, (np.sin(w) - b) / safe)
    return da, db


def se2_exp(d: npt.ArrayLike) -> FloatArray:
    """Pose reached from the origin by moving with a constant body twist for unit time.

    `d` = (dx, dy, dθ) is the twist times the duration (body frame). The path is a circular
    arc (a straight line when dθ = 0); the result is that arc's end pose, not an Euler step.
    """
    d = np.asarray(d, dtype=np.float64)
    w = d[..., 2]
    a, b = _exp_coefficients(w)
    dx, dy = d[..., 0], d[..., 1]
    return np.stack([a * dx - b * dy, b * dx + a * dy, wrap_angle(w)], axis=-1)


def se2_exp_jacobian(d: npt.ArrayLike) -> FloatArray:
    """∂ se2_exp(d) / ∂d, shape (..., 3, 3)."""
    d = np.asarray(d, dtype=np.float64)
    w, dx, dy = d[..., 2], d[..., 0], d[..., 1]
    a, b = _exp_coefficients(w)
    da, db = _exp_coefficient_derivatives(w)
    zero, one = np.zeros_like(w), np.ones_like(w)
    rows = [
        np.stack([a, -b, da * dx - db * dy], axis=-1),
        np.stack([b, a, db * dx + da * dy], axis=-1),
        np.stack([zero, zero, one], axis=-1),
    ]
    return np.stack(rows, axis=-2)


def se2_log(p: npt.ArrayLike) -> FloatArray:
    """The inverse of se2_exp: the (dx, dy, dθ) whose constant-twist arc ends at pose `p`.

    dθ is taken in (−π, π], so the arc is the one turning less than half a revolution.
    """
    p = np.asarray(p, dtype=np.float64)
    w = wrap_angle(p[..., 2])
    a, b = _exp_coefficients(w)
    det = a * a + b * b  # the [[a, -b], [b, a]] block's determinant; > 0 for |w| < 2π
    x, y = p[..., 0], p[..., 1]
    return np.stack([(a * x + b * y) / det, (-b * x + a * y) / det, w], axis=-1)


# -- one pose in plain floats ---------------------------------------------------------------
# The odometry and the EKF integrate one small step per encoder reading. On 3-element arrays
# numpy's per-call overhead (about a microsecond per operation) dwarfs the arithmetic, so
# their per-step maths has these float forms; they compute what the array functions above do.


def _exp_ab(w: float) -> tuple[float, float]:
    """A, B of `_exp_coefficients` for one angle."""
    if w == 0.0:
        return 1.0, 0.0
    half = 0.5 * w
    sh = math.sin(half)
    return math.sin(w) / w, sh * (sh / half)  # (1 - cos w) / w without the cancellation


def se2_exp_one(dx: float, dy: float, dw: float) -> tuple[float, float, float]:
    """`se2_exp` of one displacement, as floats."""
    a, b = _exp_ab(dw)
    return a * dx - b * dy, b * dx + a * dy, wrap_angle(dw)


def exp_coefficients(w: float) -> tuple[float, float, float, float]:
    """A, B of `_exp_coefficients` and their derivatives dA/dw, dB/dw, for one angle."""
    a, b = _exp_ab(w)
    if abs(w) < _SERIES_BELOW:
        w2 = w * w
        return a, b, -w / 3.0 + w * w2 / 30.0, 0.5 - w2 / 8.0 + w2 * w2 / 144.0
    return a, b, (math.cos(w) - a) / w, (math.sin(w) - b) / w


def arc_step(
    yaw: float, dx: float, dy: float, dw: float
) -> tuple[tuple[float, float, float], FloatArray, FloatArray]:
    """One constant-twist step d = (dx, dy, dw) from a pose with heading `yaw`.

    Returns `se2_exp(d)` as floats, and the Jacobians of pose ⊕ se2_exp(d) with respect to the
    pose (F) and to d (G), both 3×3.
    """
    a, b, da, db = exp_coefficients(dw)
    sx, sy = a * dx - b * dy, b * dx + a * dy
    c, s = math.cos(yaw), math.sin(yaw)
    F = np.array([[1.0, 0.0, -s * sx - c * sy], [0.0, 1.0, c * sx - s * sy], [0.0, 0.0, 1.0]])
    # G = R(yaw) · se2_exp_jacobian(d); its first two rows rotate (A, -B, ∂/∂w) by yaw.
    jx, jy = da * dx - db * dy, db * dx + da * dy
    G = np.array(
        [
            [c * a - s * b, -c * b - s * a, c * jx - s * jy],
            [s * a + c * b, -s * b + c * a, s * jx + c * jy],
            [0.0, 0.0, 1.0],
        ]
    )
    return (sx, sy, wrap_angle(dw)), F, G


def compose_one(
    pose: tuple[float, float, float], step: tuple[float, float, float]
) -> tuple[float, float, float]:
    """`compose` for one pose and one step, as floats."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * step[0] - s * step[1], y + s * step[0] + c * step[1], wrap_angle(yaw + step[2])
