"""ROS map_server map files: an image (PGM/PNG/...) plus a YAML description, read and written.

The format is exactly ROS map_server's (and Nav2's), so maps move between omnizen and ROS tools
unchanged. YAML keys: `image` (relative to the YAML file or absolute), `resolution` (m/pixel),
`origin` [x, y, yaw] of the lower-left pixel, `negate` (0/1), `occupied_thresh`, `free_thresh`
and the optional `mode` (trinary | scale | raw; default trinary).

Reading a pixel of 8-bit colour value x (colour channels averaged): p = (255 - x) / 255
(p = x / 255 when negate), then
- trinary: p > occupied_thresh → 100, p < free_thresh → 0, otherwise -1;
- scale:   the same ends, in between 99 · (p - free) / (occ - free); a transparent pixel → -1;
- raw:     the value is x itself (values above 100 read as -1 here, since GridMap is int8).
Writing follows map_saver: trinary writes free → 254, occupied → 0, unknown → 205, with
free_thresh 0.196 in the YAML (see DEFAULT_FREE_THRESH).
Image row 0 is the top (highest y); GridMap row 0 is the lowest y, so rows are flipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from PIL import Image

from omnizen.stack.core.gridmap import FREE_THRESHOLD, OCCUPIED_THRESHOLD, UNKNOWN, GridMap
from omnizen.stack.runtime.errors import ConfigError

MODES = ("trinary", "scale", "raw")
DEFAULT_OCCUPIED_THRESH = 0.65
# ROS 1's value. Nav2's map_saver writes 0.25, which reads its own unknown grey (205, p = 0.196)
# back as free (a known Nav2 pitfall); 0.196 keeps 205 unknown in both ROS 1 and Nav2 loaders.
DEFAULT_FREE_THRESH = 0.196

# map_saver pixel values
PIXEL_FREE = 254
PIXEL_OCCUPIED = 0
PIXEL_UNKNOWN = 205


@dataclass(frozen=True)
class MapMetadata:
    """The YAML half of a map file, as read (image resolved to an absolute path)."""

    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str = "trinary"


def _require(doc: dict[str, Any], key: str, source: Path) -> Any:
    if key not in doc:
        raise ConfigError(f"{source}: map YAML is missing '{key}'")
    return doc[key]


def _number(doc: dict[str, Any], key: str, source: Path) -> float:
    value = _require(doc, key, source)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{source}: map YAML '{key}' = {value!r}: expected a finite number")
    return float(value)


def read_metadata(yaml_path: str | Path) -> MapMetadata:
    """Parse and validate a map_server YAML file."""
    path = Path(yaml_path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read map YAML: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: map YAML must be a mapping")
    image = _require(doc, "image", path)
    if not isinstance(image, str) or not image:
        raise ConfigError(f"{path}: map YAML 'image' must be a file name")
    origin = _require(doc, "origin", path)
    if (
        not isinstance(origin, list)
        or len(origin) != 3
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)
    ):
        raise ConfigError(f"{path}: map YAML 'origin' = {origin!r}: expected [x, y, yaw]")
    resolution = _number(doc, "resolution", path)
    if resolution <= 0:
        raise ConfigError(f"{path}: map YAML 'resolution' must be > 0")
    occ = _number(doc, "occupied_thresh", path)
    free = _number(doc, "free_thresh", path)
    if not 0.0 <= free <= occ <= 1.0:
        raise ConfigError(f"{path}: map YAML needs 0 <= free_thresh <= occupied_thresh <= 1")
    negate = _require(doc, "negate", path)
    if negate not in (0, 1):  # also accepts True/False
        raise ConfigError(f"{path}: map YAML 'negate' = {negate!r}: expected 0 or 1")
    mode = str(doc.get("mode", "trinary"))
    if mode not in MODES:
        raise ConfigError(f"{path}: map YAML 'mode' = {mode!r}: expected one of {MODES}")
    image_path = Path(image) if Path(image).is_absolute() else path.parent / image
    return MapMetadata(
        image=image_path,
        resolution=resolution,
        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
        negate=bool(negate),
        occupied_thresh=occ,
        free_thresh=free,
        mode=mode,
    )


def pixels_to_cells(
    gray: npt.NDArray[np.floating[Any]],
    meta: MapMetadata,
    alpha: npt.NDArray[np.floating[Any]] | None = None,
) -> npt.NDArray[np.int8]:
    """Image pixel values (0..255, image row order) → int8 cells (GridMap row order)."""
    if meta.mode == "raw":
        raw = np.rint(gray).astype(np.int16)
        cells = np.where(raw > 100, UNKNOWN, raw).astype(np.int8)
    else:
        p = gray / 255.0 if meta.negate else (255.0 - gray) / 255.0
        occ, free = meta.occupied_thresh, meta.free_thresh
        if meta.mode == "trinary":
            mid = np.full(p.shape, UNKNOWN, dtype=np.float64)
        else:
            span = max(occ - free, 1e-12)
            mid = np.rint(99.0 * (p - free) / span)
            if alpha is not None:
                mid = np.where(alpha < 255.0, UNKNOWN, mid)
        cells = np.where(p > occ, 100, np.where(p < free, 0, mid)).astype(np.int8)
    return cells[::-1].copy()


def load_map(yaml_path: str | Path) -> GridMap:
    """Load a map_server map (YAML + image) into a GridMap."""
    meta = read_metadata(yaml_path)
    try:
        with Image.open(meta.image) as img:
            img.load()
            plain: Image.Image = img
            if img.mode not in ("L", "LA", "RGB", "RGBA", "I;16"):
                plain = img.convert("RGBA")  # palette, bilevel, CMYK ...: to plain channels
            alpha = None
            if "A" in plain.getbands():
                alpha = np.asarray(plain.getchannel("A"), dtype=np.float64)
            arr = np.asarray(plain, dtype=np.float64)
            sixteen_bit = plain.mode == "I;16"
    except OSError as exc:
        raise ConfigError(f"{meta.image}: cannot read map image: {exc}") from exc
    if arr.ndim == 3:  # colour channels averaged (alpha excluded), as map_server does
        arr = arr[..., :3].mean(axis=2) if arr.shape[2] >= 3 else arr[..., 0]
    if sixteen_bit:  # 16-bit grey: scale to the 8-bit range the thresholds assume
        arr = arr / 257.0
    cells = pixels_to_cells(arr, meta, alpha)
    return GridMap(cells, meta.resolution, meta.origin)


def cells_to_pixels(
    data: npt.NDArray[np.int8],
    mode: str = "trinary",
    occupied_value: int = OCCUPIED_THRESHOLD,
    free_value: int = FREE_THRESHOLD,
) -> npt.NDArray[np.uint8]:
    """GridMap cells → 8-bit image pixels (image row order), as map_saver writes them.

    Trinary: cells ≥ occupied_value → 0, known cells ≤ free_value → 254, the rest → 205.
    """
    d = np.asarray(data, dtype=np.int16)
    if mode == "trinary":
        pix = np.full(d.shape, PIXEL_UNKNOWN, dtype=np.uint8)
        pix[(d >= 0) & (d <= free_value)] = PIXEL_FREE
        pix[d >= occupied_value] = PIXEL_OCCUPIED
    elif mode == "scale":
        pix = np.where(d < 0, PIXEL_UNKNOWN, np.rint(255.0 - 2.55 * d)).astype(np.uint8)
    elif mode == "raw":
        pix = np.where(d < 0, 255, d).astype(np.uint8)
    else:
        raise ConfigError(f"map mode {mode!r}: expected one of {MODES}")
    return pix[::-1].copy()


def save_map(
    grid: GridMap,
    yaml_path: str | Path,
    image_format: str = "pgm",
    mode: str = "trinary",
    occupied_thresh: float = DEFAULT_OCCUPIED_THRESH,
    free_thresh: float = DEFAULT_FREE_THRESH,
    occupied_value: int = OCCUPIED_THRESHOLD,
    free_value: int = FREE_THRESHOLD,
) -> tuple[Path, Path]:
    """Write `grid` as NAME.yaml + NAME.<image_format> (pgm | png). Returns both paths.

    `occupied_value`/`free_value` classify the 0..100 cells for trinary pixels;
    `occupied_thresh`/`free_thresh` are the YAML thresholds a loader applies to the pixels.

    In scale mode, PNG keeps unknown cells as transparent pixels (so they read back as -1);
    PGM has no alpha, so scale-mode unknown cells read back as the mid value 205 encodes.
    """
    yaml_file = Path(yaml_path)
    if yaml_file.suffix not in (".yaml", ".yml"):
        yaml_file = yaml_file.with_name(yaml_file.name + ".yaml")
    fmt = image_format.lower().lstrip(".")
    if fmt not in ("pgm", "png"):
        raise ConfigError(f"map image format {image_format!r}: expected pgm or png")
    image_file = yaml_file.with_suffix("." + fmt)
    pixels = cells_to_pixels(grid.data, mode, occupied_value, free_value)
    yaml_file.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "png" and mode == "scale":
        alpha = np.where(grid.data[::-1] < 0, 0, 255).astype(np.uint8)
        Image.fromarray(np.stack([pixels, alpha], axis=-1)).save(image_file)
    else:
        Image.fromarray(pixels).save(image_file)
    x, y, yaw = grid.origin
    text = (
        f"image: {image_file.name}\n"
        f"mode: {mode}\n"
        f"resolution: {grid.resolution:.9g}\n"
        f"origin: [{x:.9g}, {y:.9g}, {yaw:.9g}]\n"
        f"negate: 0\n"
        f"occupied_thresh: {occupied_thresh:g}\n"
        f"free_thresh: {free_thresh:g}\n"
    )
    yaml_file.write_text(text)
    return yaml_file, image_file
