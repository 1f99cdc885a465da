"""Top-down matplotlib pictures of worlds and runs, shared by the CLI and the scenario runner.

    fig, ax = new_figure(world)
    plot_world(world, ax)                       # arena, obstacles, start, goal
    plot_mline(ax, world.start, world.goal)     # Bug2's start-goal line
    plot_path(ax, planned_xy)                   # a planned path (N, 2)
    plot_trajectory(ax, truth_xy, label="truth")
    plot_points(ax, hits, "hit"); plot_points(ax, leaves, "leave")
    plot_robot(ax, final_pose, radius=0.25)
    fig.savefig("run.png")

Every function draws on the given Axes and returns what it drew, so callers can restyle.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Polygon, Rectangle  # noqa: E402

from omnizen.sim.world import OccupancyGrid, World  # noqa: E402

OBSTACLE = "#5b6b82"
MOVER = "#e08a1e"
START = "#1f77b4"
GOAL = "#2ca02c"
POINT_STYLES: dict[str, dict[str, Any]] = {
    "hit": {"marker": "x", "color": "#d62728", "s": 60, "label": "hit points"},
    "leave": {"marker": "o", "facecolors": "none", "edgecolors": "#9467bd", "s": 60, "label": "leave points"},
    "waypoint": {"marker": ".", "color": "#444444", "s": 30, "label": "waypoints"},
    "collision": {"marker": "*", "color": "#000000", "s": 120, "label": "collisions"},
    "closest": {"marker": "D", "facecolors": "none", "edgecolors": "#e377c2", "s": 50, "label": "closest approach"},
}


def new_figure(world: World, size: float = 7.0) -> tuple[Figure, Axes]:
    """A figure whose aspect matches the world's."""
    xmin, ymin, xmax, ymax = world.bounds()
    aspect = (ymax - ymin) / max(xmax - xmin, 1e-9)
    fig, ax = plt.subplots(figsize=(size, max(size * aspect, 2.0)), layout="constrained")
    return fig, ax


def plot_world(world: World, ax: Axes, *, occupancy: OccupancyGrid | None = None, movers_at: float | None = 0.0,
               title: bool = True, goal: Sequence[float] | None | str = "world") -> Axes:
    """Arena, static obstacles, movers (at time `movers_at`, with their paths), start and goal.

    With `occupancy`, its occupied cells are drawn underneath (e.g. to check the raster).
    `goal` is the world's own by default; pass another point, or None for no goal.
    """
    shown_goal = world.goal if isinstance(goal, str) else goal
    if occupancy is not None:
        ny, nx = occupancy.shape
        x0, y0 = occupancy.origin
        ax.imshow(occupancy.grid, origin="lower", cmap="Greys", alpha=0.35, interpolation="nearest",
                  extent=(x0, x0 + nx * occupancy.resolution, y0, y0 + ny * occupancy.resolution))
    ax.add_patch(Rectangle((0, 0), *world.size, fill=False, ls=":", lw=0.8, ec="#999999"))
    for b in world.static_boxes():
        ax.add_patch(Polygon(b.corners(), closed=True, fc=OBSTACLE, ec="none"))
    for c in world.cylinders:
        ax.add_patch(Circle(c.center, c.radius, fc=OBSTACLE, ec="none"))
    for m in world.movers:
        pts = np.asarray(m.waypoints + (m.waypoints[:1] if m.loop else ()))
        ax.plot(pts[:, 0], pts[:, 1], ls="--", lw=0.8, color=MOVER)
        if movers_at is not None:
            x, y = m.position(movers_at)
            if m.shape == "cylinder":
                ax.add_patch(Circle((x, y), m.radius, fc=MOVER, ec="none", alpha=0.8))
            else:
                ax.add_patch(Rectangle((x - m.size[0] / 2, y - m.size[1] / 2), *m.size, fc=MOVER, alpha=0.8))
    plot_robot(ax, world.start, radius=0.25, color=START, label="start")
    if shown_goal is not None:
        ax.plot(*shown_goal, marker="*", ms=16, color=GOAL, ls="none", label="goal")
    xmin, ymin, xmax, ymax = world.bounds()
    ax.set_xlim(xmin - 0.1, xmax + 0.1)
    ax.set_ylim(ymin - 0.1, ymax + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(world.name)
    return ax


def plot_robot(ax: Axes, pose: Sequence[float], radius: float = 0.25, color: str = START,
               label: str | None = None) -> Circle:
    """The robot's footprint circle with a heading tick."""
    x, y, yaw = pose[0], pose[1], pose[2]
    circle = Circle((x, y), radius, fill=False, ec=color, lw=1.5, label=label)
    ax.add_patch(circle)
    ax.plot([x, x + radius * np.cos(yaw)], [y, y + radius * np.sin(yaw)], color=color, lw=1.5)
    return circle


def plot_trajectory(ax: Axes, xy: npt.ArrayLike, label: str = "trajectory", color: str | None = None,
                    **style: Any) -> Any:
    """A driven trajectory (N, 2) or poses (N, 3); returns the Line2D."""
    p = np.asarray(xy, dtype=float).reshape(-1, np.shape(xy)[-1])
    (line,) = ax.plot(p[:, 0], p[:, 1], label=label, color=color, lw=style.pop("lw", 1.6), **style)
    return line


def plot_path(ax: Axes, xy: npt.ArrayLike, label: str = "planned path", color: str = "#17becf") -> Any:
    """A planned path (N, 2+) drawn dashed with its vertices."""
    return plot_trajectory(ax, xy, label=label, color=color, ls="--", marker=".", ms=4, lw=1.2)


def plot_mline(ax: Axes, start: Sequence[float], goal: Sequence[float], label: str = "M-line") -> Any:
    """Bug2's M-line from the start to the goal."""
    (line,) = ax.plot([start[0], goal[0]], [start[1], goal[1]], ls=":", lw=1.2, color="#7f7f7f", label=label)
    return line


def plot_points(ax: Axes, xy: npt.ArrayLike, kind: str = "hit", **style: Any) -> Any:
    """Marked points: kind 'hit', 'leave', 'waypoint', 'collision' or 'closest' (see POINT_STYLES); style overrides."""
    p = np.asarray(xy, dtype=float).reshape(-1, 2)
    return ax.scatter(p[:, 0], p[:, 1], zorder=5, **{**POINT_STYLES[kind], **style})


def save_world_png(world: World, out: str | Path, occupancy_resolution: float | None = None) -> Path:
    """Write a top-down PNG of a world (optionally over its occupancy raster)."""
    fig, ax = new_figure(world)
    occ = world.occupancy(occupancy_resolution) if occupancy_resolution else None
    plot_world(world, ax, occupancy=occ)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return Path(out)
