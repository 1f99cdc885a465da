"""What the scenario runner's observer records of a run: collisions and the closest approach,
where they were, and nothing after the run ended."""

from __future__ import annotations

import numpy as np
import pytest

from omnizen.stack.evaluation.scenario import ScenarioObserver
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryNetwork
from omnizen.stack.runtime.node import Node


def make_pair() -> tuple[ScenarioObserver, Node]:
    net = MemoryNetwork()
    obs = ScenarioObserver("bug2", goal=(5.0, 5.0), max_sim_time=10.0, ns="rec", bus=net.bus())
    sim = Node("fake_sim", ns="rec", bus=net.bus())
    return obs, sim


def test_collisions_and_the_closest_approach_are_located() -> None:
    obs, sim = make_pair()
    truth_pub, contacts_pub = sim.publisher("sim/truth"), sim.publisher("sim/contacts")
    try:
        for k, (x, clearance, events, points) in enumerate([
            (1.0, 0.30, 0, []),
            (1.5, 0.08, 0, []),  # closer: the closest approach so far
            (2.0, 0.0, 1, [[2.3, 1.0]]),  # a collision begins: its contact point
            (2.1, 0.0, 1, [[2.35, 1.0]]),  # the same contact goes on
            (2.5, 0.20, 1, []),
            (3.0, 0.0, 2, []),  # a second one with no contact point: where the robot was
        ]):
            truth_pub.publish(msgs.Truth(pose=np.array([x, 1.0, 0.0])), stamp=0.1 * k)
            contacts_pub.publish(msgs.Contacts(active=1 if clearance == 0.0 else 0, events=events,
                                               points=np.array(points, dtype=float).reshape(-1, 2),
                                               clearance=clearance), stamp=0.1 * k)
        obs.sim_start = 0.0
        run = obs.record()
        assert run.collisions() == (2, [[2.3, 1.0], [3.0, 1.0]])
        assert run.closest_approach() == (0.0, [2.0, 1.0])  # the first time it was this close
    finally:
        sim.close()
        obs.close()


def test_the_record_ends_with_the_outcome() -> None:
    obs, sim = make_pair()
    truth_pub, status_pub = sim.publisher("sim/truth"), sim.publisher("behaviour/status")
    try:
        obs.ready.set()
        obs.sim_start = 0.0
        truth_pub.publish(msgs.Truth(pose=np.array([1.0, 1.0, 0.0])), stamp=1.0)
        status_pub.publish(msgs.BehaviourStatus(behaviour="bug2", state="done", outcome="reached", goal_id=1),
                           stamp=1.5)
        truth_pub.publish(msgs.Truth(pose=np.array([9.0, 9.0, 0.0])), stamp=2.0)  # after the end
        assert obs.finished.is_set() and obs.outcome == "reached" and obs.end_time == 1.5
        assert obs.record().truth[:, 1].tolist() == [1.0]  # what came after the end is not the run
    finally:
        sim.close()
        obs.close()


def test_a_run_that_goes_on_too_long_times_out_at_the_limit() -> None:
    obs, sim = make_pair()
    clock_pub = sim.publisher("clock")
    try:
        obs.sim_start = 0.0
        for t in (5.0, 9.99, 10.0, 10.5):
            clock_pub.publish(msgs.Clock(time=t), stamp=t)
        assert obs.outcome == "timed_out" and obs.end_time == 10.0
    finally:
        sim.close()
        obs.close()


def test_localization_time_breaks_and_final_error_of_a_navigate_run() -> None:
    net = MemoryNetwork()
    obs = ScenarioObserver("navigate", goal=(5.0, 5.0), max_sim_time=30.0, ns="rec", bus=net.bus(),
                           goal_frame="map", estimate_topic="state/pose_map",
                           localizer_status="status/localization")
    sim = Node("fake_sim", ns="rec", bus=net.bus())
    truth_pub, pose_pub = sim.publisher("sim/truth"), sim.publisher("state/pose_map")
    status_pub = sim.publisher("status/localization")
    goals: list[msgs.Goal] = []
    sim.subscribe("goal", goals.append)
    try:
        obs.sim_start = 2.0
        assert obs.record().localization() == (None, None)  # no localizer reports
        for t, converged, jumps in ((2.0, False, 0), (3.0, True, 0), (4.0, False, 0), (4.5, True, 0),
                                    (5.5, True, 1), (6.0, True, 1)):
            status_pub.publish(msgs.Status(node="localization", counters={
                "converged": float(converged), "jumps": float(jumps)}), stamp=t)
        for t in (5.0, 6.0, 7.0):
            truth_pub.publish(msgs.Truth(pose=np.array([t, 1.0, 0.0])), stamp=t)
        pose_pub.publish(msgs.PoseEstimate(pose=[6.03, 1.04, 0.0]), stamp=6.5)  # truth then: (6.5, 1)
        run = obs.record()
        # converged for good 3.5 s after the start, after a break and a jump to another place
        assert run.localization() == (3.5, 2)
        assert run.final_error() == pytest.approx(np.hypot(6.03 - 6.5, 0.04))
        status_pub.publish(msgs.Status(node="localization", counters={"converged": 0.0, "jumps": 1.0}),
                           stamp=7.0)
        assert obs.record().localization() == (None, 3)  # not converged at the end
        obs.sim_start = None  # the goal goes in the frame the behaviour takes it in
        obs.ready.set()
        obs.send_goal()
        assert goals[-1].header.frame == "map"
    finally:
        sim.close()
        obs.close()
