"""omnizen messages <-> ROS 2 messages (rosbags' Jazzy typestore), and their CDR codec.

Outbound conversions build ROS message objects from `omnizen.stack.runtime.msgs` messages;
inbound ones read ROS objects into omnizen messages. `OUT_KINDS` / `IN_KINDS` name every
conversion the bridge config can route, with the types on both sides. Planar states map
onto ROS 3D types as usual: (x, y, yaw) -> position x, y and a yaw-only quaternion; a 3x3
(x, y, yaw) covariance -> rows/columns 0, 1 and 5 of the 6x6 one (z, roll and pitch are
exactly 0 for a planar robot, so their variances are 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from omnizen.bridge.frames import Frames
from omnizen.bridge.urdf import Joint
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import DecodeError

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_T = TYPESTORE.types

# Message classes used below (attributes of the typestore; rosbags builds them at run time).
Time = _T["builtin_interfaces/msg/Time"]
Header = _T["std_msgs/msg/Header"]
Point = _T["geometry_msgs/msg/Point"]
Vector3 = _T["geometry_msgs/msg/Vector3"]
Quaternion = _T["geometry_msgs/msg/Quaternion"]
Pose = _T["geometry_msgs/msg/Pose"]
PoseStamped = _T["geometry_msgs/msg/PoseStamped"]
PoseWithCovariance = _T["geometry_msgs/msg/PoseWithCovariance"]
PoseWithCovarianceStamped = _T["geometry_msgs/msg/PoseWithCovarianceStamped"]
Twist = _T["geometry_msgs/msg/Twist"]
TwistStamped = _T["geometry_msgs/msg/TwistStamped"]
TwistWithCovariance = _T["geometry_msgs/msg/TwistWithCovariance"]
Transform = _T["geometry_msgs/msg/Transform"]
TransformStamped = _T["geometry_msgs/msg/TransformStamped"]
TFMessage = _T["tf2_msgs/msg/TFMessage"]
Odometry = _T["nav_msgs/msg/Odometry"]
OccupancyGrid = _T["nav_msgs/msg/OccupancyGrid"]
MapMetaData = _T["nav_msgs/msg/MapMetaData"]
Path = _T["nav_msgs/msg/Path"]
Range = _T["sensor_msgs/msg/Range"]
LaserScan = _T["sensor_msgs/msg/LaserScan"]
JointState = _T["sensor_msgs/msg/JointState"]
String = _T["std_msgs/msg/String"]
RosClock = _T["rosgraph_msgs/msg/Clock"]

_PLANAR = np.array([0, 1, 5])  # x, y, yaw inside a 6x6 (x, y, z, roll, pitch, yaw) covariance
_EMPTY_F8 = np.zeros(0, dtype=np.float64)


# --------------------------------------------------------------------------- codec
@cache
def type_hash(ros_type: str) -> str:
    """RIHS01 type hash of a ROS type ('nav_msgs/msg/Odometry'), as used in rmw_zenoh keys."""
    return str(TYPESTORE.hash_rihs01(ros_type))


def serialize(msg: Any) -> bytes:
    """CDR bytes (little-endian, with the 4-byte encapsulation header) of a ROS message."""
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def deserialize(data: bytes | memoryview, ros_type: str) -> Any:
    """Parse CDR bytes as `ros_type`; every failure is a DecodeError."""
    try:
        return TYPESTORE.deserialize_cdr(data, ros_type)
    except Exception as exc:  # rosbags raises struct/index/assertion errors on bad input
        raise DecodeError(f"{ros_type}: bad CDR payload: {exc.__class__.__name__}: {exc}") from None


# --------------------------------------------------------------------------- small pieces
def ros_time(t: float) -> Any:
    """builtin_interfaces/Time from seconds (negative times clamp to 0)."""
    ns = max(0, round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def seconds(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def header(stamp: float, frame: str) -> Any:
    return Header(stamp=ros_time(stamp), frame_id=frame)


def yaw_quaternion(yaw: float) -> Any:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def quaternion_yaw(q: Any) -> float:
    """Yaw (rad, wrapped) of a quaternion; roll and pitch are ignored.

    The formula is homogeneous in q, so a quaternion that is not quite unit length (a
    hand-written YAML origin, float32 round-off) gives the same yaw as its normalised self.
    """
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y),
                      q.w * q.w + q.x * q.x - q.y * q.y - q.z * q.z)


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> Any:
    return Pose(position=Point(x=float(x), y=float(y), z=float(z)), orientation=yaw_quaternion(float(yaw)))


def planar_twist(vx: float, vy: float, wz: float) -> Any:
    """geometry_msgs/Twist of a planar velocity (m/s, m/s, rad/s)."""
    return Twist(linear=Vector3(x=float(vx), y=float(vy), z=0.0), angular=Vector3(x=0.0, y=0.0, z=float(wz)))


def covariance6(cov3: np.ndarray) -> np.ndarray:
    """A 3x3 (x, y, yaw) covariance inside a flat 6x6 row-major array."""
    out = np.zeros((6, 6))
    out[np.ix_(_PLANAR, _PLANAR)] = cov3
    return out.ravel()


def covariance3(cov6: np.ndarray) -> np.ndarray:
    """The (x, y, yaw) block of a flat 6x6 covariance."""
    return np.asarray(cov6, dtype=np.float64).reshape(6, 6)[np.ix_(_PLANAR, _PLANAR)].copy()


def transform(parent: str, child: str, stamp: float, x: float, y: float, yaw: float,
              z: float = 0.0, rotation: Any = None) -> Any:
    return TransformStamped(
        header=header(stamp, parent), child_frame_id=child,
        transform=Transform(translation=Vector3(x=float(x), y=float(y), z=float(z)),
                            rotation=rotation if rotation is not None else yaw_quaternion(float(yaw))),
    )


def tf_message(transforms: Sequence[Any]) -> Any:
    return TFMessage(transforms=list(transforms))


# --------------------------------------------------------------------------- omnizen -> ROS
def odometry_to_ros(msg: msgs.Odometry, frames: Frames) -> Any:
    """nav_msgs/Odometry: pose in header frame (odom), twist in the body frame (base_link)."""
    x, y, yaw = msg.pose
    return Odometry(
        header=header(msg.header.stamp, frames.rename(msg.header.frame or "odom")),
        child_frame_id=frames.rename(msg.child_frame or "base_link"),
        pose=PoseWithCovariance(pose=planar_pose(x, y, yaw), covariance=covariance6(msg.pose_covariance)),
        twist=TwistWithCovariance(
            twist=planar_twist(msg.twist[0], msg.twist[1], msg.twist[2]),
            covariance=covariance6(msg.twist_covariance),
        ),
    )


def odometry_to_tf(msg: msgs.Odometry, frames: Frames) -> Any:
    """/tf odom -> base_link from an odometry message."""
    x, y, yaw = msg.pose
    return tf_message([transform(frames.rename(msg.header.frame or "odom"),
                                 frames.rename(msg.child_frame or "base_link"), msg.header.stamp, x, y, yaw)])


def map_to_odom_tf(msg: msgs.PoseEstimate, frames: Frames) -> Any:
    """/tf map -> odom: the localizer's correction."""
    x, y, yaw = msg.map_to_odom
    return tf_message([transform(frames.map, frames.odom, msg.header.stamp, x, y, yaw)])


def pose_estimate_to_ros(msg: msgs.PoseEstimate, frames: Frames) -> Any:
    """geometry_msgs/PoseWithCovarianceStamped of the localizer's pose in the map."""
    x, y, yaw = msg.pose
    return PoseWithCovarianceStamped(
        header=header(msg.header.stamp, frames.rename(msg.header.frame or "map")),
        pose=PoseWithCovariance(pose=planar_pose(x, y, yaw), covariance=covariance6(msg.covariance)),
    )


def range_to_ros(msg: msgs.Ranges, i: int, frame: str, radiation: int, fov: float = 0.0) -> Any:
    """sensor_msgs/Range of sensor `i`, stamped when it was measured (`beam_stamps`); no echo
    is +inf (REP-117: nothing within range).

    `fov` replaces a zero cone (a single-ray sensor) so that rviz draws something.
    """
    rng = float(msg.ranges[i]) if bool(msg.valid[i]) else math.inf
    return Range(header=header(float(msg.beam_times()[i]), frame), radiation_type=radiation,
                 field_of_view=float(msg.cone) or fov, min_range=float(msg.min_range),
                 max_range=float(msg.max_range), range=rng, variance=0.0)


def scan_to_ros(msg: msgs.LaserScan, frame: str, scan_time: float = 0.0) -> Any:
    n = len(msg.ranges)
    return LaserScan(
        header=header(msg.header.stamp, frame),
        angle_min=float(msg.angle_min),
        angle_max=float(msg.angle_min + msg.angle_increment * max(n - 1, 0)),
        angle_increment=float(msg.angle_increment), time_increment=0.0, scan_time=float(scan_time),
        range_min=float(msg.range_min), range_max=float(msg.range_max),
        ranges=np.asarray(msg.ranges, dtype=np.float32), intensities=np.zeros(0, dtype=np.float32),
    )


def grid_to_ros(msg: msgs.OccupancyGrid, frames: Frames) -> Any:
    """nav_msgs/OccupancyGrid: same cell values and row order (row 0 at the origin's y)."""
    rows, cols = msg.data.shape
    x, y, yaw = msg.origin
    return OccupancyGrid(
        header=header(msg.header.stamp, frames.rename(msg.header.frame or "map")),
        info=MapMetaData(map_load_time=ros_time(msg.header.stamp), resolution=float(msg.resolution),
                         width=cols, height=rows, origin=planar_pose(x, y, yaw)),
        data=np.ascontiguousarray(msg.data, dtype=np.int8).ravel(),
    )


def path_to_ros(msg: msgs.Path, frames: Frames) -> Any:
    frame = frames.rename(msg.header.frame or "map")
    h = header(msg.header.stamp, frame)
    return Path(header=h, poses=[PoseStamped(header=h, pose=planar_pose(x, y, yaw)) for x, y, yaw in msg.poses])


def joint_states_to_ros(msg: msgs.Encoders, names: Sequence[str]) -> Any:
    return JointState(header=header(msg.header.stamp, ""), name=list(names),
                      position=np.asarray(msg.angles, dtype=np.float64),
                      velocity=np.asarray(msg.speeds, dtype=np.float64), effort=_EMPTY_F8)


def joint_rotation(joint: Joint, angle: float) -> Any:
    """Orientation of a revolute joint's child: its origin yaw, then `angle` about the joint x axis."""
    cy, sy = math.cos(joint.yaw / 2.0), math.sin(joint.yaw / 2.0)
    ca, sa = math.cos(angle / 2.0), math.sin(angle / 2.0)
    # q_yaw(yaw) * q_x(angle)
    return Quaternion(x=cy * sa, y=sy * sa, z=sy * ca, w=cy * ca)


def wheel_tf(msg: msgs.Encoders, wheels: Sequence[Joint]) -> Any:
    """/tf base_link -> wheel links at the measured wheel angles (robot_state_publisher's job)."""
    return tf_message([
        transform(j.parent, j.child, msg.header.stamp, j.xyz[0], j.xyz[1], 0.0, j.xyz[2],
                  rotation=joint_rotation(j, float(a)))
        for j, a in zip(wheels, msg.angles, strict=True)
    ])


def static_tf(joints: Sequence[Joint], stamp: float = 0.0) -> Any:
    """/tf_static of the robot's fixed joints (sensor frames)."""
    return tf_message([transform(j.parent, j.child, stamp, j.xyz[0], j.xyz[1], j.yaw, j.xyz[2]) for j in joints])


def twist_to_ros(msg: msgs.Twist) -> Any:
    """geometry_msgs/Twist (body frame) of an omnizen Twist: the inverse of `twist_from_ros`."""
    return planar_twist(msg.vx, msg.vy, msg.wz)


def clock_to_ros(msg: msgs.Clock) -> Any:
    return RosClock(clock=ros_time(msg.time))


def robot_description(urdf: str) -> Any:
    return String(data=urdf)


# --------------------------------------------------------------------------- ROS -> omnizen
def twist_from_ros(ros: Any, base_frame: str = "base_link") -> msgs.Twist:
    """geometry_msgs/Twist (body frame) -> omnizen Twist; planar parts only."""
    t = msgs.Twist(vx=float(ros.linear.x), vy=float(ros.linear.y), wz=float(ros.angular.z))
    t.header.frame = base_frame
    _check_finite("Twist", (t.vx, t.vy, t.wz))
    return t


def twist_stamped_from_ros(ros: Any, base_frame: str = "base_link") -> msgs.Twist:
    return twist_from_ros(ros.twist, base_frame)


def goal_from_ros(ros: Any, goal_id: int, frames: Frames) -> msgs.Goal:
    """A PoseStamped goal (rviz's 2D Goal Pose) -> omnizen Goal in the goal's frame."""
    p = ros.pose.position
    g = msgs.Goal(x=float(p.x), y=float(p.y), yaw=quaternion_yaw(ros.pose.orientation), goal_id=goal_id)
    g.header.frame = _omnizen_frame(ros.header.frame_id or frames.map, frames)
    _check_finite("PoseStamped", (g.x, g.y, g.yaw))
    return g


def initialpose_from_ros(ros: Any, frames: Frames) -> msgs.PoseEstimate:
    """rviz's 2D Pose Estimate (PoseWithCovarianceStamped) -> a localizer re-initialisation."""
    p = ros.pose.pose.position
    yaw = quaternion_yaw(ros.pose.pose.orientation)
    est = msgs.PoseEstimate(pose=[p.x, p.y, yaw], covariance=covariance3(ros.pose.covariance))
    est.header.frame = _omnizen_frame(ros.header.frame_id or frames.map, frames)
    _check_finite("PoseWithCovarianceStamped", (*est.pose, *est.covariance.ravel()))
    return est


def grid_from_ros(ros: Any, frames: Frames) -> msgs.OccupancyGrid:
    """nav_msgs/OccupancyGrid (slam_toolbox's or map_server's /map) -> omnizen OccupancyGrid.

    Same cell values and row order (row-major, row 0 at the origin, the lowest y when the
    origin's yaw is 0); the origin (x, y, yaw) takes its yaw from the quaternion (roll, pitch
    and z are dropped: a map is planar). Raises DecodeError, saying what is wrong, on an empty
    grid, a data length that is not width x height, cells outside -1 (unknown) and 0..100, a
    resolution that is not a positive number, a non-finite origin, or a grid larger than an
    omnizen message may carry.
    """
    info = ros.info
    width, height = int(info.width), int(info.height)
    data = np.asarray(ros.data)
    if width == 0 or height == 0:
        raise DecodeError(f"OccupancyGrid: empty map ({width} x {height} cells, width x height)")
    if data.size != width * height:
        raise DecodeError(f"OccupancyGrid: {data.size} cells in data for a {width} x {height} map "
                          f"(width x height = {width * height})")
    if width * height > msgs.MAX_ARRAY_BYTES:
        raise DecodeError(f"OccupancyGrid: {width} x {height} cells exceed omnizen's "
                          f"{msgs.MAX_ARRAY_BYTES} byte message array limit")
    # float32 on the wire: take the shortest decimal that is that float32 (0.05, not
    # 0.0500000007), so a 0.05 m map is 0.05 m here as in its map_server YAML.
    resolution = float(str(np.float32(info.resolution)))
    if not (math.isfinite(resolution) and resolution > 0.0):
        raise DecodeError(f"OccupancyGrid: resolution must be a positive number of m/cell, got {resolution}")
    bad = np.flatnonzero((data < -1) | (data > 100))
    if bad.size:
        row, col = divmod(int(bad[0]), width)
        raise DecodeError(f"OccupancyGrid: {bad.size} cell(s) outside -1 (unknown) and 0..100, "
                          f"the first {int(data[bad[0]])} at row {row}, column {col}")
    p, q = info.origin.position, info.origin.orientation
    _check_finite("OccupancyGrid origin", (p.x, p.y, q.x, q.y, q.z, q.w))
    grid = msgs.OccupancyGrid(resolution=resolution,
                              origin=np.array([float(p.x), float(p.y), quaternion_yaw(q)]),
                              data=data.astype(np.int8).reshape(height, width))
    grid.header.frame = _omnizen_frame(ros.header.frame_id or frames.map, frames)
    return grid


def _omnizen_frame(ros_frame: str, frames: Frames) -> str:
    back = {frames.map: "map", frames.odom: "odom", frames.base: "base_link"}
    return back.get(ros_frame.lstrip("/"), ros_frame.lstrip("/"))


def _check_finite(what: str, values: Sequence[float]) -> None:
    if not all(math.isfinite(v) for v in values):
        raise DecodeError(f"{what}: NaN or inf in a received ROS message")


# --------------------------------------------------------------------------- the routable kinds
@dataclass(frozen=True)
class Kind:
    """A conversion the config can route: its ROS type and omnizen type (None: bridge-made)."""

    ros_type: str
    omnizen_type: type[msgs.Message] | None
    needs_source: bool = True
    per_sensor: str = ""  # "sonar" | "ir": one ROS topic per sensor

    @property
    def type_hash(self) -> str:
        return type_hash(self.ros_type)


OUT_KINDS: dict[str, Kind] = {
    "odometry": Kind("nav_msgs/msg/Odometry", msgs.Odometry),
    "odom_tf": Kind("tf2_msgs/msg/TFMessage", msgs.Odometry),
    "map_tf": Kind("tf2_msgs/msg/TFMessage", msgs.PoseEstimate),
    "wheel_tf": Kind("tf2_msgs/msg/TFMessage", msgs.Encoders),
    "tf_static": Kind("tf2_msgs/msg/TFMessage", None, needs_source=False),
    "robot_description": Kind("std_msgs/msg/String", None, needs_source=False),
    "joint_states": Kind("sensor_msgs/msg/JointState", msgs.Encoders),
    "sonar": Kind("sensor_msgs/msg/Range", msgs.Ranges, per_sensor="sonar"),
    "ir": Kind("sensor_msgs/msg/Range", msgs.Ranges, per_sensor="ir"),
    "scan": Kind("sensor_msgs/msg/LaserScan", msgs.LaserScan),
    "map": Kind("nav_msgs/msg/OccupancyGrid", msgs.OccupancyGrid),
    "plan": Kind("nav_msgs/msg/Path", msgs.Path),
    "pose": Kind("geometry_msgs/msg/PoseWithCovarianceStamped", msgs.PoseEstimate),
    "clock": Kind("rosgraph_msgs/msg/Clock", msgs.Clock),
    "twist": Kind("geometry_msgs/msg/Twist", msgs.Twist),  # cmd/twist as /cmd_vel (bag export)
}

IN_KINDS: dict[str, Kind] = {
    "twist": Kind("geometry_msgs/msg/Twist", msgs.Twist),
    "twist_stamped": Kind("geometry_msgs/msg/TwistStamped", msgs.Twist),
    "goal": Kind("geometry_msgs/msg/PoseStamped", msgs.Goal),
    "initialpose": Kind("geometry_msgs/msg/PoseWithCovarianceStamped", msgs.PoseEstimate),
    "map": Kind("nav_msgs/msg/OccupancyGrid", msgs.OccupancyGrid),
}
