"""The obstacle memory: placing echoes, clearing by later rays, forgetting, staleness."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnizen.stack.behaviours.ranges import (
    MemoryParams,
    ObstacleMemory,
    RangeRing,
    first_contact,
    free_distance,
    segments,
)
from omnizen.stack.core.robot import load_robot

ROBOT = load_robot()
NO_IR = (np.full(6, ROBOT.ir.max_range), np.zeros(6, dtype=bool))


def ir(front: float | None = None, **by_index: float) -> tuple[np.ndarray, np.ndarray]:
    """An IR reading with echoes only where given (index 0 = front, 1 = +60°, ...)."""
    r, v = NO_IR[0].copy(), NO_IR[1].copy()
    if front is not None:
        by_index["i0"] = front
    for key, value in by_index.items():
        i = int(key[1:])
        r[i], v[i] = value, True
    return r, v


def test_an_echo_is_placed_from_the_chassis_edge_along_the_boresight() -> None:
    mem = ObstacleMemory(ROBOT)
    mem.observe("ir", *ir(front=0.3), pose=(1.0, 2.0, math.pi / 2), t=0.0)
    assert mem.points == pytest.approx(np.array([[1.0, 2.0 + ROBOT.ir.mount_radius + 0.3]]))
    body = mem.body_points((1.0, 2.0, math.pi / 2))
    assert body == pytest.approx(np.array([[0.55, 0.0]]))


def test_ring_geometry_comes_from_the_robot_description() -> None:
    ring = RangeRing.from_spec("sonar", ROBOT.sonar)
    assert ring.count == 3
    assert np.degrees(np.arctan2(ring.direction[:, 1], ring.direction[:, 0])) == pytest.approx(
        [-60.0, 60.0, 180.0]
    )
    assert np.hypot(*ring.mount.T) == pytest.approx(ROBOT.sonar.mount_radius)
    assert ring.half_cone == pytest.approx(math.radians(7.5))


def test_invalid_out_of_range_and_stale_beams_add_nothing() -> None:
    mem = ObstacleMemory(ROBOT)
    r = np.array([0.5, 5.0, 0.01])  # in range, beyond max_range, below min_range
    v = np.array([True, True, True])
    assert mem.observe("sonar", r, v, (0, 0, 0), 0.0) == 1
    # Sonars ping one at a time: beams not pinged this time repeat old values.
    assert mem.observe("sonar", [0.5, 0.6, 0.7], [True] * 3, (0, 0, 0), 0.02, fresh=[False, True, False]) == 1
    assert len(mem) == 2


def test_a_farther_echo_along_the_same_ray_clears_an_obstacle_that_moved_away() -> None:
    mem = ObstacleMemory(ROBOT)
    mem.observe("ir", *ir(front=0.3), pose=(0, 0, 0), t=0.0)
    mem.observe("ir", *ir(front=0.7), pose=(0, 0, 0), t=0.1)
    assert mem.body_points((0, 0, 0)) == pytest.approx(np.array([[0.95, 0.0]]))


def test_a_farther_sonar_echo_clears_sonar_points_but_not_the_irs_walls() -> None:
    # Sonar 1 and IR 6 both look along -60°. A wall the IR saw at 0.5 m can be one the sonar
    # meets too obliquely to hear: the sonar's echo from 2 m does not prove it gone.
    mem = ObstacleMemory(ROBOT)
    mem.observe("ir", *ir(i5=0.5), pose=(0, 0, 0), t=0.0)
    mem.observe("sonar", [0.5, 4.0, 4.0], [True, False, False], (0, 0, 0), 0.0)
    assert len(mem.body_points((0, 0, 0), "ir")) == 1 and len(mem.body_points((0, 0, 0), "sonar")) == 1
    mem.observe("sonar", [2.0, 4.0, 4.0], [True, False, False], (0, 0, 0), 0.1)
    assert len(mem.body_points((0, 0, 0), "ir")) == 1  # kept
    sonar = mem.body_points((0, 0, 0), "sonar")
    assert len(sonar) == 1 and np.hypot(*sonar[0]) == pytest.approx(ROBOT.sonar.mount_radius + 2.0)
    mem.observe("ir", *ir(i5=0.7), pose=(0, 0, 0), t=0.2)  # the IR itself now sees past it
    ir_points = mem.body_points((0, 0, 0), "ir")
    assert len(ir_points) == 1 and np.hypot(*ir_points[0]) == pytest.approx(ROBOT.ir.mount_radius + 0.7)


def test_ir_no_echo_clears_its_ray_but_sonar_no_echo_does_not() -> None:
    mem = ObstacleMemory(ROBOT, MemoryParams(no_echo_age=0.5))
    mem.observe("ir", *ir(front=0.3), pose=(0, 0, 0), t=0.0)
    mem.observe("sonar", [1.0, 1.0, 1.0], [True] * 3, (0, 0, 0), 0.0)
    mem.observe("sonar", [4.0] * 3, [False] * 3, (0, 0, 0), 1.0)
    assert len(mem) == 4
    # A dropout right after the echo leaves it (the beam is looking at it now)...
    mem.observe("ir", *NO_IR, pose=(0, 0, 0), t=0.3)
    assert len(mem.body_points((0, 0, 0), "ir")) == 1
    # ...but "nothing there" for longer means the obstacle went away.
    mem.observe("ir", *NO_IR, pose=(0, 0, 0), t=1.0)
    assert len(mem.body_points((0, 0, 0), "ir")) == 0
    assert len(mem.body_points((0, 0, 0), "sonar")) == 3


def test_points_beside_a_ray_survive_its_clearing() -> None:
    mem = ObstacleMemory(ROBOT)
    mem.observe("ir", *ir(front=0.3), pose=(0, 0, 0), t=0.0)
    mem.observe("ir", *NO_IR, pose=(0, 0.1, 0), t=1.0)  # the ray now passes 10 cm to the side
    assert len(mem) == 1


def test_old_and_far_points_are_forgotten_and_the_newest_per_cell_kept() -> None:
    mem = ObstacleMemory(ROBOT, MemoryParams(max_age=5.0, max_radius=2.0))
    mem.observe("ir", *ir(front=0.3), pose=(0, 0, 0), t=0.0)
    mem.observe("ir", *ir(front=0.305), pose=(0, 0, 0), t=1.0)  # same 2 cm cell, newer
    mem.forget((0, 0, 0), 1.0)
    assert len(mem) == 1 and mem.stamps[0] == 1.0
    mem.forget((0, 0, 0), 6.5)
    assert len(mem) == 0
    mem.observe("ir", *ir(front=0.3), pose=(0, 0, 0), t=7.0)
    mem.forget((3.0, 0, 0), 7.0)
    assert len(mem) == 0


def test_rings_are_stale_until_read_and_after_the_timeout() -> None:
    mem = ObstacleMemory(ROBOT, MemoryParams(sensor_timeout=0.5))
    assert mem.stale(0.0) == ["sonar", "ir"]
    mem.observe("ir", *NO_IR, pose=(0, 0, 0), t=1.0)
    assert mem.stale(1.2) == ["sonar"]
    assert mem.stale(1.6) == ["sonar", "ir"]


def test_wrong_reading_length_is_an_error() -> None:
    with pytest.raises(ValueError, match="expected 6"):
        ObstacleMemory(ROBOT).observe("ir", [0.3] * 3, [True] * 3, (0, 0, 0), 0.0)


def test_first_contact_of_a_sliding_disc() -> None:
    pts = np.array([[1.0, 0.0], [2.0, 0.25], [0.5, 0.5], [-0.1, 0.0]])
    # Straight ahead: the point on the axis at 1 m, minus the disc radius.
    assert first_contact(pts, 0.0, 0.3) == (pytest.approx(0.7), 0)
    # A point 0.25 m off the axis is met when the centre is sqrt(0.3² - 0.25²) short of it.
    assert free_distance(pts[1:2], 0.0, 0.3) == pytest.approx(2.0 - math.sqrt(0.3**2 - 0.25**2))
    # Behind the centre or outside the swept strip: never.
    assert free_distance(pts[2:], 0.0, 0.3) == math.inf
    assert first_contact(np.zeros((0, 2)), 0.0, 0.3) == (math.inf, -1)
    # Along +y the point at (0.5, 0.5) is outside the strip (|across| = 0.5 > 0.3); at 45° it is hit.
    assert free_distance(pts[2:3], math.pi / 4, 0.3) == pytest.approx(math.sqrt(0.5) - 0.3)


def _wall(x0: float, x1: float, y: float = 0.0) -> np.ndarray:
    """Points every 2-3 cm along y = const from x0 to x1 (both ends included)."""
    xs = np.linspace(x0, x1, int(round((x1 - x0) / 0.025)) + 1)
    return np.stack([xs, np.full_like(xs, y)], axis=-1)


@pytest.mark.parametrize(("gap", "pieces"), [(0.4, 1), (0.69, 1), (0.72, 2), (0.8, 2), (1.0, 2)])
def test_segments_split_a_wall_at_a_gap_as_wide_as_the_link(gap: float, pieces: int) -> None:
    pts = np.concatenate([_wall(-2.0, 0.0), _wall(gap, gap + 2.0)])
    labels = segments(pts, 0.7)
    assert len(set(labels.tolist())) == pieces
    # Each side is one piece, whatever the order of the points.
    order = np.random.default_rng(1).permutation(len(pts))
    shuffled = segments(pts[order], 0.7)
    left = pts[order][:, 0] <= 0.0
    assert len(set(shuffled[left].tolist())) == 1 and len(set(shuffled[~left].tolist())) == 1


def test_segments_join_through_chains_and_handle_no_points() -> None:
    # Two jambs 0.8 m apart are one obstacle when a chain of points links them (a room's
    # far wall seen by the memory): the gap is then no passage through to anything else.
    jambs = np.concatenate([_wall(-1.0, 0.0), _wall(0.8, 1.8)])
    chain = np.stack([np.linspace(-1.0, 1.8, 20), np.full(20, 1.0)], axis=-1)
    links = np.array([[-1.0, 0.5], [1.8, 0.5]])
    assert len(set(segments(np.concatenate([jambs, chain, links]), 0.7).tolist())) == 1
    assert segments(np.zeros((0, 2)), 0.7).shape == (0,)
    with pytest.raises(ValueError, match="link"):
        segments(jambs, 0.0)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 60), st.floats(0.05, 1.0), st.integers(0, 2**32 - 1))
def test_segments_are_the_components_of_the_link_graph(n: int, link: float, seed: int) -> None:
    pts = np.random.default_rng(seed).uniform(0.0, 3.0, size=(n, 2))
    labels = segments(pts, link)
    # reference: flood fill over pairs at most link apart
    near = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1)) <= link
    ref = -np.ones(n, dtype=int)
    for k in range(n):
        if ref[k] < 0:
            ref[k], todo = k, [k]
            while todo:
                for m in np.flatnonzero(near[todo.pop()] & (ref < 0)):
                    ref[m] = k
                    todo.append(int(m))
    same = labels[:, None] == labels[None, :]
    assert np.array_equal(same, ref[:, None] == ref[None, :])
    assert sorted(set(labels.tolist())) == list(range(len(set(labels.tolist()))))
