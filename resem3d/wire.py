"""Large bytes fields without extra copies, still in plain protobuf encoding.

A 640x480 RGB-D frame is 1.5 MB of pixels; building the message, serialising
and parsing it with the protobuf runtime copies those bytes four times (about
2 ms here, measured by `resem3d bench transport`). Instead:

- encode: serialise the message with the big `bytes` fields empty, then append
  each big field as a further occurrence of its enclosing sub-message. The
  protobuf format merges repeated occurrences of a singular sub-message, so the
  result is an ordinary encoding of the full message that every protobuf
  decoder, in any language, reads as usual;
- decode: walk the wire format, hand the big fields back as zero-copy
  memoryviews of the payload, and parse only the small rest with protobuf.

A "blob path" names a bytes field through singular message fields, e.g.
``"color.data"`` in RgbdFrame.
"""

from __future__ import annotations

import functools
from typing import Mapping

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import DecodeError, Message

_LEN = 2  # wire type of length-delimited fields


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _read_varint(buf: memoryview, pos: int, end: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= end or shift > 63:
            raise DecodeError("truncated or over-long varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7


@functools.lru_cache(maxsize=256)
def _field_path(descriptor, path: str) -> tuple[FieldDescriptor, ...]:
    fields = []
    for name in path.split("."):
        if descriptor is None or name not in descriptor.fields_by_name:
            raise KeyError(f"{path!r} is not a field path of the message")
        field = descriptor.fields_by_name[name]
        fields.append(field)
        descriptor = field.message_type
    if fields[-1].type != FieldDescriptor.TYPE_BYTES:
        raise KeyError(f"{path!r} is not a bytes field")
    for field in fields[:-1]:
        if field.type != FieldDescriptor.TYPE_MESSAGE or field.is_repeated:
            raise KeyError(f"{path!r} passes through a field that is not a singular message")
    return tuple(fields)


def encode(msg: Message, blobs: Mapping[str, object]) -> bytes:
    """`msg` serialised, with each blob (bytes-like, e.g. a contiguous numpy array) at its path."""
    parts: list = [msg.SerializeToString()]
    for path, blob in blobs.items():
        fields = _field_path(msg.DESCRIPTOR, path)
        view = memoryview(blob).cast("B")
        size = view.nbytes
        # Innermost first: tag + length of the bytes field, then each enclosing message.
        prefix: list[bytes] = []
        for field in reversed(fields):
            prefix.insert(0, _varint((field.number << 3) | _LEN) + _varint(size))
            size += len(prefix[0])
        parts.extend(prefix)
        parts.append(view)
    return b"".join(parts)


def _split(buf: memoryview, start: int, end: int, descriptor, wanted: frozenset, through: frozenset,
           prefix: str, rest: list, blobs: dict) -> None:
    """Copy the fields of buf[start:end] that no blob path needs into `rest`; collect blobs.

    `wanted` holds the blob paths, `through` the paths of the messages that enclose them."""
    pos = start
    fields = descriptor.fields_by_number if descriptor is not None else {}
    while pos < end:
        field_start = pos
        key, pos = _read_varint(buf, pos, end)
        wire_type = key & 7
        if wire_type == _LEN:
            length, pos = _read_varint(buf, pos, end)
            body = pos
            pos += length
            if pos > end:
                raise DecodeError("truncated length-delimited field")
            field = fields.get(key >> 3)
            if field is not None:
                path = prefix + field.name
                if path in wanted:
                    blobs[path] = buf[body:pos]
                    continue
                if path in through:
                    inner: list = []
                    _split(buf, body, pos, field.message_type, wanted, through, path + ".", inner, blobs)
                    rest.append(_varint(key) + _varint(sum(len(p) for p in inner)))
                    rest.extend(inner)
                    continue
        elif wire_type == 0:
            _, pos = _read_varint(buf, pos, end)
        elif wire_type == 1:
            pos += 8
        elif wire_type == 5:
            pos += 4
        else:
            raise DecodeError(f"unsupported wire type {wire_type}")
        if pos > end:
            raise DecodeError("truncated field")
        rest.append(buf[field_start:pos])


def decode(msg_type: type[Message], payload, paths: tuple[str, ...]) -> tuple[Message, dict[str, memoryview]]:
    """Parse `payload`; return (message without the blob fields, {path: memoryview})."""
    for path in paths:
        _field_path(msg_type.DESCRIPTOR, path)
    buf = memoryview(payload).cast("B")
    rest: list = []
    blobs: dict[str, memoryview] = {}
    through = frozenset(p.rsplit(".", i)[0] for p in paths for i in range(1, p.count(".") + 1))
    _split(buf, 0, len(buf), msg_type.DESCRIPTOR, frozenset(paths), through, "", rest, blobs)
    msg = msg_type()
    msg.ParseFromString(b"".join(rest))
    for path in paths:
        blobs.setdefault(path, memoryview(b""))
    return msg, blobs
