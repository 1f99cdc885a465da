"""Navigating on a known map from an unknown start pose (pure core, no transport).

The robot is not told where it starts: the localizer (global MCL) must find it on the map
before a path can be planned. `Navigator` holds the goal until then and drives a bounded,
collision-free look-around that gives the filter something to see:

1. **spin**: turn on the spot through `spin_angle` at `spin_rate`. Three 15° sonars and six
   short IRs see little at once; a turn sweeps them over everything within 4 m. A round
   chassis turning about its centre sweeps no new ground, so this touches nothing.
2. **wander**: wall following (`WallFollower`, right-hand rule, with its body scan): it
   keeps the chassis `clearance` from what the rangers see, stops short of anything in its
   way, and carries the robot past changing structure (corners, doorways, furniture), which
   is what tells look-alike places apart.

The goal is released (phase `navigating`: the planner and path follower take over, on the
map pose) once the localizer has reported itself converged without a break for
`settle_time` *and* `settle_distance` of travel. Convergence reached on the spot is not
enough: a dead end or a corner looks like its twins elsewhere, and a filter can lock onto
one of them before it has seen anything that tells them apart; moving on shows it, and the
filter (augmented MCL) then drops the wrong lock. Looking around ends after
`localize_timeout` without that, or at once when the localizer says it cannot converge on
this map (a symmetric one: it looks the same from several poses), with outcome
`not_localized`.

While navigating, the follower's outcome for the goal is the navigation's. If the localizer
loses convergence for `lost_time`, or its estimate jumps to another hypothesis (the path was
planned from the wrong place), the goal is withdrawn from the planner (the robot stops) and
the look-around resumes (wall following) until the convergence has settled again, then the
goal is released again: driving on a pose the localizer no longer vouches for would be
driving blind. A jump while looking around restarts the settling as a break does.

Whether the localizer has converged, and whether it can, are its own decisions
(`MonteCarloLocalizer.estimate`, `.ambiguous`, reported on its status); this module only
times them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.stack.behaviours.limits import STOP, Twist
from omnizen.stack.behaviours.wallfollow import WallFollower
from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.params import param

IDLE = "idle"
SPIN = "spin"  # localizing: turning on the spot
WANDER = "wander"  # localizing: following walls
NAVIGATING = "navigating"
DONE = "done"
LOCALIZING = (SPIN, WANDER)

NOT_LOCALIZED = "not_localized"
ABORTED = "aborted"


@dataclass(frozen=True)
class NavigateParams:
    """Tuning of the look-around and of the release of the goal (s, rad, rad/s)."""

    spin_rate: float = param(0.8, "rad/s, turn on the spot while looking around")
    spin_angle: float = param(2.0 * math.pi, "rad turned on the spot before following walls")
    settle_time: float = param(2.0, "s the localizer must stay converged before the goal is released")
    settle_distance: float = param(1.0, "m travelled while converged before the goal is released")
    localize_timeout: float = param(60.0, "s of looking around before giving up (not_localized)")
    lost_time: float = param(1.0, "s without convergence while navigating before looking around again")

    def __post_init__(self) -> None:
        for name in ("spin_rate", "localize_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"navigate: {name} = {value!r}: expected a positive number")
        for name in ("spin_angle", "settle_time", "settle_distance", "lost_time"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"navigate: {name} = {value!r}: expected a number >= 0")


class Navigator:
    """The goal's life: held while looking around, released once localized; see the module.

    Call `start(goal_id, t)` for a goal, `localized(converged, t)` on every report of the
    localizer, `step(pose, t)` at the control rate while `driving` (the look-around's body
    twist; `pose` in the odometry frame), and `follower(outcome)` for the path follower's
    outcome. `released()` (after a step) and `withdrawn()` (after a report) say, once each
    time, that the goal must now be handed to the planner, or taken back from it.
    """

    def __init__(self, params: NavigateParams, look: WallFollower) -> None:
        self.params = params
        self.look = look  # the wall follower of the look-around (its memory and limiter too)
        self.phase = IDLE
        self.outcome = ""
        self.reason = ""  # why it ended without the follower's outcome
        self.goal_id = 0
        self.started = math.nan  # data time the look-around began
        self.localized_at = math.nan  # data time the goal was last released
        self.relocalizations = 0  # times the goal was withdrawn to look around again
        self.travelled = 0.0  # m the look-around has driven (odometry), over all goals
        self._converged_since = math.nan  # start of the current unbroken convergence
        self._travel_then = 0.0  # `travelled` at that start
        self._lost_since = math.nan  # while navigating: start of the current loss
        self._jumps: int | None = None  # the localizer's jump count, as last reported
        self._turned = 0.0
        self._last_pose: FloatArray | None = None
        self._last_t: float | None = None
        self._release = self._withdraw = False

    # -- inputs -------------------------------------------------------------------------------

    def start(self, goal_id: int, t: float) -> None:
        """A new goal at data time `t`: look around until localized (a running one is dropped)."""
        self.goal_id = goal_id
        self.outcome = self.reason = ""
        self.started = t
        self.localized_at = math.nan
        self.relocalizations = 0
        self._release = self._withdraw = False
        self._lost_since = math.nan
        self._begin_spin()

    def stop(self) -> None:
        """Abandon the goal (a stop command)."""
        if self.phase in (*LOCALIZING, NAVIGATING):
            self.phase, self.outcome = DONE, ABORTED
        self._release = False

    def localized(self, converged: bool, t: float, ambiguous: bool = False, jumps: int = 0) -> None:
        """The localizer's report at time `t`: converged or not (any break restarts the wait);
        `ambiguous`: it cannot converge on this map (looking around will not help); `jumps`:
        its count of jumps to another hypothesis (a new one restarts the wait too)."""
        jumped = self._jumps is not None and jumps != self._jumps
        self._jumps = jumps
        if ambiguous and self.driving:
            self.phase, self.outcome = DONE, NOT_LOCALIZED
            self.reason = "the map looks the same from several poses: the start cannot be told"
        if not converged:
            self._converged_since = math.nan
        elif math.isnan(self._converged_since) or jumped:
            self._converged_since, self._travel_then = t, self.travelled
        if jumped and self.phase == NAVIGATING:
            self._relocalize(t)
        if self.phase != NAVIGATING or converged:
            self._lost_since = math.nan
        elif math.isnan(self._lost_since):
            self._lost_since = t
        if t - self._lost_since >= self.params.lost_time:  # (False while NaN)
            self._relocalize(t)

    def follower(self, outcome: str) -> None:
        """The path follower's outcome for this goal ("" while it runs)."""
        if self.phase == NAVIGATING and outcome:
            self.phase, self.outcome = DONE, outcome

    # -- control ------------------------------------------------------------------------------

    @property
    def driving(self) -> bool:
        """Whether the look-around commands the robot (else cmd/twist is the follower's)."""
        return self.phase in LOCALIZING

    def converged_for(self, t: float) -> float:
        """How long (s) the localizer has been converged without a break at time `t`."""
        return 0.0 if math.isnan(self._converged_since) else max(t - self._converged_since, 0.0)

    def travelled_converged(self) -> float:
        """How far (m) the look-around has driven since the current convergence began."""
        return 0.0 if math.isnan(self._converged_since) else self.travelled - self._travel_then

    def settled(self, t: float) -> bool:
        """Whether the convergence has lasted long enough, and over enough travel, to trust."""
        p = self.params
        return self.converged_for(t) >= p.settle_time and self.travelled_converged() >= p.settle_distance

    def step(self, pose: npt.ArrayLike, t: float) -> Twist:
        """The look-around's twist for the robot at `pose` (odometry frame) at data time `t`;
        a stop when the phase ends here (released, or timed out)."""
        if not self.driving:
            return STOP
        p = self.params
        pose = np.asarray(pose, dtype=np.float64)
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        if self._last_pose is not None:
            self.travelled += float(np.hypot(*(pose[:2] - self._last_pose[:2])))
            self._turned += abs(math.remainder(float(pose[2] - self._last_pose[2]), 2.0 * math.pi))
        self._last_pose, self._last_t = pose.copy(), t
        if self.settled(t):
            self.phase, self.localized_at, self._release = NAVIGATING, t, True
            return STOP
        if t - self.started > p.localize_timeout:
            self.phase, self.outcome = DONE, NOT_LOCALIZED
            self.reason = f"not localized after {p.localize_timeout:g} s"
            return STOP
        yaw = float(pose[2])
        if self.phase == SPIN:
            if self._turned < p.spin_angle:
                return self.look.limiter(Twist(0.0, 0.0, p.spin_rate), dt)
            self.phase = WANDER
            turning = self.look.limiter.last
            self.look.reset(travel=yaw)
            self.look.limiter.reset(turning)  # no stop between the turn and the walk
        return self.look.step(pose, t)

    def released(self) -> bool:
        """True once, at the step that released the goal to the planner."""
        out, self._release = self._release, False
        return out

    def withdrawn(self) -> bool:
        """True once, at the report that made the goal be taken back from the planner."""
        out, self._withdraw = self._withdraw, False
        return out

    # -- helpers ------------------------------------------------------------------------------

    def _begin_spin(self) -> None:
        self.phase = SPIN
        self._turned = 0.0
        self._last_pose = self._last_t = None
        self.look.reset()

    def _relocalize(self, t: float) -> None:
        """The localizer lost the robot while navigating: take the goal back, look again."""
        self.phase, self.started = WANDER, t
        self.relocalizations += 1
        self._withdraw, self._release = True, False
        self._lost_since = math.nan
        self._last_pose = self._last_t = None
        self.look.reset()
