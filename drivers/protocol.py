"""The serial protocol codec: frames, CRC-16, COBS, built from `protocol_spec.toml`.

A frame on the wire is::

    0x00 | COBS( id:u8 | seq:u8 | payload | crc16:u16 LE ) | 0x00

The CRC is CRC-16/CCITT-FALSE over id, seq and payload. COBS removes every zero byte from the
frame, so 0x00 only ever delimits frames: a receiver that lost sync (garbage, a dropped byte,
a replugged cable) is back in step at the next delimiter. Senders put a delimiter before *and*
after each frame, so the first good frame after garbage is never glued to it.

The payload layouts come from the one specification file, which also generates the firmware's
C header; array lengths named "wheels", "sonar", "ir" are resolved from the robot description.
"""

from __future__ import annotations

import binascii
import hashlib
import math
import struct
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from omnizen.stack.core.robot import RobotSpec, load_robot
from omnizen.stack.runtime.errors import ConfigError

SPEC_PATH = Path(__file__).with_name("protocol_spec.toml")

DELIMITER = 0x00
HEADER_SIZE = 2  # id, seq
CRC_SIZE = 2
FIELD_TYPES: dict[str, tuple[str, int, bool]] = {  # name -> (struct code, size, signed)
    "u8": ("B", 1, False),
    "u16": ("H", 2, False),
    "u32": ("I", 4, False),
    "i8": ("b", 1, True),
    "i16": ("h", 2, True),
    "i32": ("i", 4, True),
}


# ----------------------------------------------------------------------------- primitives
def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF); crc16(b"123456789") == 0x29B1."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes | bytearray | memoryview) -> bytes:
    """Consistent Overhead Byte Stuffing: the result has no zero byte."""
    out = bytearray()
    blocks = bytes(data).split(b"\x00")
    for block in blocks:
        while len(block) >= 254:  # a full run carries no implied zero
            out.append(0xFF)
            out += block[:254]
            block = block[254:]
        out.append(len(block) + 1)
        out += block
    return bytes(out)


class CobsError(ValueError):
    """A COBS-encoded block is malformed (a length code points past its end, or a zero)."""


def cobs_decode(data: bytes | bytearray | memoryview) -> bytes:
    """Inverse of `cobs_encode`; raises CobsError on malformed input."""
    src = bytes(data)
    out = bytearray()
    i, n = 0, len(src)
    while i < n:
        code = src[i]
        if code == 0:
            raise CobsError("zero byte inside a COBS block")
        end = i + code
        if end > n:
            raise CobsError("COBS length code runs past the end of the frame")
        block = src[i + 1 : end]
        if 0 in block:
            raise CobsError("zero byte inside a COBS block")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ----------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class FieldSpec:
    """One payload field: an integer (or an array of them) with an optional SI scale."""

    name: str
    type: str
    length: int | None = None  # None: a scalar
    scale: float | None = None
    unit: str = ""
    length_symbol: str = ""  # "wheels"/"sonar"/"ir" when the length came from the robot

    @property
    def code(self) -> str:
        return FIELD_TYPES[self.type][0]

    @property
    def size(self) -> int:
        return FIELD_TYPES[self.type][1] * (self.length or 1)

    @property
    def bounds(self) -> tuple[int, int]:
        """Smallest and largest raw integer the field can carry."""
        bits = FIELD_TYPES[self.type][1] * 8
        if FIELD_TYPES[self.type][2]:
            return -(1 << (bits - 1)), (1 << (bits - 1)) - 1
        return 0, (1 << bits) - 1

    def to_raw(self, value: Any) -> int:
        """SI value (or plain integer) -> the integer on the wire; ValueError if it won't fit."""
        if self.scale is not None:
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"field '{self.name}': {value!r} is not finite")
            raw = round(v / self.scale)
        else:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"field '{self.name}': expected an integer, got {value!r}")
            raw = value
        lo, hi = self.bounds
        if not lo <= raw <= hi:
            raise ValueError(f"field '{self.name}': {value!r} is outside [{lo}, {hi}] on the wire")
        return raw

    def from_raw(self, raw: int) -> int | float:
        return raw * self.scale if self.scale is not None else raw


@dataclass(frozen=True)
class MessageSpec:
    """One message: id, name and payload layout."""

    name: str
    id: int
    doc: str
    fields: tuple[FieldSpec, ...]
    layout: struct.Struct = field(repr=False, compare=False, default=struct.Struct("<"))

    @property
    def size(self) -> int:
        return self.layout.size

    @property
    def from_host(self) -> bool:
        return self.id < 0x80

    def pack(self, values: Mapping[str, Any]) -> bytes:
        """Payload bytes from field values (arrays as sequences); ValueError on a bad value."""
        missing = [f.name for f in self.fields if f.name not in values]
        extra = set(values) - {f.name for f in self.fields}
        if missing or extra:
            raise ValueError(f"{self.name}: missing fields {missing}, unknown fields {sorted(extra)}")
        raws: list[int] = []
        for f in self.fields:
            v = values[f.name]
            if f.length is None:
                raws.append(f.to_raw(v))
                continue
            items = list(v)
            if len(items) != f.length:
                raise ValueError(f"{self.name}.{f.name}: expected {f.length} values, got {len(items)}")
            raws.extend(f.to_raw(x) for x in items)
        return self.layout.pack(*raws)

    def unpack(self, payload: bytes | bytearray | memoryview) -> dict[str, Any]:
        """Field values from payload bytes (struct.error if the size is wrong)."""
        raws = self.layout.unpack(payload)
        out: dict[str, Any] = {}
        i = 0
        for f in self.fields:
            if f.length is None:
                out[f.name] = f.from_raw(raws[i])
                i += 1
            else:
                out[f.name] = tuple(f.from_raw(r) for r in raws[i : i + f.length])
                i += f.length
        return out


@dataclass(frozen=True)
class Frame:
    """A decoded frame: message name, id, sequence number and field values."""

    name: str
    msg_id: int
    seq: int
    values: dict[str, Any]

    def __getitem__(self, key: str) -> Any:
        return self.values[key]


@dataclass(frozen=True)
class ProtocolSpec:
    """The resolved protocol: constants and message layouts for one robot's sensor counts."""

    version: int
    default_baud: int
    max_payload: int
    timing: dict[str, int]
    values: dict[str, int]
    faults: dict[str, int]  # name -> bit index
    reset_cause: dict[str, int]
    messages: tuple[MessageSpec, ...]
    counts: dict[str, int]  # "wheels", "sonar", "ir"
    by_name: dict[str, MessageSpec] = field(init=False, repr=False, compare=False)
    by_id: dict[int, MessageSpec] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "by_name", {m.name: m for m in self.messages})
        object.__setattr__(self, "by_id", {m.id: m for m in self.messages})

    @property
    def max_frame(self) -> int:
        """Longest COBS-encoded frame without delimiters."""
        raw = HEADER_SIZE + self.max_payload + CRC_SIZE
        return raw + raw // 254 + 1

    def layout_hash(self) -> int:
        """32-bit hash of every message's id and layout, compiled into the firmware too.

        A firmware built from a different spec (or for other sensor counts) answers the
        handshake with another value, even if nobody bumped the protocol version.
        """
        parts = [f"v{self.version}"]
        for m in self.messages:
            parts.append(f"{m.id:#04x}:{m.name}")
            parts.extend(f"{f.name}:{f.type}:{f.length}:{f.scale}" for f in m.fields)
        return int.from_bytes(hashlib.sha256("|".join(parts).encode()).digest()[:4], "little")

    def fault_names(self, bits: int) -> list[str]:
        """Names of the faults set in a STATUS.faults word."""
        return [name for name, bit in self.faults.items() if bits >> bit & 1]

    def fault_mask(self, *names: str) -> int:
        return sum(1 << self.faults[n] for n in names)

    def encode(self, name: str, seq: int, values: Mapping[str, Any] | None = None, **kw: Any) -> bytes:
        """One wire frame (with both delimiters) for message `name`."""
        msg = self.by_name[name]
        body = bytes((msg.id, seq & 0xFF)) + msg.pack({**(values or {}), **kw})
        return b"\x00" + cobs_encode(body + crc16(body).to_bytes(2, "little")) + b"\x00"


def _int_table(doc: dict[str, Any], key: str, source: str) -> dict[str, int]:
    table = doc.get(key, {})
    if not isinstance(table, dict) or not all(
        isinstance(v, int) and not isinstance(v, bool) for v in table.values()
    ):
        raise ConfigError(f"{source}: [{key}] must map names to integers")
    return dict(table)


def parse_spec(doc: dict[str, Any], robot: RobotSpec, source: str = "<protocol>") -> ProtocolSpec:
    """Resolve a parsed spec document against a robot's sensor counts, with precise errors."""
    proto = doc.get("protocol")
    if not isinstance(proto, dict):
        raise ConfigError(f"{source}: missing table [protocol]")
    counts = {"wheels": len(robot.wheel_angles), "sonar": robot.sonar.count, "ir": robot.ir.count}
    messages: list[MessageSpec] = []
    seen_ids: set[int] = set()
    for m in doc.get("message", []):
        name, mid = m.get("name"), m.get("id")
        where = f"{source}: message {name!r}"
        if not isinstance(name, str) or not isinstance(mid, int) or not 0 < mid < 0xFF:
            raise ConfigError(f"{where}: needs a name and an id in 1..254")
        if mid in seen_ids:
            raise ConfigError(f"{where}: duplicate id {mid:#04x}")
        seen_ids.add(mid)
        fields_: list[FieldSpec] = []
        for f in m.get("fields", []):
            ftype = f.get("type")
            if ftype not in FIELD_TYPES:
                raise ConfigError(f"{where}: field {f.get('name')!r} has unknown type {ftype!r}")
            length, symbol = f.get("len"), ""
            if isinstance(length, str):
                if length not in counts:
                    raise ConfigError(f"{where}: field {f['name']!r} len {length!r} is not one of {list(counts)}")
                symbol, length = length, counts[length]
            scale = f.get("scale")
            fields_.append(
                FieldSpec(
                    name=f["name"],
                    type=ftype,
                    length=length,
                    scale=float(scale) if scale is not None else None,
                    unit=f.get("unit", ""),
                    length_symbol=symbol,
                )
            )
        layout = struct.Struct("<" + "".join(f.code * (f.length or 1) for f in fields_))
        messages.append(MessageSpec(name, mid, m.get("doc", ""), tuple(fields_), layout))
    spec = ProtocolSpec(
        version=int(proto["version"]),
        default_baud=int(proto["default_baud"]),
        max_payload=int(proto["max_payload"]),
        timing=_int_table(doc, "timing", source),
        values=_int_table(doc, "values", source),
        faults=_int_table(doc, "faults", source),
        reset_cause=_int_table(doc, "reset_cause", source),
        messages=tuple(messages),
        counts=counts,
    )
    too_big = [m.name for m in messages if m.size > spec.max_payload]
    if too_big:
        raise ConfigError(f"{source}: payloads of {too_big} exceed max_payload = {spec.max_payload}")
    return spec


def load_spec(robot: RobotSpec | None = None, path: str | Path | None = None) -> ProtocolSpec:
    """The protocol for `robot` (default: the shipped robot.toml) from the spec file."""
    p = Path(path) if path is not None else SPEC_PATH
    if path is None and robot is None:
        return _default_spec()
    try:
        doc = tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read the protocol spec: {exc}") from exc
    return parse_spec(doc, robot if robot is not None else load_robot(), str(p))


@cache
def _default_spec() -> ProtocolSpec:
    return load_spec(load_robot(), SPEC_PATH)


# ----------------------------------------------------------------------------- decoding
@dataclass
class DecoderStats:
    """What the decoder saw; every bad candidate frame lands in exactly one error counter."""

    frames: int = 0
    crc_errors: int = 0
    cobs_errors: int = 0
    unknown_id: int = 0
    bad_length: int = 0  # right id, wrong payload size, or shorter than a header + CRC
    oversize: int = 0  # no delimiter within max_frame bytes
    bytes_in: int = 0

    @property
    def errors(self) -> int:
        return self.crc_errors + self.cobs_errors + self.unknown_id + self.bad_length + self.oversize


class FrameDecoder:
    """Incremental decoder: feed it any bytes, get the good frames; never raises on input.

    Bad candidates (between two delimiters) are dropped and counted in `stats`; decoding
    resumes at the next delimiter, so the next good frame is always recovered.
    """

    def __init__(self, spec: ProtocolSpec) -> None:
        self.spec = spec
        self.stats = DecoderStats()
        self._buf = bytearray()
        self._discarding = False  # inside an oversize run: skip to the next delimiter

    def reset(self) -> None:
        """Forget a partial frame (after the port was reopened)."""
        self._buf.clear()
        self._discarding = False

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        self.stats.bytes_in += len(data)
        frames: list[Frame] = []
        self._buf += data
        start = 0
        while True:
            end = self._buf.find(0, start)
            if end < 0:
                break
            if self._discarding:
                self._discarding = False
            elif end > start:
                frame = self._candidate(self._buf[start:end])
                if frame is not None:
                    frames.append(frame)
            start = end + 1
        del self._buf[:start]
        if len(self._buf) > self.spec.max_frame:
            if not self._discarding:
                self.stats.oversize += 1
            self._discarding = True
            self._buf.clear()
        return frames

    def _candidate(self, encoded: bytes | bytearray) -> Frame | None:
        if len(encoded) > self.spec.max_frame:
            self.stats.oversize += 1
            return None
        try:
            raw = cobs_decode(encoded)
        except CobsError:
            self.stats.cobs_errors += 1
            return None
        if len(raw) < HEADER_SIZE + CRC_SIZE:
            self.stats.bad_length += 1
            return None
        body, crc = raw[:-CRC_SIZE], int.from_bytes(raw[-CRC_SIZE:], "little")
        if crc16(body) != crc:
            self.stats.crc_errors += 1
            return None
        msg = self.spec.by_id.get(body[0])
        if msg is None:
            self.stats.unknown_id += 1
            return None
        payload = body[HEADER_SIZE:]
        if len(payload) != msg.size:
            self.stats.bad_length += 1
            return None
        self.stats.frames += 1
        return Frame(msg.name, msg.id, body[1], msg.unpack(payload))


def encode_all(spec: ProtocolSpec, items: Iterable[tuple[str, int, Mapping[str, Any]]]) -> bytes:
    """Concatenated wire frames for (name, seq, values) triples (tests, emulator bursts)."""
    return b"".join(spec.encode(name, seq, values) for name, seq, values in items)


def seq_gap(prev: int | None, seq: int) -> int:
    """Frames lost between two 8-bit sequence numbers (0 when consecutive or first)."""
    return 0 if prev is None else (seq - prev - 1) & 0xFF
