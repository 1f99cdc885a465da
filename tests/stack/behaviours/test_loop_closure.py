"""The loop-closure test shared by Bug2 (unreachable goal) and the wall follower (laps)."""

from __future__ import annotations

import math

import numpy as np

from omnizen.stack.behaviours.loop_closure import LoopClosure


def walk(loop: LoopClosure, points: np.ndarray) -> int | None:
    """Index of the point at which the loop closes, or None."""
    for k in range(1, len(points)):
        d = points[k] - points[k - 1]
        if loop.update(points[k], math.atan2(d[1], d[0])):
            return k
    return None


def test_a_lap_round_a_square_closes_just_after_the_anchor() -> None:
    side = np.linspace(0.0, 2.0, 41)[1:]
    square = np.concatenate([
        np.c_[side, np.zeros_like(side)], np.c_[np.full_like(side, 2.0), side],
        np.c_[2.0 - side, np.full_like(side, 2.0)], np.c_[np.zeros_like(side), 2.0 - side],
    ])
    points = np.concatenate([[[0.0, 0.0]], square, square])
    loop = LoopClosure(anchor_after=0.5, return_radius=0.3, loop_angle=math.radians(45))
    loop.start(points[0])
    closed = walk(loop, points)
    assert closed is not None
    assert 8.0 + 0.2 < 0.05 * closed < 8.0 + 0.5 + 0.3  # one lap, back within 0.3 m of the anchor


def test_coming_back_out_of_a_dead_end_is_not_a_lap() -> None:
    out = np.c_[np.linspace(0.0, 3.0, 61), np.zeros(61)]
    back = np.c_[np.linspace(3.0, 0.0, 61), np.full(61, 0.1)]  # the other side of a thin wall
    loop = LoopClosure(anchor_after=0.5, return_radius=0.3, loop_angle=math.radians(45))
    loop.start(out[0])
    assert walk(loop, np.concatenate([out, back])) is None
