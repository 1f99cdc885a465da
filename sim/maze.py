"""Seeded perfect mazes (recursive backtracker) turned into worlds.

Cells are `cell` metres square on a cols × rows grid; walls lie on the cell boundaries and
collinear neighbouring wall pieces are merged into one long wall. The start is the centre of
cell (0, 0), the goal the centre of the far corner cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from omnizen.sim.world import DEFAULT_WALL_THICKNESS, Wall, World
from omnizen.stack.runtime.errors import ConfigError

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class Maze:
    """Inner walls of a maze.

    `east[r, c]` is the wall between cell (r, c) and (r, c+1), shape (rows, cols-1);
    `north[r, c]` the wall between (r, c) and (r+1, c), shape (rows-1, cols). Row 0 is y = 0.
    """

    east: BoolArray
    north: BoolArray

    @property
    def rows(self) -> int:
        return int(self.north.shape[0] + 1)

    @property
    def cols(self) -> int:
        return int(self.east.shape[1] + 1)

    def neighbours(self, r: int, c: int) -> list[tuple[int, int]]:
        """Cells reachable from (r, c) in one move (no wall in between)."""
        out = []
        if c + 1 < self.cols and not self.east[r, c]:
            out.append((r, c + 1))
        if c > 0 and not self.east[r, c - 1]:
            out.append((r, c - 1))
        if r + 1 < self.rows and not self.north[r, c]:
            out.append((r + 1, c))
        if r > 0 and not self.north[r - 1, c]:
            out.append((r - 1, c))
        return out


def generate_maze(cols: int, rows: int, seed: int) -> Maze:
    """A perfect maze (exactly one path between any two cells) from an iterative backtracker."""
    if cols < 1 or rows < 1:
        raise ConfigError(f"maze size {cols}x{rows}: expected at least 1x1")
    rng = np.random.default_rng(seed)
    east = np.ones((rows, max(cols - 1, 0)), dtype=bool)
    north = np.ones((max(rows - 1, 0), cols), dtype=bool)
    visited = np.zeros((rows, cols), dtype=bool)
    stack = [(0, 0)]
    visited[0, 0] = True
    while stack:
        r, c = stack[-1]
        options = [
            (nr, nc)
            for nr, nc in ((r, c + 1), (r, c - 1), (r + 1, c), (r - 1, c))
            if 0 <= nr < rows and 0 <= nc < cols and not visited[nr, nc]
        ]
        if not options:
            stack.pop()
            continue
        nr, nc = options[int(rng.integers(len(options)))]
        if nr == r:
            east[r, min(c, nc)] = False
        else:
            north[min(r, nr), c] = False
        visited[nr, nc] = True
        stack.append((nr, nc))
    return Maze(east, north)


def _runs(flags: BoolArray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the runs of True in a 1-D array."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def maze_walls(maze: Maze, cell: float, thickness: float = DEFAULT_WALL_THICKNESS) -> list[Wall]:
    """Inner walls as merged segments (outer walls come from the world's border)."""
    walls = []
    for c in range(maze.cols - 1):  # vertical walls on x = (c+1)·cell
        x = (c + 1) * cell
        walls += [Wall((x, a * cell), (x, b * cell), thickness) for a, b in _runs(maze.east[:, c])]
    for r in range(maze.rows - 1):  # horizontal walls on y = (r+1)·cell
        y = (r + 1) * cell
        walls += [Wall((a * cell, y), (b * cell, y), thickness) for a, b in _runs(maze.north[r, :])]
    return walls


def maze_world(cols: int, rows: int, seed: int, cell: float = 1.0, thickness: float = DEFAULT_WALL_THICKNESS,
               name: str | None = None) -> World:
    """A world holding a generated maze, start in cell (0, 0), goal in cell (rows-1, cols-1)."""
    if cell - thickness < 0.8:
        raise ConfigError(
            f"maze cell {cell} m with {thickness} m walls leaves corridors under 0.8 m "
            "(the robot is 0.5 m across): use --cell 0.85 or more"
        )
    maze = generate_maze(cols, rows, seed)
    half = 0.5 * cell
    return World(
        name=name or f"maze_{cols}x{rows}_seed{seed}",
        size=(cols * cell, rows * cell),
        start=(half, half, 0.0),
        goal=((cols - 0.5) * cell, (rows - 0.5) * cell),
        walls=tuple(maze_walls(maze, cell, thickness)),
        outer_thickness=thickness,
    )
