"""The fusion node on an in-memory bus: encoders, compass and GPS in (the sensor set the run
names), initial poses, the tracked pose and its status out, its timers driven by clock
messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.stack.core.kinematics import OmniKinematics, integrate_twist
from omnizen.stack.core.robot import load_robot
from omnizen.stack.estimation.fusion_node import FusionNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe

SPEC = load_robot()
KIN = OmniKinematics.from_robot(SPEC)


@pytest.fixture
def node(probe: Probe) -> FusionNode:
    """Fusion in a run with the seed's simulator sensors: compass and GPS fused."""
    n = probe.start(FusionNode, sensors="webots")
    probe.tick(0.0)
    return n


def still(probe: Probe, t: float) -> None:
    """An encoder reading of a robot standing still, at `t`."""
    probe.publish("sensors/encoders", msgs.Encoders(angles=[0, 0, 0], speeds=[0, 0, 0]), stamp=t)


def drive(probe: Probe, twist, t0: float, t1: float, yaw0: float = 0.0, xy0=(0.0, 0.0)) -> None:
    """Publish noise-free encoders at 100 Hz, compass at 20 Hz and GPS at 5 Hz, from the truth
    of a constant twist, with a clock tick before each reading."""
    speeds = KIN.inverse_body(twist)
    start = np.array([*xy0, yaw0])
    for k in range(int(round((t1 - t0) / 0.01)) + 1):
        t = t0 + 0.01 * k
        truth = integrate_twist(start, twist, t - t0)
        probe.tick(t)
        probe.publish("sensors/encoders", msgs.Encoders(angles=speeds * (t - t0), speeds=speeds))
        if k % 5 == 0:
            probe.publish("sensors/compass", msgs.Compass(yaw=float(truth[2]), variance=4e-4))
        if k % 20 == 0:
            fix = msgs.Gps(x=float(truth[0]), y=float(truth[1]), covariance=np.eye(2) * 2.5e-3)
            probe.publish("sensors/gps", fix)


def test_waits_for_a_heading_and_a_fix_then_starts_there(probe: Probe, node: FusionNode) -> None:
    poses = probe.record("state/pose")
    still(probe, 0.0)
    still(probe, 0.01)
    assert not node.initialized and poses == []
    probe.publish("sensors/compass", msgs.Compass(yaw=1.0, variance=4e-4), stamp=0.02)
    probe.publish("sensors/gps", msgs.Gps(x=2.0, y=3.0, covariance=np.eye(2) * 2.5e-3), stamp=0.02)
    still(probe, 0.03)
    assert node.initialized
    assert np.allclose(node.ekf.pose, [2.0, 3.0, 1.0])
    assert node.ekf.covariance[0, 0] == pytest.approx(2.5e-3, rel=1e-3)  # the fix's variance
    assert np.allclose(poses[-1].pose, [2.0, 3.0, 1.0])


def test_on_the_robots_own_sensors_gps_and_compass_are_not_fused(probe: Probe) -> None:
    n = probe.start(FusionNode, name="own", use_sim_time=False)  # the default set: encoders, sonar, IR
    assert not n.use_gps and not n.use_compass
    probe.publish("sensors/gps", msgs.Gps(x=2.0, y=3.0, covariance=np.eye(2)), stamp=0.0)
    probe.publish("sensors/compass", msgs.Compass(yaw=-0.5, variance=4e-4), stamp=0.0)
    for k in range(60):
        still(probe, 0.01 * k)
    assert n.initialized and np.allclose(n.ekf.pose, 0.0)
    assert "gps" not in n.ekf.stats or n.ekf.stats["gps"].accepted == 0


@pytest.mark.parametrize("frame", ["map", "odom"])
def test_an_initial_pose_sets_the_odom_pose_and_odometry_goes_on_from_there(probe: Probe, frame: str) -> None:
    n = probe.start(FusionNode, name="told")
    poses = probe.record("state/pose")
    still(probe, 0.0)
    start = msgs.PoseEstimate(pose=np.array([2.0, 1.0, math.pi / 2]), covariance=np.diag([1e-4, 1e-4, 1e-4]))
    start.header.frame = frame
    probe.publish("initialpose", start, stamp=0.0)
    assert n.initialized and np.allclose(n.ekf.pose, [2.0, 1.0, math.pi / 2])
    assert n.ekf.covariance[0, 0] == pytest.approx(1e-4)
    twist = np.array([0.2, 0.0, 0.0])  # forward, in the body frame: +y in the world at yaw 90°
    speeds = KIN.inverse_body(twist)
    for k in range(1, 101):
        probe.publish("sensors/encoders", msgs.Encoders(angles=speeds * 0.01 * k, speeds=speeds), stamp=0.01 * k)
    assert np.allclose(poses[-1].pose, [2.0, 1.2, math.pi / 2], atol=1e-3)
    bad = msgs.PoseEstimate(pose=np.array([0.0, 0.0, 0.0]), covariance=np.zeros((3, 3)))
    probe.publish("initialpose", bad, stamp=1.0)  # a singular covariance: the default is used
    assert np.all(np.linalg.eigvalsh(n.ekf.covariance) > 0)


def test_without_gps_it_starts_at_the_origin_after_init_wait(probe: Probe) -> None:
    n = probe.start(FusionNode, name="no_gps", use_sim_time=False, sensors="compass")
    probe.publish("sensors/gps", msgs.Gps(x=2.0, y=3.0, covariance=np.eye(2)), stamp=0.0)  # not heard
    still(probe, 0.0)
    probe.publish("sensors/compass", msgs.Compass(yaw=-0.5, variance=4e-4), stamp=0.0)
    still(probe, 0.01)
    assert n.initialized and np.allclose(n.ekf.pose, [0.0, 0.0, -0.5])
    n.close()
    n = probe.start(FusionNode, name="waiting", use_sim_time=False, params={"init_wait": 0.2})
    for k in range(30):  # no compass, no GPS: start anyway once init_wait has passed
        still(probe, 0.01 * k)
    assert n.initialized and np.allclose(n.ekf.pose, 0.0)


def test_publishes_the_tracked_pose_at_50_hz(probe: Probe, node: FusionNode) -> None:
    poses, statuses = probe.record("state/pose"), probe.record("status/fusion")
    twist = np.array([0.2, 0.1, 0.5])
    drive(probe, twist, 0.0, 2.0, yaw0=0.3, xy0=(1.0, 1.0))
    stamps = np.array([m.header.stamp for m in poses])
    assert len(poses) >= 0.95 * 50 * 2.0
    assert np.allclose(np.diff(stamps[1:]), 0.02, atol=1e-6)  # on the 50 Hz grid of sensor time
    last = poses[-1]
    truth = integrate_twist(np.array([1.0, 1.0, 0.3]), twist, last.header.stamp)
    assert np.allclose(last.pose, truth, atol=1e-3)
    assert np.allclose(last.twist, twist, atol=1e-6)
    assert last.header.frame == "odom" and last.child_frame == "base_link"
    assert node.ekf.stats["gps"].accepted >= 9
    probe.tick(3.0)  # the once-a-second status
    assert statuses[-1].header.stamp == 3.0 and statuses[-1].level == "ok"
    counters = statuses[-1].counters
    assert counters["compass_accepted"] >= 39 and counters["gps_rejected"] == 0


def test_topics_in_the_default_namespace() -> None:
    with FusionNode(bus=MemoryBus()) as n:
        assert n.pose_pub.frame == "odom" and n.pose_pub.key == "sbu/state/pose"


def test_a_clock_reset_restarts_the_filter(probe: Probe, node: FusionNode) -> None:
    drive(probe, np.array([0.2, 0.0, 0.0]), 0.0, 1.0)
    assert node.initialized and node.ekf.pose[0] > 0.15
    still(probe, 0.0)
    assert not node.initialized and node.encoder_restarts == 1
    drive(probe, np.array([0.0, 0.0, 0.0]), 0.0, 0.5, yaw0=2.0, xy0=(4.0, 4.0))
    assert node.initialized and np.allclose(node.ekf.pose, [4.0, 4.0, 2.0], atol=1e-6)


@pytest.mark.parametrize("bad", [{"rate": 0.0}, {"gate_probability": 1.5}, {"init_wait": -1.0}])
def test_bad_parameters_are_config_errors(bad) -> None:
    with pytest.raises(ConfigError):
        FusionNode(bus=MemoryBus(), params=bad)


def test_noise_parameters_default_to_the_robot_description() -> None:
    with FusionNode(bus=MemoryBus(), params={"compass_variance": 0.01}) as n:
        assert n.ekf.params.compass_variance == 0.01
        assert n.ekf.params.gps_variance == pytest.approx(SPEC.gps_noise_std**2)
        assert math.isclose(n.ekf.params.slip_variance, 1e-3)


def drive_robot(probe: Probe, twist, t0: float, t1: float, angles0=None) -> np.ndarray:
    """Encoders at 100 Hz of a constant body twist from wheel angles `angles0`; the last angles."""
    speeds = KIN.inverse_body(twist)
    base = np.zeros(3) if angles0 is None else np.asarray(angles0, dtype=float)
    angles = base
    for k in range(int(round((t1 - t0) / 0.01)) + 1):
        t = t0 + 0.01 * k
        probe.tick(t)
        angles = base + speeds * (t - t0)
        probe.publish("sensors/encoders", msgs.Encoders(angles=angles, speeds=speeds))
    return angles


def test_a_restarted_node_resumes_from_its_state_file_with_the_motion_meanwhile(probe: Probe, tmp_path) -> None:
    state = tmp_path / "fusion.state"
    first = probe.start(FusionNode, name="fusion", params={"state_file": str(state)})
    probe.tick(0.0)
    probe.publish("initialpose", msgs.PoseEstimate(pose=np.array([1.0, 2.0, 0.5]), covariance=np.eye(3) * 1e-4))
    twist = np.array([0.2, 0.0, 0.3])
    angles = drive_robot(probe, twist, 0.0, 2.0)
    before = first.ekf.pose
    first.close()  # killed: a new process starts from nothing but the file
    # While it was down the robot drove on for 0.4 s: the wheel angles say so.
    speeds = KIN.inverse_body(twist)
    poses = probe.record("state/pose")
    second = probe.start(FusionNode, name="fusion", params={"state_file": str(state)})
    probe.tick(2.4)
    probe.publish("sensors/encoders", msgs.Encoders(angles=angles + speeds * 0.4, speeds=speeds))
    probe.advance(2.6, 0.01)
    probe.publish("sensors/encoders", msgs.Encoders(angles=angles + speeds * 0.4, speeds=speeds))
    assert second.resumed and second.initialized
    truth = integrate_twist(np.array([1.0, 2.0, 0.5]), twist, 2.4)
    assert np.allclose(before, integrate_twist(np.array([1.0, 2.0, 0.5]), twist, 2.0), atol=1e-6)
    assert poses and np.allclose(poses[-1].pose, truth, atol=1e-6)  # not the origin, not the pose at the kill


def test_a_checkpoint_from_later_sim_time_is_another_runs_and_ignored(probe: Probe, tmp_path) -> None:
    from omnizen.stack.estimation.checkpoint import PoseCheckpoint

    state = tmp_path / "fusion.state"
    PoseCheckpoint(50.0, np.array([3.0, 3.0, 1.0]), np.eye(3) * 1e-4, np.zeros(3)).save(state)
    node = probe.start(FusionNode, params={"state_file": str(state)})
    probe.tick(0.0)
    still(probe, 0.0)
    assert not node.resumed and not node.initialized


def test_an_initial_pose_after_the_restart_wins_over_the_checkpoint(probe: Probe, tmp_path) -> None:
    from omnizen.stack.estimation.checkpoint import PoseCheckpoint

    state = tmp_path / "fusion.state"
    PoseCheckpoint(1.0, np.array([3.0, 3.0, 1.0]), np.eye(3) * 1e-4, np.zeros(3)).save(state)
    node = probe.start(FusionNode, params={"state_file": str(state)})
    probe.tick(2.0)
    probe.publish("initialpose", msgs.PoseEstimate(pose=np.array([0.5, 0.5, 0.0]), covariance=np.eye(3) * 1e-4))
    still(probe, 2.0)
    assert not node.resumed and np.allclose(node.ekf.pose, [0.5, 0.5, 0.0])
