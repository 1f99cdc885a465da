"""Seeded world families (omnizen.sim.worldgen): valid, deterministic, openings as promised,
reachability as the planner sees it; image worlds; the shipped worlds made from them."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from omnizen.sim.cli import main_world
from omnizen.sim.world import World, load_world
from omnizen.sim.worldgen import (
    CLOSED_WIDTHS,
    CORRIDOR_WIDTHS,
    DOOR_WIDTHS,
    FAMILIES,
    LOOP_CORRIDOR_WIDTHS,
    MLINE_CLEAR,
    OFFICE_DOOR_WIDTHS,
    PILLAR_RADIUS,
    benchmark_worlds,
    corridor_world,
    cycles,
    generate,
    image_world,
    loops_world,
    reachable,
    rooms_layout,
    rooms_world,
    start_is_free,
)
from omnizen.stack.core.robot import config_path
from omnizen.stack.evaluation.scenario import reference_path
from omnizen.stack.runtime.errors import ConfigError

NEW_SHIPPED = ("two_rooms", "three_rooms", "corridor", "clutter", "floorplan", "loop", "loops")


def doors(world: World) -> list[tuple[float, float, float]]:
    """(x, low face, high face) of every opening in the walls across a rooms world."""
    out = []
    by_x: dict[float, list] = {}
    for wall in world.walls:
        by_x.setdefault(wall.start[0], []).append(wall)
    for x, (below, above) in sorted(by_x.items()):
        out.append((x, below.end[1] + 0.5 * below.thickness, above.start[1] - 0.5 * above.thickness))
    return out


def mline_y(world: World, x: float) -> float:
    assert world.goal is not None
    (x0, y0), (x1, y1) = world.start[:2], world.goal
    return y0 + (y1 - y0) * (x - x0) / (x1 - x0)


def test_benchmark_set_is_deterministic_and_valid() -> None:
    worlds = benchmark_worlds(24)
    assert [w for w, _ in worlds] == [w for w, _ in benchmark_worlds(24)]
    assert len({w.name for w, _ in worlds}) == 24
    assert sum(not ok for _, ok in worlds) == 4
    for world, ok in worlds:
        assert world.goal is not None
        assert start_is_free(world), world.name
        assert reachable(world) is ok, world.name
        # the planner's A* (what the scenario runner and the benchmark judge by) agrees
        found, length = reference_path(world, world.start[:2], world.goal)
        assert found is ok, world.name
        if ok:
            assert length is not None and length >= math.dist(world.start[:2], world.goal) - 1e-6


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("rooms", [2, 3])
def test_doors_are_0_8_to_1_m_wide_and_off_the_m_line(rooms: int, seed: int) -> None:
    world = rooms_world(seed, rooms)
    found = doors(world)
    assert len(found) == rooms - 1
    for x, low, high in found:
        assert DOOR_WIDTHS[0] - 1e-6 <= high - low <= DOOR_WIDTHS[1] + 1e-6
        crossing = mline_y(world, x)
        assert crossing <= low - MLINE_CLEAR + 1e-6 or crossing >= high + MLINE_CLEAR - 1e-6
    closed = doors(rooms_world(seed, rooms, unreachable=True))
    x, low, high = closed[-1]
    assert CLOSED_WIDTHS[0] - 1e-6 <= high - low <= CLOSED_WIDTHS[1] + 1e-6
    assert not reachable(rooms_world(seed, rooms, unreachable=True), radius=0.25)


@pytest.mark.parametrize("seed", range(6))
def test_corridors_are_0_8_to_0_9_m_wide_and_off_the_m_line(seed: int) -> None:
    world = corridor_world(seed)
    below, above = sorted(world.boxes, key=lambda b: b.center[1])
    low, high = below.center[1] + 0.5 * below.size[1], above.center[1] - 0.5 * above.size[1]
    assert CORRIDOR_WIDTHS[0] - 1e-6 <= high - low <= CORRIDOR_WIDTHS[1] + 1e-6
    crossing = mline_y(world, below.center[0])
    assert crossing <= low - MLINE_CLEAR + 1e-6 or crossing >= high + MLINE_CLEAR - 1e-6
    assert below.size[0] >= 1.0  # a corridor, not a door


def test_an_image_of_a_world_is_the_same_world(tmp_path: Path) -> None:
    source = rooms_world(4, 3)
    img = image_world(source, tmp_path / "plan.yaml")
    assert (tmp_path / "plan.pgm").is_file()
    assert img.walls == () and img.image_boxes and not img.outer_walls
    a, b = source.occupancy(0.05), img.occupancy(0.05)
    assert a.origin == pytest.approx(b.origin) and np.array_equal(a.grid, b.grid)
    assert reachable(img) and reference_path(img, img.start[:2], img.goal)[0]
    # Door faces on the 5 cm grid: the image keeps every door's width.
    for x, low, high in doors(source):
        col = int(a.cell_of((x, 0.0))[1])
        rows = np.flatnonzero(~b.grid[:, col]) * 0.05 + b.origin[1]
        assert rows.min() == pytest.approx(low) and rows.max() + 0.05 == pytest.approx(high)


def test_shipped_floorplan_matches_its_generator_commands(tmp_path: Path) -> None:
    fresh = image_world(generate("three_rooms", 5), tmp_path / "floorplan.yaml")
    shipped = load_world("floorplan")
    assert shipped.image == "floorplan.yaml" and shipped.walls == () and shipped.boxes == ()
    pixels = np.asarray(Image.open(config_path("worlds/floorplan.pgm")))
    assert np.array_equal(pixels, np.asarray(Image.open(tmp_path / "floorplan.pgm")))
    assert (shipped.start, shipped.goal, shipped.size) == (fresh.start, fresh.goal, fresh.size)


def test_shipped_clutter_matches_its_generator_command() -> None:
    fresh, shipped = generate("clutter", 3), load_world("clutter")
    assert (shipped.boxes, shipped.cylinders, shipped.start, shipped.goal) == (
        tuple(dataclasses.replace(b, center=tuple(round(v, 6) for v in b.center),
                                  size=tuple(round(v, 6) for v in b.size), yaw=round(b.yaw, 6)) for b in fresh.boxes),
        tuple(dataclasses.replace(c, center=tuple(round(v, 6) for v in c.center), radius=round(c.radius, 6))
              for c in fresh.cylinders),
        fresh.start, fresh.goal)


@pytest.mark.parametrize("name", NEW_SHIPPED)
def test_new_shipped_worlds_are_valid(name: str) -> None:
    world = load_world(name)
    assert world.goal is not None and start_is_free(world)
    assert reference_path(world, world.start[:2], world.goal)[0]
    # every opening is at least 0.8 m: a 0.39 m disc still gets through
    assert reachable(world, radius=0.39, resolution=0.02)


def test_rooms_worlds_shipped_have_their_doors_off_the_m_line() -> None:
    for name, width in (("two_rooms", 0.9), ("three_rooms", 0.85)):
        world = load_world(name)
        for x, low, high in doors(world):
            assert high - low == pytest.approx(width)
            crossing = mline_y(world, x)
            assert crossing < low - 1.0 or crossing > high + 1.0


def test_cli_generates_families_and_images(tmp_path: Path) -> None:
    out = tmp_path / "a.toml"
    assert main_world(["generate", "rooms_closed", "--seed", "2", "--out", str(out)]) == 0
    again = tmp_path / "b.toml"
    assert main_world(["generate", "rooms_closed", "--seed", "2", "--out", str(again)]) == 0
    assert out.read_text() == again.read_text()
    assert out.read_text().startswith("# Generated by: omnizen world generate rooms_closed --seed 2")
    assert load_world(out).walls == generate("rooms_closed", 2).walls
    assert main_world(["image", str(out), "--out", str(tmp_path / "img.toml"), "--format", "png"]) == 0
    img = load_world(tmp_path / "img.toml")
    assert (tmp_path / "img.png").is_file() and img.image == "img.yaml" and img.image_boxes
    assert np.array_equal(img.occupancy(0.05).grid, load_world(out).occupancy(0.05).grid)
    assert main_world(["image", str(out), "--out", str(tmp_path / "img.yaml")]) == 2


def test_bad_requests_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="family 'nope'"):
        generate("nope", 0)
    assert set(FAMILIES) >= {"two_rooms", "three_rooms", "corridor", "clutter"}
    with pytest.raises(ConfigError, match="at least 2"):
        rooms_world(0, rooms=1)
    with pytest.raises(ConfigError, match="need 1 doors"):
        rooms_layout((3.0, 3.0), 4.0, [], (1.0, 1.0, 0.0), (5.0, 1.0))
    with pytest.raises(ConfigError, match="expected 0 < low < high"):
        rooms_layout((3.0, 3.0), 4.0, [(3.5, 4.5)], (1.0, 1.0, 0.0), (5.0, 1.0))
    with pytest.raises(ConfigError, match="count"):
        benchmark_worlds(0)


def office_doors(world: World) -> list[float]:
    """The clear width of the door of each office of a loops world (its walls come five to an
    office: three sides and the two pieces of the side with the door)."""
    widths = []
    for k in range(0, len(world.walls), 5):
        office = world.walls[k:k + 5]
        for a in office:
            for b in office:
                axis = 0 if a.start[1] == a.end[1] else 1  # the coordinate that varies along the wall
                if a is not b and a.start[1 - axis] == b.start[1 - axis] == a.end[1 - axis] == b.end[1 - axis] \
                        and a.end[axis] < b.start[axis]:
                    widths.append(b.start[axis] - a.end[axis] - a.thickness)
    return widths


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("blocks, offices", [(1, False), (2, False), (2, True)])
def test_loops_worlds_have_one_cycle_per_block_and_wide_corridors(blocks: int, offices: bool, seed: int) -> None:
    world = loops_world(seed, blocks, offices)
    assert world == loops_world(seed, blocks, offices)  # seeded
    assert start_is_free(world) and reachable(world)
    assert cycles(world) == blocks
    # every corridor is LOOP_CORRIDOR_WIDTHS[0] wide or more, less a pillar: a 0.95 m disc goes all round
    assert cycles(world, radius=0.5 * (LOOP_CORRIDOR_WIDTHS[0] - 2 * PILLAR_RADIUS) - 0.025, resolution=0.025) == blocks
    if offices:
        doors = office_doors(world)
        assert len(doors) == blocks
        assert all(OFFICE_DOOR_WIDTHS[0] - 1e-6 <= w <= OFFICE_DOOR_WIDTHS[1] + 1e-6 for w in doors), doors
        # inside each office: through its door
        occ = world.occupancy(0.02).inflated(0.39)
        xs = sorted({w.start[0] for w in world.walls if w.start[0] == w.end[0]})
        ys = sorted({w.start[1] for w in world.walls if w.start[1] == w.end[1]})
        for k in range(blocks):
            inside = (0.5 * (xs[2 * k] + xs[2 * k + 1]), 0.5 * (ys[0] + ys[-1]))
            assert occ.connects(world.start[:2], inside), (k, inside)


def test_shipped_loop_worlds_match_their_generator_commands() -> None:
    for name, family, seed, blocks in (("loop", "loop", 0, 1), ("loops", "loops", 0, 2)):
        shipped, fresh = load_world(name), generate(family, seed)
        assert (shipped.walls, shipped.boxes, shipped.start, shipped.goal, shipped.size) == (
            fresh.walls, fresh.boxes, fresh.start, fresh.goal, fresh.size), name
        assert cycles(shipped) == blocks
