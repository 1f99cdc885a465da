"""Hostile payloads into every shipped node and into the driver link (omnizen.stack.evaluation.fuzz).

The full 10⁴ per topic runs in benchmarks/bench_fuzz.py (tens of minutes); here every node
gets FUZZ_COUNT per topic, which covers each payload family many times.
"""

from __future__ import annotations

import math
import re
import time

import msgpack
import numpy as np
import pytest

from omnizen.stack.core.robot import declare_robot, load_robot
from omnizen.stack.evaluation.fuzz import (
    NEEDS_ZENOH,
    HostilePayloads,
    NodeFuzzer,
    fuzz_driver_link,
    shipped_nodes,
)
from omnizen.stack.motion.kinematics_node import KinematicsNode
from omnizen.stack.runtime import msgs, validation
from omnizen.stack.runtime.errors import DecodeError
from omnizen.stack.runtime.group import load_group
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.testing import Probe

FUZZ_COUNT = 150
ROBOT = load_robot()
# The ROS 2 bridge is not fuzzed (NEEDS_ZENOH says why): a known gap, tested as such below.
NODES = [n for n in shipped_nodes() if n.cls not in NEEDS_ZENOH]


def test_the_nodes_under_test_are_every_class_the_groups_launch() -> None:
    from omnizen.stack.evaluation.fuzz import group_files

    classes = {cfg.cls for path in group_files() for cfg in load_group(path).nodes.values() if cfg.cls}
    assert {n.cls for n in shipped_nodes()} == classes
    assert classes - {n.cls for n in NODES} == {"omnizen.bridge.bridge_node:BridgeNode"}  # the one not fuzzed
    assert "omnizen.drivers.driver_node:DriverNode" in classes and len(group_files()) >= 20


@pytest.mark.timeout(300)
@pytest.mark.parametrize("nut", NODES, ids=[f"{n.name}-{i}" for i, n in enumerate(NODES)])
def test_a_shipped_node_survives_hostile_payloads_on_every_input(nut) -> None:  # noqa: ANN001
    result = NodeFuzzer(nut, ROBOT, FUZZ_COUNT, seed=1).run()
    assert result.crashes == []
    assert result.callback_errors == 0
    assert result.wheel_violations == []
    assert result.max_abs_wheels <= ROBOT.max_wheel_speed
    assert result.still_works, (result.outputs_before, result.outputs_after)
    for t in result.topics:
        assert t.payloads == FUZZ_COUNT
        assert t.decode_rejections > FUZZ_COUNT // 2  # most hostile payloads do not decode
        rejected = t.decode_rejections + t.semantic_rejections
        # Each payload is dropped at the subscription or handed to the node (which may still
        # reject it itself: `Node.reject`, counted in both). The clock is not a callback's.
        assert rejected <= FUZZ_COUNT and (t.topic == "clock" or t.accepted + rejected >= FUZZ_COUNT)
    assert sum(t.semantic_rejections for t in result.topics) > 0


def test_the_kinematics_chain_never_sends_nan_or_too_fast_wheels() -> None:
    nut = next(n for n in NODES if n.cls.endswith("KinematicsNode"))
    result = NodeFuzzer(nut, ROBOT, 2000, seed=2).run()
    assert result.wheel_samples > 100  # it kept publishing through the fuzz
    assert result.wheel_violations == [] and result.crashes == [] and result.callback_errors == 0
    assert result.max_abs_wheels == pytest.approx(ROBOT.max_wheel_speed)  # saturated, not beyond


def test_payloads_are_seeded_and_cover_every_family() -> None:
    template = msgs.Twist(vx=0.1)
    gen1, gen2 = HostilePayloads(template, seed=3), HostilePayloads(template, seed=3)
    first = [next(gen1) for _ in range(200)]
    assert first == [next(gen2) for _ in range(200)]
    assert {f for f, _ in first} == set(HostilePayloads.FAMILIES)
    assert [p for _, p in first] != [p for _, p in (next(HostilePayloads(template, seed=4)) for _ in range(200))]


def test_the_input_rule() -> None:
    ok = msgs.Twist(vx=0.3, header=msgs.Header(stamp=12.0))
    assert validation.problem(ok) is None
    assert "vx" in (validation.problem(msgs.Twist(vx=1e13)) or "")
    assert "stamp" in (validation.problem(msgs.Twist(header=msgs.Header(stamp=-0.5))) or "")
    assert "clock" in (validation.problem(msgs.Clock(time=-1.0)) or "")
    assert validation.problem(msgs.Clock(time=1.8e9)) is None  # wall time
    scan = msgs.LaserScan(ranges=np.array([1.0, np.inf, -np.inf, np.nan], np.float32))
    assert validation.problem(scan) is None  # REP-117 specials stay allowed
    scan.ranges[0] = 3e12
    assert validation.problem(scan) is not None
    assert validation.problem(msgs.Goal(x=1.0)) is None  # NaN yaw: any heading
    far = msgs.Odometry(pose=np.array([2e12, 0.0, 0.0]))
    assert "pose" in (validation.problem(far) or "")
    body = msgpack.unpackb(msgs.Goal(x=1.0).encode())
    body["yaw"] = math.inf
    with pytest.raises(DecodeError, match="inf"):
        msgs.Goal.decode(msgpack.packb(body))


class _RingReader(Node):
    """A node that declares the robot and reads the sonar ring."""

    def __init__(self, **kw: object) -> None:
        super().__init__("ring_reader", **kw)  # type: ignore[arg-type]
        declare_robot(self)
        self.got: list[msgs.Ranges] = []
        self.subscribe("sensors/sonar", self.got.append)


def test_a_ring_of_another_size_is_rejected_and_counted(probe: Probe) -> None:
    node = probe.start(_RingReader)
    n = ROBOT.sonar.count
    ring = msgs.Ranges(ranges=np.ones(n), valid=np.ones(n, bool), yaw=np.array(ROBOT.sonar.yaw), max_range=4.0)
    probe.publish("sensors/sonar", ring)
    big = msgs.Ranges(ranges=np.ones(n + 5), valid=np.ones(n + 5, bool), yaw=np.zeros(n + 5), max_range=4.0)
    probe.publish("sensors/sonar", big)
    assert len(node.got) == 1 and node.stats.rejected == {"sensors/sonar": 1}


def test_rejections_are_counted_logged_rate_limited_and_in_status(probe: Probe, capfd: pytest.CaptureFixture[str]) -> None:
    node = probe.start(KinematicsNode)
    probe.tick(1.0)
    statuses = probe.record("status/kin")
    status = node.publisher("status/kin", msgs.Status)
    capfd.readouterr()
    t0 = time.monotonic()
    key = probe.key("cmd/twist")
    absurd = msgs.Twist(vx=1e300, header=msgs.Header(1.0, 1, "base_link")).encode()  # finite: it decodes
    for k in range(10_000):
        probe.network.put(key, absurd if k % 2 else b"\xc1garbage", None)
    elapsed = time.monotonic() - t0
    status.publish(msgs.Status(node="kin"))
    err = capfd.readouterr().err
    assert node.stats.rejected == {"cmd/twist": 5000}
    assert node.stats.decode_errors == {"cmd/twist": 5000}
    lines = [ln for ln in err.splitlines() if re.search(r"rejected implausible|dropped invalid", ln)]
    assert 2 <= len(lines) <= 2 * (2 + elapsed / 2.0), len(lines)  # one line per 2 s per kind
    assert statuses[-1].counters["in_rejected"] == 5000 and statuses[-1].counters["in_decode_errors"] == 5000
    assert not math.isnan(statuses[-1].counters["in_received"])


@pytest.mark.timeout(120)
def test_the_driver_link_survives_hostile_frames() -> None:
    result = fuzz_driver_link(10_000, seed=0)
    assert result.crashes == [] and result.violations == []
    assert result.frames == 10_000 and result.readings > 100  # plausible frames still came through
    assert result.decoder_rejections > 5000 and result.value_rejections > 50
    assert result.max_abs_setpoint <= ROBOT.max_wheel_speed
    assert result.still_works


def test_a_map_with_an_impossible_cell_size_does_not_reach_the_planner(probe: Probe) -> None:
    """Found at 10⁴ per topic: a 5e-324 m resolution made the planner's clearance search
    int(inf). The schema now keeps cells between 1 mm and 100 m."""
    from omnizen.planners.planner_node import PlannerNode

    nut = next(n for n in NODES if n.cls.endswith("PlannerNode"))
    node = probe.start(PlannerNode, params=nut.params)
    probe.tick(1.0)
    probe.publish("state/pose", msgs.Odometry(pose=np.array([1.0, 1.0, 0.0])))
    probe.publish("goal", msgs.Goal(x=2.5, y=2.5, goal_id=1))
    grid = np.zeros((80, 80), np.int8)
    body = msgpack.unpackb(msgs.OccupancyGrid(resolution=0.05, data=grid).encode())
    for bad in (5e-324, 1e-9, 1e6):
        body["resolution"] = bad
        probe.network.put(probe.key("map"), msgpack.packb(body), None)
    assert node.stats.decode_errors == {"map": 3} and node.stats.callback_errors == 0
    with pytest.raises(ValueError, match="resolution"):
        msgs.OccupancyGrid(resolution=1e-9, data=grid).encode()
