"""The compiled per-class fast paths accept, refuse and produce exactly what the reference
(checked) codec does: same bytes on encode, same message or same DecodeError on decode."""

from __future__ import annotations

import copy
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
from tests.stack.test_msgs import ALL_TYPES, message_strategy


def assert_same(a: msgs.Message, b: msgs.Message) -> None:
    """Equal type, fields and array dtypes (repr: NaN compares equal to NaN, in dicts too)."""
    assert type(a) is type(b)
    assert repr(a) == repr(b)
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert type(x) is type(y), f.name
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name

BAD_VALUES: list[Any] = [None, "x", 1.5, -3, 0, 2, [], [3], [3.0], [True], {}, b"\x00", math.nan,
                         math.inf, True, 1e308, 2**63]


def reference_decode(payload: bytes) -> Any:
    """Outcome of the checked decoder alone: a message, or the DecodeError text."""
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True)
    except Exception:
        return "not msgpack"
    try:
        return msgs._decode_checked(body)
    except DecodeError as exc:
        return f"DecodeError: {exc}"


def fast_decode(payload: bytes) -> Any:
    try:
        return msgs.decode(payload)
    except DecodeError as exc:
        if str(exc).startswith("not a msgpack message"):
            return "not msgpack"
        return f"DecodeError: {exc}"


def assert_same_outcome(payload: bytes) -> None:
    want, got = reference_decode(payload), fast_decode(payload)
    if isinstance(want, str) or isinstance(got, str):
        assert got == want
    else:
        assert_same(want, got)
    # The typed decoder (what subscribers use) agrees as well.
    if not isinstance(want, str):
        assert_same(want, msgs.decoder(type(want))(payload))


def mutations(body: dict[str, Any]) -> list[dict[str, Any]]:
    """The body with one value replaced, one key dropped or one added, at every level."""
    out: list[dict[str, Any]] = []

    def at(path: tuple[str, ...], value: Any = None, drop: bool = False) -> dict[str, Any]:
        d = copy.deepcopy(body)
        inner = d
        for key in path[:-1]:
            inner = inner[key]
        if drop:
            del inner[path[-1]]
        else:
            inner[path[-1]] = value
        return d

    paths: list[tuple[str, ...]] = []
    for key, value in body.items():
        paths.append((key,))
        if isinstance(value, dict):
            paths += [(key, sub) for sub in value]
            paths.append((key, "bogus"))
    paths.append(("bogus",))
    for path in paths:
        if path[-1] != "bogus":
            out.append(at(path, drop=True))
        for bad in BAD_VALUES:
            out.append(at(path, bad))
    return out


SAMPLES = [
    msgs.Twist(vx=0.1, vy=-2.0, wz=3.5),
    msgs.Clock(time=12.5),
    msgs.WheelSpeeds(speeds=[1, 2, 3]),
    msgs.Ranges(ranges=[1.0, 2.0, 3.0], valid=[True, True, False], yaw=[0.0, 1.0, 2.0], max_range=4.0),
    msgs.Compass(yaw=0.5, variance=0.01),
    msgs.Gps(x=1.0, y=2.0, covariance=np.eye(2)),
    msgs.LaserScan(range_max=8.0, ranges=np.array([1.0, np.inf, 2.0], np.float32)),
    msgs.Odometry(pose=[1, 2, 0.5], pose_covariance=np.eye(3)),
    msgs.OccupancyGrid(data=np.zeros((4, 5), np.int8)),
    msgs.Goal(x=1.0, y=2.0),
    msgs.Path(poses=np.zeros((2, 3))),
    msgs.BehaviourStatus(behaviour="bug2", outcome="reached", hit_points=np.ones((2, 2))),
    msgs.Contacts(points=np.ones((1, 2))),
    msgs.Status(node="n", counters={"a": 1, "b": 2.5}),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.TYPE)
def test_mutated_payloads_decode_as_the_reference_does(msg: msgs.Message) -> None:
    msg.header = msgs.Header(stamp=1.5, seq=7, frame="base_link")
    body = msgpack.unpackb(msg.encode())
    assert_same_outcome(msg.encode())
    for mutated in mutations(body):
        assert_same_outcome(msgpack.packb(mutated, use_bin_type=True))


@pytest.mark.parametrize("cls", ALL_TYPES, ids=lambda c: c.TYPE)
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_fast_encode_writes_the_reference_bytes(cls: type[msgs.Message], data: st.DataObject) -> None:
    msg = data.draw(message_strategy(cls))
    want = msgs._encode_checked(copy.deepcopy(msg))
    assert msgs.encode(msg) == want
    assert msgs.encoder(cls)(msg) == want
    assert_same_outcome(want)


def built(cls: type[msgs.Message], **values: Any) -> msgs.Message:
    """A message with fields set after construction (so its constructor checks nothing)."""
    msg = cls()
    for name, value in values.items():
        setattr(msg, name, value)
    return msg


def encode_outcome(fn: Any, msg: msgs.Message) -> Any:
    try:
        return fn(msg)
    except (TypeError, ValueError) as exc:
        return f"{type(exc).__name__}: {exc}"


@pytest.mark.parametrize(
    "make",
    [
        lambda: msgs.Twist(vx=1),  # an int where a float goes: converted
        lambda: msgs.Twist(vx=np.float64(0.5)),
        lambda: msgs.Twist(vx=1e308, vy=1e308),  # finite, though their sum overflows
        lambda: msgs.Twist(vx=math.nan),
        lambda: msgs.Twist(vx="fast"),
        lambda: msgs.Odometry(pose=np.array([1e308, 1e308, 0.0])),
        lambda: built(msgs.Odometry, pose=np.array([1.0, math.inf, 0.0])),
        lambda: msgs.Odometry(pose=np.array([1.0, 2.0, 9.0])),  # yaw out of range
        lambda: msgs.Path(poses=np.full((20, 3), 1e308)),
        lambda: built(msgs.Path, poses=np.full((20, 3), math.nan)),
        lambda: built(msgs.Gps, covariance=np.array([[0.0, 1.0], [math.nan, 0.0]])),
        lambda: msgs.Goal(yaw=math.nan, goal_id=3),
        lambda: msgs.Goal(command="fly"),
        lambda: msgs.Status(counters={"a": "b"}),
    ],
)
def test_unusual_messages_encode_as_the_reference_does(make: Any) -> None:
    a, b = make(), make()
    want = encode_outcome(msgs._encode_checked, a)
    got = encode_outcome(msgs.encode, b)
    assert got == want
    if isinstance(want, bytes):
        assert_same_outcome(want)


def test_odd_values_set_after_construction_go_through_the_checked_path() -> None:
    msg = msgs.Odometry()
    msg.pose = [1.0, 2.0, 0.5]  # a list, not an array
    msg.header.stamp = 3  # an int stamp
    want = msgs._encode_checked(copy.deepcopy(msg))
    assert msgs.encode(msg) == want
    wheels = msgs.WheelSpeeds()
    wheels.speeds = np.array([1, 2, 3], dtype=np.float32)  # wrong dtype: converted
    assert msgs.encode(wheels) == msgs._encode_checked(copy.deepcopy(wheels))
    wheels.speeds = np.array([1.0, 2.0])  # wrong length: refused
    with pytest.raises(ValueError, match="shape"):
        msgs.encode(wheels)


def test_decoded_arrays_are_writable_and_own_their_memory() -> None:
    back = msgs.Odometry.decode(msgs.Odometry(pose=[1, 2, 0.5], pose_covariance=np.eye(3)).encode())
    for arr in (back.pose, back.pose_covariance, back.twist):
        assert arr.flags.writeable and arr.flags.owndata and arr.dtype == np.float64
    back.pose[2] = 0.0
    scan = msgs.LaserScan.decode(msgs.LaserScan(ranges=np.arange(360, dtype=np.float32)).encode())
    assert scan.ranges.flags.writeable and scan.ranges.dtype == np.float32


def test_typed_decoder_refuses_other_types_with_the_same_error() -> None:
    with pytest.raises(DecodeError, match="expected a Twist message, got Clock"):
        msgs.decoder(msgs.Twist)(msgs.Clock(time=1.0).encode())
    with pytest.raises(DecodeError, match="unknown message type"):
        msgs.decoder(msgs.Twist)(msgpack.packb({"type": ["Twist"]}))
    assert isinstance(msgs.decoder(msgs.Message)(msgs.Clock(time=1.0).encode()), msgs.Clock)


@pytest.mark.parametrize(
    ("msg", "field", "values"),
    [
        (msgs.Odometry(), "pose", [math.nan, 0.0, 0.0]),
        (msgs.Odometry(), "pose", [1e308, 1e308, 0.0]),  # finite: accepted though the sum overflows
        (msgs.Odometry(), "pose_covariance", [[0.0] * 3, [0.0, math.inf, 0.0], [0.0] * 3]),
        (msgs.Path(), "poses", [[1e308, 1e308, 0.0]] * 20),
        (msgs.Path(), "poses", [[0.0, 0.0, 0.0]] * 19 + [[0.0, -math.inf, 0.0]]),
        (msgs.BehaviourStatus(), "goal", [math.nan, math.inf]),  # allowed here
        (msgs.LaserScan(), "ranges", [1.0, math.nan, -math.inf]),  # REP-117: all allowed
    ],
)
def test_array_contents_decode_as_the_reference_does(msg: msgs.Message, field: str, values: Any) -> None:
    body = msgpack.unpackb(msg.encode())
    dtype = msgs._arrays(type(msg))[field].wire
    arr = np.asarray(values, dtype=dtype)
    body[field] = {"s": list(arr.shape), "b": arr.tobytes()}
    assert_same_outcome(msgpack.packb(body, use_bin_type=True))


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.TYPE)
def test_ordinary_messages_take_the_fast_paths(msg: msgs.Message, monkeypatch: pytest.MonkeyPatch) -> None:
    """Plain messages never reach the reference path (else the tests above prove little)."""
    codec = msgs._codec(type(msg))

    def refuse(_: Any) -> Any:
        raise AssertionError("took the reference path")

    for fn in (codec.encode, codec.decode, codec.decode_body):
        for name in ("checked_encode", "checked_decode"):
            monkeypatch.setitem(fn.__globals__, name, refuse)
    payload = msgs.encoder(type(msg))(msg)
    assert_same(msgs.decoder(type(msg))(payload), msgs._decode_checked(msgpack.unpackb(payload)))
    assert isinstance(msgs.decode(payload), type(msg))
