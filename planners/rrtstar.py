"""RRT* (OMPL 2.x, PyPI `ompl`) over the plane for the holonomic base.

The state space is RealVectorStateSpace(2) bounded by the map; heading is planned separately
(see smoothing.headings). Collision checking is one Python call per motion into the
vectorised ClearanceMap (samples ≤ half a cell apart), not OMPL's per-state discrete checker.
The search is anytime: it stops at the time budget, or as soon as the best cost drops below
a threshold (OMPL's optimization-objective cost threshold), e.g. within a few percent of a
known reference cost (the A* length) or of the straight-line lower bound.

Reproducible on demand: with `iterations` > 0 the search stops after that many RRT*
iterations (or at the cost threshold) whatever the wall time, and with a `seed` OMPL's
random numbers restart from that seed for the query. With both, the same map, query and
config give the same path bit for bit, in one process or in another, on an idle or a loaded
machine. With the time budget, how far the search gets depends on the machine's speed.
OMPL's seed is process-global: it seeds every RNG that OMPL creates afterwards (in this
process, from any thread), so seeded queries must not run concurrently with other OMPL use.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from omnizen.planners.clearance import ClearanceMap

FloatArray = npt.NDArray[np.float64]

ou.setLogLevel(ou.LOG_WARN)

# Iterations that give paths about as good as the 1 s time budget on the benchmark maps
# (benchmarks/bench_planning.py's mazes, random fields and worlds, through the planner facade):
# RRT* found its own path as often (25/29 maps), median length ratio 1.0000, median query time
# 0.73 s vs 0.92 s on an idle machine (docs/planning.md). The planner node's `iterations` when
# a seed is set; the library's default stays 0 (the time budget).
REPRODUCIBLE_ITERATIONS = 3000


@dataclass(frozen=True)
class RRTStarConfig:
    """Parameters of one RRT* query."""

    time_budget: float = 1.0  # s, wall time of the search itself (unused with iterations > 0)
    cost_tolerance: float = 0.02  # stop once cost <= (1 + tol) * reference cost
    max_extension: float = 0.6  # m, RRT* range (short steps get through corridors); 0: OMPL default
    goal_bias: float = 0.05
    rewire_factor: float = 1.1
    informed_sampling: bool = True  # sample the ellipse that can still improve the cost
    goal_tolerance: float = 1e-3  # m
    # Reproducibility (module docstring): > 0 stops after that many iterations, independent
    # of wall time (0: at time_budget); a seed restarts OMPL's random numbers for each query.
    iterations: int = 0
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.iterations < 0:
            raise ValueError(f"RRT* iterations must be >= 0, got {self.iterations}")
        if self.seed is not None and self.seed < 0:
            raise ValueError(f"RRT* seed must be >= 0 or None, got {self.seed}")


@dataclass
class RRTStarResult:
    """Raw RRT* output (before smoothing)."""

    path: FloatArray | None  # (N, 2) start..goal, None when no exact solution was found
    status: str
    cost: float  # path length (m), inf without a solution
    iterations: int
    elapsed: float  # s
    threshold: float  # the cost that would have stopped the search early


class _MotionValidator(ob.MotionValidator):  # type: ignore[misc]
    """OMPL motion validator backed by the vectorised distance field."""

    def __init__(self, si: ob.SpaceInformation, cmap: ClearanceMap) -> None:
        super().__init__(si)
        self._cmap = cmap

    def checkMotion(self, s1: ob.State, s2: ob.State) -> bool:  # noqa: N802 (OMPL's name)
        return self._cmap.motion_valid((s1[0], s1[1]), (s2[0], s2[1]))


def seed_ompl(seed: int) -> None:
    """Restart OMPL's process-global random numbers from `seed` (>= 0).

    Every OMPL RNG takes its seed from one generator when it is created (planners, samplers
    and nearest-neighbour structures create theirs), so this must run before the query's OMPL
    objects are built. OMPL complains when the generator is reseeded after use; for a
    per-query restart that is the point, so its message is silenced here.
    """
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(1 + seed % 0xFFFFFFFF)  # OMPL takes 32 bits and refuses 0
    finally:
        ou.setLogLevel(level)


def plan_rrtstar(
    cmap: ClearanceMap,
    start: npt.ArrayLike,
    goal: npt.ArrayLike,
    config: RRTStarConfig | None = None,
    reference_cost: float | None = None,
) -> RRTStarResult:
    """Run RRT* from start to goal (x, y) on the clearance map.

    The early-stop threshold is (1 + cost_tolerance) × reference_cost when a reference is
    given (e.g. the A* path length), else × the straight-line distance (a lower bound, so then
    the search normally uses the whole budget unless the straight line is free).
    With `iterations` > 0 that count, not the budget, ends the search; with a `seed`, OMPL's
    random numbers restart from it first (both: a reproducible path).
    """
    cfg = config or RRTStarConfig()
    s_xy = np.asarray(start, dtype=np.float64)[:2]
    g_xy = np.asarray(goal, dtype=np.float64)[:2]
    straight = float(np.hypot(*(g_xy - s_xy)))
    reference = (
        reference_cost if reference_cost is not None and math.isfinite(reference_cost) else straight
    )
    threshold = (1.0 + cfg.cost_tolerance) * max(reference, straight)
    t0 = time.perf_counter()
    if not cmap.is_valid_xy(s_xy):
        return RRTStarResult(None, "invalid start", math.inf, 0, 0.0, threshold)
    if not cmap.is_valid_xy(g_xy):
        return RRTStarResult(None, "invalid goal", math.inf, 0, 0.0, threshold)
    if cmap.motion_valid(s_xy, g_xy):  # the lower bound is attainable: nothing to search
        return RRTStarResult(np.vstack([s_xy, g_xy]), "straight line", straight, 0, 0.0, threshold)

    if cfg.seed is not None:
        seed_ompl(cfg.seed)  # before any OMPL object of this query exists
    space = ob.RealVectorStateSpace(2)
    xmin, ymin, xmax, ymax = cmap.bounds
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, xmin)
    bounds.setHigh(0, xmax)
    bounds.setLow(1, ymin)
    bounds.setHigh(1, ymax)
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(lambda s: bool(cmap.is_valid(s[0], s[1])))
    validator = _MotionValidator(si, cmap)
    si.setMotionValidator(validator)
    si.setup()

    s_state = space.allocState()
    s_state[0], s_state[1] = float(s_xy[0]), float(s_xy[1])
    g_state = space.allocState()
    g_state[0], g_state[1] = float(g_xy[0]), float(g_xy[1])
    pdef = ob.ProblemDefinition(si)
    pdef.setStartAndGoalStates(s_state, g_state, cfg.goal_tolerance)
    objective = ob.PathLengthOptimizationObjective(si)
    objective.setCostThreshold(ob.Cost(threshold))
    pdef.setOptimizationObjective(objective)

    planner = og.RRTstar(si)
    if cfg.max_extension > 0:
        planner.setRange(cfg.max_extension)
    planner.setGoalBias(cfg.goal_bias)
    planner.setRewireFactor(cfg.rewire_factor)
    planner.setInformedSampling(cfg.informed_sampling)
    planner.setProblemDefinition(pdef)
    planner.setup()
    if cfg.iterations > 0:
        # OMPL's RRT* tests the condition once per iteration, before counting it.
        limit = cfg.iterations
        status = planner.solve(
            ob.PlannerTerminationCondition(lambda: planner.numIterations() >= limit)
        )
    else:
        status = planner.solve(max(cfg.time_budget - (time.perf_counter() - t0), 1e-3))
    elapsed = time.perf_counter() - t0
    iterations = int(planner.numIterations())
    if not pdef.hasExactSolution():
        return RRTStarResult(None, status.asString(), math.inf, iterations, elapsed, threshold)
    sol = pdef.getSolutionPath()
    pts = np.array([[sol.getState(i)[0], sol.getState(i)[1]] for i in range(sol.getStateCount())])
    if np.hypot(*(pts[-1] - g_xy)) > 1e-9 and cmap.motion_valid(pts[-1], g_xy):
        pts = np.vstack([pts, g_xy])
    cost = float(np.hypot(*np.diff(pts, axis=0).T).sum())
    return RRTStarResult(pts, status.asString(), cost, iterations, elapsed, threshold)
