"""robot.toml + World → a MuJoCo model (generated MJCF), and an index of the ids we need.

Collision design (contype/conaffinity bits):
- chassis: 1/1; static obstacles and movers: 0/1, so only the chassis touches them;
- floor: 4/0 and roller geoms 0/4 (roller model); capsule wheels collide with nothing and
  touch the floor through one explicit <pair> each, which carries the anisotropic friction.
Geom groups (what the range sensors see): 0 = obstacles and movers, 1 = floor,
2 = robot collision geoms, 3 = robot decoration. Rays are cast against group 0 only.

Wheel models:
- "capsule" (default): one capsule per wheel, axis along the outward radius (the rollers'
  free direction), friction 0.002 along it and 1 across it; needs an elliptic cone and stiff
  contacts. Only valid against a plane floor.
- "rollers": passive capsule rollers on each wheel rim, isotropic friction; slower, closer to
  the real wheel's roller-to-roller bumps.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from omnizen.sim.world import World
from omnizen.stack.core.robot import RobotSpec
from omnizen.stack.runtime.errors import ConfigError

WHEEL_MODELS = ("capsule", "rollers")
TIMESTEP = 0.002
GROUP_OBSTACLE, GROUP_FLOOR, GROUP_ROBOT, GROUP_DECOR = 0, 1, 2, 3
ROLLERS_PER_WHEEL = 12
# Stiff, barely-penetrating contacts (MUJOCO_NOTES: soft ones sank 0.2 mm, robot 0.4% slow).
SOLREF = "0.004 1"
SOLIMP = "0.95 0.99 0.0005"
DEFAULT_ARMATURE = 1e-3  # kg m²: a PLG32-class rotor (~1.4e-6) × 27²
CAPSULE_HALF_LENGTH = 0.0005  # a longer (6 mm) wheel capsule chattered


@dataclass(frozen=True)
class ModelIndex:
    """Ids and addresses into a compiled model that the simulator and sensors use."""

    model: mujoco.MjModel
    base_body: int
    base_qpos: int  # free joint: qpos[adr:adr+3] position, [adr+3:adr+7] quaternion
    base_qvel: int
    wheel_qpos: npt.NDArray[np.intp]  # (3,)
    wheel_qvel: npt.NDArray[np.intp]
    wheel_actuators: npt.NDArray[np.intp]
    mover_mocap: npt.NDArray[np.intp]  # mocap index per world mover
    robot_bodies: npt.NDArray[np.intp]  # every body of the robot (base, wheels, rollers)
    floor_geom: int
    wheel_model: str


def wheel_armature(robot: RobotSpec) -> float:
    """Reflected rotor inertia at the wheel (kg m²): [motors] armature, default 1e-3.

    A geared motor's rotor inertia times gear_ratio² dominates the wheel's own inertia; it
    also keeps the velocity servo well conditioned (3× faster and more accurate steps).
    """
    value = robot.raw.get("motors", {}).get("armature", DEFAULT_ARMATURE)
    if not isinstance(value, int | float) or isinstance(value, bool) or not value >= 0:
        raise ConfigError(f"{robot.source}: [motors] armature = {value!r}: expected a number >= 0 (kg m²)")
    return float(value)


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.9g}" for v in values)


def _yaw_quat(yaw: float) -> str:
    return _fmt(math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw))


def _sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, {k.rstrip("_"): v for k, v in attrs.items()})


def _add_world(root: ET.Element, body: ET.Element, world: World) -> None:
    xmin, ymin, xmax, ymax = world.bounds()
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    half = 0.5 * max(xmax - xmin, ymax - ymin) + 1.0
    _sub(body, "geom", name="floor", type="plane", pos=_fmt(cx, cy, 0), size=_fmt(half, half, 0.1),
         material="floor", contype="4", conaffinity="0", group=str(GROUP_FLOOR))
    _sub(body, "light", name="sun", pos=_fmt(cx, cy, 6), dir="0 0 -1", directional="true",
         diffuse="0.45 0.45 0.45", specular="0.1 0.1 0.1")
    obstacle = {"contype": "0", "conaffinity": "1", "group": str(GROUP_OBSTACLE)}
    for i, b in enumerate(world.static_boxes()):
        _sub(body, "geom", name=f"box{i}", type="box", material="wall",
             pos=_fmt(b.center[0], b.center[1], 0.5 * b.height),
             size=_fmt(0.5 * b.size[0], 0.5 * b.size[1], 0.5 * b.height), quat=_yaw_quat(b.yaw), **obstacle)
    for i, c in enumerate(world.cylinders):
        _sub(body, "geom", name=f"cyl{i}", type="cylinder", material="wall",
             pos=_fmt(c.center[0], c.center[1], 0.5 * c.height), size=_fmt(c.radius, 0.5 * c.height), **obstacle)
    for i, m in enumerate(world.movers):
        x, y = m.position(0.0)
        mb = _sub(body, "body", name=f"mover{i}", mocap="true", pos=_fmt(x, y, 0.5 * m.height))
        if m.shape == "cylinder":
            _sub(mb, "geom", type="cylinder", size=_fmt(m.radius, 0.5 * m.height), material="mover", **obstacle)
        else:
            _sub(mb, "geom", type="box", size=_fmt(0.5 * m.size[0], 0.5 * m.size[1], 0.5 * m.height),
                 material="mover", **obstacle)
    if world.goal is not None:
        _sub(body, "site", name="goal", pos=_fmt(world.goal[0], world.goal[1], 0.002),
             size="0.12 0.001", type="cylinder", rgba="0.1 0.8 0.2 0.6", group=str(GROUP_DECOR))


def _add_wheel(base: ET.Element, root: ET.Element, robot: RobotSpec, i: int, wheel_model: str) -> None:
    r, base_r, a = robot.wheel_radius, robot.base_radius, robot.wheel_angles[i]
    # Body z along the outward radius: the hinge turns about it, so positive φ̇ drives the
    # contact point along (sin α, −cos α), the reference model's rolling direction.
    wb = _sub(base, "body", name=f"wheel{i + 1}", pos=_fmt(base_r * math.cos(a), base_r * math.sin(a), r),
              zaxis=_fmt(math.cos(a), math.sin(a), 0))
    _sub(wb, "joint", name=f"wheel{i + 1}", type="hinge", axis="0 0 1", armature=_fmt(wheel_armature(robot)))
    _sub(wb, "geom", name=f"wheel{i + 1}_hub", type="cylinder", size=_fmt(0.6 * r, 0.5 * robot.wheel_width),
         material="hub", contype="0", conaffinity="0", group=str(GROUP_DECOR), mass="0")
    if wheel_model == "capsule":
        _sub(wb, "geom", name=f"wheel{i + 1}", type="capsule", size=_fmt(r, CAPSULE_HALF_LENGTH),
             mass=_fmt(robot.wheel_mass), contype="0", conaffinity="0", group=str(GROUP_ROBOT), material="tyre")
        # Friction order on a capsule-plane contact: tangent 1 = capsule axis (roller free
        # direction), tangent 2 = rolling direction, then torsion and rolling.
        _sub(root.find("contact"), "pair", geom1="floor", geom2=f"wheel{i + 1}", condim="3",  # type: ignore[arg-type]
             friction="0.002 1 0.005 0.0001 0.0001", solref=SOLREF, solimp=SOLIMP)
        return
    # Rollers: n capsules on the rim, axes tangent to it, envelope radius = r.
    n = ROLLERS_PER_WHEEL
    rr = 0.45 * r  # roller radius
    # Roller centres at rho from the axle, half-length rho·tan(π/n) so neighbours meet. The
    # envelope then bulges from rho + rr (mid-roller) to √(rho² + half²) + rr (roller ends):
    # rho makes the mean of the two equal r, so the wheel rolls with its nominal radius.
    rho = 2.0 * (r - rr) / (1.0 + 1.0 / math.cos(math.pi / n))
    half_len = rho * math.tan(math.pi / n)
    roller_mass = 0.5 * robot.wheel_mass / n
    _sub(wb, "geom", name=f"wheel{i + 1}_core", type="cylinder", size=_fmt(0.5 * r, 0.5 * robot.wheel_width),
         mass=_fmt(0.5 * robot.wheel_mass), contype="0", conaffinity="0", group=str(GROUP_DECOR))
    for k in range(n):
        psi = 2 * math.pi * (k + 0.5 * (i % 2)) / n
        rb = _sub(wb, "body", name=f"wheel{i + 1}_roller{k}", pos=_fmt(rho * math.cos(psi), rho * math.sin(psi), 0),
                  zaxis=_fmt(-math.sin(psi), math.cos(psi), 0))
        _sub(rb, "joint", type="hinge", axis="0 0 1", damping="1e-5", armature="1e-6")
        _sub(rb, "geom", type="capsule", size=_fmt(rr, half_len), mass=_fmt(roller_mass), contype="0",
             conaffinity="4", condim="3", friction="1 0.005 0.0001", solref=SOLREF, solimp=SOLIMP,
             group=str(GROUP_ROBOT), material="tyre")


def _add_robot(root: ET.Element, body: ET.Element, robot: RobotSpec, start: tuple[float, float, float],
               wheel_model: str) -> None:
    clearance = float(robot.raw.get("chassis", {}).get("ground_clearance", 0.0))
    base = _sub(body, "body", name="base", pos=_fmt(start[0], start[1], 0), quat=_yaw_quat(start[2]))
    _sub(base, "freejoint", name="base")
    _sub(base, "geom", name="chassis", type="cylinder", mass=_fmt(robot.chassis_mass),
         size=_fmt(robot.chassis_radius, 0.5 * robot.chassis_height),
         pos=_fmt(0, 0, clearance + 0.5 * robot.chassis_height),
         contype="1", conaffinity="1", group=str(GROUP_ROBOT), material="chassis")
    # A nose marker so pictures show the heading (+x).
    _sub(base, "geom", name="nose", type="box", size="0.04 0.015 0.004", mass="0",
         pos=_fmt(robot.chassis_radius - 0.05, 0, robot.chassis_height + 0.006),
         contype="0", conaffinity="0", group=str(GROUP_DECOR), rgba="0.9 0.2 0.1 1")
    for i in range(3):
        _add_wheel(base, root, robot, i, wheel_model)
    act = root.find("actuator")
    assert act is not None
    for i in range(3):
        _sub(act, "velocity", name=f"wheel{i + 1}", joint=f"wheel{i + 1}", kv=_fmt(robot.velocity_gain),
             forcelimited="true", forcerange=_fmt(-robot.max_torque, robot.max_torque),
             ctrllimited="true", ctrlrange=_fmt(-robot.max_wheel_speed, robot.max_wheel_speed))


def build_mjcf(robot: RobotSpec, world: World, wheel_model: str = "capsule") -> str:
    """MJCF text of the world with the robot at the world's start pose."""
    if wheel_model not in WHEEL_MODELS:
        raise ConfigError(f"wheel_model = {wheel_model!r}: expected one of {', '.join(WHEEL_MODELS)}")
    root = ET.Element("mujoco", model=f"{robot.name}_{world.name}")
    _sub(root, "compiler", angle="radian", autolimits="true")
    opt = _sub(root, "option", timestep=_fmt(TIMESTEP), integrator="implicitfast", cone="elliptic")
    _sub(opt, "flag", energy="disable")
    vis = _sub(root, "visual")
    _sub(vis, "global", offwidth="1920", offheight="1440")
    _sub(vis, "quality", shadowsize="2048")
    _sub(vis, "headlight", ambient="0.2 0.2 0.2", diffuse="0.3 0.3 0.3", specular="0 0 0")
    asset = _sub(root, "asset")
    _sub(asset, "texture", name="grid", type="2d", builtin="checker", width="512", height="512",
         rgb1="0.82 0.82 0.80", rgb2="0.74 0.74 0.72")
    _sub(asset, "texture", name="sky", type="skybox", builtin="gradient", rgb1="0.6 0.7 0.8",
         rgb2="0.2 0.25 0.3", width="64", height="64")
    _sub(asset, "material", name="floor", texture="grid", texrepeat="1 1", texuniform="true", reflectance="0")
    _sub(asset, "material", name="wall", rgba="0.45 0.5 0.6 1")
    _sub(asset, "material", name="mover", rgba="0.85 0.55 0.15 1")
    _sub(asset, "material", name="chassis", rgba="0.2 0.35 0.75 1")
    _sub(asset, "material", name="tyre", rgba="0.1 0.1 0.1 1")
    _sub(asset, "material", name="hub", rgba="0.7 0.7 0.7 1")
    body = _sub(root, "worldbody")
    _sub(root, "contact")
    _sub(root, "actuator")
    _add_world(root, body, world)
    _add_robot(root, body, robot, world.start, wheel_model)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def build_model(robot: RobotSpec, world: World, wheel_model: str = "capsule") -> ModelIndex:
    """Compile the model and collect the ids the simulator needs."""
    xml = build_mjcf(robot, world, wheel_model)
    try:
        m = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        raise ConfigError(f"{world.source}: MuJoCo rejected the generated model: {exc}") from exc
    obj = mujoco.mjtObj
    base = mujoco.mj_name2id(m, obj.mjOBJ_BODY, "base")
    jnt = [mujoco.mj_name2id(m, obj.mjOBJ_JOINT, f"wheel{i + 1}") for i in range(3)]
    free = mujoco.mj_name2id(m, obj.mjOBJ_JOINT, "base")
    movers = [m.body_mocapid[mujoco.mj_name2id(m, obj.mjOBJ_BODY, f"mover{i}")] for i in range(len(world.movers))]
    robot_bodies = [b for b in range(m.nbody) if b == base or _is_descendant(m, b, base)]
    return ModelIndex(
        model=m,
        base_body=base,
        base_qpos=int(m.jnt_qposadr[free]),
        base_qvel=int(m.jnt_dofadr[free]),
        wheel_qpos=np.array([m.jnt_qposadr[j] for j in jnt], dtype=np.intp),
        wheel_qvel=np.array([m.jnt_dofadr[j] for j in jnt], dtype=np.intp),
        wheel_actuators=np.array(
            [mujoco.mj_name2id(m, obj.mjOBJ_ACTUATOR, f"wheel{i + 1}") for i in range(3)], dtype=np.intp
        ),
        mover_mocap=np.array(movers, dtype=np.intp),
        robot_bodies=np.array(robot_bodies, dtype=np.intp),
        floor_geom=mujoco.mj_name2id(m, obj.mjOBJ_GEOM, "floor"),
        wheel_model=wheel_model,
    )


def _is_descendant(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(m.body_parentid[body])
    return False
