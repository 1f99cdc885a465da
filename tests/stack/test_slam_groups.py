"""The SLAM variants of the behaviours' groups (configs/slam*.toml) as the scenario runner
builds them, and what its observer makes of a SLAM run's loop closures."""

from __future__ import annotations

import numpy as np
import pytest

from omnizen.sim.world import resolve_world
from omnizen.stack.core.geometry import relative
from omnizen.stack.core.robot import config_path
from omnizen.stack.evaluation.scenario import (
    ODOMETRY_MAP_TOPIC,
    ODOMETRY_MAPPER,
    SLAM_BEHAVIOURS,
    RunRecord,
    ScenarioObserver,
    ScenarioOptions,
    build_group,
    tells_start_pose,
)
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryNetwork
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import load_group
from omnizen.stack.runtime.node import Node

SLAM_CLASS = "omnizen.stack.slam.slam_node:SlamNode"
# the nodes of each behaviour that drive on a pose, and the map builders SLAM replaces
POSE_CONSUMERS = {"explore": ("explore", "planner", "follower"), "plan": ("planner", "follower"),
                  "navigate": ("planner", "follower")}
REPLACED = ("mapper", "map_server", "localization")


def slam_group(behaviour: str, **kw):
    opts = ScenarioOptions(world="room", behaviour=behaviour, slam=True, **kw)
    return build_group(opts, resolve_world("room"), (0.8, 0.8, 0.0))


@pytest.mark.parametrize("behaviour", SLAM_BEHAVIOURS)
def test_the_slam_group_has_the_slam_node_in_place_of_mapper_map_server_and_localizer(behaviour: str) -> None:
    group = slam_group(behaviour)
    plain = load_group(config_path(f"{behaviour}.toml"))
    assert group.nodes["slam"].cls == SLAM_CLASS
    assert not set(REPLACED) & set(group.nodes)
    # everything else of the behaviour's group is there, and nothing waits for a removed node
    assert set(plain.nodes) - set(REPLACED) <= set(group.nodes)
    assert "fusion" in group.nodes and group.nodes["slam"].params["odom_topic"] == "state/pose"
    for node in group.nodes.values():
        assert not set(node.after) & set(REPLACED), node.name
    for name in POSE_CONSUMERS[behaviour]:
        assert group.nodes[name].params["pose_topic"] == "state/pose_map", name
    assert group.nodes["planner"].params["unknown_is_free"] is True  # the map is being built
    # the SLAM grid covers the world, as the mapper's does; the run waits for it
    slam = group.nodes["slam"].params
    assert slam["origin_x"] < 0 and slam["width"] > 7.0 and slam["height"] > 5.0
    assert "slam" in group.nodes["sim"].params["lockstep_wait_for"]
    assert tells_start_pose(ScenarioOptions(world="room", behaviour=behaviour, slam=True))


def test_navigate_on_slam_looks_around_on_odometry_and_waits_for_the_slam_status() -> None:
    group = slam_group("navigate")
    nav = group.nodes["navigate"].params
    assert nav["pose_topic"] == "odom/wheel" and nav["localizer_status"] == "status/slam"
    assert group.nodes["planner"].params["goal_topic"] == "plan/goal"
    assert not tells_start_pose(ScenarioOptions(world="room", behaviour="navigate"))  # without SLAM: global MCL


def test_the_odometry_only_mapper_runs_beside_the_slam_node() -> None:
    group = slam_group("explore", odometry_map=True, extra_params={ODOMETRY_MAPPER: {"publish_rate": 0.5}})
    mapper = group.nodes[ODOMETRY_MAPPER]
    assert mapper.cls == load_group(config_path("explore.toml")).nodes["mapper"].cls
    assert mapper.params["pose_topic"] == "state/pose" and mapper.params["map_topic"] == ODOMETRY_MAP_TOPIC
    assert mapper.params["publish_rate"] == 0.5
    assert {k: mapper.params[k] for k in ("origin_x", "origin_y", "width", "height")} == {
        k: group.nodes["slam"].params[k] for k in ("origin_x", "origin_y", "width", "height")}
    assert ODOMETRY_MAPPER in group.nodes["sim"].params["lockstep_wait_for"]
    assert [n.name for n in group.start_order()].index("fusion") < [n.name for n in group.start_order()].index(
        ODOMETRY_MAPPER)


def test_the_standalone_slam_group_maps_while_driving_to_goals() -> None:
    group = load_group(config_path("slam.toml"))
    assert {"sim", "kinematics", "fusion", "slam", "planner", "follower"} == set(group.nodes)
    assert group.nodes["planner"].params["pose_topic"] == group.nodes["follower"].params["pose_topic"] == "state/pose_map"


def test_slam_variants_only_where_they_exist() -> None:
    with pytest.raises(ConfigError, match="--slam goes with --behaviour explore, plan, navigate"):
        slam_group("bug2")
    with pytest.raises(ConfigError, match="goes with --slam"):
        build_group(ScenarioOptions(world="room", behaviour="explore", odometry_map=True), resolve_world("room"),
                    (0.8, 0.8, 0.0))


def test_a_slam_runs_loop_closures_are_counted_and_judged_on_truth() -> None:
    net = MemoryNetwork()
    obs = ScenarioObserver("explore", goal=None, max_sim_time=100.0, ns="rec", bus=net.bus(),
                           estimate_topic="state/pose_map", slam=True)
    sim = Node("fake_slam", ns="rec", bus=net.bus())
    truth_pub, loop_pub = sim.publisher("sim/truth"), sim.publisher("slam/loops")
    odom_pub, map_pub = sim.publisher("state/pose"), sim.publisher(ODOMETRY_MAP_TOPIC, msgs.OccupancyGrid)
    try:
        poses = {t: np.array([0.1 * t, 0.05 * t, 0.02 * t]) for t in range(0, 51)}
        for t, p in poses.items():
            truth_pub.publish(msgs.Truth(pose=p), stamp=float(t))
            odom_pub.publish(msgs.Odometry(pose=p + [0.01, 0.0, 0.0]), stamp=float(t))
        true_rel = relative(poses[5], poses[40])
        for rel, accepted in ((true_rel, True), (true_rel + [0.3, 0, 0], True), (true_rel, False),
                              (true_rel + [0, 0, 0.5], False)):
            loop_pub.publish(msgs.LoopClosure(current=40, match=5, current_stamp=40.0, match_stamp=5.0,
                                              relative=np.asarray(rel), accepted=accepted), stamp=41.0)
        loop_pub.publish(msgs.LoopClosure(current=9, match=1, current_stamp=99.0, match_stamp=1.0,
                                          accepted=True), stamp=42.0)  # beyond the truth: unjudged
        map_pub.publish(msgs.OccupancyGrid(), stamp=45.0)
        obs.end_time = 50.0
        run: RunRecord = obs.record()
        assert run.loop_scores() == {"loops_accepted": 3, "loops_rejected": 2, "loops_false": 1,
                                     "loops_rejected_false": 1, "loops_unjudged": 1}
        assert run.odometry.shape == (51, 4) and run.odometry_map is not None
    finally:
        sim.close()
        obs.close()
