"""MCAP record layout (https://mcap.dev/spec): opcodes, magic and the little-endian primitives
shared by the writer, the reader and the recovery (pure data, no I/O)."""
from __future__ import annotations

import struct

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

#: opcode (uint8) + record length (uint64)
RECORD_PREFIX = struct.Struct("<BQ")
#: Message record body before the payload: channel id, sequence, log time [ns], publish time [ns]
MESSAGE_HEADER = struct.Struct("<HIQQ")
#: Chunk record body before compression string: start [ns], end [ns], uncompressed size, crc
CHUNK_HEADER = struct.Struct("<QQQI")
U16 = struct.Struct("<H")
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")


class McapFormatError(ValueError):
    """A file or record is not valid MCAP; the message says where and what."""


def pack_string(text: str) -> bytes:
    raw = text.encode("utf-8")
    return U32.pack(len(raw)) + raw


def pack_bytes(data: bytes) -> bytes:
    return U32.pack(len(data)) + data


def pack_string_map(mapping: dict[str, str]) -> bytes:
    # Keys sorted so that equal maps give equal bytes (the spec leaves the order free).
    body = b"".join(pack_string(k) + pack_string(v) for k, v in sorted(mapping.items()))
    return U32.pack(len(body)) + body


def record(opcode: int, body: bytes) -> bytes:
    return RECORD_PREFIX.pack(opcode, len(body)) + body


class Cursor:
    """Reads MCAP primitives from one record body, raising McapFormatError when it runs short."""

    __slots__ = ("data", "pos", "end", "what")

    def __init__(self, data: bytes | memoryview, what: str, start: int = 0, end: int | None = None):
        self.data = data
        self.pos = start
        self.end = len(data) if end is None else end
        self.what = what

    def _take(self, size: int) -> int:
        start = self.pos
        if start + size > self.end:
            raise McapFormatError(f"{self.what}: record ends {start + size - self.end} byte(s) early")
        self.pos = start + size
        return start

    def u8(self) -> int:
        return self.data[self._take(1)]

    def u16(self) -> int:
        return U16.unpack_from(self.data, self._take(2))[0]

    def u32(self) -> int:
        return U32.unpack_from(self.data, self._take(4))[0]

    def u64(self) -> int:
        return U64.unpack_from(self.data, self._take(8))[0]

    def raw(self, size: int) -> bytes:
        start = self._take(size)
        return bytes(self.data[start:start + size])

    def string(self) -> str:
        size = self.u32()
        try:
            return self.raw(size).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise McapFormatError(f"{self.what}: string is not UTF-8 ({exc})") from None

    def bytes_u32(self) -> bytes:
        return self.raw(self.u32())

    def string_map(self) -> dict[str, str]:
        size = self.u32()
        end = self.pos + size
        if end > self.end:
            raise McapFormatError(f"{self.what}: map runs past the record end")
        out = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        return out

    def rest(self) -> bytes:
        start = self.pos
        self.pos = self.end
        return bytes(self.data[start:self.end])
