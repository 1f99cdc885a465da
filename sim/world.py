"""World files: a TOML description of an arena and its obstacles, parsed into a `World`.

A world is a rectangular arena x ∈ [0, W], y ∈ [0, H] (outer walls sit just outside it),
a start pose, an optional goal, static obstacles (walls, boxes, cylinders, cells of a ROS map
image) and moving obstacles. The format is documented in docs/worlds.md.

Everything static is reduced to two primitives, oriented boxes and upright cylinders, so the
MuJoCo model, the occupancy raster and the plots all read the same shapes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from omnizen.sim.mapimage import map_boxes
from omnizen.sim.shapes import DEFAULT_HEIGHT, Box
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import config_path
from omnizen.stack.runtime.configfile import read_toml
from omnizen.stack.runtime.errors import ConfigError

FloatArray = npt.NDArray[np.float64]

DEFAULT_WALL_THICKNESS = 0.05
MOVER_SHAPES = ("cylinder", "box")


@dataclass(frozen=True)
class Wall:
    """A straight wall from `start` to `end` (its centre line).

    It is a box `thickness` wide whose ends extend thickness/2 past both end points, so
    walls that meet at an end point close the corner.
    """

    start: tuple[float, float]
    end: tuple[float, float]
    thickness: float = DEFAULT_WALL_THICKNESS
    height: float = DEFAULT_HEIGHT

    def as_box(self) -> Box:
        (x0, y0), (x1, y1) = self.start, self.end
        length = math.hypot(x1 - x0, y1 - y0)
        return Box(
            center=(0.5 * (x0 + x1), 0.5 * (y0 + y1)),
            size=(length + self.thickness, self.thickness),
            yaw=math.atan2(y1 - y0, x1 - x0),
            height=self.height,
        )


@dataclass(frozen=True)
class Cylinder:
    center: tuple[float, float]
    radius: float
    height: float = DEFAULT_HEIGHT


@dataclass(frozen=True)
class Mover:
    """A moving obstacle following its waypoints at constant speed.

    `loop=True` goes round the closed polygon (last waypoint back to the first);
    `loop=False` goes back and forth along the open polyline.
    """

    shape: str  # "cylinder" or "box"
    waypoints: tuple[tuple[float, float], ...]
    speed: float
    radius: float = 0.0  # cylinder
    size: tuple[float, float] = (0.0, 0.0)  # box, full extents
    height: float = DEFAULT_HEIGHT
    loop: bool = True

    def _path(self) -> tuple[FloatArray, FloatArray]:
        pts = np.asarray(self.waypoints, dtype=np.float64)
        if self.loop:
            pts = np.vstack([pts, pts[:1]])
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        return pts, arc

    def position(self, t: float) -> tuple[float, float]:
        """Centre (x, y) at time t (s)."""
        pts, arc = self._path()
        total = arc[-1]
        if total <= 0.0 or self.speed == 0.0:
            return (float(pts[0, 0]), float(pts[0, 1]))
        s = self.speed * t
        s = s % total if self.loop else total - abs(s % (2 * total) - total)
        return (float(np.interp(s, arc, pts[:, 0])), float(np.interp(s, arc, pts[:, 1])))


@dataclass(frozen=True)
class OccupancyGrid:
    """A boolean raster of the static obstacles, laid out like a ROS OccupancyGrid.

    `grid[row, col]` covers x ∈ origin.x + [col, col+1)·resolution, y likewise with row, so
    row 0 is the bottom (smallest y). True means some obstacle overlaps the cell.
    """

    grid: npt.NDArray[np.bool_]
    resolution: float
    origin: tuple[float, float]

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.grid.shape[0]), int(self.grid.shape[1]))

    def cell_of(self, xy: npt.ArrayLike) -> npt.NDArray[np.intp]:
        """(row, col) indices of world points, shape (..., 2); not clipped to the grid."""
        p = np.asarray(xy, dtype=np.float64)
        col = np.floor((p[..., 0] - self.origin[0]) / self.resolution)
        row = np.floor((p[..., 1] - self.origin[1]) / self.resolution)
        return np.stack([row, col], axis=-1).astype(np.intp)

    def cell_centers(self) -> tuple[FloatArray, FloatArray]:
        """x and y of every cell centre, each of shape grid.shape."""
        ny, nx = self.grid.shape
        xs = self.origin[0] + (np.arange(nx) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(ny) + 0.5) * self.resolution
        gx, gy = np.meshgrid(xs, ys)
        return gx, gy

    def to_gridmap(self) -> GridMap:
        """The same raster as the stack's GridMap (occupied 100, free 0, frame map)."""
        return GridMap.from_occupancy(self.grid, self.resolution, (self.origin[0], self.origin[1], 0.0))

    def connects(self, a: npt.ArrayLike, b: npt.ArrayLike) -> bool:
        """Whether the free cells join the points a and b (x, y): both free and 4-connected.

        On `inflated(r)`, whether a disc of radius r can move from a to b. Points off the
        grid are not free.
        """
        from scipy import ndimage

        labels, _ = ndimage.label(~self.grid)
        ends = []
        for p in (a, b):
            row, col = (int(v) for v in self.cell_of(p))
            inside = 0 <= row < self.grid.shape[0] and 0 <= col < self.grid.shape[1]
            ends.append(int(labels[row, col]) if inside else 0)
        return ends[0] > 0 and ends[0] == ends[1]

    def inflated(self, radius: float) -> OccupancyGrid:
        """The grid with every obstacle grown by `radius` (m): the robot's configuration space."""
        from scipy.ndimage import binary_dilation

        k = int(math.ceil(radius / self.resolution - 1e-9))
        yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
        disc = np.hypot(xx, yy) * self.resolution <= radius + 1e-9
        return OccupancyGrid(binary_dilation(self.grid, structure=disc), self.resolution, self.origin)


@dataclass(frozen=True)
class World:
    """A parsed world file. Static shapes are in `boxes` and `cylinders` (walls included)."""

    name: str
    size: tuple[float, float]
    start: tuple[float, float, float]
    goal: tuple[float, float] | None = None
    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()
    cylinders: tuple[Cylinder, ...] = ()
    movers: tuple[Mover, ...] = ()
    image_boxes: tuple[Box, ...] = ()  # cells of an [image] map merged into boxes
    image: str | None = None  # map YAML path as written in the file
    outer_walls: bool = True
    outer_thickness: float = DEFAULT_WALL_THICKNESS
    outer_height: float = DEFAULT_HEIGHT
    source: str = "<world>"
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def border_walls(self) -> tuple[Wall, ...]:
        """The four outer walls, their inner faces on the arena edges."""
        if not self.outer_walls:
            return ()
        w, h = self.size
        o = 0.5 * self.outer_thickness
        t, ht = self.outer_thickness, self.outer_height
        return (
            Wall((0.0, -o), (w, -o), t, ht),
            Wall((w + o, 0.0), (w + o, h), t, ht),
            Wall((w, h + o), (0.0, h + o), t, ht),
            Wall((-o, h), (-o, 0.0), t, ht),
        )

    def static_boxes(self) -> tuple[Box, ...]:
        """Every static box: outer walls, walls, boxes and image cells."""
        walls = self.border_walls() + self.walls
        return tuple(w.as_box() for w in walls) + self.boxes + self.image_boxes

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the arena and everything static in it."""
        pts = [np.array([[0.0, 0.0], list(self.size)])]
        pts += [b.corners() for b in self.static_boxes()]
        pts += [np.array([c.center]) + [[-c.radius, -c.radius], [c.radius, c.radius]] for c in self.cylinders]
        allp = np.vstack(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def occupancy(self, resolution: float = 0.05, pad: float = 0.0) -> OccupancyGrid:
        """Rasterise every static shape (movers excluded) into a boolean grid.

        A cell is occupied when a shape overlaps its square (exact box/square and
        circle/square overlap tests), so walls thinner than a cell are never lost. The grid
        covers `bounds()` plus `pad`, snapped outward to whole cells from the arena origin.
        """
        if not resolution > 0:
            raise ConfigError(f"{self.source}: occupancy resolution must be > 0, got {resolution}")
        xmin, ymin, xmax, ymax = self.bounds()
        x0 = math.floor((xmin - pad) / resolution + 1e-9) * resolution
        y0 = math.floor((ymin - pad) / resolution + 1e-9) * resolution
        nx = int(math.ceil((xmax + pad - x0) / resolution - 1e-9))
        ny = int(math.ceil((ymax + pad - y0) / resolution - 1e-9))
        out = OccupancyGrid(np.zeros((ny, nx), dtype=bool), resolution, (x0, y0))
        gx, gy = out.cell_centers()
        half = 0.5 * resolution
        eps = 1e-9  # faces that only touch a cell edge do not occupy the cell
        grid = out.grid
        for b in self.static_boxes():
            c, s = abs(math.cos(b.yaw)), abs(math.sin(b.yaw))
            hx, hy = 0.5 * b.size[0], 0.5 * b.size[1]
            dx, dy = gx - b.center[0], gy - b.center[1]
            du = dx * math.cos(b.yaw) + dy * math.sin(b.yaw)
            dv = -dx * math.sin(b.yaw) + dy * math.cos(b.yaw)
            cell_proj = half * (c + s)
            # Separating-axis test on the two world axes and the two box axes.
            grid |= (
                (np.abs(dx) < hx * c + hy * s + half - eps)
                & (np.abs(dy) < hx * s + hy * c + half - eps)
                & (np.abs(du) < hx + cell_proj - eps)
                & (np.abs(dv) < hy + cell_proj - eps)
            )
        for cyl in self.cylinders:
            qx = np.clip(cyl.center[0], gx - half, gx + half)
            qy = np.clip(cyl.center[1], gy - half, gy + half)
            grid |= np.hypot(qx - cyl.center[0], qy - cyl.center[1]) < cyl.radius - eps
        return out

    def segments(self, circle_sides: int = 24) -> FloatArray:
        """Outline edges of every static shape, shape (N, 2, 2): [[x0, y0], [x1, y1]] rows."""
        polys = [b.corners() for b in self.static_boxes()]
        ang = np.linspace(0.0, 2 * np.pi, circle_sides, endpoint=False)
        ring = np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        polys += [np.asarray(c.center) + c.radius * ring for c in self.cylinders]
        if not polys:
            return np.zeros((0, 2, 2))
        return np.concatenate([np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in polys])


# --------------------------------------------------------------------------- parsing


class _Reader:
    """Typed access to one TOML table, with errors that name file, key and expectation."""

    def __init__(self, table: Any, source: str, where: str) -> None:
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {where} must be a table, got {type(table).__name__}")
        self.t, self.source, self.where = table, source, where

    def _fail(self, key: str, expected: str) -> ConfigError:
        value = self.t.get(key)
        return ConfigError(
            f"{self.source}: {self.where}.{key} = {value!r}: expected {expected}"
            if key in self.t
            else f"{self.source}: {self.where} is missing key '{key}' ({expected})"
        )

    def has(self, key: str) -> bool:
        return key in self.t

    def number(self, key: str, default: float | None = None, positive: bool = False) -> float:
        expected = "a positive number" if positive else "a number"
        if key not in self.t:
            if default is None:
                raise self._fail(key, expected)
            return default
        v = self.t[key]
        ok = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        if not ok or (positive and v <= 0):
            raise self._fail(key, expected)
        return float(v)

    def vector(self, key: str, n: int, required: bool = True) -> tuple[float, ...] | None:
        expected = f"a list of {n} numbers"
        if key not in self.t:
            if required:
                raise self._fail(key, expected)
            return None
        v = self.t[key]
        if not (
            isinstance(v, list)
            and len(v) == n
            and all(isinstance(e, int | float) and not isinstance(e, bool) and math.isfinite(e) for e in v)
        ):
            raise self._fail(key, expected)
        return tuple(float(e) for e in v)

    def points(self, key: str, min_count: int) -> tuple[tuple[float, float], ...]:
        expected = f"a list of at least {min_count} [x, y] points"
        v = self.t.get(key)
        if not isinstance(v, list) or len(v) < min_count:
            raise self._fail(key, expected)
        out = []
        for p in v:
            if not (isinstance(p, list) and len(p) == 2 and all(isinstance(e, int | float) and not isinstance(e, bool) for e in p)):
                raise self._fail(key, expected)
            out.append((float(p[0]), float(p[1])))
        return tuple(out)

    def string(self, key: str, default: str | None = None, choices: tuple[str, ...] = ()) -> str:
        expected = "one of " + ", ".join(repr(c) for c in choices) if choices else "a string"
        if key not in self.t:
            if default is None:
                raise self._fail(key, expected)
            return default
        v = self.t[key]
        if not isinstance(v, str) or (choices and v not in choices):
            raise self._fail(key, expected)
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.t.get(key, default)
        if not isinstance(v, bool):
            raise self._fail(key, "true or false")
        return v

    def check_keys(self, allowed: set[str]) -> None:
        unknown = sorted(set(self.t) - allowed)
        if unknown:
            raise ConfigError(
                f"{self.source}: {self.where} has unknown key(s) {', '.join(unknown)}; "
                f"expected some of {', '.join(sorted(allowed))}"
            )


def _array(doc: dict[str, Any], key: str, source: str) -> list[_Reader]:
    items = doc.get(key, [])
    if not isinstance(items, list):
        raise ConfigError(f"{source}: '{key}' must be an array of tables ([[{key}]])")
    return [_Reader(t, source, f"{key}[{i}]") for i, t in enumerate(items)]


_TOP_KEYS = {"world", "start", "goal", "walls", "boxes", "cylinders", "movers", "image"}


def parse_world(doc: dict[str, Any], source: str = "<world>", base_dir: Path | None = None) -> World:
    """Build a World from a parsed TOML document; `base_dir` resolves relative image paths."""
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown table(s) {', '.join(unknown)}; expected {', '.join(sorted(_TOP_KEYS))}")
    if "world" not in doc:
        raise ConfigError(f"{source}: missing table [world]")
    w = _Reader(doc["world"], source, "[world]")
    w.check_keys({"name", "size", "outer_walls", "wall_thickness", "wall_height"})
    size = w.vector("size", 2)
    assert size is not None
    if not all(v > 0 for v in size):
        raise ConfigError(f"{source}: [world].size = {list(size)}: expected two positive numbers [W, H]")
    if "start" not in doc:
        raise ConfigError(f"{source}: missing table [start] (pose = [x, y, yaw])")
    st = _Reader(doc["start"], source, "[start]")
    st.check_keys({"pose"})
    start = st.vector("pose", 3)
    assert start is not None
    goal = None
    if "goal" in doc:
        g = _Reader(doc["goal"], source, "[goal]")
        g.check_keys({"position"})
        goal = g.vector("position", 2)

    thickness = w.number("wall_thickness", DEFAULT_WALL_THICKNESS, positive=True)
    wall_height = w.number("wall_height", DEFAULT_HEIGHT, positive=True)
    walls = []
    for r in _array(doc, "walls", source):
        r.check_keys({"from", "to", "thickness", "height"})
        a, b = r.vector("from", 2), r.vector("to", 2)
        assert a is not None and b is not None
        if a == b:
            raise ConfigError(f"{source}: {r.where}: 'from' and 'to' are the same point {list(a)}")
        walls.append(
            Wall((a[0], a[1]), (b[0], b[1]), r.number("thickness", thickness, positive=True),
                 r.number("height", wall_height, positive=True))
        )
    boxes = []
    for r in _array(doc, "boxes", source):
        r.check_keys({"center", "size", "yaw", "height"})
        c, s = r.vector("center", 2), r.vector("size", 2)
        assert c is not None and s is not None
        if not all(v > 0 for v in s):
            raise ConfigError(f"{source}: {r.where}.size = {list(s)}: expected two positive numbers")
        boxes.append(Box((c[0], c[1]), (s[0], s[1]), r.number("yaw", 0.0), r.number("height", wall_height, positive=True)))
    cylinders = []
    for r in _array(doc, "cylinders", source):
        r.check_keys({"center", "radius", "height"})
        c = r.vector("center", 2)
        assert c is not None
        cylinders.append(
            Cylinder((c[0], c[1]), r.number("radius", positive=True), r.number("height", wall_height, positive=True))
        )
    movers = []
    for r in _array(doc, "movers", source):
        r.check_keys({"shape", "radius", "size", "waypoints", "speed", "height", "loop"})
        shape = r.string("shape", "cylinder", MOVER_SHAPES)
        radius = r.number("radius", positive=True) if shape == "cylinder" else 0.0
        msize = r.vector("size", 2) if shape == "box" else None
        movers.append(
            Mover(
                shape=shape,
                waypoints=r.points("waypoints", 1),
                speed=r.number("speed", 0.0),
                radius=radius,
                size=(msize[0], msize[1]) if msize else (0.0, 0.0),
                height=r.number("height", wall_height, positive=True),
                loop=r.boolean("loop", True),
            )
        )
    image, image_boxes = None, ()
    if "image" in doc:
        im = _Reader(doc["image"], source, "[image]")
        im.check_keys({"map", "height"})
        image = im.string("map")
        p = Path(image)
        if not p.is_absolute():
            p = (base_dir or Path.cwd()) / p
        image_boxes = tuple(map_boxes(p, im.number("height", wall_height, positive=True)))
    return World(
        name=w.string("name", Path(source).stem),
        size=(size[0], size[1]),
        start=(start[0], start[1], start[2]),
        goal=(goal[0], goal[1]) if goal else None,
        walls=tuple(walls),
        boxes=tuple(boxes),
        cylinders=tuple(cylinders),
        movers=tuple(movers),
        image_boxes=image_boxes,
        image=image,
        outer_walls=w.boolean("outer_walls", True),
        outer_thickness=thickness,
        outer_height=wall_height,
        source=source,
        raw=doc,
    )


def resolve_world(name_or_path: str | Path) -> Path:
    """Path of a world: an existing file path, or the name of a shipped world ('maze')."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    if p.suffix == "" and p.parent == Path("."):
        shipped = config_path(f"worlds/{p.name}.toml")
        if shipped.is_file():
            return shipped
    names = ", ".join(shipped_worlds())
    raise ConfigError(f"{name_or_path}: no such world file and no shipped world of that name (shipped: {names})")


def shipped_worlds() -> list[str]:
    """Names of the worlds in configs/worlds/."""
    return sorted(p.stem for p in config_path("worlds").glob("*.toml"))


def load_world(name_or_path: str | Path) -> World:
    """Load a world by shipped name or file path."""
    p = resolve_world(name_or_path)
    return parse_world(read_toml(p, "world file"), str(p), p.parent)


# --------------------------------------------------------------------------- writing


def _num(v: float) -> str:
    return repr(round(float(v), 6))


def _vec(v: Any) -> str:
    return "[" + ", ".join(_num(e) for e in v) + "]"


def dump_world(world: World, header: str = "") -> str:
    """TOML text of a world (image cells are written back as the [image] reference)."""
    out = [f"# {line}" for line in header.splitlines()]
    out += ["[world]", f'name = "{world.name}"', f"size = {_vec(world.size)}"]
    if not world.outer_walls:
        out.append("outer_walls = false")
    if world.outer_thickness != DEFAULT_WALL_THICKNESS:
        out.append(f"wall_thickness = {_num(world.outer_thickness)}")
    if world.outer_height != DEFAULT_HEIGHT:
        out.append(f"wall_height = {_num(world.outer_height)}")
    out += ["", "[start]", f"pose = {_vec(world.start)}"]
    if world.goal is not None:
        out += ["", "[goal]", f"position = {_vec(world.goal)}"]
    if world.image is not None:
        out += ["", "[image]", f'map = "{world.image}"']
    for wall in world.walls:
        out += ["", "[[walls]]", f"from = {_vec(wall.start)}", f"to = {_vec(wall.end)}"]
        if wall.thickness != world.outer_thickness:
            out.append(f"thickness = {_num(wall.thickness)}")
        if wall.height != world.outer_height:
            out.append(f"height = {_num(wall.height)}")
    for b in world.boxes:
        out += ["", "[[boxes]]", f"center = {_vec(b.center)}", f"size = {_vec(b.size)}", f"yaw = {_num(b.yaw)}"]
        if b.height != world.outer_height:
            out.append(f"height = {_num(b.height)}")
    for c in world.cylinders:
        out += ["", "[[cylinders]]", f"center = {_vec(c.center)}", f"radius = {_num(c.radius)}"]
        if c.height != world.outer_height:
            out.append(f"height = {_num(c.height)}")
    for m in world.movers:
        out += ["", "[[movers]]", f'shape = "{m.shape}"']
        out.append(f"radius = {_num(m.radius)}" if m.shape == "cylinder" else f"size = {_vec(m.size)}")
        out.append("waypoints = [" + ", ".join(_vec(p) for p in m.waypoints) + "]")
        out.append(f"speed = {_num(m.speed)}")
        if not m.loop:
            out.append("loop = false")
    return "\n".join(out) + "\n"
