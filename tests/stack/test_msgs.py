"""Message schemas: round trips, and nothing but DecodeError from bad bytes."""

from __future__ import annotations

import contextlib
import math
from dataclasses import fields
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import DecodeError

# Non-finite fields that may be NaN but not inf: a goal's heading is one, or NaN (any).
NAN_ONLY = {(msgs.Goal, "yaw")}
finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e6, max_value=1e6)
angle = st.floats(min_value=-math.pi, max_value=math.pi)


def _array_strategy(spec: msgs.ArraySpec) -> st.SearchStrategy[np.ndarray]:
    dims = [st.integers(0, 6) if d is None else st.just(d) for d in spec.shape]
    kind = np.dtype(spec.dtype).kind

    def fill(shape: tuple[int, ...]) -> st.SearchStrategy[np.ndarray]:
        n = math.prod(shape)
        if kind == "b":
            elems: st.SearchStrategy[Any] = st.booleans()
        elif kind == "i":
            elems = st.integers(-1, 100)
        else:
            elems = st.floats(allow_nan=False, allow_infinity=not spec.finite, width=32)
        return st.lists(elems, min_size=n, max_size=n).map(
            lambda v: np.asarray(v, dtype=spec.dtype).reshape(shape)
        )

    return st.tuples(*dims).flatmap(fill)


def message_strategy(cls: type[msgs.Message]) -> st.SearchStrategy[msgs.Message]:
    """Valid instances of any message class, derived from its schema."""
    arrays = msgs._arrays(cls)
    scalars = msgs._scalars(cls)
    parts: dict[str, st.SearchStrategy[Any]] = {}
    for name, spec in arrays.items():
        parts[name] = _array_strategy(spec)
    for name, (kind, is_finite) in scalars.items():
        if kind is float:
            specials = [st.just(math.nan)] if (cls, name) in NAN_ONLY else [st.just(math.inf), st.just(math.nan)]
            parts[name] = finite if is_finite else st.one_of(finite, *specials)
        elif kind is int:
            parts[name] = st.integers(0, 2**31)
        elif kind is str:
            parts[name] = st.text(max_size=12)
        elif kind is bool:
            parts[name] = st.booleans()
        elif kind is dict:
            parts[name] = st.dictionaries(st.text(max_size=5), finite, max_size=3)
    header = st.builds(msgs.Header, stamp=finite, seq=st.integers(0, 2**40), frame=st.text(max_size=8))

    def build(values: dict[str, Any], h: msgs.Header) -> msgs.Message:
        # Values that the per-type invariants constrain are drawn freely, then fixed up here.
        if cls is msgs.Ranges:
            n = len(values["ranges"])
            values["valid"] = values["valid"][:n] if len(values["valid"]) >= n else np.ones(n, bool)
            values["yaw"] = np.zeros(n)
            stamps = values["beam_stamps"]
            values["beam_stamps"] = stamps[:n] if len(stamps) >= n and len(stamps) % 2 else np.zeros(0)
            values["min_range"], values["max_range"] = sorted(abs(v) for v in (values["min_range"], values["max_range"]))
        if cls in (msgs.Compass,):
            values["yaw"] = math.remainder(values["yaw"], 2 * math.pi)
            values["variance"] = abs(values["variance"])
        if cls is msgs.Odometry:
            values["pose"][2] = math.remainder(values["pose"][2], 2 * math.pi)
        if cls is msgs.OccupancyGrid:
            values["resolution"] = min(abs(values["resolution"]) + 0.01, 100.0)  # 1 mm to 100 m
        if cls is msgs.Goal:
            values["command"] = "go"
        if cls is msgs.BehaviourStatus:
            values["outcome"] = "reached"
        if cls is msgs.Status:
            values["level"] = "warn"
        return cls(header=h, **values)

    return st.tuples(st.fixed_dictionaries(parts), header).map(lambda p: build(*p))


def assert_same(a: msgs.Message, b: msgs.Message) -> None:
    assert type(a) is type(b)
    assert a.header == b.header
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape
            np.testing.assert_array_equal(x, y)
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y)
        else:
            assert x == y, f.name


ALL_TYPES = sorted(msgs.MESSAGE_TYPES.values(), key=lambda c: c.TYPE)


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.TYPE)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_round_trip_every_type(cls: type[msgs.Message], data: st.DataObject) -> None:
    msg = data.draw(message_strategy(cls))
    back = msgs.decode(msg.encode())
    assert_same(msg, back)


def test_scans_carry_rep117_special_ranges() -> None:
    ranges = np.array([1.5, np.inf, -np.inf, np.nan], np.float32)  # no return, too close, invalid
    back = msgs.LaserScan.decode(msgs.LaserScan(ranges=ranges).encode())
    assert np.array_equal(back.ranges, ranges, equal_nan=True)


def test_arrays_travel_as_packed_binary_not_lists() -> None:
    scan = msgs.LaserScan(ranges=np.linspace(0.1, 8, 360, dtype=np.float32))
    body = msgpack.unpackb(scan.encode())
    assert isinstance(body["ranges"]["b"], bytes)
    assert len(body["ranges"]["b"]) == 360 * 4


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_raise_only_decode_error(payload: bytes) -> None:
    with pytest.raises(DecodeError):
        msgs.decode(payload)


def _mutations(body: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for key in list(body):
        d = dict(body)
        del d[key]
        out.append(d)  # missing field
        for bad in (None, "x", 1.5, -3, [], {}, b"\x00", math.nan, math.inf, True):
            d = dict(body)
            d[key] = bad
            out.append(d)  # wrong type / value
    extra = dict(body)
    extra["bogus"] = 1
    out.append(extra)  # unknown field
    return out


@pytest.mark.parametrize(
    "msg",
    [
        msgs.Twist(vx=0.1),
        msgs.Ranges(ranges=[1.0, 2.0, 3.0], valid=[True, True, False], yaw=[0.0, 1.0, 2.0],
                    beam_stamps=[0.1, 0.2, 0.3], max_range=4.0),
        msgs.Odometry(pose=[1, 2, 0.5]),
        msgs.OccupancyGrid(data=np.zeros((4, 5), np.int8)),
        msgs.BehaviourStatus(behaviour="bug2", outcome="reached"),
    ],
    ids=lambda m: m.TYPE,
)
def test_every_field_mutation_raises_only_decode_error(msg: msgs.Message) -> None:
    body = msgpack.unpackb(msg.encode())
    for mutated in _mutations(body):
        payload = msgpack.packb(mutated, use_bin_type=True)
        try:
            back = msgs.decode(payload)
        except DecodeError:
            continue
        # The few mutations that stay valid (e.g. an int where a float goes) must decode sanely.
        assert type(back) is type(msg)


def test_ranges_say_when_each_beam_was_measured_and_which_are_new() -> None:
    def sonar(sent: float, stamps: list[float]) -> msgs.Ranges:
        m = msgs.Ranges(ranges=[1.0, 2.0, 3.0], valid=[True] * 3, yaw=[0.0, 1.0, 2.0], beam_stamps=stamps,
                        max_range=4.0)
        m.header.stamp = sent
        return m

    first = sonar(0.156, [0.078, 0.104, 0.130])
    groups = first.measured_since(None)
    assert [g[0] for g in groups] == pytest.approx([0.078, 0.104, 0.130])  # oldest first
    assert [g[1].tolist() for g in groups] == [[True, False, False], [False, True, False], [False, False, True]]
    # The next cycle renews sonar 1 and 2 only (sonar 3's value is the one already seen)
    later = sonar(0.234, [0.156, 0.182, 0.130])
    assert [(t, m.tolist()) for t, m in later.measured_since(first.beam_times())] == [
        (pytest.approx(0.156), [True, False, False]), (pytest.approx(0.182), [False, True, False])]
    # No beam stamps: every beam at the header's stamp, in one group
    ir = msgs.Ranges(ranges=[0.5, 0.6], valid=[True, False], yaw=[0.0, 1.0], max_range=0.8)
    ir.header.stamp = 2.0
    assert ir.beam_times().tolist() == [2.0, 2.0]
    assert [(t, m.tolist()) for t, m in ir.measured_since(np.array([1.98, 1.98]))] == [(2.0, [True, True])]
    assert ir.measured_since(np.array([2.0, 2.0])) == []  # the same message again
    with pytest.raises(ValueError, match="beam_stamps"):
        msgs.Ranges(ranges=[0.5, 0.6], valid=[True, False], yaw=[0.0, 1.0], beam_stamps=[1.0]).encode()


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_byte_flips_raise_only_decode_error(data: st.DataObject) -> None:
    payload = bytearray(msgs.Ranges(ranges=[1.0, 2.0], valid=[True, False], yaw=[0.0, 1.0], max_range=4).encode())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(payload) - 1))
        payload[i] = data.draw(st.integers(0, 255))
    with contextlib.suppress(DecodeError):
        msgs.decode(bytes(payload))


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda b: b.update(v=99), "schema version"),
        (lambda b: b.update(type="Nope"), "unknown message type"),
        (lambda b: b.update(vx=math.nan), "NaN"),
        (lambda b: b.pop("wz"), "missing"),
        (lambda b: b.update(extra=1), "unknown field"),
        (lambda b: b.update(vx="fast"), "expected a number"),
    ],
)
def test_errors_say_what_is_wrong(change: Any, needle: str) -> None:
    body = msgpack.unpackb(msgs.Twist(vx=0.1).encode())
    change(body)
    with pytest.raises(DecodeError, match=needle):
        msgs.decode(msgpack.packb(body))


def test_wrong_array_length_is_rejected() -> None:
    body = msgpack.unpackb(msgs.WheelSpeeds(speeds=[1, 2, 3]).encode())
    body["speeds"] = {"s": [2], "b": np.zeros(2).tobytes()}
    with pytest.raises(DecodeError, match="shape"):
        msgs.decode(msgpack.packb(body))


def test_typed_decode_rejects_other_types() -> None:
    with pytest.raises(DecodeError, match="expected a Twist"):
        msgs.Twist.decode(msgs.Clock(time=1.0).encode())


def test_from_dict_validates_for_topic_pub() -> None:
    assert msgs.Twist.from_dict({"vx": 0.2}).vx == 0.2
    with pytest.raises(DecodeError, match="unknown field"):
        msgs.Twist.from_dict({"vz": 0.2})
    with pytest.raises(DecodeError):
        msgs.WheelSpeeds.from_dict({"speeds": [1, 2]})


def test_every_topic_in_the_design_has_a_type() -> None:
    for topic in ["clock", "cmd/twist", "cmd/wheels", "sensors/encoders", "sensors/sonar", "sensors/ir",
                  "sensors/compass", "sensors/gps", "sensors/scan", "odom/wheel", "state/pose",
                  "state/pose_map", "map", "goal", "plan/path", "behaviour/status", "sim/truth",
                  "sim/contacts"]:
        assert issubclass(msgs.topic_type(topic), msgs.Message)
    with pytest.raises(KeyError, match="unknown topic"):
        msgs.topic_type("no/such")


def test_oversized_and_mislabelled_arrays_are_refused() -> None:
    grid = msgs.OccupancyGrid(data=np.zeros((10, 10), np.int8))
    body = msgpack.unpackb(grid.encode())
    body["data"] = {"s": [100_000, 100_000], "b": b""}
    with pytest.raises(DecodeError, match="exceeds"):
        msgs.decode(msgpack.packb(body))
    body["data"] = {"s": [10, 10], "b": bytes(100), "z": True}  # no packed array has other keys
    with pytest.raises(DecodeError, match="expected a packed array"):
        msgs.decode(msgpack.packb(body))

