"""Fusion node logic on an isolated transport: callbacks and timers driven by hand."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from omnizen.stack.core.kinematics import OmniKinematics, integrate_twist
from omnizen.stack.core.robot import load_robot
from omnizen.stack.estimation.fusion_node import FusionNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import isolated_transport

SPEC = load_robot()
KIN = OmniKinematics.from_robot(SPEC)


class Recorder:
    """Stands in for a TypedPublisher: keeps (stamp, message) pairs."""

    def __init__(self, node: FusionNode) -> None:
        self.node = node
        self.sent: list[tuple[float, Any]] = []

    def publish(self, msg: Any, stamp: float | None = None) -> None:
        self.sent.append((self.node.now() if stamp is None else stamp, msg))


@pytest.fixture
def node() -> Iterator[FusionNode]:
    n = FusionNode(transport=isolated_transport(), use_sim_time=True)
    n.pose_pub = Recorder(n)  # type: ignore[assignment]
    n.status_pub = Recorder(n)  # type: ignore[assignment]
    n.clock.set_sim_time(0.0)
    try:
        yield n
    finally:
        n.close()


def stamped(msg: Any, t: float) -> Any:
    msg.header.stamp = t
    return msg


def drive(node: FusionNode, twist, t0: float, t1: float, yaw0: float = 0.0, xy0=(0.0, 0.0)) -> None:
    """Feed noise-free encoders at 100 Hz, compass at 20 Hz and GPS at 5 Hz, from the truth of
    a constant twist, advancing the node clock so its timers fire."""
    speeds = KIN.inverse_body(twist)
    start = np.array([*xy0, yaw0])
    for k in range(int(round((t1 - t0) / 0.01)) + 1):
        t = t0 + 0.01 * k
        truth = integrate_twist(start, twist, t - t0)
        node.drive_clock(t)
        node.on_encoders(stamped(msgs.Encoders(angles=speeds * (t - t0), speeds=speeds), t))
        if k % 5 == 0:
            node.on_compass(stamped(msgs.Compass(yaw=float(truth[2]), variance=4e-4), t))
        if k % 20 == 0:
            fix = msgs.Gps(x=float(truth[0]), y=float(truth[1]), covariance=np.eye(2) * 2.5e-3)
            node.on_gps(stamped(fix, t))
        node.spin_once(0)


def test_waits_for_a_heading_and_a_fix_then_starts_there(node: FusionNode) -> None:
    node.on_encoders(stamped(msgs.Encoders(angles=[0, 0, 0], speeds=[0, 0, 0]), 0.0))
    node.on_encoders(stamped(msgs.Encoders(angles=[0, 0, 0], speeds=[0, 0, 0]), 0.01))
    assert not node.initialized and node.pose_pub.sent == []  # type: ignore[attr-defined]
    node.on_compass(stamped(msgs.Compass(yaw=1.0, variance=4e-4), 0.02))
    node.on_gps(stamped(msgs.Gps(x=2.0, y=3.0, covariance=np.eye(2) * 2.5e-3), 0.02))
    node.on_encoders(stamped(msgs.Encoders(angles=[0, 0, 0], speeds=[0, 0, 0]), 0.03))
    assert node.initialized
    assert np.allclose(node.ekf.pose, [2.0, 3.0, 1.0])
    assert node.ekf.covariance[0, 0] == pytest.approx(2.5e-3, rel=1e-3)  # the fix's variance


def test_without_gps_it_starts_at_the_origin_after_init_wait() -> None:
    with FusionNode(transport=isolated_transport(), params={"use_gps": False}) as n:
        n.on_encoders(stamped(msgs.Encoders(angles=[0, 0, 0], speeds=[0, 0, 0]), 0.0))
        n.on_compass(stamped(msgs.Compass(yaw=-0.5, variance=4e-4), 0.0))
        n.on_encoders(stamped(msgs.Encoders(angles=[0, 0, 0], speeds=[0, 0, 0]), 0.01))
        assert n.initialized and np.allclose(n.ekf.pose, [0.0, 0.0, -0.5])
    with FusionNode(transport=isolated_transport(), params={"init_wait": 0.2}) as n:
        for k in range(30):  # no compass, no GPS: start anyway once init_wait has passed
            n.on_encoders(stamped(msgs.Encoders(angles=[0, 0, 0], speeds=[0, 0, 0]), 0.01 * k))
        assert n.initialized and np.allclose(n.ekf.pose, 0.0)


def test_publishes_the_tracked_pose_at_50_hz(node: FusionNode) -> None:
    twist = np.array([0.2, 0.1, 0.5])
    drive(node, twist, 0.0, 2.0, yaw0=0.3, xy0=(1.0, 1.0))
    sent = node.pose_pub.sent  # type: ignore[attr-defined]
    stamps = np.array([s for s, _ in sent])
    assert len(sent) >= 0.95 * 50 * 2.0
    assert np.allclose(np.diff(stamps[1:]), 0.02, atol=1e-6)  # on the 50 Hz grid of sensor time
    stamp, last = sent[-1]
    truth = integrate_twist(np.array([1.0, 1.0, 0.3]), twist, stamp)
    assert np.allclose(last.pose, truth, atol=1e-3)
    assert np.allclose(last.twist, twist, atol=1e-6)
    assert last.child_frame == "base_link"
    last.validate()
    assert node.pose_pub.node is node and node.ekf.stats["gps"].accepted >= 9  # type: ignore[attr-defined]
    node.on_status()
    counters = node.status_pub.sent[-1][1].counters  # type: ignore[attr-defined]
    assert counters["compass_accepted"] >= 39 and counters["gps_rejected"] == 0


def test_frame_and_keys() -> None:
    with FusionNode(transport=isolated_transport()) as n:
        assert n.pose_pub.frame == "odom" and n.pose_pub.key == "sbu/state/pose"


def test_a_clock_reset_restarts_the_filter(node: FusionNode) -> None:
    drive(node, np.array([0.2, 0.0, 0.0]), 0.0, 1.0)
    assert node.initialized and node.ekf.pose[0] > 0.15
    node.on_encoders(stamped(msgs.Encoders(angles=[0, 0, 0], speeds=[0, 0, 0]), 0.0))
    assert not node.initialized and node.encoder_restarts == 1
    drive(node, np.array([0.0, 0.0, 0.0]), 0.0, 0.5, yaw0=2.0, xy0=(4.0, 4.0))
    assert node.initialized and np.allclose(node.ekf.pose, [4.0, 4.0, 2.0], atol=1e-6)


@pytest.mark.parametrize("bad", [{"rate": 0.0}, {"gate_probability": 1.5}, {"init_wait": -1.0}])
def test_bad_parameters_are_config_errors(bad) -> None:
    with pytest.raises(ConfigError):
        FusionNode(transport=isolated_transport(), params=bad)


def test_noise_parameters_default_to_the_robot_description() -> None:
    with FusionNode(transport=isolated_transport(), params={"compass_variance": 0.01}) as n:
        assert n.ekf.params.compass_variance == 0.01
        assert n.ekf.params.gps_variance == pytest.approx(SPEC.gps_noise_std**2)
        assert math.isclose(n.ekf.params.slip_variance, 1e-3)
