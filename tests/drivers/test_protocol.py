"""The serial codec: CRC, COBS, frame round trips, and a decoder that survives any bytes."""

from __future__ import annotations

import copy
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnizen.drivers.protocol import (
    SPEC_PATH,
    CobsError,
    FrameDecoder,
    MessageSpec,
    cobs_decode,
    cobs_encode,
    crc16,
    load_spec,
    parse_spec,
    seq_gap,
)
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime.errors import ConfigError

SPEC = load_spec()
ROBOT = load_robot()


def test_crc16_is_ccitt_false() -> None:
    assert crc16(b"123456789") == 0x29B1  # the catalogue check value of CRC-16/CCITT-FALSE
    assert crc16(b"") == 0xFFFF


@given(st.binary(max_size=700))
def test_cobs_round_trip_and_no_zero(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + len(data) // 254 + 1
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize("n", [253, 254, 255, 508])
def test_cobs_long_runs(n: int) -> None:
    for data in (b"\x01" * n, b"\x01" * n + b"\x00", b"\x00" + b"\x02" * n):
        assert cobs_decode(cobs_encode(data)) == data


def test_cobs_rejects_malformed() -> None:
    with pytest.raises(CobsError):
        cobs_decode(b"\x05\x01\x02")  # code points past the end
    with pytest.raises(CobsError):
        cobs_decode(b"\x03\x01\x00")


def _values(msg: MessageSpec) -> st.SearchStrategy[dict[str, object]]:
    """Field values that fit the wire, as SI values for scaled fields."""
    parts = {}
    for f in msg.fields:
        lo, hi = f.bounds
        raw = st.integers(lo, hi)
        one = raw.map(lambda r, f=f: r * f.scale) if f.scale is not None else raw
        parts[f.name] = one if f.length is None else st.tuples(*[one] * f.length)
    return st.fixed_dictionaries(parts)


@st.composite
def frames(draw: st.DrawFn) -> tuple[str, int, dict[str, object]]:
    msg = draw(st.sampled_from(SPEC.messages))
    return msg.name, draw(st.integers(0, 255)), draw(_values(msg))


def _close(a: object, b: object) -> bool:
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    assert isinstance(a, int | float) and isinstance(b, int | float)
    return abs(a - b) <= 1e-9 * max(1.0, abs(a))


@given(st.lists(frames(), min_size=1, max_size=8))
def test_frames_round_trip(items: list[tuple[str, int, dict[str, object]]]) -> None:
    wire = b"".join(SPEC.encode(name, seq, values) for name, seq, values in items)
    dec = FrameDecoder(SPEC)
    out = dec.feed(wire)
    assert [(f.name, f.seq) for f in out] == [(n, s) for n, s, _ in items]
    for frame, (_, _, values) in zip(out, items, strict=True):
        assert frame.values.keys() == values.keys()
        assert all(_close(frame[k], v) for k, v in values.items())
    assert dec.stats.errors == 0


@given(frames(), st.integers(1, 17))
def test_round_trip_byte_by_byte(item: tuple[str, int, dict[str, object]], chunk: int) -> None:
    wire = SPEC.encode(*item)
    dec = FrameDecoder(SPEC)
    out = [f for i in range(0, len(wire), chunk) for f in dec.feed(wire[i : i + chunk])]
    assert len(out) == 1 and out[0].name == item[0]


def test_scaled_setpoint_quantises_to_the_wire_resolution() -> None:
    wire = SPEC.encode("setpoint", 3, wheel_speed=(1.23456, -20.0, 0.0004))
    (frame,) = FrameDecoder(SPEC).feed(wire)
    assert frame["wheel_speed"] == pytest.approx((1.235, -20.0, 0.0), abs=1e-12)


def test_encode_rejects_out_of_range_and_wrong_fields() -> None:
    with pytest.raises(ValueError, match="outside"):
        SPEC.encode("setpoint", 0, wheel_speed=(40.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="expected 3 values"):
        SPEC.encode("setpoint", 0, wheel_speed=(1.0, 0.0))
    with pytest.raises(ValueError, match="missing fields"):
        SPEC.encode("ping", 0)
    with pytest.raises(ValueError, match="not finite"):
        SPEC.encode("setpoint", 0, wheel_speed=(float("nan"), 0.0, 0.0))


@settings(max_examples=300)
@given(st.binary(max_size=2000))
def test_random_bytes_never_raise_and_errors_are_counted(data: bytes) -> None:
    dec = FrameDecoder(SPEC)
    for frame in dec.feed(data):
        assert frame.msg_id in SPEC.by_id  # a random CRC hit must still be well formed
    stats = dec.stats
    assert stats.bytes_in == len(data)
    assert stats.frames + stats.errors <= len(data) + 1


@settings(max_examples=200)
@given(st.binary(max_size=300), frames(), frames())
def test_resync_on_next_good_frame_after_garbage(
    garbage: bytes, first: tuple[str, int, dict[str, object]], good: tuple[str, int, dict[str, object]]
) -> None:
    dec = FrameDecoder(SPEC)
    dec.feed(SPEC.encode(*first)[:-3])  # a frame cut short (cable pulled mid-frame)
    dec.feed(garbage)
    out = dec.feed(SPEC.encode(*good))
    assert out and out[-1].name == good[0] and out[-1].seq == good[1]


@settings(max_examples=300, derandomize=True)  # a CRC collision is possible, in principle
@given(frames(), st.data())
def test_corrupted_frame_is_dropped_and_counted(item: tuple[str, int, dict[str, object]], data: st.DataObject) -> None:
    wire = bytearray(SPEC.encode(*item))
    pos = data.draw(st.integers(1, len(wire) - 2))  # inside the frame, not a delimiter
    flip = data.draw(st.integers(1, 255))
    wire[pos] ^= flip
    dec = FrameDecoder(SPEC)
    assert dec.feed(bytes(wire)) == []  # CRC-16 catches every burst shorter than 16 bits...
    assert dec.stats.errors >= 1  # ...or COBS/length checks do first
    assert dec.feed(SPEC.encode(*item))[0].name == item[0]


def test_long_garbage_without_delimiter_is_bounded() -> None:
    dec = FrameDecoder(SPEC)
    dec.feed(b"\x55" * 10_000)
    assert dec.stats.oversize == 1
    assert len(dec._buf) <= SPEC.max_frame
    assert dec.feed(SPEC.encode("ping", 9, token=7))[0]["token"] == 7


def test_crc_error_counter() -> None:
    wire = bytearray(SPEC.encode("ping", 1, token=0x01020304))
    wire[-2] ^= 0x01  # last CRC byte (COBS keeps non-zero bytes in place)
    dec = FrameDecoder(SPEC)
    assert dec.feed(bytes(wire)) == []
    assert dec.stats.crc_errors == 1


def test_unknown_id_and_bad_length_are_counted_separately() -> None:
    body = bytes([0x7E, 0]) + b"\x01\x02"
    dec = FrameDecoder(SPEC)
    dec.feed(b"\x00" + cobs_encode(body + crc16(body).to_bytes(2, "little")) + b"\x00")
    body = bytes([SPEC.by_name["ping"].id, 0]) + b"\x01"  # ping needs 4 payload bytes
    dec.feed(b"\x00" + cobs_encode(body + crc16(body).to_bytes(2, "little")) + b"\x00")
    assert (dec.stats.unknown_id, dec.stats.bad_length) == (1, 1)


def test_seq_gap_wraps() -> None:
    assert seq_gap(None, 5) == 0
    assert seq_gap(5, 6) == 0
    assert seq_gap(254, 1) == 2


def test_array_lengths_follow_the_robot() -> None:
    assert SPEC.by_name["ir"].fields[1].length == ROBOT.ir.count
    assert SPEC.by_name["sonar"].fields[1].length == ROBOT.sonar.count
    assert SPEC.by_name["encoders"].fields[1].length == len(ROBOT.wheel_angles)


def test_layout_hash_tracks_the_layout() -> None:
    doc = tomllib.loads(SPEC_PATH.read_text())
    assert parse_spec(doc, ROBOT).layout_hash() == SPEC.layout_hash()
    changed = copy.deepcopy(doc)
    changed["message"][1]["fields"][0]["type"] = "i32"
    assert parse_spec(changed, ROBOT).layout_hash() != SPEC.layout_hash()


def test_spec_errors_are_precise() -> None:
    doc = tomllib.loads(SPEC_PATH.read_text())
    dup = copy.deepcopy(doc)
    dup["message"][1]["id"] = dup["message"][0]["id"]
    with pytest.raises(ConfigError, match="duplicate id"):
        parse_spec(dup, ROBOT)
    bad = copy.deepcopy(doc)
    bad["message"][0]["fields"][0]["type"] = "f64"
    with pytest.raises(ConfigError, match="unknown type 'f64'"):
        parse_spec(bad, ROBOT)
    sym = copy.deepcopy(doc)
    sym["message"][1]["fields"][0]["len"] = "legs"
    with pytest.raises(ConfigError, match="'legs'"):
        parse_spec(sym, ROBOT)


def test_setpoint_range_covers_max_wheel_speed() -> None:
    f = SPEC.by_name["setpoint"].fields[0]
    assert f.scale is not None
    assert f.bounds[1] * f.scale >= ROBOT.max_wheel_speed
