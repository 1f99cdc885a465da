"""Has a walk along a boundary come back round to where it began?

Bug2 uses it to tell that a boundary encloses the goal (unreachable); the wall follower to
count laps. The walk is anchored `anchor_after` metres after its start (the start itself may
lie off the followed path: Bug2's hit point is hit_gap out from the wall). The loop closes
when the walk, having gone more than twice `return_radius` away from the anchor, comes back
within `return_radius` of it going the same way (within `loop_angle`): on the way back out of
a dead-end corridor, or across a corner, it passes close by in another direction.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray, wrap_angle

ANCHOR_AFTER = 0.5  # m walked from the start to the point where the loop is closed
RETURN_RADIUS = 0.3  # m: back this close to the anchor means a closed loop...
LOOP_ANGLE = math.radians(45.0)  # rad: ...when passing it within this of the first way


class LoopClosure:
    """Tracks one walk: `update(xy, travel)` each step; True once the loop has closed."""

    def __init__(
        self, anchor_after: float = ANCHOR_AFTER, return_radius: float = RETURN_RADIUS,
        loop_angle: float = LOOP_ANGLE,
    ) -> None:
        self.anchor_after, self.return_radius, self.loop_angle = anchor_after, return_radius, loop_angle
        self.start(np.zeros(2))

    def start(self, xy: npt.ArrayLike) -> None:
        """Begin a new walk at `xy`."""
        self.walked = 0.0  # m along the walk
        self.left_anchor = False  # been more than 2 return_radius away from the anchor
        self.anchor: tuple[FloatArray, float] | None = None  # (point, direction of travel)
        self._last = np.asarray(xy, dtype=np.float64)[:2].copy()

    def update(self, xy: npt.ArrayLike, travel: float | None) -> bool:
        """Advance the walk to `xy`, moving in direction `travel` (rad, None if unknown)."""
        xy = np.asarray(xy, dtype=np.float64)[:2]
        self.walked += float(np.hypot(*(xy - self._last)))
        self._last = xy.copy()
        if self.anchor is None:
            if self.walked >= self.anchor_after and travel is not None:
                self.anchor = (xy.copy(), travel)
            return False
        from_anchor = float(np.hypot(*(xy - self.anchor[0])))
        if from_anchor > 2.0 * self.return_radius:
            self.left_anchor = True
            return False
        return self.left_anchor and from_anchor < self.return_radius and self._same_way(travel)

    def _same_way(self, travel: float | None) -> bool:
        if travel is None or self.anchor is None:
            return True
        return abs(wrap_angle(travel - self.anchor[1])) < self.loop_angle


LapEvent = Literal["lap", "wall lost"] | None
LAP: LapEvent = "lap"
WALL_LOST: LapEvent = "wall lost"


class LapCounter:
    """Counts a wall follower's laps round the boundary it follows.

    The walk starts at the first contact with a wall (state "follow") and a lap is a closed
    loop of it (`LoopClosure`). Losing the wall (state "lost" or "seek") ends the walk: the
    follower then drives an arc, and a full arc comes back onto itself the same way without
    having gone round anything. The next contact starts a new walk. While "blind" the robot
    stands still and the walk just waits.
    """

    def __init__(self, loop: LoopClosure | None = None) -> None:
        self.loop = loop or LoopClosure()
        self.laps = 0
        self.walking = False  # a walk has started at a wall contact and is still in contact
        self.restarts = 0  # walks ended because the wall was lost
        self.last_walk = 0.0  # m walked by the lap or walk that ended last

    def reset(self) -> None:
        """Forget the laps and the walk."""
        self.laps, self.walking, self.restarts, self.last_walk = 0, False, 0, 0.0

    def update(self, xy: npt.ArrayLike, state: str, travel: float | None) -> LapEvent:
        """Advance with the follower at `xy` in `state`, travelling along `travel` (rad).

        Returns LAP when this step completed a lap, WALL_LOST when it ended a walk (the
        length of either is then `last_walk`), else None."""
        if state in ("lost", "seek"):
            if not self.walking:
                return None
            self.walking = False
            self.restarts += 1
            self.last_walk = self.loop.walked
            return WALL_LOST
        if state != "follow":
            return None
        if not self.walking:
            self.loop.start(xy)
            self.walking = True
            return None
        if not self.loop.update(xy, travel):
            return None
        self.laps += 1
        self.last_walk = self.loop.walked
        self.loop.start(xy)
        return LAP
