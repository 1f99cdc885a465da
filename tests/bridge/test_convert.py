"""omnizen <-> ROS conversions: type hashes, CDR round trips of every bridged type."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from omnizen.bridge import convert as cv
from omnizen.bridge.frames import Frames
from omnizen.bridge.urdf import fixed_joints, robot_urdf, wheel_joints
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import DecodeError

FRAMES = Frames()

# Full RIHS01 hashes (Jazzy). Odometry, Twist and String agree with values published
# elsewhere (rmw_zenoh's design.md for String); the 8-digit prefixes of the others with
# the design notes.
HASHES = {
    "nav_msgs/msg/Odometry": "3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "tf2_msgs/msg/TFMessage": "e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "sensor_msgs/msg/Range": "b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a",
    "sensor_msgs/msg/LaserScan": "64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
    "nav_msgs/msg/OccupancyGrid": "8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
    "nav_msgs/msg/Path": "1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
    "sensor_msgs/msg/JointState": "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    "geometry_msgs/msg/Twist": "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped": "5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "geometry_msgs/msg/PoseStamped": "10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "geometry_msgs/msg/PoseWithCovarianceStamped":
        "26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    "std_msgs/msg/String": "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
}


@pytest.mark.parametrize("ros_type", sorted(HASHES))
def test_type_hashes(ros_type: str) -> None:
    assert cv.type_hash(ros_type) == "RIHS01_" + HASHES[ros_type]


def test_every_routable_kind_has_a_hash() -> None:
    for kind in (*cv.OUT_KINDS.values(), *cv.IN_KINDS.values()):
        assert kind.type_hash.startswith("RIHS01_") and len(kind.type_hash) == 7 + 64


def roundtrip(ros_msg: object) -> object:
    raw = cv.serialize(ros_msg)
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
    return cv.deserialize(raw, ros_msg.__msgtype__)  # type: ignore[attr-defined]


def yaw_of(q: object) -> float:
    return cv.quaternion_yaw(q)


# --------------------------------------------------------------------------- golden bytes
def test_cdr_bytes_of_twist_and_string() -> None:
    twist = cv.Twist(linear=cv.Vector3(x=1.0, y=-2.0, z=0.0), angular=cv.Vector3(x=0.0, y=0.0, z=0.5))
    assert cv.serialize(twist) == b"\x00\x01\x00\x00" + struct.pack("<6d", 1.0, -2.0, 0.0, 0.0, 0.0, 0.5)
    assert cv.serialize(cv.String(data="hi")) == bytes.fromhex("00010000" "03000000" "686900")


def test_time_conversion() -> None:
    t = cv.ros_time(12.25)
    assert (t.sec, t.nanosec) == (12, 250_000_000)
    t = cv.ros_time(1.9999999999)
    assert (t.sec, t.nanosec) == (2, 0)
    assert cv.seconds(cv.ros_time(1234.000000123)) == pytest.approx(1234.000000123, abs=1e-9)
    assert (cv.ros_time(-3.0).sec, cv.ros_time(-3.0).nanosec) == (0, 0)


# --------------------------------------------------------------------------- outbound
def odom_msg() -> msgs.Odometry:
    cov = np.diag([0.01, 0.02, 0.03])
    cov[0, 2] = cov[2, 0] = 0.005
    m = msgs.Odometry(pose=[1.0, 2.0, 2.5], twist=[0.3, -0.1, 0.4], pose_covariance=cov,
                      twist_covariance=np.diag([0.1, 0.2, 0.3]))
    m.header = msgs.Header(stamp=5.5, seq=3, frame="odom")
    return m


def test_odometry() -> None:
    r = roundtrip(cv.odometry_to_ros(odom_msg(), FRAMES))
    assert r.header.frame_id == "odom" and r.child_frame_id == "base_link"  # type: ignore[attr-defined]
    assert (r.header.stamp.sec, r.header.stamp.nanosec) == (5, 500_000_000)  # type: ignore[attr-defined]
    p = r.pose.pose  # type: ignore[attr-defined]
    assert (p.position.x, p.position.y, p.position.z) == (1.0, 2.0, 0.0)
    assert yaw_of(p.orientation) == pytest.approx(2.5)
    cov6 = r.pose.covariance.reshape(6, 6)  # type: ignore[attr-defined]
    assert cov6[0, 0] == 0.01 and cov6[5, 5] == 0.03 and cov6[0, 5] == 0.005 and cov6[2, 2] == 0.0
    np.testing.assert_array_equal(cv.covariance3(r.pose.covariance), odom_msg().pose_covariance)  # type: ignore[attr-defined]
    tw = r.twist.twist  # type: ignore[attr-defined]
    assert (tw.linear.x, tw.linear.y, tw.angular.z) == (0.3, -0.1, 0.4)
    assert r.twist.covariance.reshape(6, 6)[1, 1] == 0.2  # type: ignore[attr-defined]


def test_renamed_frames() -> None:
    frames = Frames(odom="sbu/odom", base="sbu/base_link")
    r = cv.odometry_to_ros(odom_msg(), frames)
    assert (r.header.frame_id, r.child_frame_id) == ("sbu/odom", "sbu/base_link")


def test_tf_messages() -> None:
    r = roundtrip(cv.odometry_to_tf(odom_msg(), FRAMES))
    (t,) = r.transforms  # type: ignore[attr-defined]
    assert (t.header.frame_id, t.child_frame_id) == ("odom", "base_link")
    assert (t.transform.translation.x, t.transform.translation.y) == (1.0, 2.0)
    assert yaw_of(t.transform.rotation) == pytest.approx(2.5)

    est = msgs.PoseEstimate(pose=[3.0, 4.0, 0.1], map_to_odom=[0.5, -0.5, -0.2])
    (t,) = roundtrip(cv.map_to_odom_tf(est, FRAMES)).transforms  # type: ignore[attr-defined]
    assert (t.header.frame_id, t.child_frame_id) == ("map", "odom")
    assert (t.transform.translation.x, t.transform.translation.y) == (0.5, -0.5)
    assert yaw_of(t.transform.rotation) == pytest.approx(-0.2)


def _rotate(q: object, v: np.ndarray) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w  # type: ignore[attr-defined]
    u = np.array([x, y, z])
    return 2 * (u @ v) * u + (w * w - u @ u) * v + 2 * w * np.cross(u, v)


def test_static_and_wheel_tf() -> None:
    spec = load_robot()
    r = roundtrip(cv.static_tf(fixed_joints(spec)))
    by_child = {t.child_frame_id: t for t in r.transforms}  # type: ignore[attr-defined]
    assert {f"sonar_{i}" for i in (1, 2, 3)} | {f"ir_{i}" for i in range(1, 7)} | {"laser"} <= set(by_child)
    s1 = by_child["sonar_1"]
    assert s1.header.frame_id == "base_link"
    assert s1.transform.translation.x == pytest.approx(spec.sonar.mount_xy(0)[0])
    assert yaw_of(s1.transform.rotation) == pytest.approx(spec.sonar.yaw[0])

    wheels = wheel_joints(spec)
    enc = msgs.Encoders(angles=[math.pi / 2, 0.0, -1.0], speeds=[1.0, 2.0, 3.0])
    r = roundtrip(cv.wheel_tf(enc, wheels))
    t1, t2, _ = r.transforms  # type: ignore[attr-defined]
    assert t1.child_frame_id == "wheel_1_link" and t1.transform.translation.z == pytest.approx(spec.wheel_radius)
    # wheel 1 (alpha 0) turned +90 deg about its radial x axis: its y axis now points up
    np.testing.assert_allclose(_rotate(t1.transform.rotation, np.array([0.0, 1.0, 0.0])), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(_rotate(t1.transform.rotation, np.array([1.0, 0.0, 0.0])), [1, 0, 0], atol=1e-12)
    # wheel 2 at angle 0: only its mounting yaw
    assert yaw_of(t2.transform.rotation) == pytest.approx(wheels[1].yaw)


def ranges_msg() -> msgs.Ranges:
    m = msgs.Ranges(ranges=[1.5, 4.0, 0.3], valid=[True, False, True], yaw=[-1.0, 1.0, 3.14],
                    min_range=0.02, max_range=4.0, cone=0.26)
    m.header.stamp = 1.0
    return m


def test_range() -> None:
    r = roundtrip(cv.range_to_ros(ranges_msg(), 0, "sonar_1", cv.Range.ULTRASOUND))
    assert r.header.frame_id == "sonar_1" and r.radiation_type == 0  # type: ignore[attr-defined]
    assert r.range == 1.5 and r.field_of_view == pytest.approx(0.26)  # type: ignore[attr-defined]
    assert (r.min_range, r.max_range) == pytest.approx((0.02, 4.0))  # type: ignore[attr-defined]
    no_echo = roundtrip(cv.range_to_ros(ranges_msg(), 1, "sonar_2", cv.Range.ULTRASOUND))
    assert no_echo.range == math.inf  # type: ignore[attr-defined]
    ir = ranges_msg()
    ir.cone = 0.0
    r = cv.range_to_ros(ir, 2, "ir_3", cv.Range.INFRARED, fov=0.05)
    assert r.radiation_type == 1 and r.field_of_view == 0.05


def test_each_range_is_stamped_when_its_sensor_pinged() -> None:
    m = ranges_msg()
    assert roundtrip(cv.range_to_ros(m, 2, "sonar_3", cv.Range.ULTRASOUND)).header.stamp.sec == 1  # type: ignore[attr-defined]
    m.beam_stamps = np.array([0.922, 0.948, 0.974])  # a sonar cycle sent at 1.0 s
    stamps = [roundtrip(cv.range_to_ros(m, i, f"sonar_{i + 1}", cv.Range.ULTRASOUND)).header.stamp  # type: ignore[attr-defined]
              for i in range(3)]
    assert [(t.sec, t.nanosec) for t in stamps] == [(0, 922_000_000), (0, 948_000_000), (0, 974_000_000)]


def test_laser_scan() -> None:
    ranges = np.full(360, 2.0, dtype=np.float32)
    ranges[10] = np.inf
    m = msgs.LaserScan(angle_min=-math.pi, angle_increment=2 * math.pi / 360, range_min=0.12,
                       range_max=8.0, ranges=ranges)
    r = roundtrip(cv.scan_to_ros(m, "laser", scan_time=0.1))
    assert r.ranges.dtype == np.float32 and len(r.ranges) == 360 and np.isinf(r.ranges[10])  # type: ignore[attr-defined]
    assert r.angle_max == pytest.approx(-math.pi + 359 * 2 * math.pi / 360)  # type: ignore[attr-defined]
    assert r.scan_time == pytest.approx(0.1) and r.header.frame_id == "laser"  # type: ignore[attr-defined]


def test_occupancy_grid_cell_order() -> None:
    data = np.zeros((3, 4), dtype=np.int8)  # 3 rows (y), 4 columns (x)
    data[0, 1] = 100
    data[1, 0] = -1
    data[2, 3] = 55
    m = msgs.OccupancyGrid(resolution=0.05, origin=[-1.0, -2.0, 0.0], data=data)
    m.header.frame = "map"
    r = roundtrip(cv.grid_to_ros(m, FRAMES))
    assert (r.info.width, r.info.height) == (4, 3)  # type: ignore[attr-defined]
    assert r.info.resolution == pytest.approx(0.05)  # type: ignore[attr-defined]
    assert (r.info.origin.position.x, r.info.origin.position.y) == (-1.0, -2.0)  # type: ignore[attr-defined]
    # ROS: data[row * width + col], row 0 at the origin (lowest y) -- same as omnizen
    assert r.data[1] == 100 and r.data[4] == -1 and r.data[2 * 4 + 3] == 55  # type: ignore[attr-defined]
    assert r.data.dtype == np.int8 and r.data.sum() == 154  # type: ignore[attr-defined]


def test_path() -> None:
    m = msgs.Path(poses=[[0.0, 0.0, 0.0], [1.0, 0.5, 0.4], [2.0, 1.0, 0.8]])
    m.header.frame = "map"
    r = roundtrip(cv.path_to_ros(m, FRAMES))
    assert r.header.frame_id == "map" and len(r.poses) == 3  # type: ignore[attr-defined]
    last = r.poses[-1]  # type: ignore[attr-defined]
    assert (last.pose.position.x, last.pose.position.y) == (2.0, 1.0)
    assert yaw_of(last.pose.orientation) == pytest.approx(0.8) and last.header.frame_id == "map"
    assert len(roundtrip(cv.path_to_ros(msgs.Path(), FRAMES)).poses) == 0  # type: ignore[attr-defined]


def test_joint_states() -> None:
    enc = msgs.Encoders(angles=[0.1, 0.2, 0.3], speeds=[1.0, -2.0, 3.0])
    names = [j.name for j in wheel_joints(load_robot())]
    r = roundtrip(cv.joint_states_to_ros(enc, names))
    assert r.name == ["wheel_1_joint", "wheel_2_joint", "wheel_3_joint"]  # type: ignore[attr-defined]
    np.testing.assert_array_equal(r.position, [0.1, 0.2, 0.3])  # type: ignore[attr-defined]
    np.testing.assert_array_equal(r.velocity, [1.0, -2.0, 3.0])  # type: ignore[attr-defined]


def test_robot_description_and_clock() -> None:
    urdf = robot_urdf(load_robot())
    assert roundtrip(cv.robot_description(urdf)).data == urdf  # type: ignore[attr-defined]
    r = roundtrip(cv.clock_to_ros(msgs.Clock(time=3.5)))
    assert (r.clock.sec, r.clock.nanosec) == (3, 500_000_000)  # type: ignore[attr-defined]


def test_pose_estimate() -> None:
    est = msgs.PoseEstimate(pose=[1.0, 2.0, -0.5], covariance=np.diag([0.1, 0.2, 0.3]))
    est.header.frame = "map"
    r = roundtrip(cv.pose_estimate_to_ros(est, FRAMES))
    assert r.header.frame_id == "map"  # type: ignore[attr-defined]
    np.testing.assert_array_equal(cv.covariance3(r.pose.covariance), np.diag([0.1, 0.2, 0.3]))  # type: ignore[attr-defined]


# --------------------------------------------------------------------------- inbound
def test_twist_in() -> None:
    ros = roundtrip(cv.Twist(linear=cv.Vector3(x=0.2, y=0.1, z=9.0), angular=cv.Vector3(x=1.0, y=1.0, z=-0.3)))
    t = cv.twist_from_ros(ros)
    assert (t.vx, t.vy, t.wz) == (0.2, 0.1, -0.3) and t.header.frame == "base_link"
    t.encode()  # a valid omnizen message

    stamped = cv.TwistStamped(header=cv.header(1.0, "base_link"), twist=ros)
    t = cv.twist_stamped_from_ros(roundtrip(stamped))
    assert (t.vx, t.vy, t.wz) == (0.2, 0.1, -0.3)

    bad = cv.Twist(linear=cv.Vector3(x=math.nan, y=0.0, z=0.0), angular=cv.Vector3(x=0.0, y=0.0, z=0.0))
    with pytest.raises(DecodeError):
        cv.twist_from_ros(roundtrip(bad))


def test_twist_out_and_back() -> None:
    t = msgs.Twist(vx=0.25, vy=-0.125, wz=0.75)
    ros = roundtrip(cv.twist_to_ros(t))
    assert ros.__msgtype__ == "geometry_msgs/msg/Twist"
    assert (ros.linear.z, ros.angular.x, ros.angular.y) == (0.0, 0.0, 0.0)
    back = cv.twist_from_ros(ros)
    assert (back.vx, back.vy, back.wz) == (t.vx, t.vy, t.wz)


def test_goal_in() -> None:
    ros = cv.PoseStamped(header=cv.header(2.0, "map"), pose=cv.planar_pose(3.0, -1.0, 1.2))
    g = cv.goal_from_ros(roundtrip(ros), goal_id=7, frames=FRAMES)
    assert (g.x, g.y, g.goal_id, g.command, g.header.frame) == (3.0, -1.0, 7, "go", "map")
    assert g.yaw == pytest.approx(1.2)
    g.encode()
    renamed = Frames(map="world")
    ros = cv.PoseStamped(header=cv.header(2.0, "world"), pose=cv.planar_pose(0.0, 0.0, 0.0))
    assert cv.goal_from_ros(ros, 1, renamed).header.frame == "map"


def test_initialpose_in() -> None:
    cov6 = np.zeros((6, 6))
    cov6[0, 0], cov6[1, 1], cov6[5, 5], cov6[0, 1], cov6[1, 0] = 0.25, 0.25, 0.07, 0.01, 0.01
    cov6[2, 2] = 99.0  # z is ignored
    ros = cv.PoseWithCovarianceStamped(
        header=cv.header(0.0, "map"),
        pose=cv.PoseWithCovariance(pose=cv.planar_pose(1.0, 2.0, -2.0), covariance=cov6.ravel()),
    )
    est = cv.initialpose_from_ros(roundtrip(ros), FRAMES)
    np.testing.assert_allclose(est.pose, [1.0, 2.0, -2.0])
    np.testing.assert_array_equal(est.covariance, [[0.25, 0.01, 0], [0.01, 0.25, 0], [0, 0, 0.07]])
    assert est.header.frame == "map"
    est.encode()


def test_bad_cdr_is_a_decode_error() -> None:
    raw = cv.serialize(cv.String(data="hello"))
    for bad in (b"", raw[:6], b"\x00\x01\x00\x00\xff\xff\xff\x7f"):
        with pytest.raises(DecodeError):
            cv.deserialize(bad, "std_msgs/msg/String")


# --------------------------------------------------------------------------- maps in
def ros_grid(width: int = 5, height: int = 3, yaw: float = 0.7, origin: tuple[float, float] = (1.5, -2.0),
             resolution: float = 0.05, data: np.ndarray | None = None, frame: str = "map") -> object:
    """A nav_msgs/OccupancyGrid as slam_toolbox or map_server would send it."""
    if data is None:  # every cell different where it can be, with -1, 0 and 100 among them
        data = np.array([(37 * i) % 102 - 1 for i in range(width * height)], dtype=np.int8)
        data[[0, 1, -1]] = (-1, 0, 100)
    return cv.OccupancyGrid(
        header=cv.header(12.5, frame),
        info=cv.MapMetaData(map_load_time=cv.ros_time(12.5), resolution=resolution, width=width,
                            height=height, origin=cv.planar_pose(origin[0], origin[1], yaw)),
        data=np.asarray(data, dtype=np.int8),
    )


def test_occupancy_grid_from_ros_and_back() -> None:
    """ROS CDR -> omnizen -> ROS CDR on a non-square map with a rotated, offset origin."""
    sent = ros_grid(width=5, height=3, yaw=0.7)
    cdr = cv.serialize(sent)
    grid = cv.grid_from_ros(cv.deserialize(cdr, "nav_msgs/msg/OccupancyGrid"), FRAMES)
    assert grid.data.shape == (3, 5) and grid.data.dtype == np.int8  # rows = height, cols = width
    for row in range(3):
        for col in range(5):
            assert grid.data[row, col] == sent.data[row * 5 + col]  # type: ignore[attr-defined]
    assert {-1, 0, 100} <= set(grid.data.ravel().tolist())
    np.testing.assert_allclose(grid.origin, [1.5, -2.0, 0.7], atol=1e-12)
    assert grid.resolution == 0.05 and grid.header.frame == "map"  # float32 on the wire, 0.05 here
    again = msgs.OccupancyGrid.decode(grid.encode())  # a valid omnizen message on the wire
    np.testing.assert_array_equal(again.data, grid.data)

    back = cv.deserialize(cv.serialize(cv.grid_to_ros(again, FRAMES)), "nav_msgs/msg/OccupancyGrid")
    assert (back.info.width, back.info.height, back.info.resolution) == (5, 3, np.float32(0.05))
    np.testing.assert_array_equal(back.data, sent.data)  # type: ignore[attr-defined]
    assert back.data.tobytes() == sent.data.tobytes()  # type: ignore[attr-defined]
    p, q = back.info.origin.position, back.info.origin.orientation
    o = sent.info.origin.orientation  # type: ignore[attr-defined]
    assert (p.x, p.y, p.z) == (1.5, -2.0, 0.0)
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [o.x, o.y, o.z, o.w], atol=1e-15)
    assert back.header.frame_id == "map"


def test_occupancy_grid_to_ros_and_back() -> None:
    """omnizen -> ROS CDR -> omnizen keeps every cell, a negative yaw and a tall map."""
    rng = np.random.default_rng(3)
    data = rng.integers(-1, 101, size=(7, 4)).astype(np.int8)
    m = msgs.OccupancyGrid(resolution=0.1, origin=[-3.25, 0.5, -2.5], data=data)
    m.header.frame = "map"
    ros = cv.deserialize(cv.serialize(cv.grid_to_ros(m, FRAMES)), "nav_msgs/msg/OccupancyGrid")
    assert (ros.info.width, ros.info.height) == (4, 7)
    back = cv.grid_from_ros(ros, FRAMES)
    np.testing.assert_array_equal(back.data, data)
    np.testing.assert_allclose(back.origin, [-3.25, 0.5, -2.5], atol=1e-12)
    assert back.resolution == pytest.approx(0.1) and back.header.frame == "map"


def test_map_cells_sit_where_ros_puts_them() -> None:
    """Cell (row j, column i) of a ROS map is centred at origin * ((i + .5) r, (j + .5) r);
    omnizen's GridMap must place the converted cell at the same point, yaw included."""
    yaw, r, (ox, oy) = 0.7, 0.05, (1.5, -2.0)
    grid = GridMap.from_msg(cv.grid_from_ros(roundtrip(ros_grid(yaw=yaw, resolution=r, origin=(ox, oy))), FRAMES))
    for j, i in ((0, 0), (2, 4), (1, 3)):
        lx, ly = (i + 0.5) * r, (j + 0.5) * r
        want = (ox + math.cos(yaw) * lx - math.sin(yaw) * ly, oy + math.sin(yaw) * lx + math.cos(yaw) * ly)
        got = grid.cell_to_world(j, i)
        assert (float(got[0]), float(got[1])) == pytest.approx(want, abs=1e-12)
        assert tuple(int(v) for v in grid.world_to_cell(*want)) == (j, i)


def test_map_origin_yaw_from_an_unnormalised_quaternion() -> None:
    ros = ros_grid(yaw=0.0)
    ros.info.origin.orientation = cv.Quaternion(x=0.0, y=0.0, z=2 * math.sin(0.6), w=2 * math.cos(0.6))  # type: ignore[attr-defined]
    assert cv.grid_from_ros(ros, FRAMES).origin[2] == pytest.approx(1.2)
    renamed = Frames(map="world")
    assert cv.grid_from_ros(ros_grid(frame="world"), renamed).header.frame == "map"


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        (lambda: ros_grid(width=5, height=3, data=np.zeros(14, dtype=np.int8)), r"14 cells in data for a 5 x 3 map"),
        (lambda: ros_grid(width=0, height=3, data=np.zeros(0, dtype=np.int8)), "empty map"),
        (lambda: ros_grid(width=2, height=2, data=np.array([0, 101, 5, -2], dtype=np.int8)),
         r"2 cell\(s\) outside -1 \(unknown\) and 0..100, the first 101 at row 0, column 1"),
        (lambda: ros_grid(width=2, height=1, data=np.array([0, -128], dtype=np.int8)), "the first -128"),
        (lambda: ros_grid(resolution=0.0), "resolution must be a positive number"),
        (lambda: ros_grid(resolution=-0.05), "resolution"),
        (lambda: ros_grid(resolution=math.nan), "resolution"),
        (lambda: ros_grid(origin=(math.inf, 0.0)), "NaN or inf"),
    ],
)
def test_malformed_maps_are_rejected(grid, message: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(DecodeError, match=message):
        cv.grid_from_ros(roundtrip(grid()), FRAMES)
