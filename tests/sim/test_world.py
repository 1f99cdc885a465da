"""World files: parsing, precise errors, occupancy raster, shipped worlds."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from omnizen.sim.shapes import Box
from omnizen.sim.world import (
    Mover,
    dump_world,
    load_world,
    parse_world,
    resolve_world,
    shipped_worlds,
)
from omnizen.stack.runtime.errors import ConfigError
from tests.sim.gaps import shape_gaps

ROBOT_RADIUS = 0.25
MINIMAL = {"world": {"size": [4.0, 3.0]}, "start": {"pose": [1.0, 1.0, 0.0]}}


def doc(**extra: object) -> dict[str, object]:
    return {**MINIMAL, **extra}


def test_minimal_world_has_outer_walls_on_the_arena_edges() -> None:
    w = parse_world(doc(), "mini.toml")
    assert w.size == (4.0, 3.0) and w.goal is None
    boxes = w.static_boxes()
    assert len(boxes) == 4
    xs = np.concatenate([b.corners()[:, 0] for b in boxes])
    # inner faces at x = 0 and x = 4, walls outside the arena
    assert xs.min() == pytest.approx(-0.05) and xs.max() == pytest.approx(4.05)


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"world": {"size": [4.0]}}, r"\[world\]\.size = \[4\.0\]: expected a list of 2 numbers"),
        ({"world": {"size": [4.0, -1.0]}}, r"expected two positive numbers"),
        ({"start": {}}, r"\[start\] is missing key 'pose'"),
        ({"walls": [{"from": [0, 0], "to": [1, "a"]}]}, r"walls\[0\]\.to = \[1, 'a'\]: expected a list of 2 numbers"),
        ({"walls": [{"from": [0, 0], "to": [0, 0]}]}, r"walls\[0\]: 'from' and 'to' are the same point"),
        ({"boxes": [{"center": [1, 1], "size": [1, 1], "colour": "red"}]}, r"boxes\[0\] has unknown key\(s\) colour"),
        ({"cylinders": [{"center": [1, 1], "radius": 0}]}, r"cylinders\[0\]\.radius = 0: expected a positive number"),
        ({"movers": [{"shape": "cone", "waypoints": [[1, 1]], "speed": 1}]}, r"movers\[0\]\.shape = 'cone': expected one of"),
        ({"walls": {"from": [0, 0]}}, r"'walls' must be an array of tables"),
        ({"lights": {}}, r"unknown table\(s\) lights"),
    ],
)
def test_errors_name_the_file_key_and_expectation(bad: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        parse_world({**MINIMAL, **bad}, "bad.toml")
    assert str(info.value).startswith("bad.toml: ")


def test_missing_world_table_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="missing table \\[world\\]"):
        parse_world({"start": {"pose": [0, 0, 0]}}, "x.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[world\nsize = 1")
    with pytest.raises(ConfigError, match="broken.toml: invalid TOML"):
        load_world(broken)
    with pytest.raises(ConfigError, match="no shipped world of that name"):
        resolve_world("no_such_world")


def test_wall_box_covers_its_end_points_so_corners_close() -> None:
    w = parse_world(doc(walls=[{"from": [1, 1], "to": [3, 1]}, {"from": [3, 1], "to": [3, 2.5]}]), "c.toml")
    occ = w.occupancy(0.01)
    r, c = occ.cell_of([3.02, 0.98])  # the outer corner of the L
    assert occ.grid[r, c]


def test_occupancy_never_loses_a_wall_thinner_than_a_cell() -> None:
    w = parse_world(doc(walls=[{"from": [0.5, 1.53], "to": [3.5, 1.53], "thickness": 0.02}],
                        world={"size": [4.0, 3.0], "outer_walls": False}), "thin.toml")
    occ = w.occupancy(0.2)
    free = ~occ.grid
    lab, _ = ndimage.label(free, structure=np.ones((3, 3)))  # 8-connected: no diagonal leaks
    below, above = occ.cell_of([2.0, 0.5]), occ.cell_of([2.0, 2.5])
    # the wall only spans x in [0.49, 3.51]: going round is possible, but each column it spans is blocked
    cols = np.arange(occ.cell_of([0.6, 1.53])[1], occ.cell_of([3.4, 1.53])[1] + 1)
    assert occ.grid[occ.cell_of([2.0, 1.53])[0], cols].all()
    assert lab[tuple(below)] == lab[tuple(above)]


def test_occupancy_areas_match_the_shapes() -> None:
    w = parse_world(doc(world={"size": [4.0, 3.0], "outer_walls": False},
                        boxes=[{"center": [1.0, 1.0], "size": [1.0, 0.5], "yaw": 0.6}],
                        cylinders=[{"center": [3.0, 2.0], "radius": 0.4}]), "area.toml")
    res = 0.005
    occ = w.occupancy(res)
    gx, _ = occ.cell_centers()
    box_cells = occ.grid & (gx < 2.0)
    cyl_cells = occ.grid & (gx >= 2.0)
    # overlap rasterisation adds about half a cell along the perimeter
    assert box_cells.sum() * res**2 == pytest.approx(0.5 + 3.0 * res, rel=0.02)
    assert cyl_cells.sum() * res**2 == pytest.approx(math.pi * 0.16 + 2 * math.pi * 0.4 * res, rel=0.02)
    gm = occ.to_gridmap()
    assert gm.occupied_mask().sum() == occ.grid.sum() and gm.origin[:2] == occ.origin


def test_mover_follows_its_loop_and_ping_pongs() -> None:
    loop = Mover("cylinder", ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)), speed=0.5, radius=0.1)
    assert loop.position(0.0) == (0.0, 0.0)
    assert loop.position(3.0) == pytest.approx((1.0, 0.5))
    perimeter = 2 + math.sqrt(2)
    assert loop.position(perimeter / 0.5) == pytest.approx((0.0, 0.0))
    pp = Mover("cylinder", ((0.0, 0.0), (2.0, 0.0)), speed=1.0, radius=0.1, loop=False)
    assert pp.position(3.0) == pytest.approx((1.0, 0.0))  # 2 m out, 1 m back
    assert pp.position(4.0) == pytest.approx((0.0, 0.0))


def test_dump_and_parse_round_trip() -> None:
    w = load_world("moving")
    again = parse_world(tomllib.loads(dump_world(w)), w.source)
    assert (again.walls, again.boxes, again.movers, again.start, again.goal) == (
        w.walls, w.boxes, w.movers, w.start, w.goal)
    w2 = load_world("obstacles")
    again2 = parse_world(tomllib.loads(dump_world(w2)), w2.source)
    assert again2.static_boxes() == w2.static_boxes() and again2.cylinders == w2.cylinders


def test_box_corners_are_rotated_about_the_centre() -> None:
    corners = Box((1.0, 2.0), (2.0, 1.0), yaw=math.pi / 2).corners()
    assert np.allclose(np.sort(corners[:, 0]), [0.5, 0.5, 1.5, 1.5])
    assert np.allclose(np.sort(corners[:, 1]), [1.0, 1.0, 3.0, 3.0])


EXPECTED_WORLDS = {"empty", "room", "maze", "obstacles", "moving", "enclosed"}


def _connected(world_name: str, radius: float) -> bool:
    w = load_world(world_name)
    occ = w.occupancy(0.02)
    free = ~occ.inflated(radius).grid
    lab, _ = ndimage.label(free)
    assert w.goal is not None
    s, g = lab[tuple(occ.cell_of(w.start[:2]))], lab[tuple(occ.cell_of(w.goal))]
    return bool(s > 0 and s == g)


def test_all_worlds_are_shipped_with_start_and_goal() -> None:
    assert set(shipped_worlds()) >= EXPECTED_WORLDS
    for name in EXPECTED_WORLDS:
        w = load_world(name)
        assert w.goal is not None, name
        assert resolve_world(name).name == f"{name}.toml"


@pytest.mark.parametrize("name", sorted(EXPECTED_WORLDS - {"enclosed"}))
def test_shipped_worlds_are_solvable_with_margin(name: str) -> None:
    # a 0.4 m "robot" still gets through: every passage is at least 0.8 m wide
    assert _connected(name, ROBOT_RADIUS + 0.01)
    assert _connected(name, 0.4)


def test_enclosed_goal_is_unreachable() -> None:
    assert not _connected("enclosed", 0.05)


@pytest.mark.parametrize("name", sorted(EXPECTED_WORLDS))
def test_no_ambiguous_gaps(name: str) -> None:
    # gaps are either closed for the 0.5 m robot (< 0.5 m) or comfortably open (>= 0.8 m)
    narrow = [g for g in shape_gaps(load_world(name)) if 0.04 < g[0] < 0.8]
    assert narrow == []
