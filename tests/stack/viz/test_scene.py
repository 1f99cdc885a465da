"""omnizen messages → Foxglove schemas (omnizen.stack.viz.scene), checked on the encoded bytes
that Foxglove receives, decoded by the schema each message carries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.stack.core.geometry import compose
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.viz import scene
from tests.stack.viz.protowire import decode_message

SPEC = load_robot()


def yaw_of(q: dict[str, float]) -> float:
    """Yaw (rad) of a decoded rotation about +z (proto3 leaves zero fields out)."""
    assert q.get("x", 0.0) == 0.0 and q.get("y", 0.0) == 0.0
    return math.atan2(2 * q.get("w", 0.0) * q.get("z", 0.0), 1 - 2 * q.get("z", 0.0) ** 2)


def xyz(p: dict[str, float]) -> tuple[float, float, float]:
    return (p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0))


def stamped(msg: msgs.Message, stamp: float, frame: str = "") -> msgs.Message:
    msg.header.stamp = stamp
    msg.header.frame = frame
    return msg


# ----------------------------------------------------------------------------- the map
def test_grid_cells_map_unknown_free_and_occupied():
    cells = scene.grid_cells(np.array([[-1, 0, 50, 100]], dtype=np.int8))
    assert cells.dtype == np.uint8 and cells.shape == (1, 4, 2)
    assert cells[0, :, 0].tolist() == [scene.UNKNOWN_OCCUPANCY, 0, 50, 100]  # occupancy: lossless
    assert cells[0, :, 1].tolist() == [scene.UNKNOWN_SHADE, 255, 128, 0]  # shade: free white, wall black


def test_map_grid_keeps_origin_resolution_and_row_order():
    data = np.array([[0, 100, -1], [50, 0, 0]], dtype=np.int8)  # row 0 is the lowest y
    grid = msgs.OccupancyGrid(resolution=0.05, origin=[-1.5, 2.25, 0.3], data=data)
    out = decode_message(scene.occupancy_grid(stamped(grid, 12.5, "map")))
    assert out["frame_id"] == "map"
    assert out["timestamp"] == {"seconds": 12, "nanos": 500_000_000}
    assert xyz(out["pose"]["position"]) == pytest.approx((-1.5, 2.25, 0.0))
    assert yaw_of(out["pose"]["orientation"]) == pytest.approx(0.3)
    assert out["cell_size"] == pytest.approx({"x": 0.05, "y": 0.05})
    assert out["column_count"] == 3
    assert out["cell_stride"] == 2 and out["row_stride"] == 6
    assert [f["name"] for f in out["fields"]] == ["occupancy", "shade"]
    assert [f.get("offset", 0) for f in out["fields"]] == [0, 1]
    raw = np.frombuffer(out["data"], dtype=np.uint8).reshape(2, 3, 2)
    assert raw[:, :, 0].tolist() == [[0, 100, 255], [50, 0, 0]]  # the first row sent is row 0


# ----------------------------------------------------------------------------- sonar and IR
def sonar_reading(ranges: list[float], valid: list[bool]) -> msgs.Ranges:
    return msgs.Ranges(ranges=ranges, valid=valid, yaw=list(SPEC.sonar.yaw), min_range=SPEC.sonar.min_range,
                       max_range=SPEC.sonar.max_range, cone=SPEC.sonar.cone)


def test_sonar_cone_apex_is_at_the_sensor_and_reaches_the_reading():
    ranges = [0.8, 1.7, 3.0]
    out = decode_message(scene.sonar_scene(stamped(sonar_reading(ranges, [True, True, True]), 3.0), SPEC.sonar))
    entities = out["entities"]
    assert [e["id"] for e in entities] == ["sonar/0", "sonar/1", "sonar/2"]
    for i, entity in enumerate(entities):
        yaw = SPEC.sonar.yaw[i]
        mount = (*SPEC.sonar.mount_xy(i), SPEC.sonar.height)
        assert entity["frame_id"] == "base_link" and entity["frame_locked"]
        points = [xyz(p) for p in entity["triangles"][0]["points"]]
        assert len(points) % 3 == 0
        for k in range(0, len(points), 3):
            assert points[k] == pytest.approx(mount, abs=1e-9)  # every triangle starts at the sensor
            for far in points[k + 1:k + 3]:
                d = np.subtract(far, mount)
                assert math.hypot(d[0], d[1]) == pytest.approx(ranges[i])
                off = math.remainder(math.atan2(d[1], d[0]) - yaw, 2 * math.pi)
                assert abs(off) <= SPEC.sonar.cone / 2 + 1e-9
        assert entity["texts"][0]["text"] == f"{ranges[i]:.2f} m"


def test_sonar_without_echo_is_drawn_to_max_range_and_says_so():
    out = decode_message(scene.sonar_scene(sonar_reading([4.0, 1.0, 4.0], [False, True, False]), SPEC.sonar))
    texts = [e["texts"][0]["text"] for e in out["entities"]]
    assert texts == ["no echo", "1.00 m", "no echo"]


def test_ir_ray_starts_at_the_sensor_and_is_as_long_as_the_reading():
    ranges = [0.15, 0.3, 0.45, 0.6, 0.75, 0.8]
    valid = [True] * 5 + [False]
    msg = msgs.Ranges(ranges=ranges, valid=valid, yaw=list(SPEC.ir.yaw), min_range=SPEC.ir.min_range,
                      max_range=SPEC.ir.max_range)
    out = decode_message(scene.ir_scene(msg, SPEC.ir))
    assert len(out["entities"]) == 6
    for i, entity in enumerate(out["entities"]):
        start, end = (xyz(p) for p in entity["lines"][0]["points"])
        assert start == pytest.approx((*SPEC.ir.mount_xy(i), SPEC.ir.height), abs=1e-9)
        assert math.dist(start, end) == pytest.approx(ranges[i])
        direction = math.atan2(end[1] - start[1], end[0] - start[0])
        assert math.remainder(direction - SPEC.ir.yaw[i], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert out["entities"][5]["texts"][0]["text"] == "no echo"
    assert out["entities"][0]["texts"][0]["text"] == "0.15 m"


# ----------------------------------------------------------------------------- frames and poses
def test_frame_tree_composes_to_the_robots_map_pose():
    odom_pose = np.array([2.0, -1.0, 2.8])
    map_to_odom = np.array([0.4, 0.3, -0.5])  # the localizer's correction
    pose_map = compose(map_to_odom, odom_pose)
    odom = stamped(msgs.Odometry(pose=odom_pose), 7.25, "odom")
    out = decode_message(scene.frame_tree(odom, map_to_odom, laser_height=0.12))
    by_child = {t["child_frame_id"]: t for t in out["transforms"]}
    assert {c: t["parent_frame_id"] for c, t in by_child.items()} == {"odom": "map", "base_link": "odom",
                                                                       "laser": "base_link"}
    chain = np.zeros(3)
    for child in ("odom", "base_link"):
        t = by_child[child]
        x, y, _ = xyz(t["translation"])
        chain = compose(chain, [x, y, yaw_of(t["rotation"])])
        assert t["timestamp"] == {"seconds": 7, "nanos": 250_000_000}
    assert chain[:2] == pytest.approx(pose_map[:2])
    assert math.remainder(chain[2] - pose_map[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert xyz(by_child["laser"]["translation"]) == pytest.approx((0.0, 0.0, 0.12))


def test_frame_tree_without_a_localizer_has_map_equal_to_odom():
    out = decode_message(scene.frame_tree(msgs.Odometry(pose=[1.0, 2.0, 0.5]), None, 0.1))
    map_odom = next(t for t in out["transforms"] if t["child_frame_id"] == "odom")
    assert xyz(map_odom.get("translation", {})) == (0.0, 0.0, 0.0)
    assert yaw_of(map_odom["rotation"]) == 0.0


@pytest.mark.parametrize("yaw", [0.0, 1.0, -3.0, math.pi])
def test_pose_in_frame_keeps_position_and_wrapped_heading(yaw: float):
    out = decode_message(scene.pose_in_frame([3.0, -4.0, yaw], "map", 1.0))
    assert out["frame_id"] == "map"
    assert xyz(out["pose"]["position"]) == pytest.approx((3.0, -4.0, 0.0))
    assert math.remainder(yaw_of(out["pose"]["orientation"]) - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- lidar, plan, goal, robot
def test_laser_scan_angles_and_invalid_readings():
    scan = msgs.LaserScan(angle_min=-math.pi, angle_increment=math.pi / 2, range_min=0.12, range_max=8.0,
                          ranges=[1.0, math.inf, 0.05, math.nan, 7.5])
    out = decode_message(scene.laser_scan(stamped(scan, 1.0, "laser")))
    assert out["frame_id"] == "laser"
    assert out["start_angle"] == pytest.approx(-math.pi) and out["end_angle"] == pytest.approx(math.pi)
    shown = out["ranges"]
    assert shown[0] == 1.0 and shown[4] == 7.5
    assert all(math.isnan(v) for v in shown[1:4])  # no return, too close, invalid: not drawn


def test_path_is_a_line_strip_through_its_poses_and_an_empty_one_deletes_it():
    path = stamped(msgs.Path(poses=[[0, 0, 0], [1, 0.5, 0], [2, 2, 1]]), 4.0, "map")
    out = decode_message(scene.path_scene(path))
    (entity,) = out["entities"]
    assert entity["id"] == "plan" and entity["frame_id"] == "map"
    assert [xyz(p)[:2] for p in entity["lines"][0]["points"]] == [(0, 0), (1, 0.5), (2, 2)]
    empty = decode_message(scene.path_scene(msgs.Path()))
    assert empty["deletions"][0]["id"] == "plan" and "entities" not in empty


def test_goal_marker_and_stop():
    goal = stamped(msgs.Goal(x=5.5, y=-2.0, yaw=1.2, goal_id=3), 0.0, "map")
    (entity,) = decode_message(scene.goal_scene(goal))["entities"]
    assert entity["id"] == "goal"
    assert xyz(entity["cylinders"][0]["pose"]["position"])[:2] == (5.5, -2.0)
    assert yaw_of(entity["arrows"][0]["pose"]["orientation"]) == pytest.approx(1.2)
    no_heading = decode_message(scene.goal_scene(msgs.Goal(x=1, y=1)))["entities"][0]
    assert "arrows" not in no_heading
    stop = decode_message(scene.goal_scene(msgs.Goal(command="stop")))
    assert stop["deletions"][0]["id"] == "goal"


def test_robot_footprint_is_the_chassis_and_faces_plus_x():
    (entity,) = decode_message(scene.robot_scene(SPEC, 2.0))["entities"]
    assert entity["frame_id"] == "base_link" and entity["frame_locked"]
    size = xyz(entity["cylinders"][0]["size"])
    assert size[:2] == pytest.approx((2 * SPEC.chassis_radius, 2 * SPEC.chassis_radius))
    arrow = entity["arrows"][0]
    assert yaw_of(arrow["pose"]["orientation"]) == 0.0 and arrow["shaft_length"] > 0
    wheels = [xyz(c["pose"]["position"])[:2] for c in entity["cubes"]]
    expected = [(SPEC.base_radius * math.cos(a), SPEC.base_radius * math.sin(a)) for a in SPEC.wheel_angles]
    assert np.array(wheels) == pytest.approx(np.array(expected))


def test_negative_stamps_clamp_to_zero():
    assert scene.nanoseconds(-1.0) == 0
    t = scene.timestamp(1.000000001)
    assert (t.sec, t.nsec) == (1, 1)
