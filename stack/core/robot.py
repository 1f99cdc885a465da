"""The robot description: `configs/robot.toml` loaded into typed, validated dataclasses.

Every consumer (kinematics, simulator model, URDF, firmware constants) reads the geometry from
here, so it is written down exactly once.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

from omnizen.stack.runtime.configfile import read_toml
from omnizen.stack.runtime.errors import ConfigError

DEFAULT_ROBOT = "robot.toml"
# Every sensor a robot description can name, as robot.toml's tables call them.
SENSOR_NAMES = ("encoders", "sonar", "ir", "compass", "gps", "lidar")
# Where a sensor is fitted: on the robot as built, an optional add-on, or only in the simulator.
FITTED = ("robot", "add-on", "simulator")


@dataclass(frozen=True)
class RangeSensorSpec:
    """A ring of range sensors (sonar or IR) mounted on the chassis edge."""

    yaw: tuple[float, ...]  # boresight per sensor, rad, in base_link
    mount_radius: float
    height: float
    min_range: float
    max_range: float
    period: float
    noise_std: float
    noise_rel: float
    dropout_prob: float
    cone: float = 0.0  # full cone angle, rad (0: a single ray)
    fan_rays: int = 1
    resolution: float = 0.0
    # A ray meeting a surface farther than this from its normal hears no echo (rad; None:
    # no such rule, as for IR). See omnizen.stack.core.sonar.
    max_incidence: float | None = None

    @property
    def count(self) -> int:
        return len(self.yaw)

    def ring_problem(self, msg: Any) -> str | None:
        """What makes a `Ranges` message unfit to be this ring's reading (another number of
        beams than the ring has), or None. A node that declares the robot rejects such
        messages on sensors/sonar and sensors/ir (`declare_robot`)."""
        if len(msg.ranges) != self.count:
            return f"{len(msg.ranges)} beams, the ring has {self.count}"
        return None

    def mount_xy(self, i: int) -> tuple[float, float]:
        """Mount position of sensor `i` in base_link (m)."""
        return (self.mount_radius * math.cos(self.yaw[i]), self.mount_radius * math.sin(self.yaw[i]))


@dataclass(frozen=True)
class LidarSpec:
    beams: int
    min_range: float
    max_range: float
    period: float
    height: float
    noise_std: float


@dataclass(frozen=True)
class RobotSpec:
    """Everything about the robot that more than one module needs."""

    name: str
    wheel_radius: float
    base_radius: float
    wheel_angles: tuple[float, float, float]  # rad
    wheel_width: float
    wheel_mass: float
    chassis_radius: float
    chassis_height: float
    chassis_mass: float
    max_wheel_speed: float
    max_torque: float
    velocity_gain: float
    encoder_cpr: int
    gear_ratio: float
    sonar: RangeSensorSpec
    ir: RangeSensorSpec
    encoder_period: float
    compass_period: float
    compass_noise_std: float
    compass_bias: float
    gps_period: float
    gps_noise_std: float
    lidar: LidarSpec
    fitted: dict[str, str] = field(default_factory=dict)  # sensor -> one of FITTED
    sensor_sets: dict[str, tuple[str, ...]] = field(default_factory=dict)
    default_sensors: str = "robot"  # the set a run uses unless told otherwise
    source: str = ""
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def resolve_sensors(self, text: str | None = None) -> tuple[str, ...]:
        """The sensors a run uses, in SENSOR_NAMES order, from a set name, a sensor name, or a
        `+`/`,` sum of them ("robot+lidar", "encoders,sonar"); None or "" means the default set."""
        text = (text or "").strip() or self.default_sensors
        chosen: set[str] = set()
        for part in (p.strip() for p in text.replace(",", "+").split("+")):
            if part in self.sensor_sets:
                chosen.update(self.sensor_sets[part])
            elif part in SENSOR_NAMES:
                chosen.add(part)
            else:
                raise ConfigError(
                    f"sensors {text!r}: unknown set or sensor {part!r}; sets (robot.toml [sensors.sets]): "
                    f"{sorted(self.sensor_sets)}, sensors: {list(SENSOR_NAMES)}"
                )
        return tuple(name for name in SENSOR_NAMES if name in chosen)

    def on_robot(self, sensors: tuple[str, ...]) -> bool:
        """Whether every sensor named is fitted on the robot as built."""
        return all(self.fitted.get(name) == "robot" for name in sensors)

    @property
    def counts_per_wheel_rev(self) -> float:
        """Encoder counts for one full turn of the wheel (after the gearbox)."""
        return self.encoder_cpr * self.gear_ratio

    def geometry_hash(self) -> int:
        """A 32-bit hash of the motion-relevant geometry, shared with the firmware.

        Computed over a canonical text of the values, so the firmware generator and the
        driver agree on it without sharing floating-point formatting quirks.
        """
        text = ";".join(
            f"{v:.6f}"
            for v in (
                self.wheel_radius,
                self.base_radius,
                *self.wheel_angles,
                self.max_wheel_speed,
                float(self.encoder_cpr),
                self.gear_ratio,
            )
        )
        return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def _get(table: dict[str, Any], key: str, source: str, section: str, kind: type | tuple[type, ...]) -> Any:
    if key not in table:
        raise ConfigError(f"{source}: [{section}] is missing key '{key}'")
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        name = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise ConfigError(
            f"{source}: [{section}] {key} = {value!r}: expected {name}, got {type(value).__name__}"
        )
    return value


def _section(doc: dict[str, Any], name: str, source: str) -> dict[str, Any]:
    table = doc.get(name)
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: missing table [{name}]")
    return table


def _floats(table: dict[str, Any], key: str, source: str, section: str) -> tuple[float, ...]:
    values = _get(table, key, source, section, list)
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        raise ConfigError(f"{source}: [{section}] {key} must be a list of numbers, got {values!r}")
    return tuple(float(v) for v in values)


def _positive(value: float, source: str, where: str) -> float:
    if not (value > 0 and math.isfinite(value)):
        raise ConfigError(f"{source}: {where} = {value!r}: expected a positive finite number")
    return value


def _range_sensor(doc: dict[str, Any], name: str, source: str) -> RangeSensorSpec:
    t = _section(doc, name, source)
    yaw = tuple(math.radians(a) for a in _floats(t, "yaw_deg", source, name))
    count = t.get("count", len(yaw))
    if count != len(yaw):
        raise ConfigError(f"{source}: [{name}] count = {count} but yaw_deg has {len(yaw)} entries")
    spec = RangeSensorSpec(
        yaw=yaw,
        mount_radius=_get(t, "mount_radius", source, name, float),
        height=_get(t, "height", source, name, float),
        min_range=_get(t, "min_range", source, name, float),
        max_range=_get(t, "max_range", source, name, float),
        period=_positive(_get(t, "period", source, name, float), source, f"[{name}] period"),
        noise_std=_get(t, "noise_std", source, name, float),
        noise_rel=_get(t, "noise_rel", source, name, float),
        dropout_prob=_get(t, "dropout_prob", source, name, float),
        cone=math.radians(float(t.get("cone_deg", 0.0))),
        fan_rays=int(t.get("fan_rays", 1)),
        resolution=float(t.get("resolution", 0.0)),
        max_incidence=_max_incidence(t, source, name),
    )
    if not 0 <= spec.min_range < spec.max_range:
        raise ConfigError(f"{source}: [{name}] needs 0 <= min_range < max_range")
    return spec


def _sensor_catalogue(doc: dict[str, Any], source: str) -> dict[str, Any]:
    """`fitted`, `sensor_sets` and `default_sensors` from robot.toml, checked."""
    fitted: dict[str, str] = {}
    for name in SENSOR_NAMES:
        where = _section(doc, name, source).get("fitted")
        if where not in FITTED:
            raise ConfigError(f"{source}: [{name}] fitted = {where!r}: expected one of {list(FITTED)}")
        fitted[name] = where
    table = _section(doc, "sensors", source)
    raw_sets = table.get("sets")
    if not isinstance(raw_sets, dict) or not raw_sets:
        raise ConfigError(f"{source}: [sensors.sets] must name at least one set of sensors")
    sets: dict[str, tuple[str, ...]] = {}
    for set_name, members in raw_sets.items():
        if not isinstance(members, list) or not all(m in SENSOR_NAMES for m in members):
            raise ConfigError(f"{source}: [sensors.sets] {set_name} = {members!r}: expected a list drawn from "
                              f"{list(SENSOR_NAMES)}")
        sets[set_name] = tuple(m for m in SENSOR_NAMES if m in members)
    default = table.get("default", "robot")
    if default not in sets:
        raise ConfigError(f"{source}: [sensors] default = {default!r}: not a set in [sensors.sets] {sorted(sets)}")
    return {"fitted": fitted, "sensor_sets": sets, "default_sensors": default}


def _max_incidence(t: dict[str, Any], source: str, name: str) -> float | None:
    if "max_incidence_deg" not in t:
        return None
    deg = _get(t, "max_incidence_deg", source, name, float)
    if not 0 < deg <= 90:
        raise ConfigError(f"{source}: [{name}] max_incidence_deg = {deg}: expected 0 < angle <= 90")
    return math.radians(deg)


def parse_robot(doc: dict[str, Any], source: str = "<robot>") -> RobotSpec:
    """Build a RobotSpec from a parsed robot.toml document, with precise errors."""
    w = _section(doc, "wheels", source)
    angles = tuple(math.radians(a) for a in _floats(w, "angles_deg", source, "wheels"))
    if len(angles) != 3:
        raise ConfigError(f"{source}: [wheels] angles_deg must have 3 entries, got {len(angles)}")
    c = _section(doc, "chassis", source)
    m = _section(doc, "motors", source)
    enc = _section(doc, "encoders", source)
    comp = _section(doc, "compass", source)
    gps = _section(doc, "gps", source)
    lid = _section(doc, "lidar", source)
    spec = RobotSpec(
        name=str(doc.get("robot", {}).get("name", "robot")),
        wheel_radius=_positive(_get(w, "radius", source, "wheels", float), source, "[wheels] radius"),
        base_radius=_positive(
            _get(w, "base_radius", source, "wheels", float), source, "[wheels] base_radius"
        ),
        wheel_angles=(angles[0], angles[1], angles[2]),
        wheel_width=float(w.get("width", 0.025)),
        wheel_mass=float(w.get("mass", 0.1)),
        chassis_radius=_get(c, "radius", source, "chassis", float),
        chassis_height=_get(c, "height", source, "chassis", float),
        chassis_mass=_positive(_get(c, "mass", source, "chassis", float), source, "[chassis] mass"),
        max_wheel_speed=_positive(
            _get(m, "max_wheel_speed", source, "motors", float), source, "[motors] max_wheel_speed"
        ),
        max_torque=_positive(_get(m, "max_torque", source, "motors", float), source, "[motors] max_torque"),
        velocity_gain=_positive(
            _get(m, "velocity_gain", source, "motors", float), source, "[motors] velocity_gain"
        ),
        encoder_cpr=_get(m, "encoder_cpr", source, "motors", int),
        gear_ratio=_positive(_get(m, "gear_ratio", source, "motors", float), source, "[motors] gear_ratio"),
        sonar=_range_sensor(doc, "sonar", source),
        ir=_range_sensor(doc, "ir", source),
        encoder_period=_get(enc, "period", source, "encoders", float),
        compass_period=_get(comp, "period", source, "compass", float),
        compass_noise_std=_get(comp, "noise_std", source, "compass", float),
        compass_bias=float(comp.get("bias", 0.0)),
        gps_period=_get(gps, "period", source, "gps", float),
        gps_noise_std=_get(gps, "noise_std", source, "gps", float),
        lidar=LidarSpec(
            beams=_get(lid, "beams", source, "lidar", int),
            min_range=_get(lid, "min_range", source, "lidar", float),
            max_range=_get(lid, "max_range", source, "lidar", float),
            period=_get(lid, "period", source, "lidar", float),
            height=_get(lid, "height", source, "lidar", float),
            noise_std=_get(lid, "noise_std", source, "lidar", float),
        ),
        **_sensor_catalogue(doc, source),
        source=source,
        raw=doc,
    )
    if spec.chassis_radius < spec.base_radius + spec.wheel_radius:
        raise ConfigError(
            f"{source}: [chassis] radius {spec.chassis_radius} must cover base_radius + wheel radius "
            f"({spec.base_radius + spec.wheel_radius:.3f}): the wheels collide only with the floor"
        )
    return spec


def config_path(name: str) -> Path:
    """Path of a shipped config file (e.g. 'robot.toml', 'worlds/maze.toml')."""
    return Path(str(resources.files("omnizen.configs").joinpath(name)))


def load_robot(path: str | Path | None = None) -> RobotSpec:
    """Load a robot description; None means the shipped `configs/robot.toml`."""
    p = Path(path) if path is not None else config_path(DEFAULT_ROBOT)
    return parse_robot(read_toml(p, "robot description"), str(p))


class DeclaresParams(Protocol):
    """What `declare_robot` needs of a node (omnizen.stack.runtime.node.Node)."""

    def declare_param(self, name: str, default: Any, doc: str = "", kind: type | None = None) -> Any: ...

    def expect(self, topic: str, check: Callable[[Any], str | None]) -> None: ...


ROBOT_PARAM = "robot"
ROBOT_PARAM_DOC = "robot.toml path; empty: the shipped one"


RING_TOPICS = {"sensors/sonar": "sonar", "sensors/ir": "ir"}


def declare_robot(node: DeclaresParams) -> RobotSpec:
    """Declare the node's `robot` parameter (every node that needs the robot has it) and load
    that robot description. The node then rejects sonar and IR messages that are not of its
    robot's rings (`RangeSensorSpec.ring_problem`; omnizen.stack.runtime.validation)."""
    path: str = node.declare_param(ROBOT_PARAM, "", ROBOT_PARAM_DOC)
    spec = load_robot(path or None)
    for topic, ring in RING_TOPICS.items():
        node.expect(topic, getattr(spec, ring).ring_problem)
    return spec


class HasSensorChoice(Protocol):
    """What `node_sensors` needs of a node: the run's sensor choice (Node.sensor_choice)."""

    sensor_choice: str


def node_sensors(node: HasSensorChoice, spec: RobotSpec) -> tuple[str, ...]:
    """The sensors this node's run uses (the group's `sensors`, `--sensors`), resolved against
    the robot description; ConfigError on an unknown name."""
    return spec.resolve_sensors(node.sensor_choice)
