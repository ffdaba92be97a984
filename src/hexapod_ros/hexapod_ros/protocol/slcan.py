"""SLCAN (Lawicel ASCII) frame lines, in batches: bytes of many lines <-> FrameArray (pure, no I/O).

Lines end in CR; an adapter answers a command with CR (ok) or BEL (error) alone. Frame lines:
`tIIIL DD..` / `TIIIIIIIIL DD..` data (L = 0..8 bytes), `rIIIL` / `RIIIIIIIIL` remote, and the
CANable 2.0 extension for CAN FD, `dIIIL..` (no bit rate switch) / `bIIIL..` (with), `D`/`B` with
29-bit identifiers, L the FD length code in hex (0..F -> 0..8, 12, 16, 20, 24, 32, 48, 64 bytes).
Hex digits are written upper case and read in either case. This is the line format python-can's
`slcan` interface writes and reads (`slcanBus.send`, `_recv_internal`), checked against it in
tests/test_protocol_batch.py.

Why our own: python-can's slcan reads one byte per pyserial `read()` call and builds a Message
per line (300 us of CPU a frame reading a pty, 43,000 lines/s even from memory); the surface's
buses carry thousands of frames per second per process. Batches of 1000 lines: 1.5 million
lines/s parsed, 1.9 million formatted (benchmarks/bench_protocol.py, on a loaded 2-core machine):
`parse_lines`/`format_frames` handle a whole read or write with numpy over the byte buffer
(vectorised over the lines; only malformed and non-frame lines are looked at one by one).
`format_frame`/`parse_frame` are the single-line forms on python-can Messages, for the simulated
adapter and for tests: one line through the line-by-line form, so there is one set of rules for
a line and a batch.
"""
from __future__ import annotations

import binascii
import re
import time
from dataclasses import dataclass, field

import can
import numpy as np

from hexapod_ros.protocol.frames import CLASSIC_WIDTH, FrameArray

CR, BEL = 0x0D, 0x07

#: CAN FD length code -> data bytes
FD_DLC_BYTES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF
#: longest frame line without its CR: 'B' + 8 identifier digits + length code + 64 bytes in hex
MAX_LINE = 1 + 8 + 1 + 2 * 64

_HEX_VALUE = np.full(256, -1, np.int16)
for _i, _c in enumerate(b"0123456789ABCDEF"):
    _HEX_VALUE[_c] = _i
for _i, _c in enumerate(b"abcdef"):
    _HEX_VALUE[_c] = 10 + _i
_HEX_CHAR = np.frombuffer(b"0123456789ABCDEF", np.uint8)
_FRAME_KINDS = b"tTrRdDbB"
_IS_FRAME_KIND = np.zeros(256, bool)
_IS_FRAME_KIND[np.frombuffer(_FRAME_KINDS, np.uint8)] = True
_FD_BYTES = np.array(FD_DLC_BYTES, np.int64)


def _kind_table(kinds: bytes) -> np.ndarray:
    table = np.zeros(256, bool)
    table[np.frombuffer(kinds, np.uint8)] = True
    return table


# per first character of a line: which kind of frame line it is (lookups, cheaper than np.isin)
_IS_EXTENDED = _kind_table(b"TRDB")
_IS_FD, _IS_BRS, _IS_REMOTE = _kind_table(b"dDbB"), _kind_table(b"bB"), _kind_table(b"rR")
_FD_CODE = np.full(65, -1, np.int64)
_FD_CODE[_FD_BYTES] = np.arange(16)


@dataclass
class SlcanRead:
    """What one buffer of SLCAN lines holds (each line as read, its terminator included)."""

    frames: FrameArray  # every well-formed frame line (t T r R d D b B), in order
    bad_lines: list[bytes] = field(default_factory=list)  # frame lines that are not well formed
    other_lines: list[bytes] = field(default_factory=list)  # replies (CR, BEL), 'V1013', 'F00', commands, ...
    rest: bytes = b""  # an incomplete last line (no CR yet): pass it back in front of the next read


#: a read of at most this many bytes (~45 classic lines) is parsed line by line, a batch of at
#: most SMALL_BATCH frames formatted line by line: below these sizes numpy's fixed cost per call
#: (some 40 array operations) is more than Python's per line. benchmarks/bench_protocol.py,
#: "slcan_small_batches", on the 2-core machine: six 8-byte frames (one hexapod's command or
#: status set) parsed in 39 us line by line against 199 us with arrays, formatted in 13 us against
#: 158 us; the two break even near 64 lines read and 96 frames formatted. Both forms follow the
#: same rules and are tested against each other line for line (tests/test_protocol_batch.py).
SMALL_READ = 1024
SMALL_BATCH = 64


def parse_lines(buffer: bytes, timestamp: float | None = None) -> SlcanRead:
    """Bytes of CR-terminated lines (BEL alone is a reply line) -> SlcanRead; the frames are stamped
    `timestamp` [s] (default time.time())."""
    stamp = time.time() if timestamp is None else timestamp
    if len(buffer) <= SMALL_READ:
        return _parse_rows(bytes(buffer), stamp)
    return _parse_arrays(buffer, stamp)


_TERMINATED_LINE = re.compile(rb"[^\r\a]*[\r\a]")
_HEX_BYTES = b"0123456789ABCDEFabcdef"
_HEX_DIGIT = {c: int(chr(c), 16) for c in _HEX_BYTES}
_ROW_FD, _ROW_BRS, _ROW_EXTENDED, _ROW_REMOTE = (frozenset(k) for k in (b"dDbB", b"bB", b"TRDB", b"rR"))
_ROW_FRAME_KINDS = frozenset(_FRAME_KINDS)


def _parse_rows(buffer: bytes, stamp: float) -> SlcanRead:
    """parse_lines line by line (small reads; the rules of `_parse_arrays`, one line at a time)."""
    ids, lengths, payloads, bad, other = [], [], [], [], []
    fds, brss, extendeds, remotes = [], [], [], []
    end = 0
    for match in _TERMINATED_LINE.finditer(buffer):
        line = match.group()
        end = match.end()
        first = line[0]
        if first not in _ROW_FRAME_KINDS:  # an empty line's first character is its terminator
            other.append(line)
            continue
        body = line[:-1]
        extended = first in _ROW_EXTENDED
        id_len = 8 if extended else 3
        fd, remote = first in _ROW_FD, first in _ROW_REMOTE
        dlc = _HEX_DIGIT.get(body[1 + id_len], -1) if len(body) >= 2 + id_len else -1
        if line[-1] != CR or len(body) > MAX_LINE or dlc < 0 or (not fd and dlc > 8):
            bad.append(line)
            continue
        nbytes = FD_DLC_BYTES[dlc] if fd else dlc
        count = 0 if remote else nbytes
        id_text, payload = body[1:1 + id_len], body[2 + id_len:]
        if (len(body) != 2 + id_len + 2 * count or id_text.translate(None, _HEX_BYTES)
                or payload.translate(None, _HEX_BYTES)):
            bad.append(line)
            continue
        ident = int(id_text, 16)
        if ident > (MAX_EXTENDED_ID if extended else MAX_STANDARD_ID):
            bad.append(line)
            continue
        ids.append(ident)
        lengths.append(dlc if remote else nbytes)
        payloads.append(binascii.unhexlify(payload))
        fds.append(fd)
        brss.append(first in _ROW_BRS)
        extendeds.append(extended)
        remotes.append(remote)
    rest = buffer[end:]
    n = len(ids)
    if not n:
        return SlcanRead(FrameArray.empty(stamp), bad, other, rest)
    width = max(CLASSIC_WIDTH, max(len(p) for p in payloads))
    data = np.frombuffer(bytearray(b"".join(p.ljust(width, b"\0") for p in payloads)), np.uint8).reshape(n, width)
    frames = FrameArray(np.array(ids, np.int64), data, np.array(lengths, np.int64), np.array(fds, bool),
                        np.array(brss, bool), np.array(extendeds, bool), np.array(remotes, bool), stamp)
    return SlcanRead(frames, bad, other, rest)


def _parse_arrays(buffer: bytes, stamp: float) -> SlcanRead:
    """parse_lines with numpy over the whole buffer (large reads)."""
    buf = np.frombuffer(buffer, np.uint8)
    term = np.flatnonzero((buf == CR) | (buf == BEL))
    if term.size == 0:
        return SlcanRead(FrameArray.empty(stamp), [], [], bytes(buffer))
    rest = bytes(buffer[int(term[-1]) + 1:])
    n, size = term.size, buf.size
    starts = np.empty(n, np.int64)
    starts[0] = 0
    starts[1:] = term[:-1] + 1
    lens = term - starts  # without the terminator
    first = buf[starts]  # an empty line's "first character" is its terminator: not a frame kind
    framish = _IS_FRAME_KIND[first]
    rows = np.flatnonzero(framish & (buf[term] == CR) & (lens <= MAX_LINE))

    # every frame line at once: the whole buffer's hex values once, then gathers per line
    s, ln, kind = starts[rows], lens[rows], first[rows]
    ext, fd, remote = _IS_EXTENDED[kind], _IS_FD[kind], _IS_REMOTE[kind]
    id_len = np.where(ext, 8, 3)
    hv = _HEX_VALUE[buf]  # int16, -1 where not a hex digit
    last = size - 1
    dlc = np.where(ln >= 2 + id_len, hv[np.minimum(s + 1 + id_len, last)], -1).astype(np.int64)
    dlc_ok = (dlc >= 0) & (fd | (dlc <= 8))
    nbytes = np.where(fd, _FD_BYTES[dlc & 15], np.minimum(np.maximum(dlc, 0), 8))
    data_bytes = np.where(remote, 0, nbytes)
    shaped = np.flatnonzero(dlc_ok & (ln == 2 + id_len + 2 * data_bytes))
    rows, s, id_len, ext, count = rows[shaped], s[shaped], id_len[shaped], ext[shaped], data_bytes[shaped]
    # identifier digits: a non-hex digit (-1) makes the identifier negative
    ident = np.zeros(rows.size, np.int64)
    for j in range(3):
        ident = (ident << 4) | hv[np.minimum(s + 1 + j, last)]
    if ext.any():
        e = np.flatnonzero(ext)
        wide = np.zeros(e.size, np.int64)
        for j in range(8):
            wide = (wide << 4) | hv[np.minimum(s[e] + 1 + j, last)]
        ident[e] = wide
    good = (ident >= 0) & (ident <= np.where(ext, MAX_EXTENDED_ID, MAX_STANDARD_ID))
    nb = int(count.max(initial=0))
    values = None
    if nb:
        pairs = (hv[:-1] << 4) | hv[1:]  # the byte each two hex digits starting here stand for; < 0 if not hex
        values = pairs[np.minimum((s + 2 + id_len)[:, None] + 2 * np.arange(nb), size - 2)]
        if int(count.min()) < nb:
            outside = np.arange(nb) >= count[:, None]
            values[outside] = 0
        good &= (values >= 0).all(axis=1)
    g = np.flatnonzero(good)
    frame_rows = rows[g]
    k = kind[shaped][g]
    is_remote = _IS_REMOTE[k]
    width = max(CLASSIC_WIDTH, int(count[g].max(initial=0)))
    data = np.zeros((g.size, width), np.uint8)
    if values is not None and g.size:
        data[:, :nb] = values[g, :min(nb, width)]
    length = np.where(is_remote, dlc[shaped][g], nbytes[shaped][g])
    frames = FrameArray(ident[g], data, length, _IS_FD[k], _IS_BRS[k], _IS_EXTENDED[k], is_remote, stamp)
    bad, other = [], []
    if g.size != n:
        ok = np.zeros(n, bool)
        ok[frame_rows] = True
        ends = (term + 1).tolist()
        begin = starts.tolist()
        framish_list = framish.tolist()
        for row in np.flatnonzero(~ok).tolist():
            (bad if framish_list[row] else other).append(bytes(buffer[begin[row]:ends[row]]))
    return SlcanRead(frames, bad, other, rest)


def _frame_shape(frames: FrameArray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(identifier digits, data bytes, length character value) per frame; ValueError naming the first
    frame that has no SLCAN line (identifier out of range, impossible length)."""
    ids, length = frames.ids, frames.length
    id_len = np.where(frames.extended, 8, 3)
    id_bad = (ids < 0) | (ids > np.where(frames.extended, MAX_EXTENDED_ID, MAX_STANDARD_ID))
    fd_code = _FD_CODE[np.clip(length, 0, 64)]
    classic_bad = (length < 0) | (length > 8)
    fd_bad = (length < 0) | (length > 64) | (fd_code < 0) | frames.remote
    length_bad = np.where(frames.fd, fd_bad, classic_bad)
    bad = id_bad | length_bad
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        what = (f"identifier 0x{int(ids[row]):X} out of range" if id_bad[row] else
                f"{'CAN FD ' if frames.fd[row] else ''}{'remote ' if frames.remote[row] else ''}frame of {int(length[row])} bytes")
        raise ValueError(f"frame {row} has no SLCAN line: {what}")
    data_bytes = np.where(frames.remote, 0, length)
    dlc_char = np.where(frames.fd, fd_code, length)
    return id_len, data_bytes, dlc_char


def format_frames(frames: FrameArray) -> bytes:
    """FrameArray -> one SLCAN line + CR per frame, in order (the lines python-can's slcan writes);
    ValueError naming the first frame that has no line."""
    n = len(frames)
    if n == 0:
        return b""
    if n <= SMALL_BATCH:
        return _format_rows(frames)
    return _format_arrays(frames)


_FD_CODE_OF = {count: code for code, count in enumerate(FD_DLC_BYTES)}


def _format_rows(frames: FrameArray) -> bytes:
    """format_frames line by line (small batches; the rules of `_format_arrays`)."""
    width = frames.data.shape[1]
    raw = frames.data.tobytes()
    out = []
    rows = zip(frames.ids.tolist(), frames.length.tolist(), frames.fd.tolist(), frames.brs.tolist(),
               frames.extended.tolist(), frames.remote.tolist())
    for row, (ident, length, fd, brs, extended, remote) in enumerate(rows):
        if not 0 <= ident <= (MAX_EXTENDED_ID if extended else MAX_STANDARD_ID):
            raise ValueError(f"frame {row} has no SLCAN line: identifier 0x{ident:X} out of range")
        if (length not in _FD_CODE_OF or remote) if fd else not 0 <= length <= 8:
            raise ValueError(f"frame {row} has no SLCAN line: {'CAN FD ' if fd else ''}"
                             f"{'remote ' if remote else ''}frame of {length} bytes")
        head = f"{ident:08X}" if extended else f"{ident:03X}"
        if remote:
            out.append(f"{'R' if extended else 'r'}{head}{length:d}\r")
            continue
        data = raw[row * width:row * width + length].hex().upper()
        if fd:
            kind = ("B" if brs else "D") if extended else ("b" if brs else "d")
            out.append(f"{kind}{head}{_FD_CODE_OF[length]:X}{data}\r")
        else:
            out.append(f"{'T' if extended else 't'}{head}{length:d}{data}\r")
    return "".join(out).encode("ascii")


def _format_arrays(frames: FrameArray) -> bytes:
    """format_frames with numpy over the whole batch (large batches)."""
    n = len(frames)
    id_len, data_bytes, dlc_char = _frame_shape(frames)
    line_len = 3 + id_len + 2 * data_bytes
    offsets = np.zeros(n, np.int64)
    np.cumsum(line_len[:-1], out=offsets[1:])
    out = np.empty(int(offsets[-1] + line_len[-1]), np.uint8)
    ext, fd, brs, remote = frames.extended, frames.fd, frames.brs, frames.remote
    kind = np.where(remote, np.where(ext, ord("R"), ord("r")),
                    np.where(fd, np.where(brs, np.where(ext, ord("B"), ord("b")), np.where(ext, ord("D"), ord("d"))),
                             np.where(ext, ord("T"), ord("t"))))
    out[offsets] = kind
    ids = frames.ids
    for digits in (3, 8):
        rows = np.flatnonzero(id_len == digits)
        if rows.size == 0:
            continue
        shifts = 4 * np.arange(digits - 1, -1, -1)
        out[offsets[rows, None] + 1 + np.arange(digits)] = _HEX_CHAR[(ids[rows, None] >> shifts) & 0xF]
    out[offsets + 1 + id_len] = _HEX_CHAR[dlc_char]
    nb = int(data_bytes.max())
    if nb:
        data = frames.data[:, :nb]
        pos = (offsets + 2 + id_len)[:, None] + 2 * np.arange(nb)
        if int(data_bytes.min()) < nb:  # ragged: only the bytes each frame has
            inside = np.arange(nb) < data_bytes[:, None]
            pos, data = pos[inside], data[inside]
        out[pos] = _HEX_CHAR[data >> 4]
        out[pos + 1] = _HEX_CHAR[data & 0xF]
    out[offsets + line_len - 1] = CR
    return out.tobytes()


def format_frame(message: can.Message) -> bytes:
    """python-can Message -> one SLCAN line (CR included); ValueError if it has none."""
    return _format_rows(FrameArray.from_messages([message], timestamp=0.0))


def parse_frame(line: str) -> can.Message:
    """One SLCAN frame line without its CR -> Message; ValueError if it is not well formed."""
    read = _parse_rows(line.encode("ascii", errors="replace") + b"\r", 0.0)
    if len(read.frames) != 1 or read.bad_lines or read.other_lines or read.rest:
        raise ValueError(f"not a well-formed SLCAN frame line: {line!r}")
    return read.frames.to_messages()[0]


__all__ = ["FD_DLC_BYTES", "MAX_LINE", "SlcanRead", "format_frame", "format_frames", "parse_frame", "parse_lines"]
