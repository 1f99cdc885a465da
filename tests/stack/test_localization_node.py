"""Localization node logic on an isolated transport, fed a synthetic drive by hand."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from omnizen.stack.core.geometry import compose
from omnizen.stack.core.mapio import save_map
from omnizen.stack.estimation.localization_node import LocalizationNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import isolated_transport
from tests.stack.mcl_world import SPEC, drive, lidar_reading, ring_reading, room

GRID = room()


class Recorder:
    def __init__(self, node: LocalizationNode) -> None:
        self.node = node
        self.sent: list[tuple[float, Any]] = []

    def publish(self, msg: Any, stamp: float | None = None) -> None:
        self.sent.append((self.node.now() if stamp is None else stamp, msg))


def stamped(msg: Any, t: float) -> Any:
    msg.header.stamp = t
    return msg


def feed(node: LocalizationNode, duration: float, lidar: bool, seed: int = 0) -> tuple[Any, list]:
    """Odometry at 50 Hz, sonar/IR at 25 Hz, scans at 10 Hz, the clock advancing with them."""
    run = drive(duration, dt=0.02, seed=seed)
    rng = np.random.default_rng(seed)
    errors = []
    for k, t in enumerate(run.t):
        node.drive_clock(t)
        node.on_odom(stamped(msgs.Odometry(pose=run.odom[k]), t))
        for name, ring in (("sonar", SPEC.sonar), ("ir", SPEC.ir)) if k % 2 == 0 else ():
            r, v = ring_reading(GRID, run.truth[k], ring, rng)
            node.on_ring(
                name,
                stamped(
                    msgs.Ranges(
                        ranges=r,
                        valid=v,
                        yaw=ring.yaw,
                        min_range=ring.min_range,
                        max_range=ring.max_range,
                        cone=ring.cone,
                    ),
                    t,
                ),
            )
        if lidar and k % 5 == 0:
            scan = msgs.LaserScan(
                angle_min=0.0,
                angle_increment=2 * math.pi / 60,
                range_min=SPEC.lidar.min_range,
                range_max=SPEC.lidar.max_range,
                ranges=lidar_reading(GRID, run.truth[k], 60, rng),
            )
            node.on_scan(stamped(scan, t))
        node.spin_once(0)
        msg = node.estimate_message()
        if msg is not None:
            errors.append(np.hypot(*(msg.pose[:2] - run.truth[k, :2])))
    return run, errors


@pytest.mark.parametrize("lidar", [False, True])
def test_tracks_the_robot_and_publishes_pose_and_correction(lidar: bool) -> None:
    params = {
        "init": "pose",
        "initial_pose": [1.2, 1.0, 0.3],
        "seed": 3,
        "use_lidar": lidar,
        "adaptive": False,
    }
    with LocalizationNode(transport=isolated_transport(), use_sim_time=True, params=params) as n:
        n.pose_pub = Recorder(n)  # type: ignore[assignment]
        n.on_map(GRID.to_msg())
        run, errors = feed(n, 12.0, lidar)
        assert n.mcl is not None and n.mcl.updates > 50
        assert max(errors[-100:]) < 0.1
        sent = n.pose_pub.sent  # type: ignore[attr-defined]
        assert len(sent) >= 0.9 * 20 * 12.0  # 20 Hz
        stamp, last = sent[-1]
        last.validate()
        # the correction maps the odometry pose of that instant onto the published pose
        k = int(round(stamp / 0.02))
        assert np.allclose(compose(last.map_to_odom, run.odom[k]), last.pose, atol=1e-9)
        assert n.timed is not None and n.timed.stale == 0


def test_loads_a_map_file_and_reports_status(tmp_path) -> None:
    yaml_path, _ = save_map(GRID, tmp_path / "room.yaml")
    params = {"map_file": str(yaml_path), "global_particles": 3000, "seed": 1}
    with LocalizationNode(transport=isolated_transport(), use_sim_time=True, params=params) as n:
        n.status_pub = Recorder(n)  # type: ignore[assignment]
        assert n.mcl is not None and len(n.mcl.particles) == 3000
        assert n.estimate_message() is None  # nothing before the first update
        n.on_status()
        status = n.status_pub.sent[-1][1]  # type: ignore[attr-defined]
        assert status.level == "warn" and status.counters["particles"] == 3000


@pytest.mark.parametrize(
    "bad", [{"odom_topic": "odom"}, {"init": "maybe"}, {"rate": 0.0}, {"initial_pose": [1.0]}]
)
def test_bad_parameters_are_config_errors(bad) -> None:
    with pytest.raises(ConfigError):
        LocalizationNode(transport=isolated_transport(), params=bad)


def test_an_initial_pose_message_restarts_the_filter_there() -> None:
    params = {"seed": 2, "adaptive": False}
    with LocalizationNode(transport=isolated_transport(), use_sim_time=True, params=params) as n:
        n.on_initialpose(msgs.PoseEstimate(pose=[1.0, 1.0, 0.0]))  # before the map: ignored
        n.on_map(GRID.to_msg())
        assert n.mcl is not None and len(n.mcl.particles) == n.mcl.params.global_particles
        cov = np.diag([0.01, 0.01, 0.001])
        n.on_initialpose(msgs.PoseEstimate(pose=[3.0, 2.0, 1.0], covariance=cov))
        p = n.mcl.particles
        assert len(p) == n.mcl.params.particles
        assert np.allclose(p.mean(axis=0), [3.0, 2.0, 1.0], atol=0.02)
        assert np.allclose(np.cov(p.T), cov, atol=3e-3)
        n.on_initialpose(msgs.PoseEstimate(pose=[3.0, 2.0, 1.0]))  # zero covariance: the default
        assert np.allclose(n.mcl.particles[:, 0].std(), 0.1, rtol=0.2)
