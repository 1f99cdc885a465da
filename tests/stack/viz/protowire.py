"""A small protobuf reader for the tests: decodes a Foxglove message's bytes into dicts by
field name, using the FileDescriptorSet the message's own schema carries (no protobuf
library needed). Enough of the wire format for Foxglove's schemas: varints, fixed 32/64,
length-delimited (strings, bytes, messages, packed repeated numbers)."""

from __future__ import annotations

import struct
from typing import Any

REPEATED = 3
DOUBLE, FLOAT, INT64, UINT64, INT32, FIXED64, FIXED32, BOOL, STRING = 1, 2, 3, 4, 5, 6, 7, 8, 9
MESSAGE, BYTES, UINT32, ENUM, SFIXED32, SFIXED64, SINT32, SINT64 = 11, 12, 13, 14, 15, 16, 17, 18
VARINT_TYPES = {INT64, UINT64, INT32, BOOL, UINT32, ENUM, SINT32, SINT64}


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def raw_fields(buf: bytes) -> list[tuple[int, int, Any]]:
    """(field number, wire type, raw value) in order."""
    out = []
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i:i + 8], i + 8
        elif wire == 5:
            value, i = buf[i:i + 4], i + 4
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i:i + n], i + n
        else:
            raise ValueError(f"wire type {wire} not supported")
        out.append((number, wire, value))
    return out


class Descriptors:
    """Message descriptors by full name ('foxglove.Grid'), from a FileDescriptorSet."""

    def __init__(self, file_descriptor_set: bytes) -> None:
        self.messages: dict[str, dict[int, tuple[str, int, int, str]]] = {}
        for number, _, file_bytes in raw_fields(file_descriptor_set):
            if number != 1:
                continue
            package = ""
            fields = raw_fields(file_bytes)
            for n, _, v in fields:
                if n == 2:
                    package = v.decode()
            for n, _, v in fields:
                if n == 4:
                    self._message(package, v)

    def _message(self, scope: str, buf: bytes) -> None:
        fields = raw_fields(buf)
        name = next(v.decode() for n, _, v in fields if n == 1)
        full = f"{scope}.{name}" if scope else name
        table: dict[int, tuple[str, int, int, str]] = {}
        for n, _, v in fields:
            if n == 2:
                f = {k: val for k, _, val in raw_fields(v)}
                table[f[3]] = (f[1].decode(), f.get(4, 1), f[5], f.get(6, b"").decode().lstrip("."))
            elif n == 3:
                self._message(full, v)
        self.messages[full] = table

    def decode(self, type_name: str, buf: bytes) -> dict[str, Any]:
        table = self.messages[type_name]
        out: dict[str, Any] = {}
        for number, wire, raw in raw_fields(buf):
            if number not in table:
                continue
            name, label, kind, sub = table[number]
            if label == REPEATED and wire == 2 and kind not in (STRING, BYTES, MESSAGE):
                values = self._packed(kind, raw)
            else:
                values = [self._scalar(kind, sub, wire, raw)]
            if label == REPEATED:
                out.setdefault(name, []).extend(values)
            else:
                out[name] = values[0]
        return out

    def _scalar(self, kind: int, sub: str, wire: int, raw: Any) -> Any:
        if kind == DOUBLE:
            return struct.unpack("<d", raw)[0]
        if kind == FLOAT:
            return struct.unpack("<f", raw)[0]
        if kind in (FIXED32, SFIXED32):
            return struct.unpack("<I" if kind == FIXED32 else "<i", raw)[0]
        if kind in (FIXED64, SFIXED64):
            return struct.unpack("<Q" if kind == FIXED64 else "<q", raw)[0]
        if kind == STRING:
            return raw.decode()
        if kind == BYTES:
            return bytes(raw)
        if kind == MESSAGE:
            return self.decode(sub, raw)
        if kind == BOOL:
            return bool(raw)
        if kind in (SINT32, SINT64):
            return (raw >> 1) ^ -(raw & 1)
        if kind in (INT32, INT64) and raw >= 1 << 63:
            return raw - (1 << 64)
        return raw

    def _packed(self, kind: int, raw: bytes) -> list[Any]:
        if kind == DOUBLE:
            return list(struct.unpack(f"<{len(raw) // 8}d", raw))
        if kind == FLOAT:
            return list(struct.unpack(f"<{len(raw) // 4}f", raw))
        values, i = [], 0
        while i < len(raw):
            v, i = _varint(raw, i)
            values.append(self._scalar(kind, "", 0, v))
        return values


def decode_message(message: Any) -> dict[str, Any]:
    """A foxglove.messages object's encoded fields, by name (proto3: defaults are absent)."""
    schema = message.get_schema()
    return Descriptors(schema.data).decode(schema.name, message.encode())


def decode_bytes(schema_name: str, schema_data: bytes, payload: bytes) -> dict[str, Any]:
    """A payload of the named schema (e.g. from a WebSocket or MCAP channel), by field name."""
    return Descriptors(schema_data).decode(schema_name, payload)
