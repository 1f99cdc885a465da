import math

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from omnizen.planners.synthetic import add_box, walled_box
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import load_robot
from omnizen.stack.mapping.mapping import MapperConfig, OccupancyMapper, SensorModel

from .raycast import cast, ring_reading

ROBOT = load_robot()


def _room() -> GridMap:
    truth = walled_box(8.0, 6.0, 0.05)
    add_box(truth, 3.5, 2.5, 4.5, 3.5)  # a pillar in the middle
    return truth


def _loop(n: int = 80) -> np.ndarray:
    """A loop around the pillar, heading along the motion, slowly spinning as well."""
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    x = 4.0 + 2.3 * np.cos(t)
    y = 3.0 + 1.6 * np.sin(t)
    return np.column_stack([x, y, t * 3.0])


def _mapper() -> OccupancyMapper:
    return OccupancyMapper(
        MapperConfig(width=8.0, height=6.0, resolution=0.05, origin=(0.0, 0.0, 0.0))
    )


def _agreement(truth: GridMap, grid: GridMap, region: np.ndarray) -> tuple[float, float]:
    """(fraction of region cells known, fraction of the known ones classified as in truth)."""
    known = (grid.occupied_mask() | grid.free_mask()) & region
    agree = (grid.occupied_mask() == truth.occupied_mask()) & known
    return known.sum() / region.sum(), agree.sum() / max(known.sum(), 1)


def test_lidar_map_matches_the_room():
    truth, mapper = _room(), _mapper()
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    for pose in _loop():
        r = cast(truth, pose[0], pose[1], pose[2] + angles, ROBOT.lidar.max_range)
        mapper.update_scan(pose, angles, r, ROBOT.lidar.min_range, ROBOT.lidar.max_range)
    grid = mapper.to_gridmap()
    inside = np.zeros(truth.data.shape, dtype=bool)
    inside[2:-2, 2:-2] = True  # everything but the outer wall's far face
    covered, agree = _agreement(truth, grid, inside)
    assert covered > 0.95 and agree > 0.98
    # the pillar's faces and the walls' inner faces are occupied
    xs, ys = grid.cell_centres()
    assert grid.value_at(4.0, 2.52) >= 65 and grid.value_at(3.52, 3.0) >= 65
    assert grid.value_at(0.07, 3.0) >= 65 and grid.value_at(4.0, 5.93) >= 65
    assert grid.value_at(2.0, 3.0) <= 25 and grid.value_at(6.0, 1.0) <= 25


def test_sonar_and_ir_map_walls_and_free_space():
    truth, mapper = _room(), _mapper()
    for _ in range(3):
        for pose in _loop(120):
            mapper.clear_footprint(pose, ROBOT.chassis_radius)
            for spec in (ROBOT.sonar, ROBOT.ir):
                r, ok = ring_reading(truth, pose, spec)
                mapper.update_ranges(pose, spec, r, ok)
    grid = mapper.to_gridmap()
    # free space swept by the robot and its sonars: known and free
    xs, ys = grid.cell_centres()
    ring = np.abs(np.hypot((xs - 4.0) / 2.3, (ys - 3.0) / 1.6) - 1.0) < 0.1
    assert (grid.free_mask() & ring).sum() / ring.sum() > 0.95
    # inner faces of the walls and of the pillar (one cell deep): mostly occupied
    occ = truth.occupied_mask()
    free_truth = ~occ
    face = occ & (
        np.roll(free_truth, 1, 0)
        | np.roll(free_truth, -1, 0)
        | np.roll(free_truth, 1, 1)
        | np.roll(free_truth, -1, 1)
    )
    face[[0, -1], :] = False
    face[:, [0, -1]] = False
    near_face = (
        face
        | np.roll(face, 1, 0)
        | np.roll(face, -1, 0)
        | np.roll(face, 1, 1)
        | np.roll(face, -1, 1)
    )
    # within a cell of every face cell the map holds an obstacle, for most of the faces
    hit = grid.occupied_mask() & near_face
    dilated = (
        hit | np.roll(hit, 1, 0) | np.roll(hit, -1, 0) | np.roll(hit, 1, 1) | np.roll(hit, -1, 1)
    )
    assert (dilated & face).sum() / face.sum() > 0.8
    # sonar arcs blur obstacles by a few cells; beyond 0.3 m from any obstacle the map is clean
    far = distance_transform_edt(free_truth) * truth.resolution > 0.3
    assert (grid.occupied_mask() & far).sum() / far.sum() < 0.01


def test_no_echo_policy():
    truth = walled_box(12.0, 12.0, 0.05)  # walls far beyond sonar range from the centre
    spec = ROBOT.sonar
    pose = np.array([6.0, 6.0, 0.0])
    r, ok = ring_reading(truth, pose, spec)
    assert not ok.any()
    free_sonar = SensorModel(0.7, -0.5, 0.1, no_echo="free")
    free_mapper = OccupancyMapper(
        MapperConfig(width=12, height=12, origin=(0, 0, 0), sonar=free_sonar)
    )
    free_mapper.update_ranges(pose, spec, r, ok)
    ahead = (
        6.0 + (spec.mount_radius + 2.0) * math.cos(spec.yaw[0]),
        6.0 + (spec.mount_radius + 2.0) * math.sin(spec.yaw[0]),
    )
    assert free_mapper.logodds[free_mapper.to_gridmap().world_to_cell(*ahead)] < 0
    far = (
        6.0 + (spec.mount_radius + 3.9) * math.cos(spec.yaw[0]),
        6.0 + (spec.mount_radius + 3.9) * math.sin(spec.yaw[0]),
    )
    assert free_mapper.to_gridmap().value_at(*far) == -1  # beyond max_range - margin
    ignore = OccupancyMapper(MapperConfig(width=12, height=12, origin=(0, 0, 0)))  # sonar default
    ignore.update_ranges(pose, spec, r, ok)
    assert not ignore.seen.any()
    # IR: nothing within 0.8 m clears the first 0.3 m of each beam by default
    r_ir, ok_ir = ring_reading(truth, pose, ROBOT.ir)
    ignore.update_ranges(pose, ROBOT.ir, r_ir, ok_ir)
    assert ignore.to_gridmap().value_at(6.0 + ROBOT.ir.mount_radius + 0.2, 6.0) <= 25


def test_logodds_are_clamped_so_the_map_can_change():
    truth, mapper = _room(), _mapper()
    pose = np.array([2.0, 3.0, 0.0])
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    r = cast(truth, pose[0], pose[1], pose[2] + angles, 8.0)
    for _ in range(200):
        mapper.update_scan(pose, angles, r, 0.12, 8.0)
    assert mapper.logodds.max() == pytest.approx(mapper.config.l_max)
    assert mapper.logodds.min() == pytest.approx(mapper.config.l_min)
    # the pillar is removed: a few scans of the new truth clear it
    empty = walled_box(8.0, 6.0, 0.05)
    r2 = cast(empty, pose[0], pose[1], pose[2] + angles, 8.0)
    for _ in range(15):
        mapper.update_scan(pose, angles, r2, 0.12, 8.0)
    assert mapper.to_gridmap().value_at(3.52, 3.0) <= 25


def test_invalid_scan_readings_leave_the_map_alone():
    """REP-117: NaN is an invalid reading and -inf an object too close to measure; neither
    says anything about the cells along the beam, unlike +inf (no return: free)."""
    angles = np.array([0.0, 0.5, 1.0])
    pose = (4.0, 3.0, 0.0)
    untouched = _mapper().to_gridmap().data
    mapper = _mapper()
    mapper.update_scan(pose, angles, np.array([np.nan, -np.inf, np.nan]), 0.12, 8.0)
    assert np.array_equal(mapper.to_gridmap().data, untouched)
    mapper.update_scan(pose, angles, np.array([1.0, np.nan, np.inf]), 0.12, 8.0)
    reference = _mapper()
    reference.update_scan(pose, angles[[0, 2]], np.array([1.0, np.inf]), 0.12, 8.0)
    assert np.array_equal(mapper.to_gridmap().data, reference.to_gridmap().data)


def test_a_sonar_echo_from_past_a_known_wall_does_not_clear_it_or_what_lies_behind() -> None:
    # The HC-SR04 misses a wall met steeply and hears a farther one: its cone must not erase the
    # nearer wall that the IR (or an echo met square on) put in the map, nor clear behind it.
    spec = ROBOT.sonar
    pose = np.array([2.0, 3.0, -spec.yaw[0]])  # sonar 1 looking along +x
    apex_x = 2.0 + spec.mount_radius
    wall_x = apex_x + 1.0
    for told in (True, False):
        m = _mapper()
        grid = m.to_gridmap()
        if told:
            for y in np.arange(2.6, 3.4, 0.05):  # the wall, certain: several decisive IR hits
                cell = grid.world_to_cell(wall_x, y)
                m.logodds[cell], m.seen[cell] = m.config.l_max, True
        r = np.full(spec.count, spec.max_range)
        valid = np.zeros(spec.count, dtype=bool)
        r[0], valid[0] = 2.5, True  # an echo 1.5 m past the wall
        for _ in range(3):
            m.update_ranges(pose, spec, r, valid)
        out = m.to_gridmap()
        assert out.value_at(apex_x + 0.5, 3.0) <= 25  # before the wall: cleared either way
        if told:
            assert out.value_at(wall_x, 3.0) >= 65  # the wall stands
            assert out.value_at(wall_x + 0.7, 3.0) == -1  # behind it: not cleared
        else:
            assert out.value_at(wall_x + 0.7, 3.0) <= 25  # nothing known there: the cone clears
