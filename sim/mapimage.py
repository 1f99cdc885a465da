"""ROS map_server maps (YAML + PGM/PNG image) read as occupied cells and merged into boxes.

Only the flat `key: value` YAML that map_server writes is understood (image, resolution,
origin, negate, occupied_thresh, free_thresh, mode), so no YAML library is needed.
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from omnizen.sim.world import DEFAULT_HEIGHT, Box
from omnizen.stack.errors import ConfigError


@dataclass(frozen=True)
class MapImage:
    """Occupied cells of a map image; `occupied[row, col]` with row 0 at the bottom (min y)."""

    occupied: npt.NDArray[np.bool_]
    resolution: float
    origin: tuple[float, float, float]  # pose of the lower-left pixel's corner (x, y, yaw)
    source: str


def _parse_flat_yaml(text: str, source: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        key, sep, value = line.partition(":")
        if not sep:
            raise ConfigError(f"{source}:{n}: expected 'key: value', got {line!r}")
        value = value.strip()
        try:
            out[key.strip()] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key.strip()] = value.strip("'\"")
    return out


def _number(doc: dict[str, object], key: str, source: str, default: float | None = None) -> float:
    v = doc.get(key, default)
    if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
        raise ConfigError(f"{source}: '{key}' = {doc.get(key)!r}: expected a number")
    return float(v)


def load_map_image(yaml_path: str | Path) -> MapImage:
    """Read a map_server YAML and its image; cells with occupancy > occupied_thresh are occupied."""
    p = Path(yaml_path)
    try:
        doc = _parse_flat_yaml(p.read_text(), str(p))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read map YAML: {exc.strerror}") from exc
    image = doc.get("image")
    if not isinstance(image, str):
        raise ConfigError(f"{p}: 'image' = {image!r}: expected the image file name")
    resolution = _number(doc, "resolution", str(p))
    if resolution <= 0:
        raise ConfigError(f"{p}: 'resolution' = {resolution}: expected a positive number")
    origin = doc.get("origin", [0.0, 0.0, 0.0])
    if not (isinstance(origin, list | tuple) and len(origin) == 3 and all(isinstance(v, int | float) for v in origin)):
        raise ConfigError(f"{p}: 'origin' = {origin!r}: expected [x, y, yaw]")
    thresh = _number(doc, "occupied_thresh", str(p), 0.65)
    negate = int(_number(doc, "negate", str(p), 0))
    img_path = Path(image) if Path(image).is_absolute() else p.parent / image
    try:
        from PIL import Image  # pillow comes with matplotlib

        with Image.open(img_path) as im:
            pixels = np.asarray(im.convert("L"), dtype=np.float64)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read map image {img_path}: {exc}") from exc
    # map_server: p = (255 - v) / 255, or v / 255 when negated; p > occupied_thresh is occupied.
    occ_prob = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
    occupied = np.flipud(occ_prob > thresh)
    return MapImage(occupied, resolution, (float(origin[0]), float(origin[1]), float(origin[2])), str(p))


def merge_cells(occupied: npt.NDArray[np.bool_]) -> list[tuple[int, int, int, int]]:
    """Cover the True cells with few axis-aligned rectangles (row0, col0, rows, cols).

    Each row is split into runs of True cells; a run identical in columns to one in the
    previous row extends that rectangle upward. Exact cover, no overlap.
    """
    occ = np.asarray(occupied, dtype=bool)
    done: list[tuple[int, int, int, int]] = []
    open_: dict[tuple[int, int], int] = {}  # (col0, cols) -> row0
    for r in range(occ.shape[0] + 1):
        runs: set[tuple[int, int]] = set()
        if r < occ.shape[0]:
            padded = np.concatenate([[False], occ[r], [False]]).astype(np.int8)
            edges = np.flatnonzero(np.diff(padded))
            runs = {(int(a), int(b - a)) for a, b in zip(edges[::2], edges[1::2], strict=True)}
        for key in list(open_):
            if key not in runs:
                row0 = open_.pop(key)
                done.append((row0, key[0], r - row0, key[1]))
        for key in runs:
            open_.setdefault(key, r)
    return done


def occupied_boxes(m: MapImage, height: float = DEFAULT_HEIGHT) -> list[Box]:
    """The map's occupied cells as a few world boxes (the map origin's yaw is honoured)."""
    ox, oy, yaw = m.origin
    c, s = math.cos(yaw), math.sin(yaw)
    boxes = []
    for row0, col0, rows, cols in merge_cells(m.occupied):
        lx = (col0 + 0.5 * cols) * m.resolution
        ly = (row0 + 0.5 * rows) * m.resolution
        center = (ox + c * lx - s * ly, oy + s * lx + c * ly)
        boxes.append(Box(center, (cols * m.resolution, rows * m.resolution), yaw, height))
    return boxes
