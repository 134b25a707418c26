"""Decode protobuf messages with the schema a Foxglove channel carries, without protobuf.

foxglove-sdk's messages encode only (no decode), and google.protobuf is not a dependency, so
the tests read the wire format themselves: the channel's schema is a serialised
``FileDescriptorSet`` (itself protobuf, read with the field numbers of descriptor.proto), and
a message is decoded field by field with it into plain dicts: field names as keys, nested
messages as dicts, repeated fields as lists, absent fields absent (proto3 defaults are the
caller's ``.get(name, default)``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

# FieldDescriptorProto.Type
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL = range(1, 9)
_STRING, _GROUP, _MESSAGE, _BYTES, _UINT32, _ENUM, _SFIXED32, _SFIXED64 = range(9, 17)
_SINT32, _SINT64 = 17, 18
_REPEATED = 3
_VARINT_TYPES = {_INT64, _UINT64, _INT32, _BOOL, _UINT32, _ENUM, _SINT32, _SINT64}


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, i
        shift += 7


def fields(buf: bytes) -> list[tuple[int, int, Any]]:
    """(field number, wire type, raw value) of every field of one message, in order."""
    out: list[tuple[int, int, Any]] = []
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i : i + 8], i + 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i : i + n], i + n
        elif wire == 5:
            value, i = buf[i : i + 4], i + 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
        out.append((number, wire, value))
    return out


@dataclass(frozen=True)
class Field:
    name: str
    number: int
    type: int
    repeated: bool
    type_name: str


def _strings(buf: bytes, number: int) -> list[str]:
    return [v.decode() for n, w, v in fields(buf) if n == number and w == 2]


def _message_types(buf: bytes, prefix: str, out: dict[str, dict[int, Field]]) -> None:
    """Register a DescriptorProto (and its nested types) under ``prefix``."""
    name = _strings(buf, 1)[0]
    full = f"{prefix}.{name}"
    table: dict[int, Field] = {}
    for n, _, v in fields(buf):
        if n == 2:  # FieldDescriptorProto
            f = {k: val for k, _, val in fields(v)}
            table[f[3]] = Field(
                name=f[1].decode(),
                number=f[3],
                type=f[5],
                repeated=f.get(4) == _REPEATED,
                type_name=f.get(6, b"").decode(),
            )
        elif n == 3:
            _message_types(v, full, out)
    out[full] = table


class Schema:
    """The message types of a ``FileDescriptorSet``, and a decoder for one of them."""

    def __init__(self, descriptor_set: bytes) -> None:
        self.types: dict[str, dict[int, Field]] = {}
        for n, _, file_buf in fields(descriptor_set):
            if n != 1:
                continue
            pkg = _strings(file_buf, 2)
            prefix = "." + pkg[0] if pkg else ""
            for m, _, msg_buf in fields(file_buf):
                if m == 4:
                    _message_types(msg_buf, prefix, self.types)

    def decode(self, type_name: str, buf: bytes) -> dict[str, Any]:
        """``buf`` as the message ``type_name`` (``foxglove.SceneUpdate``)."""
        name = type_name if type_name.startswith(".") else "." + type_name
        table = self.types[name]
        out: dict[str, Any] = {}
        for number, wire, raw in fields(buf):
            f = table.get(number)
            if f is None:
                continue
            if f.repeated and wire == 2 and f.type not in (_STRING, _BYTES, _MESSAGE):
                values = self._packed(f.type, raw)
            else:
                values = [self._scalar(f, wire, raw)]
            if f.repeated:
                out.setdefault(f.name, []).extend(values)
            else:
                out[f.name] = values[0]
        return out

    def _packed(self, kind: int, raw: bytes) -> list[Any]:
        if kind == _DOUBLE:
            return list(struct.unpack(f"<{len(raw) // 8}d", raw))
        if kind == _FLOAT:
            return list(struct.unpack(f"<{len(raw) // 4}f", raw))
        if kind in (_FIXED32, _SFIXED32):
            return list(struct.unpack(f"<{len(raw) // 4}{'I' if kind == _FIXED32 else 'i'}", raw))
        if kind in (_FIXED64, _SFIXED64):
            return list(struct.unpack(f"<{len(raw) // 8}{'Q' if kind == _FIXED64 else 'q'}", raw))
        out, i = [], 0
        while i < len(raw):
            v, i = _varint(raw, i)
            out.append(_from_varint(kind, v))
        return out

    def _scalar(self, f: Field, wire: int, raw: Any) -> Any:
        if f.type == _MESSAGE:
            return self.decode(f.type_name, raw)
        if f.type == _STRING:
            return raw.decode()
        if f.type == _BYTES:
            return bytes(raw)
        if f.type == _DOUBLE:
            return struct.unpack("<d", raw)[0]
        if f.type == _FLOAT:
            return struct.unpack("<f", raw)[0]
        if f.type in (_FIXED32, _SFIXED32):
            return struct.unpack("<I" if f.type == _FIXED32 else "<i", raw)[0]
        if f.type in (_FIXED64, _SFIXED64):
            return struct.unpack("<Q" if f.type == _FIXED64 else "<q", raw)[0]
        if f.type in _VARINT_TYPES:
            return _from_varint(f.type, raw)
        raise ValueError(f"unsupported field type {f.type} ({f.name})")


def _from_varint(kind: int, v: int) -> Any:
    if kind == _BOOL:
        return bool(v)
    if kind in (_SINT32, _SINT64):
        return (v >> 1) ^ -(v & 1)
    if kind in (_INT32, _INT64, _ENUM) and v >= 1 << 63:
        return v - (1 << 64)
    return v


def decode_message(message: Any) -> dict[str, Any]:
    """A ``foxglove.messages`` object decoded through its own schema (encode, then read)."""
    schema = message.get_schema()
    return Schema(bytes(schema.data)).decode(schema.name, bytes(message.encode()))
