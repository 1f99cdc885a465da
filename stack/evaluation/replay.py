"""Replay a recorded run into nodes, without the simulator, and compare what they publish.

`replay_bag(bag, nodes=["fusion"])` builds the named nodes of the recorded group (the bag's
`group` metadata, or a group file), with their recorded parameters and any overrides, on one
in-memory bus in lockstep, and puts a ReplayNode (omnizen.stack.recording.replay_node) in
the simulator's place. The replay publishes the recorded messages of the topics those nodes
subscribe to and do not publish themselves (their inputs: sensors, initialpose, ...), step by
recorded step. Everything the nodes publish is collected (and, with `out`, recorded into a
new bag) and compared with the recording, topic by topic: messages matched by header stamp,
identical ones counted, and for poses the largest position and heading difference.

Under lockstep a deterministic node fed the same inputs in the same order publishes the same
messages: fusion's `state/pose` comes out identical (0 m). What bounds the difference
otherwise: replaying a node without the nodes upstream of it (say SLAM without fusion) feeds
it the recorded upstream messages at the start of each step instead of in the round they
arrived in, so its callbacks may run in another order; and a bag recorded free-running (no
lockstep) has its messages in arrival order, not in the rounds' order.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.recording.bag import BagReader
from omnizen.stack.recording.recorder_node import RecorderNode
from omnizen.stack.recording.replay_node import ReplayNode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import GroupConfig, NodeConfig, group_from_dict, load_group
from omnizen.stack.runtime.inprocess import InProcessGroup
from omnizen.stack.runtime.node import Node

# The estimators: what a replay re-runs unless told otherwise (those the group has).
ESTIMATORS = ("fusion", "localization", "mapper", "slam", "mapper_odom")
REPLAY_NODE = "replay"


@dataclass
class TopicComparison:
    """One output topic: the recording's messages against the replay's."""

    topic: str
    recorded: int = 0
    replayed: int = 0
    matched: int = 0  # replayed messages with a recorded one of the same stamp (n-th with n-th)
    identical: int = 0  # of those, equal in every field (the header seq aside)
    max_position_error_m: float | None = None  # poses: the largest |Δ(x, y)| over matched
    max_yaw_error_rad: float | None = None

    def to_json(self) -> dict[str, Any]:
        return dict(vars(self))


@dataclass
class ReplayResult:
    nodes: list[str]
    inputs: list[str]
    steps: int
    messages_in: int
    topics: dict[str, TopicComparison] = field(default_factory=dict)
    out: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {"nodes": self.nodes, "inputs": self.inputs, "steps": self.steps, "messages_in": self.messages_in,
                "topics": {k: v.to_json() for k, v in self.topics.items()}, "out": self.out}

    def summary(self) -> str:
        lines = [f"replayed {', '.join(self.nodes)} on {len(self.inputs)} recorded topics "
                 f"({self.messages_in} messages, {self.steps} steps)"]
        for c in self.topics.values():
            pose = ""
            if c.max_position_error_m is not None:
                pose = f", max pose difference {c.max_position_error_m * 1000:.3f} mm / " \
                       f"{math.degrees(c.max_yaw_error_rad or 0.0):.4f}°"
            lines.append(f"  {c.topic:<22} recorded {c.recorded:>6}  replayed {c.replayed:>6}  "
                         f"matched {c.matched:>6}  identical {c.identical:>6}{pose}")
        return "\n".join(lines)


class _Collector(Node):
    """Keeps every message the replayed nodes publish (an observer: not in the rounds)."""

    def __init__(self, topics: Iterable[str], **kw: Any) -> None:
        super().__init__("replay_collector", **kw)
        self.got: dict[str, list[msgs.Message]] = defaultdict(list)
        for topic in topics:
            self.subscribe(topic, self.got[topic].append, msgs.topic_type(topic), in_lockstep=False)


def recorded_group(reader: BagReader, group_file: str | Path | None,
                   overrides: dict[str, dict[str, Any]] | None = None) -> GroupConfig:
    """The group to replay: `group_file`, else the one the bag recorded. ConfigError if neither."""
    if group_file:
        return load_group(group_file, overrides)
    meta = reader.metadata().get("group")
    if not meta or "json" not in meta:
        raise ConfigError(f"{reader.files[0]}: the bag does not say which group ran (recorded by "
                          "`omnizen bag record`?): pass --group FILE")
    try:
        doc = json.loads(meta["json"])
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{reader.files[0]}: its group metadata is not JSON ({exc})") from exc
    return group_from_dict(doc, f"{reader.files[0]} [group]", overrides)


def _endpoints(group: InProcessGroup, role: str, names: Iterable[str]) -> set[str]:
    """Topics the named nodes declared as `role` ('pub' or 'sub'), from their liveliness tokens."""
    found: set[str] = set()
    ns = group.group.namespace
    bus = group.bus()
    for name in names:
        def seen(key: str, alive: bool) -> None:
            if alive:  # {ns}/@role/<node>/<type>/<topic...>
                found.add(key.split("/", 4)[4])

        bus.watch_tokens(f"{ns}/@{role}/{name}/**", seen)
    bus.close()
    return found


def _pose(m: msgs.Message) -> tuple[float, float, float] | None:
    if isinstance(m, msgs.Odometry | msgs.PoseEstimate):
        return float(m.pose[0]), float(m.pose[1]), float(m.pose[2])
    return None


def _same(a: msgs.Message, b: msgs.Message) -> bool:
    da, db = a.to_dict(), b.to_dict()
    da["header"].pop("seq"), db["header"].pop("seq")
    return bool(da == db)


def compare(topic: str, recorded: list[msgs.Message], replayed: list[msgs.Message]) -> TopicComparison:
    """Match the n-th message of a stamp in one list with the n-th of that stamp in the other."""
    c = TopicComparison(topic, recorded=len(recorded), replayed=len(replayed))
    by_stamp: dict[float, list[msgs.Message]] = defaultdict(list)
    for m in recorded:
        by_stamp[m.header.stamp].append(m)
    used: dict[float, int] = defaultdict(int)
    pos_err: list[float] = []
    yaw_err: list[float] = []
    for m in replayed:
        stamp = m.header.stamp
        k = used[stamp]
        if k >= len(by_stamp.get(stamp, ())):
            continue
        used[stamp] += 1
        ref = by_stamp[stamp][k]
        c.matched += 1
        c.identical += _same(m, ref)
        p, q = _pose(m), _pose(ref)
        if p is not None and q is not None:
            pos_err.append(math.hypot(p[0] - q[0], p[1] - q[1]))
            yaw_err.append(abs(wrap_angle(p[2] - q[2])))
    if pos_err:
        c.max_position_error_m = float(np.max(pos_err))
        c.max_yaw_error_rad = float(np.max(yaw_err))
    return c


def replay_bag(bag: str | Path, nodes: list[str] | None = None, group_file: str | Path | None = None,
               overrides: dict[str, dict[str, Any]] | None = None, out: str | Path | None = None,
               progress: IO[str] | None = None) -> ReplayResult:
    """Re-run `nodes` (default: the group's estimators) of a recorded run on its recorded
    inputs, in lockstep, in this process; see the module docstring."""
    reader = BagReader(bag)
    source = recorded_group(reader, group_file, overrides)
    chosen = list(nodes) if nodes else [n for n in ESTIMATORS if n in source.nodes]
    unknown = [n for n in chosen if n not in source.nodes]
    if unknown or not chosen:
        raise ConfigError(f"replay: node(s) {unknown or chosen} not in the recorded group; it has "
                          f"{sorted(source.nodes)}")
    commands = [n for n in chosen if source.nodes[n].cls is None]
    if commands:
        raise ConfigError(f"replay: {commands} run as commands, not node classes: they cannot be replayed in-process")
    bag_topics = set(reader.summary().topics)
    group = GroupConfig(name=f"replay of {source.name}", namespace=source.namespace, use_sim_time=True,
                        router="none", nodes={n: source.nodes[n] for n in chosen}, source=str(bag),
                        lockstep=True, sensors=source.sensors)
    for n in group.nodes.values():
        n.after = [a for a in n.after if a in group.nodes]
    # The inputs are known once the nodes have declared their endpoints: the replay node, the
    # group's simulator, is told them after the group is built.
    replay_cfg = {"file": str(bag), "lockstep_wait_for": chosen}

    group.nodes[REPLAY_NODE] = NodeConfig(name=REPLAY_NODE, cls="omnizen.stack.recording.replay_node:ReplayNode",
                                          command=None, params=replay_cfg)
    inproc = InProcessGroup(group)
    recorder: RecorderNode | None = None
    try:
        subs = _endpoints(inproc, "sub", chosen)
        pubs = _endpoints(inproc, "pub", chosen)
        inputs = sorted(t for t in subs - pubs if t in bag_topics and t != "clock")
        outputs = sorted(t for t in pubs if not t.startswith("@"))
        replay = inproc.simulator
        assert isinstance(replay, ReplayNode)
        replay.set_topics(inputs)
        collector = _Collector(outputs, ns=group.namespace, bus=inproc.bus(), use_sim_time=True)
        inproc.add(collector)
        if out:
            recorder = RecorderNode(ns=group.namespace, bus=inproc.bus(), use_sim_time=True,
                                    params={"file": str(out), "topics": outputs})
        if progress:
            progress.write(f"replay: {', '.join(chosen)} on {', '.join(inputs)}\n")
        inproc.run(lambda: False)
    finally:
        if recorder is not None:
            recorder.close()
        inproc.close()
    result = ReplayResult(nodes=chosen, inputs=inputs, steps=replay.steps, messages_in=replay.published,
                          out=[str(f) for f in recorder.writer.files] if recorder else [])
    recorded: dict[str, list[msgs.Message]] = defaultdict(list)
    for m in reader.messages(outputs):
        try:
            recorded[m.topic].append(m.decode())
        except Exception:  # noqa: BLE001 - a bad recorded message is just not compared
            continue
    for topic in outputs:
        if recorded.get(topic) or collector.got.get(topic):
            result.topics[topic] = compare(topic, recorded.get(topic, []), collector.got.get(topic, []))
    return result
