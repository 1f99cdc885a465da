"""Offscreen MuJoCo pictures (headless: EGL with Mesa's software rasteriser by default).

Needs the system packages libegl1, libegl-mesa0 and libgl1-mesa-dri. mujoco picks its GL
backend from MUJOCO_GL when it is first imported, so this module sets MUJOCO_GL=egl (unless
already set) before importing mujoco; a process that imported mujoco earlier without it gets
a clear error (set MUJOCO_GL=egl in the environment then).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

if "mujoco" not in sys.modules:
    os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from omnizen.sim.model import GROUP_DECOR  # noqa: E402
from omnizen.sim.simulator import Simulator  # noqa: E402
from omnizen.sim.world import World  # noqa: E402

VIEWS = ("top", "perspective")


def camera_for(world: World, view: str = "perspective") -> mujoco.MjvCamera:
    """A free camera framing the whole world: straight down (orthographic) or at 55° elevation."""
    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    xmin, ymin, xmax, ymax = world.bounds()
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (0.5 * (xmin + xmax), 0.5 * (ymin + ymax), 0.0)
    extent = max(xmax - xmin, ymax - ymin)
    cam.azimuth = 90.0  # looking along +y: x to the right, as in the plots
    if view == "top":
        cam.elevation, cam.distance, cam.orthographic = -90.0, 1.6 * extent, 1
    else:
        cam.elevation, cam.distance = -55.0, 1.25 * extent
    return cam


def render_frame(sim: Simulator, width: int = 960, height: int = 720, view: str = "perspective",
                 camera: mujoco.MjvCamera | None = None) -> npt.NDArray[np.uint8]:
    """One RGB frame (height, width, 3) of the simulator's current state."""
    from mujoco.rendering.classic.renderer import Renderer

    try:
        renderer = Renderer(sim.model, height=height, width=width)
    except mujoco.FatalError as exc:
        raise RuntimeError(
            f"no offscreen OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}): run with "
            "MUJOCO_GL=egl set before mujoco is imported, with libegl1 libegl-mesa0 libgl1-mesa-dri installed"
        ) from exc
    option = mujoco.MjvOption()
    option.geomgroup[GROUP_DECOR] = 1
    option.sitegroup[GROUP_DECOR] = 1
    vis = sim.model.vis.global_
    fovy = vis.fovy
    cam = camera or camera_for(sim.world, view)
    if cam.orthographic:  # an orthographic free camera's fovy is the visible height in metres
        xmin, ymin, xmax, ymax = sim.world.bounds()
        vis.fovy = 1.08 * max(ymax - ymin, (xmax - xmin) * height / width)
    try:
        renderer.update_scene(sim.data, camera=cam, scene_option=option)
        return np.asarray(renderer.render()).copy()
    finally:
        vis.fovy = fovy
        renderer.close()


def render_world(world: str | Path | World, out: str | Path, width: int = 960, height: int = 720,
                 view: str = "perspective", wheel_model: str = "capsule") -> Path:
    """Render a world with the robot at its start pose to a PNG file."""
    from PIL import Image

    sim = Simulator(world, wheel_model=wheel_model)
    Image.fromarray(render_frame(sim, width, height, view)).save(out)
    return Path(out)
