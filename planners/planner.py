"""The planner facade: one `Planner` that plans with RRT* or A* on the inflated map.

`Planner.set_map(grid)` builds the clearance field once per map; `plan(start, goal)` returns a
`PlanResult` with poses (x, y, yaw): the geometric path from the chosen algorithm, smoothed
against the distance field, with headings from the path tangent (the goal heading at the end).

A* always runs first when it is the algorithm, the fallback, or the RRT* reference: it is
complete on the grid, so "no path" from A* means the goal is unreachable at this inflation
and RRT* is not tried. RRT* then searches with an early stop at (1 + tol) × the A* length, for
at most what is left of `time_budget` after A* and a smoothing reserve (or for a fixed number
of iterations: `RRTStarConfig.iterations`, `seed`, for reproducible paths), and A* answers if
RRT* finds nothing in that time. Both raw paths are smoothed the same way; with `keep_shorter`, the
shorter one is returned (`details` records RRT*'s own smoothed length either way).

With a preferred margin (`InflationConfig.preferred_margin` above the safety margin) a query
is first planned on the map inflated by that larger margin, so that paths keep their distance
from obstacles where the map leaves room: a path that grazes the safety margin leaves no room
for a map a cell off or a tracking error of a few cm. When that finds no path, or only one more
than `detour_limit` × the length of A* at the safety margin (a long way round a gap the robot
fits through), the query is planned again at the safety margin. `details["margin"]` says which.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from omnizen.planners.astar import astar_grid, compress_collinear
from omnizen.planners.clearance import ClearanceMap, InflationConfig
from omnizen.planners.rrtstar import RRTStarConfig, plan_rrtstar
from omnizen.planners.smoothing import headings, path_length, smooth_path
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.runtime.params import param

FloatArray = npt.NDArray[np.float64]

ALGORITHMS = ("rrtstar", "astar")


@dataclass(frozen=True)
class PlannerConfig:
    algorithm: str = param("rrtstar", f"one of {ALGORITHMS}")
    # Not with rrtstar.iterations > 0: then RRT* runs that many iterations whatever the time
    # (and with rrtstar.seed the query is reproducible: nothing else in a query reads the
    # clock, smoothing included).
    time_budget: float = param(1.0, "s per planning query: RRT* gets what A* and smoothing leave")
    smoothing_reserve: float = 0.2  # s kept back from RRT* for smoothing
    inflation: InflationConfig = field(default_factory=InflationConfig)
    rrtstar: RRTStarConfig = field(default_factory=RRTStarConfig)
    fallback_to_astar: bool = True
    astar_reference: bool = True  # run A* first and stop RRT* near its cost
    keep_shorter: bool = True  # with both paths at hand, return the shorter after smoothing
    smooth: bool = True
    tighten_rounds: int = 4
    start_snap: float = 0.3  # m: a start inside the inflation zone moves to free space this near
    goal_snap: float = 0.2  # m: likewise for the goal
    detour_limit: float = 1.2  # a path at the preferred margin may be this much longer, no more

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"planner algorithm {self.algorithm!r}: expected one of {ALGORITHMS}")


@dataclass
class PlanResult:
    ok: bool
    poses: FloatArray  # (N, 3) x, y, yaw; empty when not ok
    algorithm: str  # what produced it: rrtstar | astar | astar (fallback) | astar (shorter) | ""
    message: str  # "" when ok, else why not (starts with "no path" when unreachable)
    length: float = math.inf  # m, of the returned path
    raw_length: float = math.inf  # m, before smoothing
    astar_length: float = math.inf  # m, raw A* length when A* ran
    elapsed: float = 0.0  # s, whole query
    details: dict[str, float | str] = field(default_factory=dict)

    @property
    def xy(self) -> FloatArray:
        return self.poses[:, :2]


def _fail(message: str, t0: float, **details: float | str) -> PlanResult:
    return PlanResult(
        False,
        np.zeros((0, 3)),
        "",
        message,
        elapsed=time.perf_counter() - t0,
        details=dict(details),
    )


class Planner:
    """Plans collision-free paths for the robot's centre on the current map."""

    def __init__(self, config: PlannerConfig | None = None) -> None:
        self.config = config or PlannerConfig()
        self.cmap: ClearanceMap | None = None  # inflated by the safety margin
        self.preferred_cmap: ClearanceMap | None = None  # by the preferred margin, when on

    def set_map(self, grid: GridMap) -> ClearanceMap:
        self.cmap = ClearanceMap(grid, self.config.inflation)
        radius = self.config.inflation.preferred_radius
        self.preferred_cmap = self.cmap.with_inflation(radius) if radius is not None else None
        return self.cmap

    def _endpoint(self, cmap: ClearanceMap, xy: FloatArray, snap: float) -> FloatArray | None:
        if cmap.on_traversable_cell(xy):
            return xy
        # A valid point whose cell centre is a little too close to an obstacle: one of the four
        # centres around it is traversable (the field is bilinear), so snap there even with
        # snapping off. Otherwise snap only as far as allowed.
        reach = max(snap, 1.5 * cmap.resolution) if cmap.is_valid_xy(xy) else snap
        return cmap.nearest_traversable(xy, reach) if reach > 0 else None

    def astar(self, start: FloatArray, goal: FloatArray, cmap: ClearanceMap | None = None) -> FloatArray | None:
        """Raw A* polyline (turn cells only) between two valid points, endpoints exact, on
        `cmap` (default: the map at the safety margin)."""
        cmap = cmap or self.cmap
        assert cmap is not None
        grid = cmap.grid
        s_rc = tuple(int(v) for v in grid.world_to_cell(start[0], start[1]))
        g_rc = tuple(int(v) for v in grid.world_to_cell(goal[0], goal[1]))
        cells = astar_grid(cmap.traversable, (s_rc[0], s_rc[1]), (g_rc[0], g_rc[1]))
        if cells is None:
            return None
        turns = compress_collinear(cells)
        cx, cy = grid.cell_to_world(turns[:, 0], turns[:, 1])
        pts = np.column_stack([cx, cy])
        # Replace the first/last cell centres by the exact endpoints when that stays valid.
        pts[0], pts[-1] = start, goal
        if not cmap.path_valid(pts):
            full = np.column_stack(
                grid.cell_to_world(np.asarray(cells)[:, 0], np.asarray(cells)[:, 1])
            )
            pts = np.vstack([start, full, goal])
        return pts

    def plan(
        self,
        start: npt.ArrayLike,
        goal: npt.ArrayLike,
        algorithm: str | None = None,
    ) -> PlanResult:
        """Plan from start (x, y[, yaw]) to goal (x, y[, yaw]; yaw NaN or absent: any heading)."""
        t0 = time.perf_counter()
        algo = algorithm or self.config.algorithm
        if algo not in ALGORITHMS:
            raise ValueError(f"planner algorithm {algo!r}: expected one of {ALGORITHMS}")
        if self.cmap is None:
            return _fail("no map", t0)
        s_in = np.asarray(start, dtype=np.float64)
        g_in = np.asarray(goal, dtype=np.float64)
        if self.preferred_cmap is not None:
            # A* at the safety margin first: if even that finds no path, neither does the
            # roomier map; else its length (a raw grid path, no shorter than a smoothed one)
            # bounds the detour. Planning at the safety margin after all reuses that search.
            tight = self._snapped_astar(self.cmap, s_in, g_in)
            if tight is None:
                result = self._plan_on(self.cmap, s_in, g_in, algo, t0)  # says why not
            else:
                roomy = self._plan_on(self.preferred_cmap, s_in, g_in, algo, t0)
                if roomy.ok and roomy.length <= self.config.detour_limit * path_length(tight[0]):
                    roomy.details["margin"] = self.config.inflation.preferred_margin
                    return roomy
                result = self._plan_on(self.cmap, s_in, g_in, algo, t0, tight)
        else:
            result = self._plan_on(self.cmap, s_in, g_in, algo, t0)
        result.details["margin"] = self.config.inflation.safety_margin
        return result

    def _snapped_astar(
        self, cmap: ClearanceMap, s_in: FloatArray, g_in: FloatArray
    ) -> tuple[FloatArray, float] | None:
        """The raw A* path on `cmap` between the endpoints snapped as `_plan_on` snaps them,
        and the search time (s); None: no path."""
        start = self._endpoint(cmap, s_in[:2], self.config.start_snap)
        goal = self._endpoint(cmap, g_in[:2], self.config.goal_snap)
        if start is None or goal is None:
            return None
        ta = time.perf_counter()
        path = self.astar(start, goal, cmap)
        return None if path is None else (path, time.perf_counter() - ta)

    def _plan_on(
        self, cmap: ClearanceMap, s_in: FloatArray, g_in: FloatArray, algo: str, t0: float,
        known_astar: tuple[FloatArray, float] | None = None,
    ) -> PlanResult:
        """One query on one inflation of the map, within what is left of the time budget;
        `known_astar` is this query's A* search on `cmap` when it has already run."""
        cfg = self.config
        goal_yaw = float(g_in[2]) if len(g_in) > 2 and math.isfinite(g_in[2]) else None
        start_yaw = float(s_in[2]) if len(s_in) > 2 else None
        s_xy = self._endpoint(cmap, s_in[:2], cfg.start_snap)
        if s_xy is None:
            return _fail("no path: start is in collision", t0)
        g_xy = self._endpoint(cmap, g_in[:2], cfg.goal_snap)
        if g_xy is None:
            return _fail("no path: goal is in collision or off the map", t0)

        raw: FloatArray | None = None
        used = ""
        details: dict[str, float | str] = {}
        astar_path: FloatArray | None = None
        astar_len = math.inf
        if algo == "astar" or cfg.astar_reference:
            if known_astar is not None:
                astar_path, details["astar_time"] = known_astar
            else:
                ta = time.perf_counter()
                astar_path = self.astar(s_xy, g_xy, cmap)
                details["astar_time"] = time.perf_counter() - ta
            if astar_path is None:
                return _fail("no path: goal unreachable", t0, **details)
            astar_len = path_length(astar_path)
        if algo == "rrtstar":
            rrt_cfg = cfg.rrtstar
            if rrt_cfg.iterations == 0:  # a wall-time search: what the query's budget leaves
                left = cfg.time_budget - (time.perf_counter() - t0) - cfg.smoothing_reserve
                rrt_cfg = replace(rrt_cfg, time_budget=max(min(rrt_cfg.time_budget, left), 0.05))
            res = plan_rrtstar(
                cmap,
                s_xy,
                g_xy,
                rrt_cfg,
                reference_cost=astar_len if cfg.astar_reference else None,
            )
            details.update(
                rrt_status=res.status, rrt_time=res.elapsed, rrt_iterations=float(res.iterations)
            )
            if res.path is not None:
                raw, used = res.path, "rrtstar"
            elif cfg.fallback_to_astar:
                if astar_path is None:
                    astar_path = self.astar(s_xy, g_xy, cmap)
                    astar_len = path_length(astar_path) if astar_path is not None else math.inf
                raw, used = astar_path, "astar (fallback)"
        else:
            raw, used = astar_path, "astar"
        if raw is None:
            return _fail("no path: planner found none", t0, **details)

        raw_len = path_length(raw)
        xy = smooth_path(raw, cmap, cfg.tighten_rounds) if cfg.smooth else raw
        if used == "rrtstar" and astar_path is not None and cfg.keep_shorter:
            # RRT* may settle in a longer corridor than A* (a different way round an obstacle)
            # when its time runs out: keep whichever smoothed path is shorter.
            details["rrt_length"] = path_length(xy)
            alt = (
                smooth_path(astar_path, cmap, cfg.tighten_rounds) if cfg.smooth else astar_path
            )
            details["astar_smoothed_length"] = path_length(alt)
            if path_length(alt) < path_length(xy):
                xy, raw, used = alt, astar_path, "astar (shorter)"
                raw_len = path_length(raw)
        # Snapped endpoints: the path starts where the robot is, and ends at the requested goal
        # when the robot physically fits there (inside the safety margin, not in an obstacle).
        if not np.array_equal(s_xy, s_in[:2]):
            xy = np.vstack([s_in[:2], xy])
        if not np.array_equal(g_xy, g_in[:2]) and self._fits(xy[-1], g_in[:2]):
            xy = np.vstack([xy, g_in[:2]])
        yaw = headings(xy, goal_yaw, start_yaw)
        return PlanResult(
            True,
            np.column_stack([xy, yaw]),
            used,
            "",
            length=path_length(xy),
            raw_length=raw_len,
            astar_length=astar_len,
            elapsed=time.perf_counter() - t0,
            details=details,
        )

    def _fits(self, a: npt.ArrayLike, b: npt.ArrayLike) -> bool:
        """The robot's footprint (no safety margin) stays clear along a → b."""
        assert self.cmap is not None
        return bool(self.cmap.segments_min_clearance(a, b)[0] >= self.config.inflation.robot_radius)

    def path_blocked(
        self, poses: npt.ArrayLike, from_index: int = 0, margin: float | None = None
    ) -> bool:
        """Whether a planned path (from vertex `from_index` on) has lost its room on the
        current map: the re-plan trigger. `margin` is the clearance it was planned with
        (`details["margin"]`; default the safety margin).

        A path planned at the safety margin is blocked only once it runs the robot's footprint
        into an obstacle, so that one grazing the margin does not thrash re-planning. A path
        planned with the preferred margin is blocked once the new map has taken more than the
        safety margin's worth of that room: there was room for it, and a sonar map often
        places a thin wall's end a cell or two short until the robot is close.
        """
        if self.cmap is None:
            return False
        p = np.asarray(poses, dtype=np.float64)[from_index:, :2]
        if len(p) < 2:
            return False
        inflation = self.config.inflation
        room = max((inflation.safety_margin if margin is None else margin) - inflation.safety_margin, 0.0)
        clear = self.cmap.segments_min_clearance(p[:-1], p[1:])
        return bool((clear < inflation.robot_radius + room).any())
