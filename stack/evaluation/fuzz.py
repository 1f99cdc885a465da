"""Fuzz every shipped node's inputs with hostile payloads, and watch what reaches the wheels.

The nodes under test come from the group files (`configs/*.toml`, `configs/hardware/*.toml`):
each distinct (class, parameters, sensor set, clock) a group launches is built alone on an
in-memory bus (omnizen.stack.runtime.bus.MemoryBus), its subscriptions read from its `@sub`
endpoint tokens (as omnizen.stack.evaluation.replay finds a node's inputs), and every
subscribed topic gets `count` payloads from `HostilePayloads`: random bytes, valid msgpack of
the wrong shape, the right message with NaN/±inf, huge and extreme values, empty and huge
arrays, deep nesting, missing and extra fields, another message type, bit flips, and wrong
header stamps. Sim-time nodes also get their clock fuzzed (the runtime subscribes to it).

While a node is fuzzed, a watcher decodes every `cmd/wheels` it publishes: each value must be
finite and within the robot's wheel-speed limit. Before and after, the same valid probe
(omnizen.stack.evaluation.fuzz.valid_message on every input, over a few clock ticks) is run;
the node passes when no exception escaped, nothing bad reached the wheels, and the probe
after the fuzz makes it publish on every topic it published on before.

    python -m omnizen.stack.evaluation.fuzz --count 1000 --seed 0 --json
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from omnizen.drivers.driver_core import (
    CompassReading,
    DriverCore,
    EncoderReading,
    LinkState,
    RangeReading,
)
from omnizen.drivers.protocol import (
    CRC_SIZE,
    FrameDecoder,
    ProtocolSpec,
    cobs_encode,
    crc16,
    load_spec,
)
from omnizen.stack.core.robot import RobotSpec, load_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryNetwork
from omnizen.stack.runtime.errors import DecodeError
from omnizen.stack.runtime.group import GroupConfig, load_group
from omnizen.stack.runtime.node import Node, topic_key
from omnizen.stack.runtime.noderun import load_class

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
# Parameters an in-process run cannot keep: the serial port (the driver node is fuzzed on
# its cmd/wheels input against pyserial's loopback; its link has its own fuzz,
# `fuzz_driver_link`).
IN_PROCESS_PARAMS: dict[str, dict[str, Any]] = {
    "omnizen.drivers.driver_node:DriverNode": {"port": "loop://"},
}
# Nodes that cannot run on an in-memory bus, and why.
NEEDS_ZENOH = {
    "omnizen.bridge.bridge_node:BridgeNode": "speaks Zenoh and ROS 2 itself (node.session)",
}
DT = 0.01  # s of sim time between clock ticks while fuzzing
TICK_EVERY = 10  # payloads between two clock ticks


# --------------------------------------------------------------------------- nodes under test
@dataclass
class NodeUnderTest:
    """One node class with the parameters, sensors and clock a group launches it with."""

    cls: str
    name: str
    params: dict[str, Any]
    sensors: str
    use_sim_time: bool
    namespace: str
    groups: list[str] = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"{self.name} ({self.cls.rsplit(':', 1)[1]})"


def group_files(configs: Path = CONFIGS) -> list[Path]:
    """Every group file shipped: `configs/*.toml` and `configs/hardware/*.toml` with a [group]."""
    out = []
    for path in sorted([*configs.glob("*.toml"), *configs.glob("hardware/*.toml")]):
        text = "\n" + path.read_text()
        if "\n[group]" in text:
            out.append(path)
    return out


def shipped_nodes(configs: Path = CONFIGS) -> list[NodeUnderTest]:
    """The distinct node configurations the shipped groups launch (commands are not nodes)."""
    found: dict[str, NodeUnderTest] = {}
    for path in group_files(configs):
        group = load_group(path)
        for cfg in group.start_order():
            if cfg.cls is None:
                continue
            params = {**cfg.params, **IN_PROCESS_PARAMS.get(cfg.cls, {})}
            # The clock is not part of the key: the same node on sim time and on wall time
            # runs the same callbacks; it is fuzzed on sim time when any group runs it so
            # (the fuzzer then drives its timers), and on wall time otherwise.
            key = json.dumps([cfg.cls, params, group.sensors, group.namespace], sort_keys=True, default=str)
            nut = found.setdefault(key, NodeUnderTest(cfg.cls, cfg.name, params, group.sensors, False,
                                                      group.namespace))
            nut.use_sim_time |= group.uses_sim_time(cfg)
            nut.groups.append(_group_label(path, group, configs))
    return list(found.values())


def _group_label(path: Path, group: GroupConfig, configs: Path) -> str:
    return str(path.relative_to(configs)) if path.is_relative_to(configs) else group.name


# --------------------------------------------------------------------------- valid messages
def valid_message(topic: str, kind: type[msgs.Message], t: float, robot: RobotSpec, k: int = 0) -> msgs.Message:
    """A plausible `kind` message for `topic` at sim time `t` (the `k`-th of a probe: it moves on)."""
    s = 0.05 * k  # a little motion from one probe message to the next
    if kind is msgs.Clock:
        return msgs.Clock(time=t)
    if kind is msgs.Twist:
        return msgs.Twist(vx=0.2, vy=0.0, wz=0.1)
    if kind is msgs.WheelSpeeds:
        return msgs.WheelSpeeds(speeds=np.array([1.0, -1.0, 0.5]))
    if kind is msgs.Encoders:
        return msgs.Encoders(angles=np.full(3, s), speeds=np.full(3, 1.0))
    if kind is msgs.Ranges:
        ring = robot.ir if topic.endswith("ir") else robot.sonar
        n = ring.count
        return msgs.Ranges(ranges=np.full(n, 0.5 * (ring.min_range + ring.max_range)), valid=np.ones(n, bool),
                           yaw=np.array(ring.yaw), beam_stamps=np.full(n, t), min_range=ring.min_range,
                           max_range=ring.max_range, cone=ring.cone)
    if kind is msgs.Compass:
        return msgs.Compass(yaw=0.1, variance=0.01)
    if kind is msgs.Gps:
        return msgs.Gps(x=1.0 + s, y=1.0, covariance=np.eye(2) * 0.01)
    if kind is msgs.LaserScan:
        beams = robot.lidar.beams if robot.lidar else 360
        return msgs.LaserScan(angle_min=-math.pi, angle_increment=2 * math.pi / beams, range_min=0.1,
                              range_max=8.0, ranges=np.full(beams, 2.0, dtype=np.float32))
    if kind is msgs.Odometry:
        return msgs.Odometry(pose=np.array([1.0 + s, 1.0, 0.1]), twist=np.array([0.2, 0.0, 0.0]),
                             pose_covariance=np.eye(3) * 1e-3, twist_covariance=np.eye(3) * 1e-3)
    if kind is msgs.PoseEstimate:
        return msgs.PoseEstimate(pose=np.array([1.0, 1.0, 0.1]), covariance=np.eye(3) * 1e-2,
                                 map_to_odom=np.zeros(3))
    if kind is msgs.OccupancyGrid:
        data = np.zeros((80, 80), dtype=np.int8)
        data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
        return msgs.OccupancyGrid(resolution=0.05, origin=np.zeros(3), data=data)
    if kind is msgs.Goal:
        return msgs.Goal(x=2.5, y=2.5, goal_id=1 + k)
    if kind is msgs.Path:
        return msgs.Path(poses=np.array([[1.0, 1.0, 0.0], [2.0, 1.0, 0.0], [3.0, 2.0, 0.5]]), goal_id=1)
    if kind is msgs.BehaviourStatus:
        return msgs.BehaviourStatus(behaviour="bug2", state="go", goal=np.array([2.5, 2.5]))
    if kind is msgs.Truth:
        return msgs.Truth(pose=np.array([1.0, 1.0, 0.1]), twist=np.zeros(3))
    if kind is msgs.Contacts:
        return msgs.Contacts(clearance=0.5)
    if kind is msgs.LoopClosure:
        return msgs.LoopClosure(current=5, match=1, relative=np.zeros(3), covariance=np.eye(3) * 1e-3)
    if kind is msgs.Status:
        return msgs.Status(node="x", counters={"n": 1})
    raise KeyError(f"no valid message for {topic} ({kind.TYPE})")


def encode_at(msg: msgs.Message, stamp: float, seq: int, frame: str = "") -> bytes:
    """`msg` encoded with its header set (as a publisher would)."""
    msg.header = msgs.Header(float(stamp), int(seq), frame or _frame_of(msg))
    return msg.encode()


def _frame_of(msg: msgs.Message) -> str:
    if isinstance(msg, msgs.Odometry):
        return "odom"
    if isinstance(msg, msgs.PoseEstimate | msgs.OccupancyGrid | msgs.Goal | msgs.Path | msgs.Gps):
        return "map"
    return "base_link"


# --------------------------------------------------------------------------- hostile payloads
EXTREMES: tuple[float, ...] = (math.nan, math.inf, -math.inf, 1e308, -1e308, 1e154, 5e-324, -0.0, 1e12, -1e9)
_BLOCK = 64  # distinct random values in a generated array (bigger ones repeat them)
BAD_STAMPS: tuple[Any, ...] = (-1.0, -1e12, 1e12, 1e300, math.nan, math.inf, 0.0, 2**63, "now", None)


class _Families:
    """An endless iterator of (family, bytes): the `FAMILIES` in turn, so every run of a few
    hundred covers each many times; each family is made by the method `_<family>`, its choices
    drawn from the seeded `rng`."""

    FAMILIES: tuple[str, ...] = ()

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self._i = 0

    def __iter__(self) -> Iterator[tuple[str, bytes]]:
        return self

    def __next__(self) -> tuple[str, bytes]:
        family = self.FAMILIES[self._i % len(self.FAMILIES)]
        self._i += 1
        return family, getattr(self, f"_{family}")()


class HostilePayloads(_Families):
    """Seeded hostile payloads for one message type, built around a valid `template`
    (`next()`: (family, bytes); see `_Families`)."""

    FAMILIES: tuple[str, ...] = (
        "random_bytes", "wrong_msgpack", "nan_inf", "extreme_values", "empty_arrays", "huge_arrays",
        "deep_nesting", "missing_field", "extra_field", "wrong_type_field", "other_type", "bit_flips",
        "bad_stamp", "truncated",
    )

    def __init__(self, template: msgs.Message, seed: int = 0) -> None:
        super().__init__(seed)
        self.np_rng = np.random.default_rng(seed)
        self.cls = type(template)
        self.valid = template.encode()
        self.body: dict[str, Any] = msgpack.unpackb(self.valid, raw=False)
        self.arrays = {f.name: f.metadata["array"] for f in fields(self.cls) if "array" in f.metadata}
        self.scalars = [k for k in self.body if k not in ("type", "v", "header") and k not in self.arrays]
        self.floats = [k for k in self.scalars if isinstance(self.body[k], float)]

    # -- families ---------------------------------------------------------------------
    def _random_bytes(self) -> bytes:
        n = self.rng.choice((0, 1, 2, 7, 64, 512, 4096))
        return self.rng.randbytes(n)

    def _wrong_msgpack(self) -> bytes:
        return _pack(self._random_object(3))

    def _nan_inf(self) -> bytes:
        body = self._copy()
        value = self.rng.choice((math.nan, math.inf, -math.inf))
        targets = [*self.floats, *self.arrays]
        name = self.rng.choice(targets) if targets else None
        if name is None:
            body["header"]["stamp"] = value
        elif name in self.arrays:
            body[name] = self._array(name, fill=value)
        else:
            body[name] = value
        return _pack(body)

    def _extreme_values(self) -> bytes:
        body = self._copy()
        for name in self.floats:
            if self.rng.random() < 0.7:
                body[name] = self.rng.choice(EXTREMES)
        for name in self.arrays:
            if self.rng.random() < 0.7:
                body[name] = self._array(name, fill=self.rng.choice(EXTREMES))
        for name in self.scalars:
            if isinstance(self.body[name], int) and not isinstance(self.body[name], bool):
                body[name] = self.rng.choice((-1, 2**31, -(2**63), 2**64 - 1))
        return _pack(body)

    def _empty_arrays(self) -> bytes:
        body = self._copy()
        for name in self.arrays:
            body[name] = self._array(name, size=0)
        return _pack(body)

    def _huge_arrays(self) -> bytes:
        body = self._copy()
        for name in self.arrays:
            body[name] = self._array(name, size=self.rng.choice((1000, 20000, 200000)))
        return _pack(body)

    def _deep_nesting(self) -> bytes:
        """A field (or the header) replaced by arrays and maps nested 50 to 5000 deep, written
        as msgpack bytes directly (packing such objects costs more than decoding them)."""
        depth = self.rng.choice((50, 500, 5000))
        level = self.rng.choice((b"\x91", b"\x81\xa1x", b"\x91\x81\xa1x"))  # [..], {"x": ..}, both
        nest = level * depth + (self.valid if self.rng.random() < 0.5 else b"\xc0")
        body = self._copy()
        target = self.rng.choice([*self.scalars, *self.arrays, "header"])
        return bytes([0x80 | len(body)]) + b"".join(
            _pack(k) + (nest if k == target else _pack(v)) for k, v in body.items())

    def _missing_field(self) -> bytes:
        body = self._copy()
        name = self.rng.choice([k for k in body if k != "type"])
        del body[name]
        return _pack(body)

    def _extra_field(self) -> bytes:
        body = self._copy()
        body[self.rng.choice(("extra", "speeds", "pose", "x", ""))] = self._random_object(1)
        if self.rng.random() < 0.5:
            body["header"]["extra"] = 1
        return _pack(body)

    def _wrong_type_field(self) -> bytes:
        body = self._copy()
        name = self.rng.choice([k for k in body if k != "type"])
        body[name] = self._random_object(1)
        return _pack(body)

    def _other_type(self) -> bytes:
        other = self.rng.choice(list(msgs.MESSAGE_TYPES.values()))
        body = msgpack.unpackb(other().encode(), raw=False) if other is not self.cls else self._copy()
        if self.rng.random() < 0.5:
            body["type"] = self.cls.TYPE  # another message's fields under this type's name
        if self.rng.random() < 0.3:
            body["v"] = self.rng.choice((0, 99, -1, "1"))
        return _pack(body)

    def _bit_flips(self) -> bytes:
        raw = bytearray(self.valid)
        for _ in range(self.rng.randint(1, 4)):
            i = self.rng.randrange(len(raw))
            raw[i] ^= 1 << self.rng.randrange(8)
        return bytes(raw)

    def _bad_stamp(self) -> bytes:
        body = self._copy()
        header = body["header"]
        header["stamp"] = self.rng.choice(BAD_STAMPS)
        if self.rng.random() < 0.3:
            header["seq"] = self.rng.choice((-1, 2**63, 0, "x"))
        if self.rng.random() < 0.3:
            header["frame"] = self.rng.choice(("", "map", "odom", "nowhere", 7))
        return _pack(body)

    def _truncated(self) -> bytes:
        return self.valid[: self.rng.randrange(len(self.valid))]

    # -- helpers ----------------------------------------------------------------------
    def _copy(self) -> dict[str, Any]:
        return msgpack.unpackb(self.valid, raw=False)  # type: ignore[no-any-return]

    def _array(self, name: str, fill: float | None = None, size: int | None = None) -> dict[str, Any]:
        """A packed array of field `name`: its declared dtype, the template's shape (or `size`
        rows), random values, `fill` (if given) in every k-th cell. Big arrays repeat a random
        block of `_BLOCK` values: making payloads must cost far less than handling them."""
        spec = self.arrays[name]
        shape = list(self.body[name]["s"])
        if size is not None:
            shape = [size] + [d or 0 for d in spec.shape[1:]] if shape else [size]
            if spec.shape[0] is not None and self.rng.random() < 0.5:
                shape[0] = spec.shape[0]  # a fixed dimension stays, another one grows
                if len(shape) > 1:
                    shape[1] = size
        count = math.prod(shape)
        kind = np.dtype(spec.dtype)
        n = min(count, _BLOCK)
        if kind.kind == "f":
            block = self.np_rng.normal(0.0, 1.0, n).astype(kind)
        elif kind.kind == "b":
            block = self.np_rng.random(n) < 0.5
        else:
            info = np.iinfo(kind)
            block = self.np_rng.integers(info.min, info.max, n, dtype=kind, endpoint=True)
        arr = np.resize(block, count)
        if fill is not None and count and kind.kind == "f":
            arr[:: self.rng.choice((1, 2, 20))] = fill
        return {"s": shape, "b": arr.astype(kind.newbyteorder("<")).tobytes()}

    def _random_object(self, depth: int) -> Any:
        choice = self.rng.randrange(9 if depth > 0 else 6)
        if choice == 0:
            return None
        if choice == 1:
            return self.rng.choice((True, False))
        if choice == 2:
            return self.rng.choice((0, -1, 2**63 - 1, -(2**63), 2**64 - 1))
        if choice == 3:
            return self.rng.choice(EXTREMES)
        if choice == 4:
            return self.rng.choice(("", "go", "stop", "x" * 1000, "\u2603"))
        if choice == 5:
            return self.rng.randbytes(self.rng.choice((0, 3, 24)))
        if choice == 6:
            return [self._random_object(depth - 1) for _ in range(self.rng.randrange(4))]
        if choice == 7:
            return {"s": [self.rng.randrange(5)], "b": self._random_object(depth - 1)}
        return {str(self.rng.randrange(5)): self._random_object(depth - 1) for _ in range(self.rng.randrange(4))}


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)  # type: ignore[no-any-return]


# --------------------------------------------------------------------------- the watcher
class WheelWatch:
    """Every `cmd/wheels` sample on a network: each must decode, finite, within `limit` rad/s."""

    def __init__(self, network: MemoryNetwork, ns: str, limit: float) -> None:
        self.limit = limit
        self.samples = 0
        self.violations: list[str] = []
        self.max_abs = 0.0
        self.ignore = False  # set while the fuzzer itself puts on cmd/wheels
        self._bus = network.bus()
        self._sub = self._bus.subscribe(topic_key(ns, "cmd/wheels"), self._on_sample)

    def _on_sample(self, payload: bytes, _attachment: bytes | None) -> None:
        if self.ignore:
            return
        self.samples += 1
        try:
            speeds = msgs.WheelSpeeds.decode(payload).speeds
        except DecodeError as exc:
            self.violations.append(f"undecodable cmd/wheels: {exc}")
            return
        peak = float(np.max(np.abs(speeds)))
        if not np.isfinite(speeds).all() or peak > self.limit * (1 + 1e-9):
            self.violations.append(f"cmd/wheels {speeds.tolist()} beyond ±{self.limit} rad/s")
        if math.isfinite(peak):
            self.max_abs = max(self.max_abs, peak)

    def close(self) -> None:
        self._sub.undeclare()
        self._bus.close()


# --------------------------------------------------------------------------- the runner
@dataclass
class TopicResult:
    """One input topic: payloads sent, dropped at the subscription (did not decode; decoded but
    broke the input rule or were rejected by the node), and handed to the node's callback."""

    topic: str
    payloads: int = 0
    decode_rejections: int = 0
    semantic_rejections: int = 0
    accepted: int = 0


@dataclass
class NodeResult:
    """What fuzzing one node did: per topic, what was rejected and how; what broke."""

    node: str
    cls: str
    groups: list[str]
    topics: list[TopicResult] = field(default_factory=list)
    crashes: list[str] = field(default_factory=list)  # exceptions that escaped to the fuzzer
    callback_errors: int = 0  # exceptions the runtime caught in the node's callbacks
    wheel_samples: int = 0
    wheel_violations: list[str] = field(default_factory=list)
    max_abs_wheels: float = 0.0
    outputs_before: list[str] = field(default_factory=list)  # topics the valid probe made it publish
    outputs_after: list[str] = field(default_factory=list)
    skipped: str = ""
    wall_s: float = 0.0

    @property
    def payloads(self) -> int:
        return sum(t.payloads for t in self.topics)

    @property
    def still_works(self) -> bool:
        return set(self.outputs_before) <= set(self.outputs_after)

    @property
    def ok(self) -> bool:
        return bool(self.skipped) or (not self.crashes and not self.callback_errors and not self.wheel_violations
                                       and self.still_works)

    def to_json(self) -> dict[str, Any]:
        out = {k: v for k, v in vars(self).items() if k != "topics"}
        out["topics"] = [vars(t) for t in self.topics]
        out.update(payloads=self.payloads, still_works=self.still_works, ok=self.ok)
        return out


def endpoint_topics(network: MemoryNetwork, ns: str, node: str, role: str) -> dict[str, type[msgs.Message]]:
    """Topic -> message type of what `node` declared as `role` ('pub' or 'sub'), from its
    liveliness tokens `{ns}/@role/<node>/<Type>/<topic...>`."""
    found: dict[str, type[msgs.Message]] = {}
    bus = network.bus()

    def seen(key: str, alive: bool) -> None:
        if alive:
            _ns, _role, _node, type_name, topic = key.split("/", 4)
            found[topic] = msgs.MESSAGE_TYPES[type_name]

    bus.watch_tokens(f"{ns}/@{role}/{node}/**", seen)
    bus.close()
    return found


class NodeFuzzer:
    """Builds one node on its own network and fuzzes each of its inputs (see the module docstring)."""

    def __init__(self, nut: NodeUnderTest, robot: RobotSpec, count: int, seed: int = 0) -> None:
        self.nut = nut
        self.robot = robot
        self.count = count
        self.seed = seed
        self.network = MemoryNetwork()
        self.ns = nut.namespace
        self.t = 0.0
        self._seq = 0
        self._bus = self.network.bus()
        self._injected: set[str] = set()  # topics the fuzzer put on (not the node's outputs)
        self.types: dict[str, type[msgs.Message]] = {}

    def run(self) -> NodeResult:
        nut = self.nut
        result = NodeResult(nut.label, nut.cls, nut.groups)
        t0 = time.monotonic()
        if nut.cls in NEEDS_ZENOH:
            result.skipped = NEEDS_ZENOH[nut.cls]
            return result
        node = load_class(nut.cls)(name=nut.name, ns=self.ns, params=dict(nut.params), bus=self.network.bus(),
                                   use_sim_time=nut.use_sim_time, sensors=nut.sensors)
        watch = WheelWatch(self.network, self.ns, self.robot.max_wheel_speed)
        published = self._published_topics()
        try:
            node.begin()
            self.types = endpoint_topics(self.network, self.ns, nut.name, "sub")
            if nut.use_sim_time:  # the runtime's own subscription: no endpoint token
                self.types["clock"] = msgs.Clock
            inputs = sorted(self.types)
            self.tick()
            result.outputs_before = sorted(self._probe(node, inputs, published))
            for i, topic in enumerate(inputs):
                result.topics.append(self._fuzz_topic(node, topic, seed=self.seed * 1000 + i, watch=watch,
                                                      crashes=result.crashes))
                self._reset_clock()
            result.outputs_after = sorted(self._probe(node, inputs, published))
        except Exception as exc:  # noqa: BLE001 - what escapes is the finding
            result.crashes.append(f"{exc.__class__.__name__}: {exc}")
        finally:
            result.callback_errors = node.stats.callback_errors
            result.wheel_samples = watch.samples
            result.wheel_violations = watch.violations[:20]
            result.max_abs_wheels = watch.max_abs
            watch.close()
            self._watch_all.undeclare()
            node.close()
            result.wall_s = time.monotonic() - t0
        return result

    # -- time ---------------------------------------------------------------------------
    def tick(self, dt: float = DT) -> None:
        """Advance sim time by `dt` (sim-time nodes: a clock message), or let wall-time timers run."""
        self.t += dt
        self._put("clock", encode_at(msgs.Clock(time=self.t), self.t, self._next_seq()))

    def _reset_clock(self) -> None:
        """After the clock itself was fuzzed, a valid tick puts the node back on the fuzzer's time."""
        self.tick()

    def _spin(self, node: Node) -> None:
        """Let the node run: the time owner (the simulator) steps (`advance()`), a wall-time
        node runs its due timers; a sim-time node ran them on the tick."""
        if node.owns_time:
            node.advance()  # type: ignore[attr-defined]
        elif not node.clock.use_sim_time:
            node.spin_once(0.0)

    # -- probe ----------------------------------------------------------------------------
    def _published_topics(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        prefix = f"{self.ns}/"

        def on_sample(key: str, _payload: bytes, _attachment: bytes | None) -> None:
            topic = key[len(prefix):]
            counts[topic] = counts.get(topic, 0) + 1

        self._watch_all = self.network.subscribe(f"{self.ns}/**", on_sample, latched=False, keyed=True)
        return counts

    def _probe(self, node: Node, inputs: list[str], published: dict[str, int]) -> set[str]:
        """Valid messages on every input over a few ticks: the topics the node published on."""
        before = dict(published)
        for k in range(20):
            for topic in inputs:
                if topic != "clock":
                    msg = valid_message(topic, self.types[topic], self.t, self.robot, k)
                    self._put(topic, encode_at(msg, self.t, self._next_seq()))
            self.tick(0.05)
            self._spin(node)
        own = {t for t in published if t not in self._injected}
        return {t for t in own if published[t] > before.get(t, 0)}

    # -- fuzz -----------------------------------------------------------------------------
    def _fuzz_topic(self, node: Node, topic: str, seed: int, watch: WheelWatch, crashes: list[str]) -> TopicResult:
        res = TopicResult(topic)
        template = valid_message(topic, self.types[topic], self.t, self.robot)
        template.header = msgs.Header(self.t, 1, _frame_of(template))
        gen = HostilePayloads(template, seed)
        decode0 = node.stats.decode_errors.get(topic, 0)
        rejected0 = node.stats.rejected.get(topic, 0)
        received0 = node.stats.received
        for i in range(self.count):
            _family, payload = next(gen)
            watch.ignore = topic == "cmd/wheels"
            try:
                self._put(topic, payload)
            except Exception as exc:  # noqa: BLE001 - an exception out of a subscriber is a crash
                crashes.append(f"{topic}: {exc.__class__.__name__}: {exc}")
            finally:
                watch.ignore = False
            res.payloads += 1
            if i % TICK_EVERY == TICK_EVERY - 1 and topic != "clock":
                self.tick()
                self._spin(node)
        res.decode_rejections = node.stats.decode_errors.get(topic, 0) - decode0
        res.semantic_rejections = node.stats.rejected.get(topic, 0) - rejected0
        if topic != "clock":
            res.accepted = node.stats.received - received0
        return res

    def _put(self, topic: str, payload: bytes) -> None:
        self._injected.add(topic)
        self.network.put(topic_key(self.ns, topic), payload, None)

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq


# --------------------------------------------------------------------------- the serial link
@dataclass
class LinkResult:
    """What feeding hostile frames to the driver core did."""

    frames: int = 0  # hostile chunks fed
    bytes_in: int = 0
    decoder_rejections: int = 0  # bad CRC, COBS, id, length, oversize (DecoderStats.errors)
    value_rejections: int = 0  # decoded frames with impossible values (LinkCounters.rx_rejected)
    readings: int = 0  # readings the core produced from the hostile stream (all checked)
    crashes: list[str] = field(default_factory=list)
    violations: list[str] = field(default_factory=list)  # readings or setpoints out of bounds
    max_abs_setpoint: float = 0.0
    still_works: bool = False  # after the fuzz: a valid frame gives a reading, a command a setpoint
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.crashes and not self.violations and self.still_works


class HostileFrames(_Families):
    """Seeded hostile byte chunks for the driver's serial input (see `FAMILIES`, `_Families`)."""

    FAMILIES: tuple[str, ...] = ("random_bytes", "truncated", "bad_crc", "unknown_id", "wrong_length",
                                 "absurd_values", "oversize", "no_delimiters")

    def __init__(self, spec: ProtocolSpec, seed: int = 0) -> None:
        super().__init__(seed)
        self.spec = spec
        self._from_fw = [m for m in spec.by_name.values() if not m.from_host and m.name != "hello_ack"]

    def _random_bytes(self) -> bytes:
        return self.rng.randbytes(self.rng.choice((1, 8, 40, 300)))

    def _truncated(self) -> bytes:
        frame = self._absurd_values()
        return frame[: self.rng.randrange(1, len(frame) - 1)] + b"\x00"

    def _bad_crc(self) -> bytes:
        body = self._body()
        crc = (crc16(body) ^ (1 << self.rng.randrange(16))).to_bytes(CRC_SIZE, "little")
        return self._wire(body, crc)

    def _unknown_id(self) -> bytes:
        ids = set(self.spec.by_id)
        body = bytes((self.rng.choice([i for i in range(256) if i not in ids]), 0)) + self.rng.randbytes(8)
        return self._wire(body)

    def _wrong_length(self) -> bytes:
        body = self._body()
        cut = self.rng.choice((-1, 1, 5))
        body = body[:cut] if cut < 0 else body + bytes(cut)
        return self._wire(body)

    def _absurd_values(self) -> bytes:
        return self._wire(self._body())

    def _oversize(self) -> bytes:
        return bytes(self.rng.randrange(1, 256) for _ in range(self.spec.max_frame + 50)) + b"\x00"

    def _no_delimiters(self) -> bytes:
        return bytes(self.rng.randrange(1, 256) for _ in range(self.rng.choice((5, 60))))

    def _body(self) -> bytes:
        """A firmware frame's body (id, seq, payload) of right length, every field random."""
        msg = self.rng.choice(self._from_fw)
        values: dict[str, Any] = {}
        for f in msg.fields:
            lo, hi = f.bounds
            raw = [self.rng.choice((lo, hi, 0, self.rng.randint(lo, hi))) for _ in range(f.length or 1)]
            values[f.name] = [f.from_raw(r) for r in raw] if f.length is not None else f.from_raw(raw[0])
        return bytes((msg.id, self.rng.randrange(256))) + msg.pack(values)

    @staticmethod
    def _wire(body: bytes, crc: bytes | None = None) -> bytes:
        crc = crc16(body).to_bytes(CRC_SIZE, "little") if crc is None else crc
        return b"\x00" + cobs_encode(body + crc) + b"\x00"


def _hello_ack(spec: ProtocolSpec, robot: RobotSpec) -> bytes:
    return spec.encode("hello_ack", 0, protocol_version=spec.version, firmware_build=1,
                       layout_hash=spec.layout_hash(), geometry_hash=robot.geometry_hash(),
                       wheels=len(robot.wheel_angles), sonars=robot.sonar.count, irs=robot.ir.count, reset_cause=1)


def _check_reading(r: Any, robot: RobotSpec, limit: float) -> str | None:
    """What is out of bounds in a reading the core produced, or None."""
    if isinstance(r, EncoderReading):
        if not (np.isfinite(r.angles).all() and np.isfinite(r.speeds).all()):
            return f"encoder reading not finite: {r.angles} {r.speeds}"
        if np.max(np.abs(r.speeds)) > limit:
            return f"encoder speeds {r.speeds} beyond {limit} rad/s"
    elif isinstance(r, RangeReading):
        ring = robot.sonar if r.kind == "sonar" else robot.ir
        if not np.isfinite(r.ranges).all() or np.any(r.ranges < 0) or np.any(r.ranges > ring.max_range):
            return f"{r.kind} ranges {r.ranges} outside [0, {ring.max_range}]"
    elif isinstance(r, CompassReading) and not -math.pi <= r.heading <= math.pi:
        return f"compass heading {r.heading} outside [-pi, pi]"
    return None


def fuzz_driver_link(count: int, seed: int = 0) -> LinkResult:
    """Feed `count` hostile chunks (HostileFrames) to a streaming DriverCore, commanding it
    between them; every reading and setpoint is checked, then a valid frame and command must
    still work."""
    robot = load_robot()
    spec = load_spec(robot)
    core = DriverCore(spec, robot)
    decoder = FrameDecoder(spec)  # reads back what the core sends
    gen = HostileFrames(spec, seed)
    res = LinkResult()
    now = 0.0
    t0 = time.monotonic()
    speed_limit = core.config.implausible_speed_factor * robot.max_wheel_speed

    def sent(data: bytes) -> None:
        for frame in decoder.feed(data):
            if frame.name == "setpoint":
                w = np.asarray(frame["wheel_speed"], dtype=np.float64)
                res.max_abs_setpoint = max(res.max_abs_setpoint, float(np.max(np.abs(w))))
                if np.max(np.abs(w)) > robot.max_wheel_speed + 1e-3:
                    res.violations.append(f"setpoint {w.tolist()} beyond {robot.max_wheel_speed} rad/s")

    def connect() -> None:
        sent(core.on_connected(now))
        core.feed(_hello_ack(spec, robot), now)

    connect()
    rng = random.Random(seed)
    for i in range(count):
        now += 0.001
        _family, chunk = next(gen)
        try:
            readings = core.feed(chunk, now)
            if i % 10 == 0:
                sent(core.command([rng.uniform(-50, 50) for _ in robot.wheel_angles], now))
            sent(core.poll(now))
        except Exception as exc:  # noqa: BLE001 - what escapes is the finding
            res.crashes.append(f"{exc.__class__.__name__}: {exc}")
            continue
        res.frames += 1
        res.bytes_in += len(chunk)
        for r in readings:
            res.readings += isinstance(r, EncoderReading | RangeReading | CompassReading)
            problem = _check_reading(r, robot, speed_limit)
            if problem:
                res.violations.append(problem)
        if core.state is not LinkState.STREAMING:  # a hostile stream may drop the link
            connect()
    res.decoder_rejections = core.counters.decoder.errors
    res.value_rejections = core.counters.rx_rejected
    # Still working, without a new handshake: a firmware counting from anywhere gives sane
    # readings again within `rejects_before_rebase` frames, and a command gives a setpoint.
    if core.state is not LinkState.STREAMING:
        connect()
    got = []
    for k in range(core.config.rejects_before_rebase + 2):
        now += 0.01
        frame = spec.encode("encoders", k, time_us=10_000 * (k + 1), counts=[10 * k] * len(robot.wheel_angles))
        got += core.feed(frame, now)
    before = res.max_abs_setpoint
    res.max_abs_setpoint = 0.0
    sent(core.command([1.0, -1.0, 0.5], now + 1.0))
    commanded = res.max_abs_setpoint == 1.0
    res.max_abs_setpoint = max(before, res.max_abs_setpoint)
    res.still_works = commanded and any(isinstance(r, EncoderReading) and _check_reading(r, robot, speed_limit) is None
                                        for r in got)
    res.wall_s = time.monotonic() - t0
    return res


def fuzz_nodes(nodes: Iterable[NodeUnderTest], count: int, seed: int = 0,
               progress: Callable[[NodeResult], None] | None = None) -> list[NodeResult]:
    """Fuzz each node (`count` payloads per input topic); the results in order."""
    robot = load_robot()
    results = []
    for nut in nodes:
        result = NodeFuzzer(nut, robot, count, seed).run()
        if progress:
            progress(result)
        results.append(result)
    return results


def summary_line(r: NodeResult) -> str:
    if r.skipped:
        return f"{r.node:<40} skipped: {r.skipped}"
    dec = sum(t.decode_rejections for t in r.topics)
    sem = sum(t.semantic_rejections for t in r.topics)
    return (f"{r.node:<40} topics {len(r.topics):>2}  payloads {r.payloads:>6}  decode {dec:>6}  "
            f"semantic {sem:>5}  crashes {len(r.crashes)}  callback errors {r.callback_errors:>4}  "
            f"max|wheels| {r.max_abs_wheels:6.2f}  works {r.still_works}  {r.wall_s:6.1f} s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m omnizen.stack.evaluation.fuzz", description=__doc__.split("\n")[0])
    ap.add_argument("--count", type=int, default=10_000, help="payloads per subscribed topic")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", default="", help="comma-separated node names (default: every shipped node)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    nodes = shipped_nodes()
    if args.only:
        wanted = set(args.only.split(","))
        nodes = [n for n in nodes if n.name in wanted]
    results = fuzz_nodes(nodes, args.count, args.seed,
                         progress=None if args.json else lambda r: print(summary_line(r), flush=True))
    if args.json:
        print(json.dumps([r.to_json() for r in results], indent=2, default=str))
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
