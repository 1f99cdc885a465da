"""The bridge's out routes as conversions: omnizen message in, ROS messages out.

One place decides how each `[[out]]` (and `[[export]]`) route of a bridge config turns an
omnizen message into ROS messages, for the live bridge node (`omnizen.bridge.bridge_node`)
and the bag exporter (`omnizen.bridge.bag_export`) alike:

- `Outbound.converter(route)`: a function from one omnizen message to the (ROS name, ROS
  message) pairs it becomes, one per sensor for the sonar and IR routes;
- `Outbound.static(route, stamp)`: the message of a route without a source (tf_static,
  robot_description), which is published once;
- `source_handlers(...)`: which messages of a route's sources the route forwards, when
  several redundant sources feed it (`SourceSelector`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from omnizen.bridge import convert
from omnizen.bridge.config import Route
from omnizen.bridge.frames import Frames
from omnizen.bridge.urdf import fixed_joints, robot_urdf, wheel_joints
from omnizen.stack.core.robot import RobotSpec
from omnizen.stack.runtime.errors import ConfigError

#: (ROS topic name as the route spells it, ROS message)
RosOut = tuple[str, Any]


class SourceSelector:
    """Priority among redundant sources of one route (e.g. state/pose over odom/wheel).

    A message from source i is forwarded unless a higher-priority source (lower index) was
    seen less than `timeout` seconds ago; so the fused estimate wins while it runs and raw
    odometry takes over when it stops.
    """

    def __init__(self, count: int, timeout: float) -> None:
        self.timeout = timeout
        self.last_seen: list[float | None] = [None] * count

    def accept(self, index: int, now: float) -> bool:
        """Whether a message from source `index`, arriving at time `now` (s), is forwarded."""
        self.last_seen[index] = now
        return not any(
            t is not None and now - t < self.timeout for t in self.last_seen[:index]
        )


def source_handlers(route: Route, timeout: float, forward: Callable[[Any], None],
                    now: Callable[[], float]) -> list[tuple[str, Callable[[Any], None]]]:
    """One (omnizen topic, handler) per source of `route`: each handler calls `forward(msg)`
    for the messages the route takes. A single source forwards all; of several, a message is
    taken unless a higher-priority source was heard less than `timeout` s before `now()`."""
    if len(route.topics) == 1:
        return [(route.topics[0], forward)]
    selector = SourceSelector(len(route.topics), timeout)
    handlers: list[tuple[str, Callable[[Any], None]]] = []
    for index, topic in enumerate(route.topics):
        def on_msg(msg: Any, index: int = index) -> None:
            if selector.accept(index, now()):
                forward(msg)

        handlers.append((topic, on_msg))
    return handlers


class Outbound:
    """The omnizen -> ROS conversions of out routes, for one robot and one set of ROS frames."""

    def __init__(self, spec: RobotSpec, frames: Frames) -> None:
        self.spec = spec
        self.frames = frames
        self.wheels = wheel_joints(spec, frames)
        self.urdf = robot_urdf(spec, frames)

    def ros_names(self, route: Route) -> list[str]:
        """The ROS topic names `route` publishes (one per sensor for sonar and IR routes)."""
        kind = convert.OUT_KINDS[route.kind]
        if kind.per_sensor:
            ring = self.spec.sonar if kind.per_sensor == "sonar" else self.spec.ir
            return route.ros_names(ring.count)
        return [route.ros]

    def static(self, route: Route, stamp: float) -> Any:
        """The one message of a route without a source (tf_static at `stamp`, robot_description)."""
        if route.kind == "tf_static":
            return convert.static_tf(fixed_joints(self.spec, self.frames), stamp)
        if route.kind == "robot_description":
            return convert.robot_description(self.urdf)
        raise ConfigError(f"route {route.ros}: kind {route.kind!r} has a source, not a static message")

    def converter(self, route: Route) -> Callable[[Any], list[RosOut]]:
        """The (ROS name, ROS message) pairs one omnizen message of `route` becomes."""
        kind = convert.OUT_KINDS[route.kind]
        if not kind.per_sensor:
            build, name = self.builder(route), route.ros
            return lambda msg: [(name, build(msg))]
        names = self.ros_names(route)
        pattern = route.frame or (self.frames.sonar if kind.per_sensor == "sonar" else self.frames.ir)
        frames = [pattern.replace("{i}", str(i + 1)) for i in range(len(names))]
        radiation = convert.Range.ULTRASOUND if kind.per_sensor == "sonar" else convert.Range.INFRARED
        fov = float(route.options.get("field_of_view", 0.0))

        def ranges(msg: Any) -> list[RosOut]:
            return [(names[i], convert.range_to_ros(msg, i, frames[i], radiation, fov))
                    for i in range(min(len(names), len(msg.ranges)))]

        return ranges

    def builder(self, route: Route) -> Callable[[Any], Any]:
        """The ROS message of one omnizen message, for the routes with one ROS topic."""
        f = self.frames
        wheels = self.wheels
        names = [j.name for j in wheels]
        scan_time = self.spec.lidar.period
        builders: dict[str, Callable[[Any], Any]] = {
            "odometry": lambda m: convert.odometry_to_ros(m, f),
            "odom_tf": lambda m: convert.odometry_to_tf(m, f),
            "map_tf": lambda m: convert.map_to_odom_tf(m, f),
            "wheel_tf": lambda m: convert.wheel_tf(m, wheels),
            "joint_states": lambda m: convert.joint_states_to_ros(m, names),
            "scan": lambda m: convert.scan_to_ros(m, f.laser, scan_time),
            "map": lambda m: convert.grid_to_ros(m, f),
            "plan": lambda m: convert.path_to_ros(m, f),
            "pose": lambda m: convert.pose_estimate_to_ros(m, f),
            "clock": convert.clock_to_ros,
            "twist": convert.twist_to_ros,
        }
        if route.kind not in builders:
            raise ConfigError(f"route {route.ros}: kind {route.kind!r} is not a one-message conversion")
        return builders[route.kind]
