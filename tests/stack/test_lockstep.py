"""The lockstep protocol on the in-memory bus: what a node handles in which round, in what order,
and at what sim time; chains settle within the step that caused them."""

from __future__ import annotations

import time
from typing import Any

import pytest

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryNetwork
from omnizen.stack.runtime.lockstep import (
    Go,
    LockstepCoordinator,
    Report,
    go_key,
    peer_prefix,
    report_key,
)
from omnizen.stack.runtime.node import Node

NS = "ls"


class Clockmaster(Node):
    """Stands where the simulator does: owns time, runs the coordinator, publishes a source."""

    owns_time = True

    def __init__(self, net: MemoryNetwork) -> None:
        super().__init__("clockmaster", ns=NS, bus=net.bus(), use_sim_time=True, lockstep=True)
        self.source = self.publisher("test/source", msgs.Clock)
        self.heard: list[tuple[float, float]] = []  # (node time, stamp) of what came back
        self.subscribe("test/back", lambda m: self.heard.append((self.now(), m.header.stamp)), msgs.Clock)


class Relay(Node):
    """Republishes what it hears on `inp` to `out`, with the same stamp; logs what it handled."""

    def __init__(self, net: MemoryNetwork, name: str, inp: list[str], out: str | None, period: float = 0.0) -> None:
        super().__init__(name, ns=NS, bus=net.bus(), use_sim_time=True, lockstep=True)
        self.handled: list[tuple[str, float, float]] = []  # (topic, stamp, node time)
        self.pub = self.publisher(out, msgs.Clock) if out else None
        for topic in inp:
            self.subscribe(topic, self._on(topic), msgs.Clock)
        self.ticks: list[float] = []
        if period:
            self.timer(period, lambda: self.ticks.append(self.now()))

    def _on(self, topic: str) -> Any:
        def handle(m: msgs.Clock) -> None:
            self.handled.append((topic, m.header.stamp, self.now()))
            if self.pub is not None:
                self.pub.publish(msgs.Clock(time=m.time), stamp=m.header.stamp)
        return handle


@pytest.fixture(autouse=True)
def close_nodes(monkeypatch: pytest.MonkeyPatch) -> Any:
    """Every node a test builds is closed after it (their tokens go quietly, not at exit)."""
    built: list[Node] = []
    init = Node.__init__

    def tracked_init(self: Node, *args: Any, **kw: Any) -> None:
        built.append(self)
        init(self, *args, **kw)

    monkeypatch.setattr(Node, "__init__", tracked_init)
    yield
    for node in reversed(built):
        node.close()


def make(net: MemoryNetwork, *nodes: Node) -> LockstepCoordinator:
    master = next(n for n in nodes if n.owns_time)
    for n in nodes:
        if n is not master:
            n.begin()
    assert master.lockstep is not None
    coord = LockstepCoordinator(NS, master.bus, master.lockstep, master.log)
    assert coord.wait_members(1.0, {n.name for n in nodes})
    return coord


def test_a_chain_settles_within_its_step_with_no_sim_time_latency() -> None:
    net = MemoryNetwork()
    master = Clockmaster(net)
    a = Relay(net, "a", ["test/source"], "test/mid")
    b = Relay(net, "b", ["test/mid"], "test/back")
    coord = make(net, master, a, b)
    for k in range(1, 4):
        t = 0.01 * k
        master.clock.set_sim_time(t)
        master.source.publish(msgs.Clock(time=t), stamp=t)
        rounds = coord.settle(t)
        # source -> a (round 0) -> b (round 1) -> back to the master (round 2)
        assert rounds == 3
        assert master.heard[-1] == pytest.approx((t, t))
    assert [h[2] for h in b.handled] == pytest.approx([0.01, 0.02, 0.03])  # at the step's time


def test_what_a_node_publishes_in_a_round_is_handled_in_the_next_one() -> None:
    net = MemoryNetwork()
    master = Clockmaster(net)
    first = Relay(net, "first", ["test/source"], "test/mid")
    # `both` hears the source and the relay: the source in round 0, the relay's copy in round
    # 1, never the two in one round (which would depend on who ran first).
    both = Relay(net, "both", ["test/source", "test/mid"], None)
    coord = make(net, master, first, both)
    master.clock.set_sim_time(0.01)
    master.source.publish(msgs.Clock(time=0.01), stamp=0.01)
    traces: list[tuple[int, str]] = []
    assert both.lockstep is not None
    original = both.lockstep.run_round

    def spy(go: Go) -> Report | None:
        before = len(both.handled)
        report = original(go)
        traces.extend((go.round, t) for t, _, _ in both.handled[before:])
        return report

    both.lockstep.run_round = spy  # type: ignore[method-assign]
    coord.settle(0.01)
    assert traces == [(0, "test/source"), (1, "test/mid")]


def test_one_round_is_handled_by_stamp_then_topic_whatever_the_order_of_arrival() -> None:
    net = MemoryNetwork()
    master = Clockmaster(net)
    other = master.publisher("test/a", msgs.Clock)
    sink = Relay(net, "sink", ["test/a", "test/source"], None)
    coord = make(net, master, sink)
    master.clock.set_sim_time(0.02)
    master.source.publish(msgs.Clock(time=0.0), stamp=0.02)
    other.publish(msgs.Clock(time=0.0), stamp=0.02)
    master.source.publish(msgs.Clock(time=0.0), stamp=0.01)
    coord.settle(0.02)
    assert [(t, s) for t, s, _ in sink.handled] == [("test/source", 0.01), ("test/a", 0.02), ("test/source", 0.02)]


def test_timers_fire_on_the_steps_sim_time() -> None:
    net = MemoryNetwork()
    master = Clockmaster(net)
    ticker = Relay(net, "ticker", [], None, period=0.05)
    coord = make(net, master, ticker)
    for k in range(0, 21):
        t = round(0.01 * k, 2)
        master.clock.set_sim_time(t)
        coord.settle(t)
    assert ticker.ticks == pytest.approx([0.05, 0.10, 0.15, 0.20])


def test_a_node_that_goes_is_left_out_and_the_steps_go_on() -> None:
    net = MemoryNetwork()
    master = Clockmaster(net)
    a = Relay(net, "a", ["test/source"], "test/back")
    gone = Relay(net, "gone", ["test/source"], None)
    coord = make(net, master, a, gone)
    gone.close()  # its tokens go with it
    assert coord.members() == ["a", "clockmaster"]
    master.clock.set_sim_time(0.01)
    master.source.publish(msgs.Clock(time=0.01), stamp=0.01)
    coord.settle(0.01)
    assert master.heard == [(0.01, 0.01)]


def test_messages_from_outside_the_group_are_handled_in_the_next_round_the_node_runs() -> None:
    net = MemoryNetwork()
    master = Clockmaster(net)
    sink = Relay(net, "sink", ["test/source", "test/outside"], None)
    coord = make(net, master, sink)
    outsider = Node("cli", ns=NS, bus=net.bus())  # not in lockstep: no attachment
    outsider.publisher("test/outside", msgs.Clock).publish(msgs.Clock(time=1.0), stamp=5.0)
    assert sink.handled == []  # held until a round
    master.clock.set_sim_time(0.01)
    master.source.publish(msgs.Clock(time=0.01), stamp=0.01)
    coord.settle(0.01)
    assert [t for t, _, _ in sink.handled] == ["test/source", "test/outside"]


def test_a_node_that_hangs_is_given_up_on_after_the_timeout_and_the_step_ends() -> None:
    net = MemoryNetwork()
    master = Clockmaster(net)
    coord = make(net, master)
    # A participant that joins and then never answers a go (as if stuck in a callback).
    bus = net.bus()
    pid = "stuck/1"
    bus.subscribe(go_key(NS, pid), lambda payload, att: None)
    bus.token(peer_prefix(NS) + pid)
    bus.publisher(report_key(NS, pid)).put(Report(pid, "hello", subs=["test/source"]).encode())
    assert coord.wait_members(1.0, {"stuck"})
    coord.timeout = 0.3
    master.clock.set_sim_time(0.01)
    master.source.publish(msgs.Clock(time=0.01), stamp=0.01)
    t0 = time.monotonic()
    coord.settle(0.01)
    assert 0.3 <= time.monotonic() - t0 < 2.0
    assert "stuck" not in coord.members()  # left out: the next steps do not wait for it
    t0 = time.monotonic()
    master.source.publish(msgs.Clock(time=0.02), stamp=0.02)
    coord.settle(0.02)
    assert time.monotonic() - t0 < 0.2


def test_a_message_published_before_its_publisher_joined_is_still_handed_on() -> None:
    net = MemoryNetwork()
    master = Clockmaster(net)
    sink = Relay(net, "sink", ["test/late"], None)
    coord = make(net, master, sink)
    # A node that publishes before the coordinator has taken it in (the scenario runner's
    # goal, sent as the last node joins): the message is handed on, not left waiting.
    late = Node("late", ns=NS, bus=net.bus(), use_sim_time=True, lockstep=True)
    late.publisher("test/late", msgs.Clock).publish(msgs.Clock(time=0.0), stamp=0.0)
    late.begin()
    assert coord.wait_members(1.0, {"late"})
    assert coord.pending()
    coord.settle(0.0, timers=False)
    assert [t for t, _, _ in sink.handled] == ["test/late"]
