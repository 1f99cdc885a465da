"""Maze generator: seeded determinism, a perfect maze, solvable world, CLI."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from omnizen.sim.cli import main_world
from omnizen.sim.maze import generate_maze, maze_world
from omnizen.sim.world import load_world
from omnizen.stack.runtime.errors import ConfigError


def bfs(maze, start=(0, 0)) -> dict[tuple[int, int], int]:  # type: ignore[no-untyped-def]
    dist = {start: 0}
    todo = deque([start])
    while todo:
        cell = todo.popleft()
        for n in maze.neighbours(*cell):
            if n not in dist:
                dist[n] = dist[cell] + 1
                todo.append(n)
    return dist


def test_same_seed_same_maze_other_seed_other_maze() -> None:
    a, b, c = generate_maze(6, 5, 3), generate_maze(6, 5, 3), generate_maze(6, 5, 4)
    assert np.array_equal(a.east, b.east) and np.array_equal(a.north, b.north)
    assert not (np.array_equal(a.east, c.east) and np.array_equal(a.north, c.north))


@pytest.mark.parametrize(("cols", "rows", "seed"), [(6, 6, 3), (5, 5, 0), (8, 3, 11), (1, 4, 2)])
def test_perfect_maze_every_cell_reachable_by_one_path(cols: int, rows: int, seed: int) -> None:
    maze = generate_maze(cols, rows, seed)
    assert len(bfs(maze)) == cols * rows
    openings = (~maze.east).sum() + (~maze.north).sum()
    assert openings == cols * rows - 1  # a spanning tree: no loops


def test_maze_world_is_solvable_by_the_robot_and_deterministic(tmp_path: Path) -> None:
    out = tmp_path / "m.toml"
    assert main_world(["maze", "--size", "5x4", "--seed", "7", "--out", str(out)]) == 0
    text = out.read_text()
    out2 = tmp_path / "m2.toml"
    main_world(["maze", "--size", "5x4", "--seed", "7", "--out", str(out2)])
    assert out2.read_text() == text
    w = load_world(out)
    assert w.size == (5.0, 4.0) and w.start[:2] == (0.5, 0.5) and w.goal == (4.5, 3.5)
    occ = w.occupancy(0.02)
    lab, _ = ndimage.label(~occ.inflated(0.26).grid)
    assert w.goal is not None
    assert lab[tuple(occ.cell_of(w.start[:2]))] == lab[tuple(occ.cell_of(w.goal))] > 0


def test_walls_are_merged_into_long_segments() -> None:
    w = maze_world(6, 6, 3)
    pieces = sum(round(abs(a - b) / 1.0) for wall in w.walls for a, b in zip(wall.start, wall.end, strict=True))
    assert len(w.walls) < pieces  # at least some merging happened
    maze = generate_maze(6, 6, 3)
    assert pieces == maze.east.sum() + maze.north.sum()


def test_shipped_maze_matches_its_generator_command() -> None:
    shipped = load_world("maze")
    fresh = maze_world(6, 6, 3, 1.0, name="maze")
    assert shipped.walls == fresh.walls and shipped.start == fresh.start and shipped.goal == fresh.goal


def test_too_narrow_corridors_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigError, match="corridors under 0.8 m"):
        maze_world(4, 4, 0, cell=0.8)
    assert main_world(["maze", "--cell", "0.7"]) == 2
    assert "corridors under 0.8 m" in capsys.readouterr().err
