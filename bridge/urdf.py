"""A URDF of the robot, generated from `RobotSpec` (never retyped), for /robot_description.

Links: base_link (the chassis cylinder; base_link sits on the floor at the chassis centre),
three wheels on continuous joints, and one frame per sensor (sonar_1..3, ir_1..6, laser,
camera_link when [camera] has an xyz). The joint list is also the source of /tf_static
(the fixed joints) and of the wheel transforms the bridge publishes on /tf, so URDF and TF
always agree.

Wheel joint i sits at the wheel centre with yaw alpha_i, so its x axis points radially
outward; the joint axis is +x. A positive wheel speed then rolls the wheel's contact point
along (sin alpha_i, -cos alpha_i), which is the reference kinematic model's convention
(row i of J1), so /joint_states angles turn the drawn wheels the right way.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from omnizen.bridge.frames import Frames
from omnizen.stack.core.robot import RobotSpec


@dataclass(frozen=True)
class Joint:
    """A joint placing `child` in `parent`: translation (m) and yaw (rad); revolute ones turn about x."""

    name: str
    kind: str  # "fixed" | "continuous"
    parent: str
    child: str
    xyz: tuple[float, float, float]
    yaw: float = 0.0


@dataclass(frozen=True)
class Visual:
    """A link's drawing: a cylinder (radius, length) or box (x, y, z), offset and pitched."""

    link: str
    shape: str
    size: tuple[float, ...]
    material: str
    z: float = 0.0
    pitch: float = 0.0
    mass: float = 0.0


SENSOR_BOX = (0.02, 0.04, 0.02)  # m, a drawing of a sonar / IR head


def _frames(frames: Frames | None) -> Frames:
    return frames or Frames()


def robot_joints(spec: RobotSpec, frames: Frames | None = None) -> list[Joint]:
    """Every joint of the robot, wheels first, then sensors in index order."""
    f = _frames(frames)
    joints = [
        Joint(f.wheel_joint.format(i=i + 1), "continuous", f.base, f.wheel_link.format(i=i + 1),
              (spec.base_radius * math.cos(a), spec.base_radius * math.sin(a), spec.wheel_radius), a)
        for i, a in enumerate(spec.wheel_angles)
    ]
    for ring, pattern in ((spec.sonar, f.sonar), (spec.ir, f.ir)):
        for i, yaw in enumerate(ring.yaw):
            x, y = ring.mount_xy(i)
            name = pattern.format(i=i + 1)
            joints.append(Joint(f"{name}_joint", "fixed", f.base, name, (x, y, ring.height), yaw))
    joints.append(Joint(f"{f.laser}_joint", "fixed", f.base, f.laser, (0.0, 0.0, spec.lidar.height)))
    camera = spec.raw.get("camera", {}).get("xyz")
    if isinstance(camera, list) and len(camera) == 3:
        cx, cy, cz = (float(v) for v in camera)
        joints.append(Joint(f"{f.camera}_joint", "fixed", f.base, f.camera, (cx, cy, cz)))
    return joints


def fixed_joints(spec: RobotSpec, frames: Frames | None = None) -> list[Joint]:
    return [j for j in robot_joints(spec, frames) if j.kind == "fixed"]


def wheel_joints(spec: RobotSpec, frames: Frames | None = None) -> list[Joint]:
    return [j for j in robot_joints(spec, frames) if j.kind == "continuous"]


def _visuals(spec: RobotSpec, joints: list[Joint], f: Frames) -> list[Visual]:
    clearance = float(spec.raw.get("chassis", {}).get("ground_clearance", 0.0))
    out = [Visual(f.base, "cylinder", (spec.chassis_radius, spec.chassis_height), "chassis",
                  z=clearance + spec.chassis_height / 2.0, mass=spec.chassis_mass)]
    for j in joints:
        if j.kind == "continuous":
            out.append(Visual(j.child, "cylinder", (spec.wheel_radius, spec.wheel_width), "wheel",
                              pitch=math.pi / 2.0, mass=spec.wheel_mass))
        elif j.child == f.laser:
            out.append(Visual(j.child, "cylinder", (0.03, 0.04), "sensor"))
        else:
            out.append(Visual(j.child, "box", SENSOR_BOX, "sensor"))
    return out


def _num(v: float) -> str:
    return f"{v:.6g}" if abs(v) > 1e-12 else "0"


def _inertia(v: Visual) -> dict[str, str]:
    """Solid cylinder, in the link frame: axis along z, or along x when the drawing is pitched."""
    r, h = v.size[0], v.size[1]
    ixx = v.mass * (3 * r * r + h * h) / 12.0
    izz = v.mass * r * r / 2.0
    if v.pitch:  # the wheel's axis is along the link's x
        ixx, izz = izz, ixx
    return {"ixx": _num(ixx), "ixy": "0", "ixz": "0", "iyy": _num(v.mass * (3 * r * r + h * h) / 12.0),
            "iyz": "0", "izz": _num(izz)}


def robot_urdf(spec: RobotSpec, frames: Frames | None = None) -> str:
    """The URDF XML text of the robot."""
    f = _frames(frames)
    joints = robot_joints(spec, f)
    robot = ET.Element("robot", name=spec.name)
    for name, rgba in (("chassis", "0.25 0.45 0.8 1"), ("wheel", "0.15 0.15 0.15 1"),
                       ("sensor", "0.95 0.6 0.1 1")):
        ET.SubElement(ET.SubElement(robot, "material", name=name), "color", rgba=rgba)
    for v in _visuals(spec, joints, f):
        link = ET.SubElement(robot, "link", name=v.link)
        origin = {"xyz": f"0 0 {_num(v.z)}", "rpy": f"0 {_num(v.pitch)} 0"}
        geometry = (
            {"tag": "cylinder", "radius": _num(v.size[0]), "length": _num(v.size[1])}
            if v.shape == "cylinder" else {"tag": "box", "size": " ".join(_num(s) for s in v.size)}
        )
        tag = geometry.pop("tag")
        for part in ("visual", "collision") if v.mass else ("visual",):
            el = ET.SubElement(link, part)
            ET.SubElement(el, "origin", origin)
            ET.SubElement(ET.SubElement(el, "geometry"), tag, geometry)
            if part == "visual":
                ET.SubElement(el, "material", name=v.material)
        if v.mass:
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "origin", {"xyz": origin["xyz"], "rpy": "0 0 0"})
            ET.SubElement(inertial, "mass", value=_num(v.mass))
            ET.SubElement(inertial, "inertia", _inertia(v))
    for j in joints:
        el = ET.SubElement(robot, "joint", name=j.name, type=j.kind)
        ET.SubElement(el, "parent", link=j.parent)
        ET.SubElement(el, "child", link=j.child)
        ET.SubElement(el, "origin", xyz=" ".join(_num(c) for c in j.xyz), rpy=f"0 0 {_num(j.yaw)}")
        if j.kind == "continuous":
            ET.SubElement(el, "axis", xyz="1 0 0")
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
