"""Seeded families of test worlds: rooms joined by doors, narrow corridors, clutter, and
worlds given only as an occupancy image.

Every generator takes a seed (numpy's default_rng: the same arguments, the same world) and
returns a `World` with a start and a goal. The goal is reachable for the 0.5 m robot
unless `unreachable=True`, when a passage it needs is narrowed below the chassis width (a
door or corridor 0.3–0.45 m wide) or the goal is penned in. Whether a goal is reachable is
checked here on the occupancy inflated by `REACH_RADIUS` (passages ≥ 0.7 m are open,
`reachable`); a benchmark judges runs with the planner's A*
(`omnizen.stack.evaluation.scenario.reference_path`), which agrees on every generated
world (tests/sim/test_worldgen.py).

Doors and corridors are placed off the M-line (the start–goal line Bug2 drives along), so
that Bug2 meets the dividing wall away from the opening and has to find it by following
the wall. Wall faces at openings lie on multiples of `GRID` (5 cm), so an image of the
world at that resolution keeps the openings' widths.

    rooms_world(seed, rooms=3)          N rooms in a row, doors 0.8–1.0 m off the M-line
    corridor_world(seed)                a barrier pierced by a 0.8–0.9 m corridor off the M-line
    clutter_world(seed)                 random boxes and cylinders, start and goal in opposite corners
    loops_world(seed, blocks=1)         a big room round blocks in the middle: corridors form cycles
    loops_world(seed, blocks=2, offices=True)  the blocks are offices with doors: an office floor
    image_world(world, "floor.yaml")    the same world as a map_server image (PGM/PNG + YAML) only
    benchmark_worlds(24)                a mixed, seeded set with start/goal and a few unreachable goals
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from omnizen.sim.mapimage import map_boxes
from omnizen.sim.shapes import Box
from omnizen.sim.world import DEFAULT_WALL_THICKNESS, Cylinder, Wall, World
from omnizen.stack.core.mapio import save_map
from omnizen.stack.runtime.errors import ConfigError

GRID = 0.05  # m: openings' faces are snapped to this, the default image resolution
ROBOT_RADIUS = 0.25  # m, the chassis (configs/robot.toml)
REACH_RADIUS = 0.35  # m: a goal is reachable when a disc this big gets there (passages >= 0.7 m)
DOOR_WIDTHS = (0.8, 1.0)  # m, clear width of a door
CORRIDOR_WIDTHS = (0.8, 0.9)  # m, clear width of a corridor
CLOSED_WIDTHS = (0.3, 0.45)  # m: an opening narrower than the 0.5 m chassis
MLINE_CLEAR = 0.5  # m between the M-line's crossing and the nearest jamb of an opening
LOOP_CORRIDOR_WIDTHS = (1.2, 1.6)  # m, clear width of the corridors round a loops world's blocks
OFFICE_DOOR_WIDTHS = (1.0, 1.2)  # m: 0.8-1.0 m doors, narrowed in the map by the sonar cones, boxed the explorer in
OFFICE_WALL_THICKNESS = 0.1  # m: an office wall's end (a door jamb, a corner) is seen, 5 cm ones hardly
PILLAR_RADIUS = 0.1  # m, the pillars along a loops world's outer walls
PILLAR_SPACING = (1.5, 2.5)  # m between pillars along a wall


def _snap(v: float) -> float:
    return round(round(v / GRID) * GRID, 6)


def reachable(world: World, radius: float = REACH_RADIUS, resolution: float = GRID) -> bool:
    """Whether a disc of `radius` can go from the world's start to its goal."""
    if world.goal is None:
        raise ConfigError(f"{world.name}: no goal to reach")
    return world.occupancy(resolution).inflated(radius).connects(world.start[:2], world.goal)


def start_is_free(world: World, resolution: float = GRID) -> bool:
    """Whether the chassis fits at the start pose."""
    occ = world.occupancy(resolution).inflated(ROBOT_RADIUS)
    return occ.connects(world.start[:2], world.start[:2])


def _opening(rng: np.random.Generator, span: tuple[float, float], width: float, avoid: float) -> tuple[float, float]:
    """(low, high) faces of an opening `width` wide within span = (lo, hi), at least
    MLINE_CLEAR from `avoid` (the M-line's crossing) and 0.4 m from the span's ends."""
    lo, hi = span[0] + 0.4, span[1] - 0.4 - width
    choices = [(lo, avoid - MLINE_CLEAR - width), (avoid + MLINE_CLEAR, hi)]
    choices = [(a, b) for a, b in choices if b >= a]
    if not choices:
        raise ConfigError(f"no room for a {width:.2f} m opening in {span} off the M-line at {avoid:.2f}")
    weights = np.array([b - a + 1e-3 for a, b in choices])
    a, b = choices[int(rng.choice(len(choices), p=weights / weights.sum()))]
    low = _snap(float(rng.uniform(a, b)))
    return low, _snap(low + width)


def _divider(x: float, height: float, door: tuple[float, float], t: float = DEFAULT_WALL_THICKNESS) -> list[Wall]:
    """A wall across the arena at x with an opening whose faces are at y = door."""
    half = 0.5 * t
    return [Wall((x, 0.0), (x, door[0] - half), t), Wall((x, door[1] + half), (x, height), t)]


def _width(rng: np.random.Generator, widths: tuple[float, float]) -> float:
    return _snap(float(rng.uniform(*widths)))


def rooms_layout(widths: Sequence[float], height: float, doors: Sequence[tuple[float, float]],
                 start: tuple[float, float, float], goal: tuple[float, float], name: str = "rooms") -> World:
    """Rooms `widths` wide in a row along x, `height` high; the wall after room k has an
    opening whose faces are at y = doors[k] (low, high)."""
    if len(doors) != len(widths) - 1:
        raise ConfigError(f"{name}: {len(widths)} rooms need {len(widths) - 1} doors, got {len(doors)}")
    walls: list[Wall] = []
    x = 0.0
    for width, door in zip(widths[:-1], doors, strict=True):
        x = round(x + width, 6)
        if not 0.0 < door[0] < door[1] < height:
            raise ConfigError(f"{name}: door {list(door)} in the wall at x = {x:g}: expected 0 < low < high < {height:g}")
        walls += _divider(x, height, door)
    return World(name=name, size=(round(sum(widths), 6), height), start=start, goal=goal, walls=tuple(walls))


def rooms_world(seed: int, rooms: int = 3, unreachable: bool = False, name: str | None = None) -> World:
    """`rooms` rooms (2.5–3.5 m wide, 4–5.5 m high) in a row along x, each divider pierced by
    a door 0.8–1.0 m wide off the M-line. Start in the first room, goal in the last.
    `unreachable`: the last door is 0.3–0.45 m wide, too narrow for the robot."""
    if rooms < 2:
        raise ConfigError(f"rooms_world: rooms = {rooms}: expected at least 2")
    rng = np.random.default_rng([seed, rooms, 1])
    widths = [_snap(float(rng.uniform(2.5, 3.5))) for _ in range(rooms)]
    height = _snap(float(rng.uniform(4.0, 5.5)))
    start = (1.0, _snap(float(rng.uniform(0.9, height - 0.9))), 0.0)
    goal = (round(sum(widths) - 1.0, 6), _snap(float(rng.uniform(0.9, height - 0.9))))
    doors = []
    for k, x in enumerate(np.cumsum(widths[:-1])):
        crossing = start[1] + (goal[1] - start[1]) * (x - start[0]) / (goal[0] - start[0])
        closed = unreachable and k == rooms - 2
        doors.append(_opening(rng, (0.0, height), _width(rng, CLOSED_WIDTHS if closed else DOOR_WIDTHS), crossing))
    kind = "rooms_closed" if unreachable else "rooms"
    return rooms_layout(widths, height, doors, start, goal, name or f"{kind}{rooms}_seed{seed}")


def corridor_world(seed: int, unreachable: bool = False, name: str | None = None) -> World:
    """An 8–10 m × 4.5–6 m arena cut in two by a solid barrier 1–2.5 m thick, pierced by a
    straight corridor 0.8–0.9 m wide off the M-line. Start left, goal right.
    `unreachable`: the corridor is 0.3–0.45 m wide."""
    rng = np.random.default_rng([seed, 2])
    size = (_snap(float(rng.uniform(8.0, 10.0))), _snap(float(rng.uniform(4.5, 6.0))))
    w, h = size
    length = _snap(float(rng.uniform(1.0, 2.5)))
    x0 = _snap(float(rng.uniform(2.5, w - 2.5 - length)))
    start = (1.0, _snap(float(rng.uniform(0.9, h - 0.9))), 0.0)
    goal = (w - 1.0, _snap(float(rng.uniform(0.9, h - 0.9))))
    mid = x0 + 0.5 * length
    crossing = start[1] + (goal[1] - start[1]) * (mid - start[0]) / (goal[0] - start[0])
    width = _width(rng, CLOSED_WIDTHS if unreachable else CORRIDOR_WIDTHS)
    lo, hi = _opening(rng, (0.0, h), width, crossing)
    cx = x0 + 0.5 * length
    boxes = (Box((cx, 0.5 * lo), (length, lo)), Box((cx, 0.5 * (hi + h)), (length, h - hi)))
    kind = "corridor_closed" if unreachable else "corridor"
    return World(name=name or f"{kind}_seed{seed}", size=size, start=start, goal=goal, boxes=boxes)


def clutter_world(seed: int, count: int = 12, size: tuple[float, float] = (8.0, 6.0), unreachable: bool = False,
                  name: str | None = None) -> World:
    """`count` boxes (0.3–1.2 m, any yaw) and cylinders (r 0.15–0.4 m) at random in a walled
    arena, 40% of them within 0.6 m of the M-line; start and goal in opposite corners;
    redrawn until the goal is `reachable`.
    `unreachable`: the goal is then penned in by four walls 1.6 m apart."""
    w, h = size
    start, goal = (0.8, 0.8, 0.0), (w - 0.8, h - 0.8)
    pen: list[Wall] = []
    if unreachable:
        gx, gy, r = goal[0] - 0.2, goal[1] - 0.2, 0.8
        corners = [(gx - r, gy - r), (gx + r, gy - r), (gx + r, gy + r), (gx - r, gy + r)]
        pen = [Wall(corners[i], corners[(i + 1) % 4]) for i in range(4)]
        goal = (gx, gy)
    for attempt in range(200):
        rng = np.random.default_rng([seed, count, 3, attempt])
        boxes: list[Box] = []
        cylinders: list[Cylinder] = []
        line = np.subtract(goal, start[:2])
        normal = np.array([-line[1], line[0]]) / np.hypot(*line)
        while len(boxes) + len(cylinders) < count:
            if rng.random() < 0.4:
                c = np.add(start[:2], rng.uniform(0.15, 0.85) * line) + rng.uniform(-0.6, 0.6) * normal
            else:
                c = rng.uniform([0.6, 0.6], [w - 0.6, h - 0.6])
            if min(math.dist(c, start[:2]), math.dist(c, goal)) < 1.3 + (1.0 if unreachable else 0.0):
                continue
            if rng.random() < 0.6:
                sx, sy = rng.uniform(0.3, 1.2, size=2)
                boxes.append(Box((float(c[0]), float(c[1])), (float(sx), float(sy)), float(rng.uniform(0, math.pi))))
            else:
                cylinders.append(Cylinder((float(c[0]), float(c[1])), float(rng.uniform(0.15, 0.4))))
        kind = "clutter_closed" if unreachable else "clutter"
        world = World(name=name or f"{kind}_seed{seed}", size=size, start=start, goal=goal, walls=tuple(pen),
                      boxes=tuple(boxes), cylinders=tuple(cylinders))
        open_goal = world if not unreachable else replace(world, walls=())
        if start_is_free(world) and reachable(open_goal):
            return world
    raise ConfigError(f"clutter_world: no reachable layout for seed {seed} in 200 draws")


def _office_walls(x0: float, y0: float, x1: float, y1: float, side: str, door: tuple[float, float],
                  t: float = DEFAULT_WALL_THICKNESS) -> list[Wall]:
    """The four walls of an office whose outer faces are the rectangle (x0, y0)-(x1, y1),
    with a door in the `side` wall ("south" | "north" | "west" | "east") whose faces lie at
    door = (low, high) along that wall."""
    h = 0.5 * t
    a, b, c, d = (round(v, 6) for v in (x0 + h, y0 + h, x1 - h, y1 - h))  # the walls' centre lines
    sides = {"south": ((a, b), (c, b)), "north": ((a, d), (c, d)), "west": ((a, b), (a, d)), "east": ((c, b), (c, d))}
    walls: list[Wall] = []
    for name, (p, q) in sides.items():
        if name != side:
            walls.append(Wall(p, q, t))
            continue
        along = 0 if name in ("south", "north") else 1
        lo_end, hi_end = list(p), list(q)
        lo_end[along], hi_end[along] = door[0] - h, door[1] + h
        walls += [Wall(p, (round(lo_end[0], 6), round(lo_end[1], 6)), t),
                  Wall((round(hi_end[0], 6), round(hi_end[1], 6)), q, t)]
    return walls


def _pillars(rng: np.random.Generator, width: float, height: float) -> list[Cylinder]:
    """Pillars of PILLAR_RADIUS against the inside of the outer walls, PILLAR_SPACING apart,
    none within 1.2 m of a corner."""
    out: list[Cylinder] = []
    r = PILLAR_RADIUS
    for length, place in ((width, lambda s: [(s, r), (s, height - r)]), (height, lambda s: [(r, s), (width - r, s)])):
        for side in range(2):
            s = 1.2 + float(rng.uniform(0.0, 0.5))
            while s <= length - 1.2:
                x, y = place(_snap(s))[side]
                out.append(Cylinder((round(x, 6), round(y, 6)), r))
                s += float(rng.uniform(*PILLAR_SPACING))
    return out


def loops_world(seed: int, blocks: int = 1, offices: bool = False, name: str | None = None) -> World:
    """A room with `blocks` rectangular blocks in a row in its middle, so that the corridors
    round them (1.2–1.6 m wide, `LOOP_CORRIDOR_WIDTHS`) form `blocks` independent cycles: a
    SLAM test bed, where the robot comes back to places it mapped long before.

    Blocks are 3.5–5.5 m long (3.0–4.0 m when there are several, 2.5–3.5 m for offices) and
    2.5–3.5 m deep. `offices`: each
    block is a hollow office of four walls (`OFFICE_WALL_THICKNESS`) with one door 1.0–1.2 m wide (`OFFICE_DOOR_WIDTHS`) in
    a random side, at least 0.4 m from its corners. Pillars (`PILLAR_RADIUS`) stand against
    the outer walls every 1.5–2.5 m, leaving at least 1.0 m clear: a sonar meeting a long wall
    obliquely hears nothing, a round pillar echoes from any side, so the corridors are
    mapped (and scans matched) with the robot's own sensors too. (Pillars at the blocks'
    corners were tried: the sonar cones smear them across the corridor in the map, and the
    explorer stopped at 42 % of the loop.) Start in the lower-left corner facing +x, goal in
    the upper-right corner."""
    if blocks < 1:
        raise ConfigError(f"loops_world: blocks = {blocks}: expected at least 1")
    rng = np.random.default_rng([seed, blocks, int(offices), 4])
    length = (2.5, 3.5) if offices else ((3.5, 5.5) if blocks == 1 else (3.0, 4.0))
    xs = [_width(rng, LOOP_CORRIDOR_WIDTHS)]
    sizes = []
    for _ in range(blocks):
        sizes.append(_snap(float(rng.uniform(*length))))
        xs.append(_width(rng, LOOP_CORRIDOR_WIDTHS))
    depth = _snap(float(rng.uniform(2.5, 3.5)))
    below, above = _width(rng, LOOP_CORRIDOR_WIDTHS), _width(rng, LOOP_CORRIDOR_WIDTHS)
    width, height = round(sum(xs) + sum(sizes), 6), round(below + depth + above, 6)
    walls: list[Wall] = []
    boxes: list[Box] = []
    x = xs[0]
    for size, gap in zip(sizes, xs[1:], strict=True):
        x0, x1, y0, y1 = x, round(x + size, 6), below, round(below + depth, 6)
        if offices:
            side = ("south", "north", "west", "east")[int(rng.integers(4))]
            span = (x0, x1) if side in ("south", "north") else (y0, y1)
            door_w = _width(rng, OFFICE_DOOR_WIDTHS)
            low = _snap(float(rng.uniform(span[0] + 0.4, span[1] - 0.4 - door_w)))
            walls += _office_walls(x0, y0, x1, y1, side, (low, _snap(low + door_w)), OFFICE_WALL_THICKNESS)
        else:
            boxes.append(Box((round(0.5 * (x0 + x1), 6), round(0.5 * (y0 + y1), 6)), (size, depth)))
        x = round(x1 + gap, 6)
    kind = "office" if offices else "loop"
    return World(name=name or f"{kind}{blocks}_seed{seed}", size=(width, height), start=(0.6, 0.6, 0.0),
                 goal=(round(width - 0.6, 6), round(height - 0.6, 6)), walls=tuple(walls), boxes=tuple(boxes),
                 cylinders=tuple(_pillars(rng, width, height)))


def cycles(world: World, radius: float = REACH_RADIUS, resolution: float = GRID) -> int:
    """How many independent cycles the space a disc of `radius` can reach from the start has:
    the obstacles (inflated by `radius`) it surrounds, which touch neither the outer walls nor
    each other. A loops world with N blocks has N."""
    from scipy import ndimage

    occ = world.occupancy(resolution).inflated(radius)
    start = tuple(int(v) for v in occ.cell_of(world.start[:2]))
    labels, _ = ndimage.label(~occ.grid)
    reach = labels == labels[start]
    walls, count = ndimage.label(~reach)
    border = set(np.unique(np.concatenate([walls[0], walls[-1], walls[:, 0], walls[:, -1]]))) - {0}
    return int(count - len(border))


def image_world(world: World, yaml_path: str | Path, resolution: float = GRID, image_format: str = "pgm") -> World:
    """Rasterise `world`'s static shapes into a map_server map (NAME.yaml + NAME.pgm|png) and
    return the world that consists of that image only (same size, start and goal; the outer
    walls are in the image). Its [image] path is the YAML's file name, so a world file saved
    beside the YAML (`dump_world`) finds it."""
    occ = world.occupancy(resolution)
    yaml_file, _ = save_map(occ.to_gridmap(), yaml_path, image_format=image_format)
    return World(
        name=f"{world.name}_image" if not world.name.endswith("_image") else world.name,
        size=world.size,
        start=world.start,
        goal=world.goal,
        image_boxes=tuple(map_boxes(yaml_file)),
        image=yaml_file.name,
        outer_walls=False,
    )


Generator = Callable[[int], World]

# family name -> (generator of a seeded world, whether its goal is reachable)
FAMILIES: dict[str, tuple[Generator, bool]] = {
    "two_rooms": (lambda seed: rooms_world(seed, rooms=2), True),
    "three_rooms": (lambda seed: rooms_world(seed, rooms=3), True),
    "corridor": (corridor_world, True),
    "clutter": (clutter_world, True),
    "loop": (lambda seed: loops_world(seed, blocks=1), True),
    "loops": (lambda seed: loops_world(seed, blocks=2), True),
    "office": (lambda seed: loops_world(seed, blocks=2, offices=True), True),
    "rooms_closed": (lambda seed: rooms_world(seed, rooms=2, unreachable=True), False),
    "corridor_closed": (lambda seed: corridor_world(seed, unreachable=True), False),
    "clutter_closed": (lambda seed: clutter_world(seed, unreachable=True), False),
}

# One benchmark round: which family, in order; 20 reachable goals and 4 unreachable ones.
_ROUND = ("two_rooms", "three_rooms", "corridor", "clutter", "two_rooms", "three_rooms", "corridor", "clutter",
          "two_rooms", "three_rooms", "corridor", "clutter", "two_rooms", "three_rooms", "corridor", "clutter",
          "two_rooms", "three_rooms", "corridor", "clutter",
          "rooms_closed", "corridor_closed", "clutter_closed", "rooms_closed")


def generate(family: str, seed: int) -> World:
    """One world of a family in FAMILIES."""
    if family not in FAMILIES:
        raise ConfigError(f"world family {family!r}: expected one of {', '.join(FAMILIES)}")
    return FAMILIES[family][0](seed)


def benchmark_worlds(count: int = 24, seed: int = 0) -> list[tuple[World, bool]]:
    """`count` seeded worlds, each with whether its goal is reachable: families in turn
    (4 of every 24 unreachable), the k-th world of a family drawn with seed `seed + k`."""
    if count < 1:
        raise ConfigError(f"benchmark_worlds: count = {count}: expected >= 1")
    out = []
    used: dict[str, int] = {}
    for i in range(count):
        family = _ROUND[i % len(_ROUND)]
        k = used.get(family, 0)
        used[family] = k + 1
        world = generate(family, seed + k)
        out.append((replace(world, name=f"{family}_seed{seed + k}"), FAMILIES[family][1]))
    return out
