"""A tiny ray caster against a truth GridMap: synthetic range readings for mapping tests."""

import numpy as np

from omnizen.stack.core.gridmap import GridMap


def cast(truth: GridMap, x, y, heading, max_range: float) -> np.ndarray:
    """Range to the first occupied cell along each ray (inf when none within max_range)."""
    x, y, heading = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, heading)))
    step = truth.resolution / 4
    s = np.arange(0.0, max_range + step, step)
    px = x[..., None] + s * np.cos(heading)[..., None]
    py = y[..., None] + s * np.sin(heading)[..., None]
    occ = truth.value_at(px, py, outside=100) >= 65
    first = np.where(occ.any(axis=-1), occ.argmax(axis=-1), -1)
    return np.where(first >= 0, s[np.maximum(first, 0)], np.inf)


def ring_reading(truth: GridMap, pose, spec, rays_per_cone: int = 5):
    """Ranges (from each mount) and valid flags for a sonar/IR ring of `spec` at `pose`."""
    x, y, th = pose
    yaw = np.asarray(spec.yaw)
    mx = x + spec.mount_radius * np.cos(th + yaw)
    my = y + spec.mount_radius * np.sin(th + yaw)
    fan = (
        np.linspace(-spec.cone / 2, spec.cone / 2, rays_per_cone) if spec.cone > 0 else np.zeros(1)
    )
    r = cast(truth, mx[:, None], my[:, None], th + yaw[:, None] + fan[None, :], spec.max_range).min(
        axis=1
    )
    valid = np.isfinite(r) & (r < spec.max_range) & (r >= spec.min_range)
    return np.where(valid, r, spec.max_range), valid
