"""Chaos: nodes and the router SIGKILLed in the middle of a run, through real processes.

- `omnizen scenario ... --chaos PERIOD`: Bug2 still reaches its goal through the maze, with
  no collision, while a random node dies every 20 s of sim time;
- a killed kinematics node: the simulator's deadman stops the wheels, judged on truth;
- a killed router: the supervisor starts it again and every node is back on it within 2 s.
"""

from __future__ import annotations

import os
import signal
import textwrap
import threading
import time
from typing import Any

import pytest

from omnizen.stack.runtime.introspect import open_session
from omnizen.stack.runtime.node import node_token_key, topic_key
from omnizen.stack.runtime.transport import tcp_endpoint_open

from .conftest import REPO, Network, Scenario
from .test_scenarios import assert_reached

DEADMAN_S = 0.5  # the simulator's `deadman` (sim s of cmd/wheels silence)
# On top of it: the step that sees the silence (0.01 s), the wheel motors' deceleration below
# 0.01 m/s (about 0.06 s), the truth period (0.02 s), and
# how far the kill lags the sim time the runner read when it sent it (a few 10 ms). Measured:
# 0.54-0.60 s.
STOP_TOLERANCE_S = 0.15
RECONNECT_S = 2.0
MOVING_MPS, TURNING_RADPS = 0.05, 0.2  # a robot faster than this was moving when killed


def gone_lines(log: str) -> tuple[int, int]:
    """In the nodes' log: lockstep members dropped on liveliness loss, and after a timeout."""
    return log.count("node gone (liveliness lost)"), log.count("did not finish its round in time")


# Wall time grows with the machine's load: this test took 406 s at load average 8-10 on 2 vCPUs;
# at 17 the same run took 884 s (benchmarks/results/chaos.md has the runs).
@pytest.mark.timeout(1320)
def test_bug2_reaches_the_goal_through_the_maze_while_nodes_are_killed(run_scenario: Scenario, tmp_path) -> None:
    code, result = run_scenario("maze", "--behaviour", "bug2", "--chaos", "20", "--seed", "0",
                                "--wall-timeout", "1200", timeout=1260)
    assert_reached(code, result)
    assert result["restarts"] >= 3 and len(result["kills"]) >= 3, result["kills"]
    assert result["restarts"] >= len(result["kills"]) - 1  # every victim but maybe the last came back
    assert {k["node"] for k in result["kills"]} <= {"bug2", "fusion", "kinematics"}
    assert all(k["back_s"] is not None for k in result["kills"][:-1])
    # A dead node is dropped from the rounds at once, never after the 10 s round timeout.
    dropped, timed_out = gone_lines((tmp_path / "nodes0.log").read_text())
    assert timed_out == 0 and dropped >= len(result["kills"])


# Bug2's group, with the kinematics node restarted 2 s (wall) after it dies: down long enough
# for the deadman to act even when a loaded machine runs the simulator below real time. Killed
# every 12 s of sim time, it has run the supervisor's HEALTHY_RUN_S (10 s wall) before each
# kill, so the delay does not double (a longer one would hold the next kill back until the
# node is in again, and that kill would find the robot not yet moving).
SLOW_KINEMATICS_GROUP = f"""
[group]
name = "bug2_slow_kinematics"
include = ["{REPO / 'configs' / 'bug2.toml'}"]
[nodes.kinematics]
backoff = 2.0
"""


@pytest.mark.timeout(300)
def test_the_wheels_stop_within_the_deadman_while_kinematics_is_down(run_scenario: Scenario, tmp_path) -> None:
    group = tmp_path / "bug2_slow_kinematics.toml"
    group.write_text(SLOW_KINEMATICS_GROUP)
    code, result = run_scenario("maze", "--behaviour", "bug2", "--group", str(group), "--chaos", "12",
                                "--chaos-nodes", "kinematics", "--max-sim-time", "40", "--wall-timeout", "240",
                                timeout=270)
    kills = result["kills"]
    assert len(kills) >= 3 and {k["node"] for k in kills} == {"kinematics"}, kills
    # Judged: kills of a moving robot whose kinematics stayed down past the deadman and tolerance
    # (one back sooner found its wheels still turning on the last command, as it should).
    limit = DEADMAN_S + STOP_TOLERANCE_S
    judged = [k for k in kills if (k["speed_mps"] > MOVING_MPS or k["turn_radps"] > TURNING_RADPS)
              and (k["back_s"] is None or k["back_s"] - k["at_s"] > limit)]
    assert len(judged) >= 2, f"too few kills of a moving robot that stayed down past {limit} s: {kills}"
    stops = [k["stopped_s"] for k in judged]
    print(f"kinematics killed while moving: stood still after {stops} s of sim time (truth); kills {kills}")
    assert all(s is not None and s <= limit for s in stops), kills
    assert result["collisions"] == 0
    dropped, timed_out = gone_lines((tmp_path / "nodes0.log").read_text())
    assert timed_out == 0 and dropped >= len(kills)


RECONNECT_GROUP = f"""
[group]
name = "reconnect"
include = ["{REPO / 'configs' / 'bug2.toml'}"]
[nodes.sim.params]
world = "room"
"""
NODES = ("sim", "kinematics", "fusion", "bug2")
DATA = ("sensors/encoders", "state/pose")  # from the simulator and from fusion


class Arrivals:
    """The first wall time a sample arrives on each of some topics."""

    def __init__(self, session: Any, ns: str, topics: tuple[str, ...]) -> None:
        self.first: dict[str, float] = {}
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(topic_key(ns, t), self._on(t)) for t in topics]

    def _on(self, topic: str) -> Any:
        def on(_sample: Any) -> None:
            with self.lock:
                self.first.setdefault(topic, time.monotonic())
        return on


def node_tokens(session: Any, ns: str) -> set[str]:
    prefix = node_token_key(ns, "")
    return {str(r.ok.key_expr)[len(prefix):] for r in session.liveliness().get(prefix + "*", timeout=0.2)
            if r.ok is not None}


@pytest.mark.timeout(120)
def test_a_killed_router_is_restarted_and_every_node_is_back_within_two_seconds(network: Network, launch) -> None:
    group = launch(textwrap.dedent(RECONNECT_GROUP))
    endpoint = network.transport.connect[0]
    with open_session(network.transport) as s:
        deadline = time.monotonic() + 60
        while set(NODES) - node_tokens(s, network.ns):
            assert time.monotonic() < deadline, f"the group never came up:\n{group.output()[-3000:]}"
    pids = group.pids()
    os.kill(pids["router"], signal.SIGKILL)
    killed = time.monotonic()
    while tcp_endpoint_open(endpoint):  # the old router's socket closes with it
        assert time.monotonic() - killed < 5
        time.sleep(0.005)
    while not tcp_endpoint_open(endpoint):
        assert time.monotonic() - killed < 15, f"no new router:\n{group.output()[-3000:]}"
        time.sleep(0.005)
    listening = time.monotonic()
    # A fresh session that knows nothing but the router: it finds the nodes only once they
    # are connected to the new router again.
    with open_session(network.transport) as fresh:
        arrivals = Arrivals(fresh, network.ns, DATA)
        seen: set[str] = set()
        while set(NODES) - seen and time.monotonic() - listening < 10:
            seen |= node_tokens(fresh, network.ns)
        tokens_back = time.monotonic() - listening
        while set(DATA) - set(arrivals.first) and time.monotonic() - listening < 10:
            time.sleep(0.01)
        with arrivals.lock:
            data_back = {t: round(at - listening, 3) for t, at in arrivals.first.items()}
    print(f"router restarted {listening - killed:.3f} s after the kill; every node's token seen "
          f"{tokens_back:.3f} s after it listened; first data {data_back} s")
    assert seen >= set(NODES), f"missing {set(NODES) - seen}:\n{group.output()[-3000:]}"
    assert tokens_back <= RECONNECT_S
    assert set(data_back) == set(DATA) and max(data_back.values()) <= RECONNECT_S
    assert "router exited with code -9: restarting it" in group.output()
    assert {n: group.pids()[n] for n in NODES} == {n: pids[n] for n in NODES}  # reconnected, not restarted
