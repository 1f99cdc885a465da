"""The in-memory bus keeps the promises a node relies on, and a node pair exchanges the same
messages over it as over Zenoh."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from omnizen.stack.motion.kinematics_node import KinematicsNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryBus, MemoryNetwork
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port


@pytest.fixture
def net() -> MemoryNetwork:
    return MemoryNetwork()


def recorder(log: list[Any], name: str) -> Callable[[bytes, bytes | None], None]:
    return lambda payload, att: log.append((name, payload, att))


# ---------------------------------------------------------------------------- delivery
def test_a_put_reaches_every_subscriber_in_declaration_order_before_it_returns(net) -> None:
    log: list[Any] = []
    first, second = net.bus(), net.bus()
    second.subscribe("sbu/cmd/twist", recorder(log, "b"))
    first.subscribe("sbu/cmd/twist", recorder(log, "a"))
    second.subscribe("sbu/cmd/twist", recorder(log, "c"))
    threads: list[int] = []
    first.subscribe("sbu/cmd/twist", lambda *_: threads.append(threading.get_ident()))
    first.publisher("sbu/cmd/twist").put(b"1", b"from")
    assert log == [("b", b"1", b"from"), ("a", b"1", b"from"), ("c", b"1", b"from")]
    assert threads == [threading.get_ident()]  # on the publisher's thread
    net.put("sbu/cmd/twist", b"2", None)
    assert [entry[1:] for entry in log[3:]] == [(b"2", None)] * 3


def test_a_put_from_a_callback_is_delivered_depth_first(net) -> None:
    bus, log = net.bus(), []
    pub = bus.publisher("sbu/b")
    bus.subscribe("sbu/a", lambda p, _: (log.append(("a1", p)), pub.put(p + b"!")))
    bus.subscribe("sbu/b", lambda p, _: log.append(("b", p)))
    bus.subscribe("sbu/a", lambda p, _: log.append(("a2", p)))
    net.put("sbu/a", b"x", None)
    assert log == [("a1", b"x"), ("b", b"x!"), ("a2", b"x")]


@pytest.mark.parametrize(("expr", "hits"), [
    ("sbu/cmd/twist", ["sbu/cmd/twist"]),
    ("sbu/cmd/*", ["sbu/cmd/twist", "sbu/cmd/wheels"]),
    ("sbu/**", ["sbu/cmd/twist", "sbu/cmd/wheels", "sbu/map", "sbu/status/driver/x"]),
    ("sbu/@node/*", ["sbu/@node/kinematics"]),
    ("*/map", ["sbu/map", "other/map"]),
])
def test_key_expressions_select_keys_as_zenoh_does(net, expr: str, hits: list[str]) -> None:
    keys = ["sbu/cmd/twist", "sbu/cmd/wheels", "sbu/map", "sbu/status/driver/x", "other/map",
            "sbu/@node/kinematics", "sbu/@node/a/b", "sbucmd/twist"]
    got: list[bytes] = []
    net.bus().subscribe(expr, lambda p, _: got.append(p))
    for key in keys:
        net.put(key, key.encode(), None)
    assert got == [k.encode() for k in hits]  # `**` does not reach the verbatim @node chunk


# ---------------------------------------------------------------------------- latching
def test_a_late_latched_subscriber_gets_the_last_latched_sample_only(net) -> None:
    pub_bus = net.bus()
    latched = pub_bus.publisher("sbu/map", latched=True)
    plain = pub_bus.publisher("sbu/scan")
    latched.put(b"old map")
    latched.put(b"new map", b"att")
    plain.put(b"scan")
    late: list[Any] = []
    net.bus().subscribe("sbu/*", recorder(late, "late"), latched=True)
    assert late == [("late", b"new map", b"att")]  # the last one, not the plain topic's
    not_latched: list[Any] = []
    net.bus().subscribe("sbu/map", recorder(not_latched, "plain"))
    assert not_latched == []  # history only for who asks for it
    latched.put(b"newer map")
    assert late[-1][1] == b"newer map" and not_latched == [("plain", b"newer map", None)]


def test_a_late_node_receives_the_latched_map() -> None:
    net = MemoryNetwork()
    with Node("map_server", bus=net.bus()) as server, Node("planner", bus=net.bus()) as planner:
        server.publisher("map").publish(msgs.OccupancyGrid(data=np.array([[0, 100]], np.int8)))
        maps: list[msgs.OccupancyGrid] = []
        planner.subscribe("map", maps.append)  # `map` is latched by default
        assert len(maps) == 1 and maps[0].data.tolist() == [[0, 100]]


# ---------------------------------------------------------------------------- tokens
def test_watched_tokens_appear_and_go_and_the_living_are_reported_at_once(net) -> None:
    a, b, watcher = net.bus(), net.bus(), net.bus()
    early = a.token("sbu/@node/early")
    seen: list[tuple[str, bool]] = []
    watcher.watch_tokens("sbu/@node/*", lambda key, alive: seen.append((key, alive)))
    assert seen == [("sbu/@node/early", True)]  # history: alive before the watch
    twin_a, twin_b = a.token("sbu/@node/twin"), b.token("sbu/@node/twin")
    b.token("other/@node/elsewhere")
    assert seen[1:] == [("sbu/@node/twin", True), ("sbu/@node/twin", True)]
    twin_a.undeclare()
    assert seen[-1] == ("sbu/@node/twin", True)  # the other one still holds the key
    twin_b.undeclare()
    twin_b.undeclare()  # idempotent
    early.undeclare()
    assert seen[3:] == [("sbu/@node/twin", False), ("sbu/@node/early", False)]


def test_undeclared_subscriptions_and_watches_hear_nothing_more(net) -> None:
    bus, got, seen = net.bus(), [], []
    sub = bus.subscribe("sbu/x", recorder(got, "s"))
    watch = bus.watch_tokens("sbu/@node/*", lambda key, alive: seen.append(alive))
    net.put("sbu/x", b"1", None)
    sub.undeclare()
    sub.undeclare()
    watch.undeclare()
    net.put("sbu/x", b"2", None)
    net.bus().token("sbu/@node/n")
    assert [g[1] for g in got] == [b"1"] and seen == []


def test_close_undoes_what_one_bus_declared_and_nothing_else(net) -> None:
    closing, staying, watcher = net.bus(), net.bus(), net.bus()
    got: list[Any] = []
    closing.subscribe("sbu/x", recorder(got, "closing"))
    staying.subscribe("sbu/x", recorder(got, "staying"))
    closing.token("sbu/@node/closing")
    closing.watch_tokens("sbu/@node/*", lambda key, alive: got.append(("watch", key)))
    staying.token("sbu/@node/staying")
    seen: list[tuple[str, bool]] = []
    watcher.watch_tokens("sbu/@node/*", lambda key, alive: seen.append((key, alive)))
    got.clear()
    closing.close()
    assert seen[-1] == ("sbu/@node/closing", False)
    net.put("sbu/x", b"after", None)
    watcher.token("sbu/@node/new")
    assert got == [("staying", b"after", None)]
    closing.close()  # twice: harmless


def test_a_node_announces_itself_and_its_topics_until_it_closes(net) -> None:
    seen: dict[str, bool] = {}
    for kind in ("node", "sub", "pub"):
        net.bus().watch_tokens(f"t/@{kind}/**", lambda key, alive: seen.__setitem__(key, alive))
    node = KinematicsNode(bus=net.bus(), ns="t", use_sim_time=True)
    assert seen["t/@node/kinematics"] is True
    assert seen["t/@sub/kinematics/Twist/cmd/twist"] is True
    assert seen["t/@pub/kinematics/WheelSpeeds/cmd/wheels"] is True
    node.close()
    assert seen and not any(seen.values())


# ---------------------------------------------------------------------------- parity with Zenoh
class Sender(Node):
    """Sends twists to the kinematics node and keeps the wheel speeds it answers with."""

    def __init__(self, **kw: Any) -> None:
        super().__init__("sender", **kw)
        self.twist = self.publisher("cmd/twist")
        self.answers: list[tuple[int, float, list[float]]] = []
        self.subscribe("cmd/wheels", self.on_wheels)
        self.nodes: set[str] = set()
        self.bus.watch_tokens(f"{self.ns}/@node/*", self.on_node)

    def on_wheels(self, msg: msgs.WheelSpeeds) -> None:
        self.answers.append((msg.header.seq, msg.header.stamp, [round(float(s), 9) for s in msg.speeds]))

    def on_node(self, key: str, alive: bool) -> None:
        name = key.rsplit("/", 1)[1]
        if alive:
            self.nodes.add(name)
        else:
            self.nodes.discard(name)


def pump(nodes: list[Node], done: Callable[[], bool], timeout: float = 10.0) -> None:
    """Spin the nodes in turn until `done()` (at once on the memory bus, which needs none)."""
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        for node in nodes:
            node.spin_once(0.005)
    assert done(), "timed out"


def exchange(kw_sender: dict[str, Any], kw_kinematics: dict[str, Any]) -> tuple[list[Any], list[set[str]]]:
    """The pair's run: what the sender received, and which nodes it saw alive, as it went."""
    ns = f"parity{uuid.uuid4().hex[:8]}"
    sender = Sender(ns=ns, **kw_sender)
    kin = KinematicsNode(ns=ns, use_sim_time=True, **kw_kinematics)
    nodes: list[Node] = [sender, kin]
    try:
        subscribed: set[tuple[str, str]] = set()
        for watcher in nodes:  # both ends have heard of the three subscriptions
            watcher.bus.watch_tokens(f"{ns}/@sub/**", lambda key, alive, w=watcher.name: subscribed.add((w, key)))
        pump(nodes, lambda: len(subscribed) == 6 and sender.nodes == {"sender", "kinematics"})
        seen = [set(sender.nodes)]
        for k in range(20):
            sender.twist.publish(msgs.Twist(vx=0.01 * k, wz=-0.02 * k), stamp=0.5 + k)
            pump(nodes, lambda k=k: len(sender.answers) == k + 1)  # in turn: one answer each
        kin.close()  # its final stop, then it is gone
        pump(nodes, lambda: len(sender.answers) == 21 and sender.nodes == {"sender"})
        seen.append(set(sender.nodes))
        return sender.answers, seen
    finally:
        for node in reversed(nodes):
            node.close()


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[dict[str, Any], dict[str, Any]]]:
    """Two Zenoh sessions linked over loopback, one listening on a free port: no router, no
    multicast scouting, nobody else."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    listen = TransportConfig(connect=[], listen=[endpoint])
    connect = TransportConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"])
    assert not listen.multicast_scouting and not connect.multicast_scouting
    yield {"transport": listen}, {"transport": connect}


@pytest.mark.timeout(60)
def test_a_node_pair_exchanges_the_same_messages_on_zenoh_as_in_memory(zenoh_pair) -> None:
    net = MemoryNetwork()
    in_memory = exchange({"bus": net.bus()}, {"bus": MemoryBus(net)})
    on_zenoh = exchange(*zenoh_pair)
    answers, seen = in_memory
    assert len(answers) == 21 and answers[-1][2] == [0.0, 0.0, 0.0]  # the final stop
    assert [a[0] for a in answers] == list(range(1, 22))
    assert seen == [{"sender", "kinematics"}, {"sender"}]
    assert on_zenoh == in_memory
