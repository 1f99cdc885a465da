"""The kinematics node on an in-memory bus: twists and encoders in, wheel speeds and odometry
out, its timers driven by clock messages."""

from __future__ import annotations

import numpy as np
import pytest

from omnizen.stack.core.kinematics import OmniKinematics, integrate_twist
from omnizen.stack.core.robot import load_robot
from omnizen.stack.motion.kinematics_node import KinematicsNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe

KIN = OmniKinematics.from_robot(load_robot())
WALL_STAMP = 1.7e9  # a teleop on wall time: a stamp on another clock than the simulator's


@pytest.fixture
def node(probe: Probe) -> KinematicsNode:
    n = probe.start(KinematicsNode)
    probe.tick(100.0)
    return n


def test_twist_becomes_saturated_wheel_speeds_at_once(probe: Probe, node: KinematicsNode) -> None:
    wheels = probe.record("cmd/wheels")
    probe.publish("cmd/twist", msgs.Twist(vx=0.2, vy=0.1, wz=0.3))
    assert len(wheels) == 1  # forwarded without waiting for the next tick
    assert np.allclose(wheels[-1].speeds, KIN.inverse_body([0.2, 0.1, 0.3]))
    probe.publish("cmd/twist", msgs.Twist(vx=5.0))  # far beyond the wheels' limit
    out = wheels[-1].speeds
    assert np.max(np.abs(out)) == pytest.approx(node.wheel_limit)
    assert np.allclose(KIN.forward_body(out)[1:], 0.0, atol=1e-12)  # still straight ahead
    assert node.saturated == 1


def test_wheel_commands_keep_the_data_time_of_their_twist(probe: Probe, node: KinematicsNode) -> None:
    # The simulator measures the control chain's lag from this stamp (sim/sim_node.py).
    wheels = probe.record("cmd/wheels")
    probe.publish("cmd/twist", msgs.Twist(vx=0.3), stamp=99.93)
    probe.advance(100.1, 0.001)
    assert len(wheels) > 1 and {m.header.stamp for m in wheels} == {99.93}
    # A stamp on another clock (here: wall time) is not trusted: now is used instead.
    probe.publish("cmd/twist", msgs.Twist(vx=0.3), stamp=WALL_STAMP)
    assert wheels[-1].header.stamp == pytest.approx(node.now())


def test_setpoints_go_out_at_a_steady_rate_and_stop_on_the_deadman(probe: Probe, node: KinematicsNode) -> None:
    wheels = probe.record("cmd/wheels")
    probe.publish("cmd/twist", msgs.Twist(vx=0.3), stamp=WALL_STAMP)  # sent out stamped now
    probe.advance(101.4, 0.001)
    stamps = np.array([m.header.stamp for m in wheels])
    assert len(wheels) == pytest.approx(70, abs=2)  # 50 Hz over 1.4 s
    assert np.allclose(np.diff(stamps), 0.02, atol=1.5e-3)
    moving = [m.header.stamp for m in wheels if np.any(m.speeds != 0)]
    # The command arrived at t = 100 and goes stale after 0.5 s of silence.
    assert max(moving) <= 100.5 + 1e-9
    assert max(moving) >= 100.48
    assert all(np.allclose(m.speeds, 0) for m in wheels if m.header.stamp > 100.5)

    probe.publish("cmd/twist", msgs.Twist(vy=-0.2), stamp=WALL_STAMP)  # commands resume
    probe.advance(101.5, 0.001)
    assert np.allclose(wheels[-1].speeds, KIN.inverse_body([0.0, -0.2, 0.0]))


def test_no_command_yet_or_clock_reset_means_zeros(probe: Probe, node: KinematicsNode) -> None:
    assert np.array_equal(node.setpoint(node.now()), np.zeros(3))
    probe.publish("cmd/twist", msgs.Twist(vx=0.3))
    assert np.any(node.setpoint(100.0) != 0)
    assert np.array_equal(node.setpoint(3.0), np.zeros(3))  # the simulator restarted


def test_shutdown_sends_a_final_stop(probe: Probe, node: KinematicsNode) -> None:
    wheels = probe.record("cmd/wheels")
    probe.publish("cmd/twist", msgs.Twist(vx=0.3))
    assert np.any(wheels[-1].speeds != 0)
    node.close()
    assert np.array_equal(wheels[-1].speeds, np.zeros(3))


def test_encoders_become_wheel_odometry(probe: Probe, node: KinematicsNode) -> None:
    odometry = probe.record("odom/wheel")
    twist = np.array([0.3, -0.1, 0.6])
    speeds = KIN.inverse_body(twist)
    for k in range(101):
        t = 10.0 + 0.01 * k
        probe.publish("sensors/encoders", msgs.Encoders(angles=speeds * (t - 10.0) + 1.0, speeds=speeds), stamp=t)
    assert len(odometry) == 100  # the first reading is the baseline
    odom = odometry[-1]
    assert odom.header.stamp == pytest.approx(11.0)
    assert odom.header.frame == "odom" and odom.child_frame == "base_link"
    assert np.allclose(odom.pose, integrate_twist(np.zeros(3), twist, 1.0), atol=1e-9)
    assert np.allclose(odom.twist, twist, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(odom.pose_covariance) > 0)


def test_malformed_twists_are_counted_and_dropped(probe: Probe, node: KinematicsNode) -> None:
    wheels = probe.record("cmd/wheels")
    probe.network.put(probe.key("cmd/twist"), b"garbage", None)
    probe.network.put(probe.key("cmd/twist"), msgs.encode(msgs.Encoders()), None)  # another type
    assert node.stats.decode_errors == {"cmd/twist": 2} and wheels == []
    probe.publish("cmd/twist", msgs.Twist(vx=0.3))  # and the node goes on
    assert len(wheels) == 1 and np.any(wheels[0].speeds != 0)


def test_topics_in_the_default_namespace() -> None:
    with KinematicsNode(bus=MemoryBus()) as n:
        assert n.odom.key == "sbu/odom/wheel" and n.wheels.key == "sbu/cmd/wheels"


def test_bad_parameters_are_config_errors() -> None:
    with pytest.raises(ConfigError):
        KinematicsNode(bus=MemoryBus(), params={"rate": 0.0})
