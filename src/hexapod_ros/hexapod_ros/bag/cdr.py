"""Decoding CDR payloads offline from the `ros2msg` schema text stored in the bag itself, so the
report and other offline tools need no ROS installation (pure Python).

Supports what ROS 2 messages use on the wire with XCDR1 (plain CDR, as Fast DDS and rosbag2
write it): primitives, strings, fixed arrays, bounded and unbounded sequences, nested
messages. Alignment is relative to the end of the 4-byte encapsulation header. Messages
decode to dicts of field name -> value (lists for arrays).
"""
from __future__ import annotations

import re
import struct
from dataclasses import dataclass

SEPARATOR_LINE = re.compile(r"^={10,}\s*$")

_PRIMITIVES = {
    "bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1), "int8": ("b", 1), "uint8": ("B", 1),
    "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4),
    "int64": ("q", 8), "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8),
}
_FIELD = re.compile(
    r"^(?P<type>[A-Za-z][A-Za-z0-9_/]*)(?:<=(?P<strbound>\d+))?(?P<array>\[(?P<bound><=)?(?P<size>\d*)\])?\s+"
    r"(?P<name>[A-Za-z][A-Za-z0-9_]*)(?P<rest>.*)$")


class CdrError(ValueError):
    """A schema cannot be parsed or a payload does not fit its schema; says which type/field."""


@dataclass(frozen=True)
class Field:
    name: str
    type: str  # primitive name, 'string', or full 'pkg/Type' of a nested message
    array: str  # '' (single), 'fixed', 'sequence'
    size: int = 0  # fixed array length


def _normalise(type_name: str, package: str) -> str:
    if type_name in _PRIMITIVES or type_name in ("string", "wstring"):
        return type_name
    if type_name == "Header":
        return "std_msgs/Header"
    parts = type_name.split("/")
    if len(parts) == 3:
        return f"{parts[0]}/{parts[2]}"
    if len(parts) == 1:
        return f"{package}/{type_name}"
    return type_name


def parse_definitions(root_type: str, text: str) -> dict[str, list[Field]]:
    """Schema text (root .msg + 'MSG: pkg/Type' sections) -> {'pkg/Type': fields}."""
    root = _normalise(root_type, root_type.split("/")[0])
    sections: dict[str, list[str]] = {root: []}
    current = root
    for line in text.splitlines():
        if SEPARATOR_LINE.match(line):
            continue
        if line.startswith("MSG: "):
            current = _normalise(line[5:].strip(), line[5:].strip().split("/")[0])
            sections.setdefault(current, [])
            continue
        sections[current].append(line)
    types: dict[str, list[Field]] = {}
    for type_name, lines in sections.items():
        package = type_name.split("/")[0]
        fields = []
        for raw in lines:
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            if line == "---":
                raise CdrError(f"{type_name}: service/action definitions cannot be decoded as a message")
            match = _FIELD.match(line)
            if not match:
                raise CdrError(f"{type_name}: cannot parse field line {raw!r}")
            rest = match.group("rest").strip()
            if rest.startswith("="):
                continue  # a constant, not on the wire
            array = ""
            size = 0
            if match.group("array"):
                if match.group("size") and not match.group("bound"):
                    array, size = "fixed", int(match.group("size"))
                else:
                    array = "sequence"
            fields.append(Field(match.group("name"), _normalise(match.group("type"), package), array, size))
        types[type_name] = fields
    return types


class MessageDecoder:
    """Decodes payloads of one type: `MessageDecoder('geometry_msgs/msg/Pose', text).decode(data)`."""

    def __init__(self, type_name: str, definition_text: str) -> None:
        self.type_name = type_name
        self.root = _normalise(type_name, type_name.split("/")[0])
        self.types = parse_definitions(type_name, definition_text)
        for name, fields in self.types.items():
            for f in fields:
                if f.type not in _PRIMITIVES and f.type != "string" and f.type not in self.types:
                    raise CdrError(f"{name}.{f.name}: type {f.type} has no definition in the schema")

    def decode(self, data: bytes) -> dict:
        if len(data) < 4:
            raise CdrError(f"{self.type_name}: payload of {len(data)} bytes has no CDR header")
        kind = data[1]
        if data[0] != 0 or kind not in (0, 1):
            raise CdrError(f"{self.type_name}: unsupported CDR encapsulation 0x{data[0]:02x}{data[1]:02x}")
        self._endian = "<" if kind == 1 else ">"
        self._data = data
        self._pos = 4
        try:
            return self._message(self.root)
        except (struct.error, IndexError):
            raise CdrError(f"{self.type_name}: payload ends early (at byte {self._pos})") from None

    def _align(self, size: int) -> None:
        offset = (self._pos - 4) % size
        if offset:
            self._pos += size - offset

    def _primitive(self, type_name: str):
        code, size = _PRIMITIVES[type_name]
        self._align(size)
        value = struct.unpack_from(self._endian + code, self._data, self._pos)[0]
        self._pos += size
        return value

    def _primitives(self, type_name: str, count: int) -> list:
        code, size = _PRIMITIVES[type_name]
        if count == 0:
            return []
        self._align(size)
        values = struct.unpack_from(f"{self._endian}{count}{code}", self._data, self._pos)
        self._pos += size * count
        return list(values)

    def _string(self) -> str:
        length = self._primitive("uint32")
        if self._pos + length > len(self._data):
            raise CdrError(f"{self.type_name}: string runs past the payload end")
        raw = self._data[self._pos:self._pos + length]
        self._pos += length
        return raw[:-1].decode("utf-8", errors="replace") if raw.endswith(b"\x00") else raw.decode("utf-8", errors="replace")

    def _value(self, type_name: str):
        if type_name in _PRIMITIVES:
            return self._primitive(type_name)
        if type_name == "string":
            return self._string()
        if type_name == "wstring":
            raise CdrError(f"{self.type_name}: wstring fields are not supported")
        return self._message(type_name)

    def _message(self, type_name: str) -> dict:
        out = {}
        for f in self.types[type_name]:
            if f.array == "":
                out[f.name] = self._value(f.type)
                continue
            count = f.size if f.array == "fixed" else self._primitive("uint32")
            if count > len(self._data):
                raise CdrError(f"{self.type_name}.{f.name}: sequence length {count} is impossible")
            if f.type in _PRIMITIVES:
                out[f.name] = self._primitives(f.type, count)
            else:
                out[f.name] = [self._value(f.type) for _ in range(count)]
        return out
