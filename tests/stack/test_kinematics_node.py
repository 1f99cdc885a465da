"""Kinematics node logic on an isolated transport: callbacks and timers driven by hand."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from omnizen.stack.core.kinematics import OmniKinematics, integrate_twist
from omnizen.stack.core.robot import load_robot
from omnizen.stack.motion.kinematics_node import KinematicsNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import isolated_transport

KIN = OmniKinematics.from_robot(load_robot())


class Recorder:
    """Stands in for a TypedPublisher: keeps (stamp, message) pairs."""

    def __init__(self, node: KinematicsNode) -> None:
        self.node = node
        self.sent: list[tuple[float, Any]] = []

    def publish(self, msg: Any, stamp: float | None = None) -> None:
        self.sent.append((self.node.now() if stamp is None else stamp, msg))


@pytest.fixture
def node() -> Iterator[KinematicsNode]:
    n = KinematicsNode(transport=isolated_transport(), use_sim_time=True)
    n.wheels = Recorder(n)  # type: ignore[assignment]
    n.odom = Recorder(n)  # type: ignore[assignment]
    n.clock.set_sim_time(100.0)
    try:
        yield n
    finally:
        n.close()


def run_until(node: KinematicsNode, t_end: float, step: float = 0.001) -> None:
    """Advance sim time in small steps, letting the executor fire due timers."""
    t = node.now()
    while t < t_end - 1e-12:
        t = min(t + step, t_end)
        node.drive_clock(t)
        node.spin_once(0)


def twist(vx: float = 0.0, vy: float = 0.0, wz: float = 0.0, stamp: float = 0.0) -> msgs.Twist:
    m = msgs.Twist(vx=vx, vy=vy, wz=wz)
    m.header.stamp = stamp
    return m


def test_twist_becomes_saturated_wheel_speeds_at_once(node: KinematicsNode) -> None:
    node.on_twist(twist(0.2, 0.1, 0.3))
    sent = node.wheels.sent  # type: ignore[attr-defined]
    assert len(sent) == 1  # forwarded without waiting for the next tick
    assert np.allclose(sent[-1][1].speeds, KIN.inverse_body([0.2, 0.1, 0.3]))
    node.on_twist(twist(5.0))  # far beyond the wheels' limit
    out = sent[-1][1].speeds
    assert np.max(np.abs(out)) == pytest.approx(node.wheel_limit)
    assert np.allclose(KIN.forward_body(out)[1:], 0.0, atol=1e-12)  # still straight ahead
    assert node.saturated == 1


def test_wheel_commands_keep_the_data_time_of_their_twist(node: KinematicsNode) -> None:
    # The simulator measures the control chain's lag from this stamp (sim/sim_node.py).
    node.on_twist(twist(0.3, stamp=99.93))
    run_until(node, 100.1)
    stamps = {s for s, _ in node.wheels.sent}  # type: ignore[attr-defined]
    assert stamps == {99.93}
    # A stamp on another clock (here: wall time) is not trusted: now is used instead.
    node.wheels.sent.clear()  # type: ignore[attr-defined]
    node.on_twist(twist(0.3, stamp=1.7e9))
    assert node.wheels.sent[-1][0] == pytest.approx(node.now())  # type: ignore[attr-defined]


def test_setpoints_go_out_at_a_steady_rate_and_stop_on_the_deadman(node: KinematicsNode) -> None:
    node.on_twist(msgs.Twist(vx=0.3))
    run_until(node, 100.4)
    run_until(node, 101.4)
    sent = node.wheels.sent  # type: ignore[attr-defined]
    stamps = np.array([s for s, _ in sent])
    assert len(sent) == pytest.approx(70, abs=2)  # 50 Hz over 1.4 s
    assert np.allclose(np.diff(stamps), 0.02, atol=1.5e-3)
    moving = [s for s, m in sent if np.any(m.speeds != 0)]
    # The command arrived at t = 100 and goes stale after 0.5 s of silence.
    assert max(moving) <= 100.5 + 1e-9
    assert max(moving) >= 100.48
    assert all(np.allclose(m.speeds, 0) for s, m in sent if s > 100.5)

    node.on_twist(msg=msgs.Twist(vy=-0.2))  # commands resume
    run_until(node, 101.5)
    assert np.allclose(sent[-1][1].speeds, KIN.inverse_body([0.0, -0.2, 0.0]))


def test_no_command_yet_or_clock_reset_means_zeros(node: KinematicsNode) -> None:
    assert np.array_equal(node.setpoint(node.now()), np.zeros(3))
    node.on_twist(msgs.Twist(vx=0.3))
    assert np.any(node.setpoint(100.0) != 0)
    assert np.array_equal(node.setpoint(3.0), np.zeros(3))  # the simulator restarted


def test_shutdown_sends_a_final_stop() -> None:
    n = KinematicsNode(transport=isolated_transport(), use_sim_time=True)
    rec = Recorder(n)
    n.wheels = rec  # type: ignore[assignment]
    n.on_twist(msgs.Twist(vx=0.3))
    n.close()
    assert np.array_equal(rec.sent[-1][1].speeds, np.zeros(3))


def test_encoders_become_wheel_odometry(node: KinematicsNode) -> None:
    twist = np.array([0.3, -0.1, 0.6])
    speeds = KIN.inverse_body(twist)
    for k in range(101):
        t = 10.0 + 0.01 * k
        enc = msgs.Encoders(angles=speeds * (t - 10.0) + 1.0, speeds=speeds)
        enc.header.stamp = t
        node.on_encoders(enc)
    sent = node.odom.sent  # type: ignore[attr-defined]
    assert len(sent) == 100  # the first reading is the baseline
    stamp, odom = sent[-1]
    assert stamp == pytest.approx(11.0)
    assert odom.child_frame == "base_link"
    assert np.allclose(odom.pose, integrate_twist(np.zeros(3), twist, 1.0), atol=1e-9)
    assert np.allclose(odom.twist, twist, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(odom.pose_covariance) > 0)
    odom.validate()  # a publishable message (yaw wrapped, shapes right)


def test_odometry_goes_out_in_frame_odom() -> None:
    with KinematicsNode(transport=isolated_transport()) as n:
        assert n.odom.frame == "odom"
        assert n.odom.key == "sbu/odom/wheel" and n.wheels.key == "sbu/cmd/wheels"


def test_bad_parameters_are_config_errors() -> None:
    with pytest.raises(ConfigError):
        KinematicsNode(transport=isolated_transport(), params={"rate": 0.0})
