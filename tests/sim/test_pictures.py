"""Pictures: the matplotlib plot API and the offscreen MuJoCo render (EGL, in a subprocess,
since mujoco picks its GL backend at import)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from omnizen.sim.plot import (
    new_figure,
    plot_mline,
    plot_path,
    plot_points,
    plot_robot,
    plot_trajectory,
    plot_world,
    save_world_png,
)
from omnizen.sim.world import load_world


def test_run_plot_draws_every_layer(tmp_path: Path) -> None:
    world = load_world("obstacles")
    fig, ax = new_figure(world)
    plot_world(world, ax, occupancy=world.occupancy(0.1))
    assert world.goal is not None
    plot_mline(ax, world.start, world.goal)
    plot_path(ax, [[1, 1], [3, 4], [9, 7]])
    plot_trajectory(ax, np.array([[1.0, 1.0, 0.0], [2.0, 1.5, 0.3]]), label="truth")
    plot_points(ax, [[3.3, 2.7]], "hit")
    plot_points(ax, [[4.0, 3.0]], "leave")
    plot_robot(ax, (2.0, 1.5, 0.3))
    labels = {h.get_label() for h in ax.get_legend_handles_labels()[0]}
    assert {"M-line", "planned path", "truth", "hit points", "leave points", "goal", "start"} <= labels
    out = tmp_path / "run.png"
    fig.savefig(out)
    assert Image.open(out).size[0] > 300


def test_world_png_has_obstacle_pixels(tmp_path: Path) -> None:
    out = save_world_png(load_world("maze"), tmp_path / "maze.png")
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    wall = np.array([0x5B, 0x6B, 0x82])
    assert (np.abs(img - wall).sum(axis=-1) < 30).mean() > 0.01


@pytest.mark.timeout(120)
def test_offscreen_render_cli(tmp_path: Path) -> None:
    out = tmp_path / "r.png"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    proc = subprocess.run(
        [sys.executable, "-m", "omnizen.stack.cli.main", "sim", "render", "moving", "--out", str(out),
         "--width", "320", "--height", "240", "--view", "top"],
        env=env, capture_output=True, text=True, timeout=100,
    )
    if proc.returncode != 0 and "OpenGL" in proc.stderr:
        pytest.skip(f"no offscreen GL here: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, proc.stderr
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    assert img.shape == (240, 320, 3)
    orange = np.array([0.85, 0.55, 0.15]) * 255  # the movers' material
    assert (np.abs(img - orange).sum(axis=-1) < 60).sum() > 20
