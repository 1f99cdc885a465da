"""Test helper: the narrowest gaps between the static shapes of a world."""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from omnizen.sim.world import World


def shape_gaps(world: World, resolution: float = 0.02) -> list[tuple[float, int, int]]:
    """(gap m, shape i, shape j) for every pair of static shapes closer than 2 m, narrowest first.

    Shapes are the world's static boxes (outer walls and walls included) then its cylinders,
    each rasterised alone on a common grid; a gap is the distance between two rasters.
    """
    empty = dataclasses.replace(world, walls=(), boxes=(), cylinders=(), image_boxes=(), outer_walls=False)
    singles = [dataclasses.replace(empty, boxes=(b,)) for b in world.static_boxes()]
    singles += [dataclasses.replace(empty, cylinders=(c,)) for c in world.cylinders]
    grid = world.occupancy(resolution, pad=0.1)
    masks = []
    for s in singles:
        occ = s.occupancy(resolution)
        m = np.zeros_like(grid.grid)
        r0 = round((occ.origin[1] - grid.origin[1]) / resolution)
        c0 = round((occ.origin[0] - grid.origin[0]) / resolution)
        m[r0 : r0 + occ.shape[0], c0 : c0 + occ.shape[1]] = occ.grid
        masks.append(m)
    out = []
    for i, mi in enumerate(masks):
        dist = ndimage.distance_transform_edt(~mi) * resolution
        for j in range(i + 1, len(masks)):
            d = float(dist[masks[j]].min()) - resolution  # cell centres to cell edges
            if d < 2.0:
                out.append((max(d, 0.0), i, j))
    return sorted(out)
