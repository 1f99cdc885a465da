"""The localization node on an in-memory bus, fed a synthetic drive: odometry, rings and scans
in, the pose in the map frame and status out, its timers driven by clock messages."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from omnizen.planners.synthetic import walled_box
from omnizen.stack.core.geometry import compose
from omnizen.stack.core.mapio import save_map
from omnizen.stack.estimation.localization_node import LocalizationNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe
from tests.stack.mcl_world import SPEC, drive, lidar_reading, ring_reading, room

GRID = room()
DT = 0.02


def feed(probe: Probe, duration: float, lidar: bool, seed: int = 0) -> Any:
    """Odometry at 50 Hz, sonar/IR at 25 Hz, scans at 10 Hz, a clock tick before each set."""
    run = drive(duration, dt=DT, seed=seed)
    rng = np.random.default_rng(seed)
    for k, t in enumerate(run.t):
        probe.tick(t)
        probe.publish("odom/wheel", msgs.Odometry(pose=run.odom[k]))
        for name, ring in (("sonar", SPEC.sonar), ("ir", SPEC.ir)) if k % 2 == 0 else ():
            r, v = ring_reading(GRID, run.truth[k], ring, rng)
            probe.publish(f"sensors/{name}", msgs.Ranges(
                ranges=r, valid=v, yaw=ring.yaw, min_range=ring.min_range, max_range=ring.max_range,
                cone=ring.cone))
        if lidar and k % 5 == 0:
            probe.publish("sensors/scan", msgs.LaserScan(
                angle_min=0.0, angle_increment=2 * math.pi / 60, range_min=SPEC.lidar.min_range,
                range_max=SPEC.lidar.max_range, ranges=lidar_reading(GRID, run.truth[k], 60, rng)))
    return run


@pytest.mark.parametrize("lidar", [False, True])
def test_tracks_the_robot_and_publishes_pose_and_correction(probe: Probe, lidar: bool) -> None:
    params = {
        "init": "pose",
        "initial_pose": [1.2, 1.0, 0.3],
        "seed": 3,
        "use_lidar": lidar,
        "adaptive": False,
    }
    n = probe.start(LocalizationNode, params=params, sensors="robot+lidar" if lidar else "robot")
    poses = probe.record("state/pose_map")
    probe.publish("map", GRID.to_msg())
    run = feed(probe, 12.0, lidar)
    assert n.mcl is not None and n.mcl.updates > 50
    assert len(poses) >= 0.9 * 20 * 12.0  # 20 Hz
    ks = [int(round(p.header.stamp / DT)) for p in poses]
    errors = [np.hypot(*(p.pose[:2] - run.truth[k, :2])) for p, k in zip(poses, ks, strict=True)]
    assert max(errors[-40:]) < 0.1  # the last 2 s
    last = poses[-1]
    assert last.header.frame == "map"
    # the correction maps the odometry pose of that instant onto the published pose
    assert np.allclose(compose(last.map_to_odom, run.odom[ks[-1]]), last.pose, atol=1e-9)
    assert n.timed is not None and n.timed.stale == 0


def test_loads_a_map_file_and_reports_status(probe: Probe, tmp_path) -> None:
    yaml_path, _ = save_map(GRID, tmp_path / "room.yaml")
    params = {"map_file": str(yaml_path), "global_particles": 3000, "seed": 1}
    n = probe.start(LocalizationNode, params=params)
    statuses, poses = probe.record("status/localization"), probe.record("state/pose_map")
    assert n.mcl is not None and len(n.mcl.particles) == 3000
    probe.tick(0.0)
    probe.advance(1.0, 0.1)  # no odometry: nothing to estimate, a status after a second
    assert poses == [] and n.estimate_message() is None
    status = statuses[-1]
    assert status.level == "warn" and status.counters["particles"] == 3000


@pytest.mark.parametrize(
    "bad", [{"odom_topic": "odom"}, {"init": "maybe"}, {"rate": 0.0}, {"initial_pose": [1.0]}]
)
def test_bad_parameters_are_config_errors(bad) -> None:
    with pytest.raises(ConfigError):
        LocalizationNode(bus=MemoryBus(), params=bad)


def test_an_initial_pose_message_restarts_the_filter_there(probe: Probe) -> None:
    n = probe.start(LocalizationNode, params={"seed": 2, "adaptive": False})
    initial = "initialpose"
    probe.publish(initial, msgs.PoseEstimate(pose=[1.0, 1.0, 0.0]))  # before the map: ignored
    probe.publish("map", GRID.to_msg())
    assert n.mcl is not None and len(n.mcl.particles) == n.mcl.params.global_particles
    cov = np.diag([0.01, 0.01, 0.001])
    probe.publish(initial, msgs.PoseEstimate(pose=[3.0, 2.0, 1.0], covariance=cov))
    p = n.mcl.particles
    assert len(p) == n.mcl.params.particles
    assert np.allclose(p.mean(axis=0), [3.0, 2.0, 1.0], atol=0.02)
    assert np.allclose(np.cov(p.T), cov, atol=3e-3)
    probe.publish(initial, msgs.PoseEstimate(pose=[3.0, 2.0, 1.0]))  # zero covariance: the default
    assert np.allclose(n.mcl.particles[:, 0].std(), 0.1, rtol=0.2)


def test_a_change_of_convergence_is_reported_at_once(probe: Probe) -> None:
    n = probe.start(LocalizationNode, params={"init": "pose", "initial_pose": [1.2, 1.0, 0.3],
                                              "initial_std": [0.02, 0.02, 0.02], "seed": 5})
    statuses = probe.record("status/localization")
    probe.publish("map", GRID.to_msg())
    feed(probe, 0.5, lidar=False)  # before the 1 Hz report is due
    assert n.mcl is not None and n.mcl.estimate().converged
    first = statuses[0]
    assert first.header.stamp < 0.5 and first.counters["converged"] == 1.0 and first.level == "ok"
    assert first.counters["symmetry"] == 1.0 and first.counters["ambiguous"] == 0.0
    assert len(statuses) == 1  # once, not at every update


def test_a_symmetric_map_is_reported_ambiguous(probe: Probe) -> None:
    probe.start(LocalizationNode, params={"global_particles": 2000, "seed": 1})
    statuses = probe.record("status/localization")
    probe.publish("map", walled_box(6.0, 6.0, 0.05).to_msg())
    probe.tick(0.0)
    probe.advance(1.0, 0.1)
    status = statuses[-1]
    assert status.counters["symmetry"] == 4.0 and status.counters["ambiguous"] == 1.0
    assert status.level == "warn" and "4 poses" in status.message
