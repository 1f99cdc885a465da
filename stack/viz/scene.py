"""omnizen messages as Foxglove schema objects (`foxglove.messages`): the live view's pictures.

Pure conversions, no bus: each function takes an omnizen message (and the robot description
where geometry is needed) and returns the Foxglove message to log. Frames are REP-105's:
`map` → `odom` → `base_link`, with the lidar at `laser` above base_link. SI units: metres,
radians, seconds; Foxglove timestamps are the omnizen header stamps (sim time in a
simulator run, wall time on the robot).

The map's cell values (`occupancy_grid`): a Foxglove Grid with two uint8 fields per cell,

=============  =============================  ==================================
field          known cell, occupancy p 0..100  unknown cell (-1)
=============  =============================  ==================================
``occupancy``  p (percent, as in the omnizen   255 (`UNKNOWN_OCCUPANCY`)
               grid: lossless)
``shade``      255 − round(2.55 p): free       205 (`UNKNOWN_SHADE`, map_server's
               white 255, occupied black 0     grey for unknown)
=============  =============================  ==================================

so a gradient from black (0) to white (255) on `shade` draws the map as map_server's PGM
images do, and `occupancy` keeps the grid's own numbers for a reader.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Grid,
    LaserScan,
    LinePrimitive,
    LinePrimitiveLineType,
    PackedElementField,
    PackedElementFieldNumericType,
    Point3,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneUpdate,
    TextPrimitive,
    Timestamp,
    TriangleListPrimitive,
    Vector2,
    Vector3,
)

from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.robot import RangeSensorSpec, RobotSpec
from omnizen.stack.runtime import msgs

MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
LASER_FRAME = "laser"

UNKNOWN_OCCUPANCY = 255  # the `occupancy` field of an unknown cell
UNKNOWN_SHADE = 205  # the `shade` field of an unknown cell (map_server's grey)
GRID_FIELDS = ("occupancy", "shade")  # per cell, one uint8 each, in this order

CONE_SEGMENTS = 8  # arc segments of a drawn sonar cone
TEXT_SIZE = 12.0  # px (scale-invariant labels)

ROBOT_COLOR = Color(r=0.20, g=0.45, b=0.90, a=0.45)
HEADING_COLOR = Color(r=0.95, g=0.95, b=0.95, a=1.0)
WHEEL_COLOR = Color(r=0.15, g=0.15, b=0.15, a=0.9)
SONAR_COLOR = Color(r=0.10, g=0.80, b=0.40, a=0.35)
IR_COLOR = Color(r=0.95, g=0.35, b=0.10, a=0.95)
NO_ECHO_COLOR = Color(r=0.6, g=0.6, b=0.6, a=0.12)
TEXT_COLOR = Color(r=1.0, g=1.0, b=1.0, a=1.0)
PATH_COLOR = Color(r=0.10, g=0.85, b=0.20, a=1.0)
GOAL_COLOR = Color(r=0.95, g=0.80, b=0.10, a=0.8)


# --------------------------------------------------------------------------- basics
def timestamp(stamp: float) -> Timestamp:
    """A Foxglove Timestamp for an omnizen stamp (s); negative stamps are clamped to 0."""
    ns = max(0, round(stamp * 1e9))
    return Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def nanoseconds(stamp: float) -> int:
    """An omnizen stamp (s) as the integer nanoseconds Foxglove logs with (≥ 0)."""
    return max(0, round(stamp * 1e9))


def yaw_quaternion(yaw: float) -> Quaternion:
    """The rotation by `yaw` (rad) about +z."""
    half = 0.5 * float(yaw)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def planar_pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> Pose:
    """A Foxglove Pose at (x, y, z) turned by `yaw` about +z."""
    return Pose(position=Vector3(x=float(x), y=float(y), z=float(z)), orientation=yaw_quaternion(yaw))


def _point(x: float, y: float, z: float = 0.0) -> Point3:
    return Point3(x=float(x), y=float(y), z=float(z))


def _delete(stamp: float, entity_id: str) -> SceneEntityDeletion:
    return SceneEntityDeletion(timestamp=timestamp(stamp), id=entity_id)


def _label(x: float, y: float, z: float, text: str) -> TextPrimitive:
    return TextPrimitive(pose=planar_pose(x, y, 0.0, z), billboard=True, font_size=TEXT_SIZE,
                         scale_invariant=True, color=TEXT_COLOR, text=text)


# --------------------------------------------------------------------------- the map
def grid_cells(data: np.ndarray) -> np.ndarray:
    """The map's cells as the Grid's bytes: shape (rows, cols, 2) uint8, fields GRID_FIELDS
    (see the module docstring for the mapping). `data` is the omnizen grid (int8, -1 unknown,
    0..100), row 0 at the lowest y."""
    cells = np.asarray(data, dtype=np.int16)
    unknown = cells < 0
    occupancy = np.where(unknown, UNKNOWN_OCCUPANCY, np.clip(cells, 0, 100)).astype(np.uint8)
    shade = np.where(unknown, UNKNOWN_SHADE, 255 - np.rint(2.55 * np.clip(cells, 0, 100))).astype(np.uint8)
    return np.stack([occupancy, shade], axis=-1)


def occupancy_grid(msg: msgs.OccupancyGrid) -> Grid:
    """The map as a Foxglove Grid in its header frame (normally `map`): the grid's pose is
    the outer corner of cell (0, 0), rows along +y, columns along +x, `resolution` square cells."""
    rows, cols = msg.data.shape
    cells = grid_cells(msg.data)
    x, y, yaw = (float(v) for v in msg.origin)
    return Grid(
        timestamp=timestamp(msg.header.stamp),
        frame_id=msg.header.frame or MAP_FRAME,
        pose=planar_pose(x, y, yaw),
        column_count=int(cols),
        cell_size=Vector2(x=float(msg.resolution), y=float(msg.resolution)),
        row_stride=int(cols) * len(GRID_FIELDS),
        cell_stride=len(GRID_FIELDS),
        fields=[PackedElementField(name=name, offset=i, type=PackedElementFieldNumericType.Uint8)
                for i, name in enumerate(GRID_FIELDS)],
        data=cells.tobytes(),
    )


# --------------------------------------------------------------------------- the robot
def robot_scene(spec: RobotSpec, stamp: float) -> SceneUpdate:
    """The robot in base_link: its footprint (chassis cylinder), a heading arrow along +x and
    its three wheels. Frame-locked, so it moves with base_link."""
    radius = spec.chassis_radius
    height = spec.chassis_height
    wheels = [
        CubePrimitive(
            pose=planar_pose(spec.base_radius * math.cos(a), spec.base_radius * math.sin(a),
                             wrap_angle(a + math.pi / 2), spec.wheel_radius),
            size=Vector3(x=2 * spec.wheel_radius, y=spec.wheel_width, z=2 * spec.wheel_radius),
            color=WHEEL_COLOR,
        )
        for a in spec.wheel_angles
    ]
    entity = SceneEntity(
        timestamp=timestamp(stamp),
        frame_id=BASE_FRAME,
        id="robot",
        frame_locked=True,
        cylinders=[CylinderPrimitive(pose=planar_pose(0.0, 0.0, 0.0, height / 2),
                                     size=Vector3(x=2 * radius, y=2 * radius, z=height),
                                     bottom_scale=1.0, top_scale=1.0, color=ROBOT_COLOR)],
        arrows=[ArrowPrimitive(pose=planar_pose(0.0, 0.0, 0.0, height + 0.01), shaft_length=0.8 * radius,
                               shaft_diameter=0.03, head_length=0.3 * radius, head_diameter=0.08,
                               color=HEADING_COLOR)],
        cubes=wheels,
    )
    return SceneUpdate(entities=[entity])


# --------------------------------------------------------------------------- range sensors
@dataclass(frozen=True)
class Beam:
    """One range reading placed in base_link: from `apex` (the sensor, x, y, z m) along `yaw`
    (rad) to `end`, `length` m; `valid` False is "no echo" (then length is max_range)."""

    index: int
    apex: tuple[float, float, float]
    yaw: float
    length: float
    valid: bool
    end: tuple[float, float, float]


def range_beams(msg: msgs.Ranges, sensor: RangeSensorSpec) -> list[Beam]:
    """Each reading of a sonar or IR ring as a Beam: the sensor sits on the chassis edge at
    robot.toml's `mount_radius` and `height`, facing the message's `yaw` (its boresight in
    base_link); a valid reading ends `range` m out, an invalid one at `max_range`."""
    beams = []
    for i, (rng, ok, yaw) in enumerate(zip(msg.ranges, msg.valid, msg.yaw, strict=True)):
        yaw = float(wrap_angle(float(yaw)))
        c, s = math.cos(yaw), math.sin(yaw)
        apex = (sensor.mount_radius * c, sensor.mount_radius * s, sensor.height)
        length = float(rng) if ok else float(msg.max_range or sensor.max_range)
        length = max(0.0, length)
        end = (apex[0] + length * c, apex[1] + length * s, sensor.height)
        beams.append(Beam(i, apex, yaw, length, bool(ok), end))
    return beams


def cone_points(beam: Beam, cone: float, segments: int = CONE_SEGMENTS) -> list[tuple[float, float, float]]:
    """The cone of `beam` (full angle `cone`, rad) as a fan of triangles: 3 points each, every
    one with its first point at the apex; the arc is `beam.length` from the apex."""
    x0, y0, z = beam.apex
    angles = [beam.yaw - cone / 2 + cone * k / segments for k in range(segments + 1)]
    arc = [(x0 + beam.length * math.cos(a), y0 + beam.length * math.sin(a), z) for a in angles]
    points: list[tuple[float, float, float]] = []
    for a, b in zip(arc[:-1], arc[1:], strict=True):
        points += [beam.apex, a, b]
    return points


def _range_text(beam: Beam) -> str:
    return f"{beam.length:.2f} m" if beam.valid else "no echo"


def sonar_scene(msg: msgs.Ranges, sensor: RangeSensorSpec) -> SceneUpdate:
    """Sonar readings as cones in base_link (entities `sonar/<i>`), each with its range as text
    at the cone's tip; a beam with no echo is drawn faint to max_range."""
    cone = float(msg.cone or sensor.cone)
    entities = []
    for beam in range_beams(msg, sensor):
        fan = [_point(*p) for p in cone_points(beam, cone)]
        entities.append(SceneEntity(
            timestamp=timestamp(msg.header.stamp), frame_id=msg.header.frame or BASE_FRAME,
            id=f"sonar/{beam.index}", frame_locked=True,
            triangles=[TriangleListPrimitive(points=fan, color=SONAR_COLOR if beam.valid else NO_ECHO_COLOR)],
            texts=[_label(*beam.end[:2], beam.end[2] + 0.05, _range_text(beam))],
        ))
    return SceneUpdate(entities=entities)


def ir_scene(msg: msgs.Ranges, sensor: RangeSensorSpec) -> SceneUpdate:
    """IR readings as rays in base_link (entities `ir/<i>`): a line from the sensor as long as
    the reading, with its range as text; no echo is drawn faint to max_range."""
    entities = []
    for beam in range_beams(msg, sensor):
        entities.append(SceneEntity(
            timestamp=timestamp(msg.header.stamp), frame_id=msg.header.frame or BASE_FRAME,
            id=f"ir/{beam.index}", frame_locked=True,
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.015,
                                 points=[_point(*beam.apex), _point(*beam.end)],
                                 color=IR_COLOR if beam.valid else NO_ECHO_COLOR)],
            texts=[_label(*beam.end[:2], beam.end[2] + 0.05, _range_text(beam))],
        ))
    return SceneUpdate(entities=entities)


# --------------------------------------------------------------------------- lidar
def laser_scan(msg: msgs.LaserScan) -> LaserScan:
    """A lidar scan as a Foxglove LaserScan in its frame (`laser`). Readings outside
    [range_min, range_max] (REP-117's ±inf and NaN among them) become NaN: not drawn."""
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    keep = np.isfinite(ranges) & (ranges >= msg.range_min) & (ranges <= msg.range_max)
    shown = np.where(keep, ranges, np.nan)
    n = len(ranges)
    return LaserScan(
        timestamp=timestamp(msg.header.stamp), frame_id=msg.header.frame or LASER_FRAME,
        pose=planar_pose(0.0, 0.0), start_angle=float(msg.angle_min),
        end_angle=float(msg.angle_min + msg.angle_increment * max(n - 1, 0)),
        ranges=shown.tolist(),
    )


# --------------------------------------------------------------------------- poses
def pose_in_frame(pose: Sequence[float], frame: str, stamp: float) -> PoseInFrame:
    """A planar pose (x, y, yaw) in `frame` as a Foxglove PoseInFrame."""
    x, y, yaw = (float(v) for v in pose[:3])
    return PoseInFrame(timestamp=timestamp(stamp), frame_id=frame, pose=planar_pose(x, y, wrap_angle(yaw)))


def odometry_pose(msg: msgs.Odometry) -> PoseInFrame:
    """The fused pose (`state/pose`, frame odom) as a PoseInFrame."""
    return pose_in_frame(msg.pose, msg.header.frame or ODOM_FRAME, msg.header.stamp)


def map_pose(msg: msgs.PoseEstimate) -> PoseInFrame:
    """The localizer's or SLAM's pose (`state/pose_map`, frame map) as a PoseInFrame."""
    return pose_in_frame(msg.pose, msg.header.frame or MAP_FRAME, msg.header.stamp)


def truth_pose(msg: msgs.Truth) -> PoseInFrame:
    """The simulator's true pose (`sim/truth`, frame map) as a PoseInFrame."""
    return pose_in_frame(msg.pose, msg.header.frame or MAP_FRAME, msg.header.stamp)


# --------------------------------------------------------------------------- plan and goal
def path_scene(msg: msgs.Path) -> SceneUpdate:
    """The planned path as a line strip (entity `plan`) in its frame; an empty path deletes it."""
    if len(msg.poses) == 0:
        return SceneUpdate(deletions=[_delete(msg.header.stamp, "plan")])
    points = [_point(float(x), float(y), 0.02) for x, y, _yaw in msg.poses]
    entity = SceneEntity(
        timestamp=timestamp(msg.header.stamp), frame_id=msg.header.frame or MAP_FRAME, id="plan",
        lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip, thickness=0.04, points=points,
                             color=PATH_COLOR)],
    )
    return SceneUpdate(entities=[entity])


def goal_scene(msg: msgs.Goal) -> SceneUpdate:
    """The goal as a marker (entity `goal`): a disc, with an arrow when it has a heading, and
    its id as text; a "stop" command deletes it."""
    if msg.command == "stop":
        return SceneUpdate(deletions=[_delete(msg.header.stamp, "goal")])
    arrows = []
    if math.isfinite(msg.yaw):
        arrows.append(ArrowPrimitive(pose=planar_pose(msg.x, msg.y, wrap_angle(msg.yaw), 0.05),
                                     shaft_length=0.3, shaft_diameter=0.03, head_length=0.1,
                                     head_diameter=0.08, color=GOAL_COLOR))
    entity = SceneEntity(
        timestamp=timestamp(msg.header.stamp), frame_id=msg.header.frame or MAP_FRAME, id="goal",
        cylinders=[CylinderPrimitive(pose=planar_pose(msg.x, msg.y, 0.0, 0.01),
                                     size=Vector3(x=0.3, y=0.3, z=0.02), bottom_scale=1.0, top_scale=1.0,
                                     color=GOAL_COLOR)],
        arrows=arrows,
        texts=[_label(msg.x, msg.y, 0.3, f"goal {msg.goal_id}")],
    )
    return SceneUpdate(entities=[entity])


# --------------------------------------------------------------------------- frames
def frame_transform(parent: str, child: str, pose: Iterable[float], stamp: float, z: float = 0.0) -> FrameTransform:
    """`child`'s planar pose (x, y, yaw) in `parent` as a FrameTransform."""
    x, y, yaw = (float(v) for v in pose)
    return FrameTransform(timestamp=timestamp(stamp), parent_frame_id=parent, child_frame_id=child,
                          translation=Vector3(x=x, y=y, z=z), rotation=yaw_quaternion(wrap_angle(yaw)))


def frame_tree(odom_pose: msgs.Odometry, map_to_odom: Sequence[float] | None, laser_height: float) -> FrameTransforms:
    """The frame tree at `odom_pose`'s stamp: map → odom (`map_to_odom`, the localizer's
    correction; None: identity), odom → base_link (the fused pose) and base_link → laser
    (the lidar, `laser_height` m up)."""
    stamp = odom_pose.header.stamp
    odom = odom_pose.header.frame or ODOM_FRAME
    base = odom_pose.child_frame or BASE_FRAME
    correction = (0.0, 0.0, 0.0) if map_to_odom is None else tuple(map_to_odom)
    return FrameTransforms(transforms=[
        frame_transform(MAP_FRAME, odom, correction, stamp),
        frame_transform(odom, base, odom_pose.pose, stamp),
        frame_transform(base, LASER_FRAME, (0.0, 0.0, 0.0), stamp, z=laser_height),
    ])
