"""The player node: publishes a bag's messages again, with their timing (`omnizen bag play`).

Payloads go out unchanged, on `{ns}/<topic>` (the namespace of this node: a bag recorded
under `sbu` plays into any other). Timing follows the recording at `rate` × real time:

- by default, the log times (when the recorder received each message); the recorded
  `clock` topic, if any, is played like any other, so sim-time nodes follow it;
- with `clock = true`, the header stamps (the time each message belongs to) and the player
  drives sim time itself: it publishes `clock` at `clock_rate` Hz and before every message,
  never behind the messages it has sent, and leaves the recorded `clock` out.

`start` skips the first seconds of the bag, `topics` picks key expressions, and `loop` plays
it again from the start (with `clock`, a new loop resets sim time, as a simulator reset does).
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable, Iterator
from typing import Any

from omnizen.stack.recording.bag import BagMessage, BagReader
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import BusPublisher
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import LATCHED_TOPICS, Node, topic_key

REORDER_WINDOW = 1.0  # s: by-stamp playback sorts messages within this much of each other


def by_stamp(messages: Iterator[BagMessage], window: float = REORDER_WINDOW) -> Iterator[BagMessage]:
    """`messages` (in log-time order) in header-stamp order, with a reorder buffer of `window`
    seconds (stamps and arrival differ by a transport's latency, not by more)."""
    heap: list[tuple[float, int, BagMessage]] = []
    counter = itertools.count()
    for m in messages:
        heapq.heappush(heap, (m.publish_time, next(counter), m))
        while heap and heap[0][0] < m.publish_time - window:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


class PlayerNode(Node):
    """Plays a bag into the namespace (see the module docstring)."""

    def __init__(self, name: str = "player", **kw: Any) -> None:
        super().__init__(name, **kw)
        self.file = str(self.declare_param("file", "", "the bag to play (required)"))
        self.rate = float(self.declare_param("rate", 1.0, "playback speed, x real time"))
        self.start_offset = float(self.declare_param("start", 0.0, "s into the bag to start at"))
        topics = self.declare_param("topics", [], "key expressions to play (empty: all)")
        self.topics: list[str] | None = list(topics) or None
        self.loop = bool(self.declare_param("loop", False, "play again from the start when done"))
        self.clock_mode = bool(self.declare_param("clock", False, "publish clock from the stamps (sim time)"))
        self.clock_rate = float(self.declare_param("clock_rate", 100.0, "Hz of clock messages with clock = true"))
        if not self.file:
            raise ConfigError(f"node '{name}': param 'file' (the bag to play) is required")
        if not self.rate > 0 or not self.clock_rate > 0 or self.start_offset < 0:
            raise ConfigError(f"node '{name}': rate and clock_rate must be > 0 and start >= 0")
        self.reader = BagReader(self.file)
        self._pubs: dict[str, BusPublisher] = {}
        self._encode_clock = msgs.encoder(msgs.Clock)
        self.played = 0
        self.loops = 0

    def _pub(self, topic: str) -> BusPublisher:
        pub = self._pubs.get(topic)
        if pub is None:
            pub = self._pubs[topic] = self.bus.publisher(topic_key(self.ns, topic), latched=topic in LATCHED_TOPICS,
                                                         block=True)
        return pub

    def _publish_clock(self, t: float) -> None:
        msg = msgs.Clock(time=t)
        msg.header.stamp = t
        self._pub("clock").put(self._encode_clock(msg))

    def _messages(self) -> Iterator[BagMessage]:
        start = self.reader.summary().start + self.start_offset if self.start_offset else None
        stream = self.reader.messages(self.topics, start=start)
        if self.clock_mode:
            return by_stamp(m for m in stream if m.topic != "clock")
        return stream

    def play_once(self, until: Callable[[], bool] | None = None,
                  progress: Callable[[float, int], None] | None = None) -> int:
        """Play the bag once; returns the messages sent. Stops early on shutdown or `until()`."""
        sent = 0
        wall0 = time.monotonic()
        t0: float | None = None
        last_clock = -float("inf")
        clock_period = 1.0 / self.clock_rate
        for m in self._messages():
            if self.shutting_down or (until and until()):
                break
            t = m.publish_time if self.clock_mode else m.log_time
            if t0 is None:
                t0 = t
            while True:  # wait for the message's time, ticking the clock meanwhile
                ahead = wall0 + (t - t0) / self.rate - time.monotonic()
                if self.clock_mode:
                    now_bag = t - max(ahead, 0.0) * self.rate
                    if now_bag - last_clock >= clock_period or ahead <= 0:
                        last_clock = max(last_clock, now_bag)
                        self._publish_clock(last_clock)
                if ahead <= 0 or self.shutting_down:
                    break
                time.sleep(min(ahead, clock_period if self.clock_mode else 0.05))
            self._pub(m.topic).put(m.data)
            sent += 1
            if progress is not None:
                progress(t - t0, sent)
        self.played += sent
        self.loops += 1
        return sent

    def spin(self, until: Callable[[], bool] | None = None) -> None:
        """Play (again and again with `loop`) until done, shutdown or `until()`."""
        self.begin()
        while not self.shutting_down and not (until and until()):
            if self.play_once(until) == 0 or not self.loop:
                break
        self.log.info("played", file=self.file, messages=self.played, loops=self.loops)
