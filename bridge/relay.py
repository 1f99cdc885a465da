"""Keeping a topic the bridge carries both ways (`map`) from looping, or from doubling up.

The bridge carries omnizen `map` out to ROS `/map` and ROS `/map` in to omnizen `map`. Two
things could go wrong, and this module holds the pure logic against each (no Zenoh here):

- An *echo*: the bridge hears its own output on the other side's input and sends it back.
  On the ROS side every sample names its publisher's GID in the rmw attachment, so the
  bridge's ROS subscriptions drop samples from its own publishers (`RosParticipant`). On the
  omnizen side messages do not name their sender, so `EchoGuard` remembers the content of
  what the bridge itself published on a topic and recognises it when it comes back.
- A *second producer*: a map from ROS published on omnizen `map` while omnizen's own mapper
  or map server also publishes there, and the planner takes whichever came last (and the
  same the other way round in rviz). `YieldingRelay` makes the bridge fill a gap only: while
  another producer announces itself on the destination topic, the bridge holds what it
  would forward and closes its publisher there (so a latched cache cannot hand a late joiner
  a stale copy); when the last other producer goes, it reopens the publisher and forwards
  the newest message it holds.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import Any, Protocol

import xxhash

from omnizen.stack.runtime import msgs


def content_digest(msg: msgs.Message) -> bytes:
    """A 128-bit digest of a message's content: every field but the header (which each
    publisher stamps with its own time and sequence number)."""
    return xxhash.xxh3_128_digest(replace(msg, header=msgs.Header()).encode())


class EchoGuard:
    """The content of the last few messages the bridge published on each omnizen topic.

    `sent(topic, msg)` before publishing; `is_echo(topic, msg)` on a message received on the
    topic is True when its content is one of those. A match is not consumed: a latched
    sample can be heard twice (history and live), and another producer's message with the
    very same content carries nothing new for the other side either.
    """

    def __init__(self, depth: int = 4) -> None:
        self.depth = depth
        self._sent: dict[str, deque[bytes]] = {}
        self.dropped = 0

    def sent(self, topic: str, msg: msgs.Message) -> None:
        """Record that the bridge is publishing `msg` on `topic`."""
        self._sent.setdefault(topic, deque(maxlen=self.depth)).append(content_digest(msg))

    def watches(self, topic: str) -> bool:
        """Whether the bridge has published on `topic` (only then can a message be its echo)."""
        return topic in self._sent

    def is_echo(self, topic: str, msg: msgs.Message) -> bool:
        """True if `msg`, received on `topic`, is one the bridge published there (counted)."""
        recent = self._sent.get(topic)
        if not recent or content_digest(msg) not in recent:
            return False
        self.dropped += 1
        return True


class Sink(Protocol):
    """Where a relay forwards to: a publisher the relay may close and open again."""

    def open(self) -> None:
        """Declare the publisher (idempotent)."""
        ...

    def close(self) -> None:
        """Undeclare the publisher and drop its latched cache (idempotent)."""
        ...

    def send(self, msg: Any) -> None:
        """Publish one message (the sink is open)."""
        ...


class YieldingRelay:
    """Forwards a (latched) stream to a sink while no other producer serves the destination.

    `offer(msg)` forwards, or holds while yielding; `producers(names)` reports the other
    producers of the destination topic (the bridge's own publisher excluded) whenever that
    set changes. `on_change(yielding, names)` is told when the relay starts or stops yielding.
    """

    def __init__(self, sink: Sink,
                 on_change: Callable[[bool, frozenset[str]], None] | None = None) -> None:
        self.sink = sink
        self.on_change = on_change
        self.others: frozenset[str] = frozenset()
        self.last: Any = None
        self.forwarded = 0
        self.withheld = 0
        sink.open()

    @property
    def yielding(self) -> bool:
        """True while another producer publishes the destination topic."""
        return bool(self.others)

    def offer(self, msg: Any) -> None:
        """A message from the source side: forwarded now, or held until the others are gone."""
        self.last = msg
        if self.yielding:
            self.withheld += 1
            return
        self.sink.send(msg)
        self.forwarded += 1

    def producers(self, others: Iterable[str]) -> None:
        """The current set of other producers at the destination."""
        now = frozenset(others)
        was = self.yielding
        self.others = now
        if now and not was:
            self.sink.close()
        elif was and not now:
            self.sink.open()
            if self.last is not None:
                self.sink.send(self.last)
                self.forwarded += 1
        else:
            return
        if self.on_change is not None:
            self.on_change(bool(now), now)
