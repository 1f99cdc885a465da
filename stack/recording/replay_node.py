"""The replay node: a bag in the simulator's place, so nodes re-run a recorded run in lockstep.

Like the simulator (omnizen.sim.sim_node) it owns sim time and coordinates the lockstep
rounds (omnizen.stack.runtime.lockstep). Instead of stepping physics it steps through the
bag: for each recorded `clock` tick t (or, in a bag without one, each distinct stamp), it
publishes the recorded messages of `topics` stamped up to t, in recorded order, with their
recorded stamps and frames, then ticks the clock to t and runs the rounds until every node
has handled what the step caused. The nodes thus get the same inputs, at the same sim
times and in the same canonical order as in the run that was recorded, and a deterministic
node (fusion, the mapper, the localizer with its seed, SLAM) publishes the same estimates.

The node runs only in lockstep groups (in-process, as `omnizen bag replay` runs it, or
through processes with `omnizen launch --lockstep`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from omnizen.stack.recording.bag import BagMessage, BagReader
from omnizen.stack.recording.player_node import by_stamp
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError, DecodeError
from omnizen.stack.runtime.lockstep import DEFAULT_TIMEOUT, LockstepCoordinator
from omnizen.stack.runtime.node import Node, TypedPublisher


class ReplayNode(Node):
    """Replays a bag's inputs into a lockstep group (see the module docstring)."""

    owns_time = True

    def __init__(self, name: str = "replay", **kw: Any) -> None:
        super().__init__(name, **kw)
        self.file = str(self.declare_param("file", "", "the bag to replay (required)"))
        self.topics: list[str] = list(self.declare_param(
            "topics", [], "recorded topics to publish (required; or set_topics before spin)"))
        self.lockstep_timeout = float(self.declare_param("lockstep_timeout", DEFAULT_TIMEOUT,
                                                         "wall s a node may take for one lockstep round"))
        self.lockstep_wait_for: list[str] = list(self.declare_param(
            "lockstep_wait_for", [], "nodes that must take part before sim time starts"))
        if not self.file:
            raise ConfigError(f"node '{name}': param 'file' is required")
        if self.lockstep is None:
            raise ConfigError(f"node '{name}': replay runs in lockstep only (a lockstep group, or --lockstep)")
        self.reader = BagReader(self.file)
        self._pubs: dict[str, TypedPublisher[Any]] = {}
        self.clock_pub = self.publisher("clock")
        self.coordinator: LockstepCoordinator | None = None
        self.sim_time = 0.0
        self.steps = 0
        self.published = 0
        self.bad = 0
        self.done = False

    def set_topics(self, topics: list[str]) -> None:
        """The recorded topics to publish, when they are known only once the group is built
        (`omnizen bag replay` works them out from the nodes' endpoints). Call before `spin`."""
        self.topics = list(topics)

    def _publish(self, m: BagMessage) -> None:
        try:
            msg = m.decode()
        except DecodeError:
            self.bad += 1
            return
        pub = self._pubs.get(m.topic)
        if pub is None:
            pub = self._pubs[m.topic] = self.publisher(m.topic, type(msg))
        pub.publish(msg, stamp=msg.header.stamp)
        self.published += 1

    def _steps(self) -> list[float]:
        ticks = [m.publish_time for m in self.reader.messages(["clock"])]
        if not ticks:  # a bag from the robot: step at every input stamp
            ticks = [m.publish_time for m in self.reader.messages(self.topics)]
        return sorted(set(ticks))

    def spin(self, until: Callable[[], bool] | None = None) -> None:
        """Replay the bag step by step; stops at its end, on shutdown or `until()`."""
        if not self.topics:
            raise ConfigError(f"node '{self.name}': no recorded topics to publish (param 'topics')")
        self.begin()
        assert self.lockstep is not None
        coord = self.coordinator = LockstepCoordinator(self.ns, self.bus, self.lockstep, self.log,
                                                      timeout=self.lockstep_timeout)
        required = set(self.lockstep_wait_for)
        try:
            deadline = time.monotonic() + 30.0
            while not coord.wait_members(0.05, required):
                self.spin_once(0.01)
                if time.monotonic() > deadline:
                    self.log.warning("replay: starting without", nodes=sorted(required - set(coord.members())))
                    break
            inputs = by_stamp(m for m in self.reader.messages(self.topics) if m.topic != "clock")
            pending: BagMessage | None = next(inputs, None)
            for t in self._steps():
                if self.shutting_down or (until and until()):
                    break
                self.spin_once(0.0)
                while pending is not None and pending.publish_time <= t + 1e-12:
                    self._publish(pending)
                    pending = next(inputs, None)
                self.sim_time = t
                self.drive_clock(t)
                self.clock_pub.publish(msgs.Clock(time=t), stamp=t)
                coord.settle(t)
                self.steps += 1
            while pending is not None and not self.shutting_down:  # stamped after the last tick
                self._publish(pending)
                pending = next(inputs, None)
            if self.published and math.isfinite(self.sim_time):
                coord.settle(self.sim_time)
        finally:
            coord.close()
            self.done = True
            self.log.info("replayed", file=self.file, steps=self.steps, messages=self.published, bad=self.bad)
