"""Helpers for tests: isolated transports, private process groups on their own ports, and a
probe that feeds and watches nodes on an in-memory bus."""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable
from typing import Any, TypeVar

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryNetwork
from omnizen.stack.runtime.node import DEFAULT_NAMESPACE, Node, TypedPublisher, topic_key
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port

N = TypeVar("N", bound=Node)


def isolated_transport() -> TransportConfig:
    """A Zenoh session that talks to nobody (no router, no scouting)."""
    return TransportConfig(connect=[], listen=["tcp/127.0.0.1:0"])


def private_network() -> tuple[TransportConfig, str]:
    """A fresh router endpoint on a free loopback port and a unique namespace, for one test."""
    port = free_tcp_port()
    ns = f"test{uuid.uuid4().hex[:8]}"
    return TransportConfig(connect=[f"tcp/127.0.0.1:{port}"]), ns


class Probe:
    """A test's own node on a MemoryNetwork: publishes real messages, records topics, and
    drives sim time, so the nodes under test run their real subscriptions, codecs and timers.

    Sketch::

        with Probe() as probe:
            node = probe.start(KinematicsNode, params={"rate": 50.0})
            wheels = probe.record("cmd/wheels")        # fills as the node publishes
            probe.tick(100.0)                          # sim time 100: due timers fire
            probe.publish("cmd/twist", msgs.Twist(vx=0.3))  # stamped 100.0, delivered at once
            assert wheels[-1].speeds.any()

    The memory bus delivers before `publish` returns, so a test reads the effect on the next
    line. Nodes built by `start` are closed, last first, by `close()`.
    """

    def __init__(self, network: MemoryNetwork | None = None, ns: str = DEFAULT_NAMESPACE,
                 name: str = "probe") -> None:
        self.network = network or MemoryNetwork()
        self.ns = ns.strip("/")
        #: The sim time of the last tick: the default stamp of what the probe publishes.
        self.time = 0.0
        self.node = Node(name, ns=self.ns, bus=self.network.bus())
        self._pubs: dict[tuple[str, type[msgs.Message]], TypedPublisher[Any]] = {}
        self._started: list[Node] = []

    def start(self, cls: Callable[..., N], *, params: dict[str, Any] | None = None,
              use_sim_time: bool = True, **kw: Any) -> N:
        """Build a node on this probe's network and namespace and begin it (parameters checked,
        `on_start` run) as `omnizen launch` would; `close()` closes it."""
        node = cls(bus=self.network.bus(), ns=self.ns, params=params, use_sim_time=use_sim_time, **kw)
        self._started.append(node)
        node.begin()
        return node

    def key(self, topic: str) -> str:
        """The bus key of `topic` in this namespace (for raw puts: `network.put(key, ...)`)."""
        return topic_key(self.ns, topic)

    def publish(self, topic: str, msg: msgs.Message, stamp: float | None = None) -> None:
        """Publish `msg` on `topic`, stamped `stamp` (default: the probe's time)."""
        kind = type(msg)
        pub = self._pubs.get((topic, kind))
        if pub is None:
            pub = self._pubs[(topic, kind)] = self.node.publisher(topic, kind)
        pub.publish(msg, stamp=self.time if stamp is None else stamp)

    def record(self, topic: str, msg_type: type[msgs.Message] | None = None) -> list[Any]:
        """A list that receives, decoded, every message published on `topic` from now on (and
        the last one of a latched topic such as `map`)."""
        got: list[Any] = []
        self.node.subscribe(topic, got.append, msg_type)
        return got

    def tick(self, t: float) -> None:
        """Publish a `clock` message at sim time `t`: sim-time nodes move to `t` and fire the
        timers due by then before this returns."""
        self.time = t
        self.publish("clock", msgs.Clock(time=t), stamp=t)

    def advance(self, to: float, step: float, until: Callable[[], bool] | None = None) -> float:
        """Tick every `step` s from the probe's time up to `to`, or until `until()` holds after
        a tick; returns the time reached."""
        start = self.time
        count = max(0, math.ceil((to - start) / step - 1e-9))
        for k in range(1, count + 1):
            self.tick(min(start + k * step, to))
            if until is not None and until():
                break
        return self.time

    def close(self) -> None:
        for node in reversed(self._started):
            node.close()
        self._started.clear()
        self.node.close()

    def __enter__(self) -> Probe:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
