"""Worlds from ROS map_server images: occupied cells become a few boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image

from omnizen.sim.mapimage import merge_cells
from omnizen.sim.world import load_world


@settings(max_examples=60, deadline=None)
@given(arrays(np.bool_, st.tuples(st.integers(1, 12), st.integers(1, 12))))
def test_merge_cells_is_an_exact_cover(occ: np.ndarray) -> None:
    cover = np.zeros(occ.shape, dtype=int)
    for r0, c0, rows, cols in merge_cells(occ):
        cover[r0 : r0 + rows, c0 : c0 + cols] += 1
    assert np.array_equal(cover, occ.astype(int))


def write_map(tmp_path: Path, pixels: np.ndarray, resolution: float = 0.1, origin: str = "[0.0, 0.0, 0.0]") -> Path:
    Image.fromarray(pixels).save(tmp_path / "map.pgm")
    (tmp_path / "map.yaml").write_text(
        f"image: map.pgm\nresolution: {resolution}\norigin: {origin}\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    return tmp_path / "map.yaml"


def test_image_world_places_occupied_pixels_as_boxes(tmp_path: Path) -> None:
    h, w = 30, 40  # 3 m x 4 m at 0.1 m
    pixels = np.full((h, w), 254, dtype=np.uint8)
    pixels[0, :] = pixels[-1, :] = 0  # top and bottom borders
    pixels[:, 0] = pixels[:, -1] = 0
    pixels[10:20, 15:18] = 0  # a 0.3 x 1.0 m pillar; image rows 10..19 are y in [1.0, 2.0)
    pixels[25, 30] = 205  # unknown: not an obstacle
    write_map(tmp_path, pixels)
    (tmp_path / "w.toml").write_text(
        '[world]\nsize = [4.0, 3.0]\nouter_walls = false\n[start]\npose = [0.5, 0.5, 0.0]\n'
        '[goal]\nposition = [3.5, 2.5]\n[image]\nmap = "map.yaml"\n'
    )
    world = load_world(tmp_path / "w.toml")
    assert len(world.image_boxes) <= 6  # 4 borders + pillar, merged
    occ = world.occupancy(0.1)
    expected = np.flipud(pixels == 0)
    assert occ.origin == (0.0, 0.0) and occ.grid.shape == expected.shape
    assert np.array_equal(occ.grid, expected)
    pillar = [b for b in world.image_boxes if np.allclose(b.size, (0.3, 1.0))]
    assert len(pillar) == 1 and np.allclose(pillar[0].center, (1.65, 1.5))


def test_map_origin_shifts_the_boxes(tmp_path: Path) -> None:
    pixels = np.full((10, 10), 254, dtype=np.uint8)
    pixels[9, 0] = 0  # bottom-left pixel
    write_map(tmp_path, pixels, 0.5, "[-2.0, 1.0, 0.0]")
    (tmp_path / "w.toml").write_text(
        '[world]\nsize = [4.0, 3.0]\n[start]\npose = [0.5, 0.5, 0.0]\n[image]\nmap = "map.yaml"\n'
    )
    (box,) = load_world(tmp_path / "w.toml").image_boxes
    assert np.allclose(box.center, (-1.75, 1.25)) and np.allclose(box.size, (0.5, 0.5))
