"""The bridge's loop and double-producer guards on their own (omnizen.bridge.relay)."""

from __future__ import annotations

from typing import Any

import numpy as np

from omnizen.bridge.relay import EchoGuard, YieldingRelay, content_digest
from omnizen.stack.runtime import msgs


def grid(value: int = 0, yaw: float = 0.0) -> msgs.OccupancyGrid:
    return msgs.OccupancyGrid(resolution=0.05, origin=[1.0, 2.0, yaw], data=np.full((3, 4), value, np.int8))


class FakeSink:
    def __init__(self) -> None:
        self.is_open = False
        self.sent: list[Any] = []
        self.events: list[str] = []

    def open(self) -> None:
        self.is_open = True
        self.events.append("open")

    def close(self) -> None:
        self.is_open = False
        self.events.append("close")

    def send(self, msg: Any) -> None:
        assert self.is_open
        self.sent.append(msg)


def test_digest_ignores_the_header_only() -> None:
    a, b = grid(), grid()
    b.header.stamp, b.header.seq, b.header.frame = 9.0, 4, "map"
    assert content_digest(a) == content_digest(b)
    assert content_digest(a) != content_digest(grid(value=100))
    assert content_digest(a) != content_digest(grid(yaw=0.1))


def test_echo_guard_knows_what_it_sent_after_a_wire_round_trip() -> None:
    guard = EchoGuard(depth=2)
    assert not guard.watches("map") and not guard.is_echo("map", grid())
    mine = grid(value=50)
    guard.sent("map", mine)
    mine.header.seq, mine.header.stamp = 3, 7.5  # what the publisher stamps on it
    heard = msgs.OccupancyGrid.decode(mine.encode())
    assert guard.is_echo("map", heard) and guard.is_echo("map", heard)  # history and live
    assert not guard.is_echo("map", grid(value=100))  # another producer's map
    assert not guard.is_echo("other", heard)
    guard.sent("map", grid(value=1))
    guard.sent("map", grid(value=2))  # depth 2: the first one is forgotten
    assert not guard.is_echo("map", heard)
    assert guard.dropped == 2


def test_relay_forwards_while_alone_and_holds_while_yielding() -> None:
    sink = FakeSink()
    changes: list[tuple[bool, frozenset[str]]] = []
    relay = YieldingRelay(sink, lambda y, names: changes.append((y, names)))
    assert sink.is_open and not relay.yielding
    relay.offer("m1")
    assert sink.sent == ["m1"]

    relay.producers({"/slam_toolbox"})
    assert relay.yielding and not sink.is_open  # its latched cache goes with it
    relay.offer("m2")
    relay.offer("m3")
    assert sink.sent == ["m1"] and relay.withheld == 2
    relay.producers({"/slam_toolbox", "/map_server"})  # still yielding: no new event
    relay.producers({"/map_server"})
    assert sink.events == ["open", "close"]

    relay.producers(set())
    assert sink.is_open and sink.sent == ["m1", "m3"]  # the newest held message, at once
    assert changes == [(True, frozenset({"/slam_toolbox"})), (False, frozenset())]
    relay.producers(set())  # no change, nothing sent again
    assert sink.sent == ["m1", "m3"] and relay.forwarded == 2


def test_relay_that_never_had_a_message_sends_nothing_on_resume() -> None:
    sink = FakeSink()
    relay = YieldingRelay(sink)
    relay.producers({"mapper"})
    relay.producers(())
    assert sink.sent == [] and sink.events == ["open", "close", "open"]
