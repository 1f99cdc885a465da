"""The generated URDF: derived from RobotSpec, a valid tree, wheel axes matching the kinematics."""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from omnizen.bridge.frames import Frames
from omnizen.bridge.urdf import fixed_joints, robot_joints, robot_urdf, wheel_joints
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import load_robot


@pytest.fixture(scope="module")
def spec():  # type: ignore[no-untyped-def]
    return load_robot()


def _xyz(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def test_links_joints_and_tree(spec) -> None:  # type: ignore[no-untyped-def]
    root = ET.fromstring(robot_urdf(spec))
    assert root.tag == "robot" and root.get("name") == spec.name
    links = {el.get("name") for el in root.findall("link")}
    expected = {"base_link", "laser", "camera_link"}
    expected |= {f"wheel_{i}_link" for i in (1, 2, 3)}
    expected |= {f"sonar_{i}" for i in (1, 2, 3)} | {f"ir_{i}" for i in range(1, 7)}
    assert links == expected
    parents: dict[str, str] = {}
    for j in root.findall("joint"):
        child, parent = j.find("child").get("link"), j.find("parent").get("link")  # type: ignore[union-attr]
        assert child in links and parent in links
        assert child not in parents, f"{child} has two parents"
        parents[child] = parent
        if j.get("name", "").startswith("wheel_"):
            assert j.get("type") == "continuous"
            assert j.find("axis").get("xyz") == "1 0 0"  # type: ignore[union-attr]
        else:
            assert j.get("type") == "fixed"
    assert links - set(parents) == {"base_link"}  # one root


def test_geometry_comes_from_the_robot_spec(spec) -> None:  # type: ignore[no-untyped-def]
    root = ET.fromstring(robot_urdf(spec))
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}  # type: ignore[union-attr]
    for i, a in enumerate(spec.wheel_angles):
        origin = joints[f"wheel_{i + 1}_link"].find("origin")
        assert origin is not None
        base, r = spec.base_radius, spec.wheel_radius
        np.testing.assert_allclose(_xyz(origin.get("xyz", "")), [base * math.cos(a), base * math.sin(a), r], atol=1e-5)
        assert _xyz(origin.get("rpy", ""))[2] == pytest.approx(a, abs=1e-5)
    for i in range(spec.sonar.count):
        origin = joints[f"sonar_{i + 1}"].find("origin")
        assert origin is not None
        x, y = spec.sonar.mount_xy(i)
        np.testing.assert_allclose(_xyz(origin.get("xyz", "")), [x, y, spec.sonar.height], atol=1e-5)
        assert _xyz(origin.get("rpy", ""))[2] == pytest.approx(spec.sonar.yaw[i], abs=1e-5)
    # change the spec: the URDF follows
    bigger = dataclasses.replace(spec, base_radius=0.3, chassis_radius=0.35)
    wheel = next(j for j in wheel_joints(bigger))
    assert wheel.xyz[0] == pytest.approx(0.3)
    assert 'radius="0.35"' in robot_urdf(bigger)


def test_wheel_axis_convention_matches_reference_kinematics(spec) -> None:  # type: ignore[no-untyped-def]
    """Spinning joint i by +phi about its URDF axis rolls the robot as the J1 model says."""
    kin = OmniKinematics.from_robot(spec)
    twist = np.array([0.3, -0.2, 0.7])  # body vx, vy, wz
    expected = kin.inverse_body(twist)
    for i, j in enumerate(wheel_joints(spec)):
        axis = np.array([math.cos(j.yaw), math.sin(j.yaw), 0.0])  # joint x in base_link
        rolling = np.cross(axis, [0.0, 0.0, 1.0])  # centre velocity per unit wheel speed / r
        centre_velocity = np.array([twist[0] - twist[2] * j.xyz[1], twist[1] + twist[2] * j.xyz[0], 0.0])
        assert centre_velocity @ rolling / spec.wheel_radius == pytest.approx(expected[i])


def test_frames_are_renamable_and_fixed_joints_are_sensors(spec) -> None:  # type: ignore[no-untyped-def]
    frames = Frames(base="base_footprint", sonar="us_{i}", laser="lidar")
    names = {j.child for j in fixed_joints(spec, frames)}
    assert {"us_1", "us_2", "us_3", "lidar"} <= names
    assert all(j.parent == "base_footprint" for j in robot_joints(spec, frames))
    assert 'link name="base_footprint"' in robot_urdf(spec, frames)
