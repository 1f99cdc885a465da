"""Frontier exploration core: where to drive next to map more, and when exploring is done.

A frontier cell is a known-free cell with an unknown 4-neighbour. Frontier cells are grouped
into 8-connected clusters (small clusters are noise and dropped). The robot cannot stand on a
frontier (it is within the inflation radius of unknown space), so a cluster's *target* is the
reachable traversable known-free cell within `reach_radius` of the cluster whose distance to
it is nearest `view_distance` (the cheapest of those from the robot), preferring cells that
keep the inflation's preferred margin from obstacles. One Dijkstra search costs every target at once; it runs through
unknown space exactly when the inflation config lets the planner do so (`unknown_is_free`).
The chosen frontier minimises cost − gain_weight × frontier length. Exploration is done when
no cluster has a reachable target. Targets the robot reached without clearing their frontier
(unobservable pockets, or targets the planner could not reach) can be blacklisted: their
cells are ignored from then on, while new frontier cells nearby still count.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from omnizen.planners.clearance import ClearanceMap, InflationConfig, despeckle, wide_unknown
from omnizen.planners.gridgraph import cost_to_come
from omnizen.stack.core.gridmap import FREE_THRESHOLD, OCCUPIED_THRESHOLD, GridMap
from omnizen.stack.runtime.params import param

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_FOUR = ndimage.generate_binary_structure(2, 1)
_EIGHT = ndimage.generate_binary_structure(2, 2)


@dataclass(frozen=True)
class FrontierConfig:
    min_cluster_size: int = param(6, "cells in the smallest frontier kept")
    reach_radius: float = 0.6  # m, how near a cluster its target must be
    view_distance: float = 0.35  # m from the cluster preferred for its target
    gain_weight: float = param(0.0, "m of path traded per m of frontier length (0: nearest first)")
    blacklist_radius: float = (
        0.15  # m: frontier cells this near a failed cluster's cells are ignored
    )
    start_snap: float = 0.4  # m, the robot may stand inside the inflation margin
    min_unknown_width: int = 3  # cells; narrower unknown speckle is not a frontier
    # m: with a value, a best target this near the robot is given up automatically (nothing
    # more to see from here); None leaves arrival to the caller (who may look around first)
    arrived_tolerance: float | None = None
    inflation: InflationConfig = field(default_factory=InflationConfig)
    occupied_threshold: int = OCCUPIED_THRESHOLD
    free_threshold: int = FREE_THRESHOLD


@dataclass
class Frontier:
    """One frontier cluster and the place to drive to for it."""

    size: int  # cells
    centroid: tuple[float, float]
    target: tuple[float, float]
    cost: float  # m of path from the robot to the target
    score: float
    cells_xy: FloatArray = field(
        repr=False, default_factory=lambda: np.zeros((0, 2))
    )  # its cells' centres


@dataclass
class ExplorationStep:
    done: bool
    frontiers: list[Frontier]  # reachable ones, best first
    unreachable: int  # clusters without a reachable target

    @property
    def best(self) -> Frontier | None:
        return self.frontiers[0] if self.frontiers else None


def frontier_mask(
    grid: GridMap,
    occupied: int = OCCUPIED_THRESHOLD,
    free: int = FREE_THRESHOLD,
    min_unknown_width: int = 1,
) -> BoolArray:
    """Known-free cells with at least one unknown 4-neighbour.

    With min_unknown_width > 1, unknown patches narrower than that many cells (the speckle
    left between diverging rays or sonar arcs) are ignored: there is nothing to explore there.
    """
    unknown = wide_unknown(grid, occupied, free, min_unknown_width)
    return grid.free_mask(free) & ndimage.binary_dilation(unknown, structure=_FOUR)


class FrontierExplorer:
    """Chooses exploration targets on successive maps."""

    def __init__(self, config: FrontierConfig | None = None) -> None:
        self.config = config or FrontierConfig()
        self.blacklist = np.zeros((0, 2))

    def mark_failed(self, frontier: Frontier, near: float | None = None) -> None:
        """Ignore this frontier's cells from now on (its target was reached or unreachable).

        With `near`, only its cells within that distance (m) of the target: the part the robot
        could have seen from there, while the rest of a long frontier stays worth visiting.
        """
        cells = frontier.cells_xy
        if near is not None:
            d = np.hypot(cells[:, 0] - frontier.target[0], cells[:, 1] - frontier.target[1])
            cells = cells[d <= near]
        self.blacklist = np.vstack([self.blacklist, cells])

    def _blacklisted(self, grid: GridMap) -> BoolArray:
        mask = np.zeros(grid.data.shape, dtype=bool)
        if len(self.blacklist):
            r, c = grid.world_to_cell(self.blacklist[:, 0], self.blacklist[:, 1])
            inside = grid.in_bounds(r, c)
            mask[r[inside], c[inside]] = True
            grow = int(round(self.config.blacklist_radius / grid.resolution))
            if grow > 0:
                mask = ndimage.binary_dilation(mask, structure=_EIGHT, iterations=grow)
        return mask

    def step(self, grid: GridMap, robot_xy: npt.ArrayLike) -> ExplorationStep:
        """The frontiers of `grid` reachable from the robot, best first; done when none is."""
        cfg = self.config
        step = self._choose(grid, robot_xy)
        if cfg.arrived_tolerance is None:
            return step
        # Standing on the best target already: the frontier is not observable from here.
        robot = np.asarray(robot_xy, dtype=np.float64)[:2]
        while (
            step.best is not None
            and np.hypot(*(np.asarray(step.best.target) - robot)) <= cfg.arrived_tolerance
        ):
            self.mark_failed(step.best)
            step = self._choose(grid, robot_xy)
        return step

    def _choose(self, grid: GridMap, robot_xy: npt.ArrayLike) -> ExplorationStep:
        cfg = self.config
        res = grid.resolution
        fmask = frontier_mask(
            grid, cfg.occupied_threshold, cfg.free_threshold, cfg.min_unknown_width
        )
        if len(self.blacklist):
            fmask &= ~self._blacklisted(grid)
        labels, count = ndimage.label(fmask, structure=_EIGHT)
        sizes = np.bincount(labels.ravel(), minlength=count + 1)
        big = sizes >= cfg.min_cluster_size
        big[0] = False
        fmask &= big[labels]
        clusters = np.flatnonzero(big)
        if clusters.size == 0:
            return ExplorationStep(True, [], 0)

        inflation = InflationConfig(
            robot_radius=cfg.inflation.robot_radius,
            safety_margin=cfg.inflation.safety_margin,
            preferred_margin=cfg.inflation.preferred_margin,
            # As the planner will: through unknown space when it may plan through it. With
            # narrow sonar cones a 1 m corridor seen from its mouth stays partly unknown,
            # and known-free reachability alone boxes the robot in at its start.
            unknown_is_free=cfg.inflation.unknown_is_free,
            occupied_threshold=cfg.occupied_threshold,
            free_threshold=cfg.free_threshold,
        )
        cmap = ClearanceMap(
            despeckle(grid, cfg.min_unknown_width, cfg.occupied_threshold, cfg.free_threshold),
            inflation,
        )
        robot = np.asarray(robot_xy, dtype=np.float64)[:2]
        start = (
            robot
            if cmap.on_traversable_cell(robot)
            else cmap.nearest_traversable(robot, cfg.start_snap)
        )
        if start is None:
            return ExplorationStep(False, [], int(clusters.size))
        r, c = grid.world_to_cell(start[0], start[1])
        cost = cost_to_come(cmap.traversable, (int(r), int(c)), res)

        # Every cell's nearest frontier cell: candidates are reachable cells near a frontier.
        dist, (ir, ic) = ndimage.distance_transform_edt(~fmask, return_indices=True)
        cand = np.isfinite(cost) & (dist * res <= cfg.reach_radius) & grid.free_mask(cfg.free_threshold)
        cand_flat = np.flatnonzero(cand)
        cand_label = labels[ir.ravel()[cand_flat], ic.ravel()[cand_flat]]
        cand_cost = cost.ravel()[cand_flat]
        # Per cluster the candidate whose distance to the frontier is nearest `view_distance`
        # (the cheaper one among equals): close enough to see into the unknown (a target at
        # the far edge of reach_radius can leave the frontier as unobservable as it was),
        # not so close that it lies against unseen obstacles the unknown may hide.
        off_view = np.round(np.abs(dist.ravel()[cand_flat] * res - cfg.view_distance) / res)
        # Before that, a target the preferred margin fits at: the planner keeps that margin
        # on the way, and a target at the bare safety margin would undo it at the end.
        roomy_radius = cfg.inflation.preferred_radius
        cramped = (cmap.cell_clearance.ravel()[cand_flat] < roomy_radius if roomy_radius is not None
                   else np.zeros(cand_flat.size, dtype=bool))
        order = np.lexsort((cand_cost, off_view, cramped, cand_label))
        first = (
            order[np.r_[True, cand_label[order][1:] != cand_label[order][:-1]]]
            if order.size
            else order
        )

        centroids = ndimage.center_of_mass(fmask, labels, clusters)
        centre_of = dict(zip(clusters.tolist(), centroids, strict=True))
        frontiers = []
        for k in first:  # one per reachable cluster
            lab = int(cand_label[k])
            tr, tc = divmod(int(cand_flat[k]), grid.cols)
            tx, ty = grid.cell_to_world(tr, tc)
            cr, cc = centre_of[lab]
            cx, cy = grid.cell_to_world(cr, cc)
            length = float(sizes[lab]) * res
            fr, fc = np.nonzero(labels == lab)
            fx, fy = grid.cell_to_world(fr, fc)
            frontiers.append(
                Frontier(
                    size=int(sizes[lab]),
                    centroid=(float(cx), float(cy)),
                    target=(float(tx), float(ty)),
                    cost=float(cand_cost[k]),
                    score=float(cand_cost[k]) - cfg.gain_weight * length,
                    cells_xy=np.column_stack([fx, fy]),
                )
            )
        frontiers.sort(key=lambda f: f.score)
        unreachable = int(clusters.size) - len(frontiers)
        return ExplorationStep(not frontiers, frontiers, unreachable)
