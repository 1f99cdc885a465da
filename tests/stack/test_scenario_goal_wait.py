"""The scenario runner sends its first goal (and the start pose) only once the behaviour has
subscribed to the goal and fusion to `initialpose`.

A node's liveliness token comes up in its base constructor, before the subclass subscribes;
the simulator starts sim time on the first goal, so a goal sent on liveliness alone could
start the run with only the simulator listening (it did, in about 4 runs of 10).
"""

from __future__ import annotations

import threading
import time

import pytest

from omnizen.stack.evaluation.scenario import ScenarioOptions, ScenarioRunner
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.introspect import token_alive
from omnizen.stack.runtime.node import Node, node_token_key, topic_key
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port, open_session

pytestmark = pytest.mark.timeout(60)


def test_the_runner_waits_for_the_goal_subscription_not_just_liveliness() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"goalwait{time.monotonic_ns() % 10**9}"
    runner = ScenarioRunner(ScenarioOptions(world="maze", behaviour="bug2"), namespace=ns)
    bug2 = Node("bug2", ns=ns, transport=TransportConfig(connect=[], listen=[endpoint]))
    fusion = Node("fusion", ns=ns, transport=TransportConfig(connect=[endpoint]))
    session = open_session(TransportConfig(connect=[endpoint]).zenoh_config())
    try:
        assert token_alive(session, node_token_key(ns, "bug2"), timeout=5.0)  # alive...
        assert not runner._takes_goals(session)  # ...but not listening for goals yet
        goals: list[msgs.Goal] = []
        bug2.subscribe("goal", goals.append)
        time.sleep(0.5)
        assert not runner._takes_goals(session)  # fusion does not listen for the start pose yet
        fusion.subscribe("initialpose", lambda m: None)
        deadline = time.monotonic() + 5.0
        while not runner._takes_goals(session):
            assert time.monotonic() < deadline, "the goal subscription was never announced"
        spinner = threading.Thread(target=bug2.spin, daemon=True)
        spinner.start()
        session.put(topic_key(ns, "goal"), msgs.Goal(x=1.0, y=2.0, goal_id=1).encode())
        deadline = time.monotonic() + 5.0
        while not goals and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [(g.x, g.y, g.goal_id) for g in goals] == [(1.0, 2.0, 1)]  # the first goal arrives
        bug2.request_shutdown()
        spinner.join(5)
    finally:
        session.close()
        bug2.close()
        fusion.close()
