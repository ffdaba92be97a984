"""The SLCAN (Lawicel ASCII) line protocol as an adapter speaks it (pure: bytes in, bytes out).

Host -> adapter lines end in CR: `O` open, `L` open listen-only, `C` close, `Sn` bitrate,
`sXXYY` bit timing, `Yn` data bitrate, `V` version, `N` serial number, `F` status flags,
`Z0|1` timestamps, `tIIILDD..` / `TIIIIIIIILDD..` data frames, `rIIIL` / `RIIIIIIIIL` remote
frames, and the CANable 2.0 extension for CAN FD: `dIIIL..` (no bit rate switch) and `bIIIL..`
(with), L the FD length code in hex. The adapter answers CR for success and BEL for an error.
Frames it receives from the bus it sends the same way (`tIIILDD..` + CR, `b..` for FD). Like a
CANable it does not acknowledge transmitted frames with `z`, so every line the host reads is
either a reply to a command or a frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import can

OK = b"\r"
ERROR = b"\a"
VERSION_REPLY = b"V1013\r"
SERIAL_REPLY = b"NHXSM\r"


#: CAN FD length code -> data bytes
FD_DLC_BYTES = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def format_frame(message: can.Message) -> bytes:
    """python-can Message -> one SLCAN line (CR included)."""
    if message.is_fd:
        code = FD_DLC_BYTES.index(len(message.data))
        kind = ("B" if message.bitrate_switch else "D") if message.is_extended_id else \
            ("b" if message.bitrate_switch else "d")
        ident = f"{message.arbitration_id:08X}" if message.is_extended_id else f"{message.arbitration_id:03X}"
        return f"{kind}{ident}{code:X}{bytes(message.data).hex().upper()}\r".encode()
    if message.is_remote_frame:
        head = f"R{message.arbitration_id:08X}" if message.is_extended_id else f"r{message.arbitration_id:03X}"
        return f"{head}{message.dlc:d}\r".encode()
    head = f"T{message.arbitration_id:08X}" if message.is_extended_id else f"t{message.arbitration_id:03X}"
    return f"{head}{len(message.data):d}{bytes(message.data).hex().upper()}\r".encode()


def parse_frame(line: str) -> can.Message:
    """One SLCAN frame line without its CR -> Message; ValueError if it is not well formed."""
    kind = line[:1]
    if kind in ("d", "b", "D", "B"):
        return _parse_fd_frame(line)
    if kind in ("t", "r"):
        id_len = 3
    elif kind in ("T", "R"):
        id_len = 8
    else:
        raise ValueError(f"not a frame line: {line!r}")
    if len(line) < 1 + id_len + 1:
        raise ValueError(f"frame line too short: {line!r}")
    ident = int(line[1:1 + id_len], 16)
    if ident > (0x7FF if id_len == 3 else 0x1FFFFFFF):
        raise ValueError(f"identifier out of range: {line!r}")
    dlc_char = line[1 + id_len]
    if not dlc_char.isdigit() or int(dlc_char) > 8:
        raise ValueError(f"bad length in {line!r}")
    dlc = int(dlc_char)
    payload = line[2 + id_len:]
    if kind in ("r", "R"):
        if payload:
            raise ValueError(f"remote frame with data: {line!r}")
        return can.Message(arbitration_id=ident, is_extended_id=id_len == 8, is_remote_frame=True, dlc=dlc)
    if len(payload) != 2 * dlc:
        raise ValueError(f"{dlc} data bytes announced, {len(payload) / 2:g} given: {line!r}")
    return can.Message(arbitration_id=ident, is_extended_id=id_len == 8, data=bytes.fromhex(payload))


def _parse_fd_frame(line: str) -> can.Message:
    kind = line[0]
    id_len = 3 if kind in ("d", "b") else 8
    if len(line) < 2 + id_len:
        raise ValueError(f"FD frame line too short: {line!r}")
    ident = int(line[1:1 + id_len], 16)
    if ident > (0x7FF if id_len == 3 else 0x1FFFFFFF):
        raise ValueError(f"identifier out of range: {line!r}")
    code = int(line[1 + id_len], 16)
    payload = line[2 + id_len:]
    if len(payload) != 2 * FD_DLC_BYTES[code]:
        raise ValueError(f"{FD_DLC_BYTES[code]} data bytes announced, {len(payload) / 2:g} given: {line!r}")
    return can.Message(arbitration_id=ident, is_extended_id=id_len == 8, is_fd=True,
                       bitrate_switch=kind in ("b", "B"), data=bytes.fromhex(payload))


@dataclass
class AdapterChannel:
    """The per-connection state of the adapter: whether the host has opened the channel."""

    is_open: bool = False
    listen_only: bool = False

    def handle_line(self, line: str) -> tuple[bytes, can.Message | None]:
        """One host line (CR stripped) -> (reply bytes, frame to put on the bus or None)."""
        if not line:
            return OK, None
        cmd = line[0]
        if cmd in "tTrRdDbB":
            if not self.is_open or self.listen_only:
                return ERROR, None
            try:
                return b"", parse_frame(line)
            except ValueError:
                return ERROR, None
        if cmd in ("O", "L") and len(line) == 1:
            self.is_open, self.listen_only = True, cmd == "L"
            return OK, None
        if cmd == "C" and len(line) == 1:
            self.is_open = False
            return OK, None
        if cmd == "S" and len(line) == 2 and line[1] in "0123456789":
            return OK, None
        if cmd == "s" and len(line) == 5:
            try:
                int(line[1:], 16)
            except ValueError:
                return ERROR, None
            return OK, None
        if cmd == "Y" and len(line) == 2:
            return OK, None
        if line == "V":
            return VERSION_REPLY, None
        if line == "N":
            return SERIAL_REPLY, None
        if line == "F":
            return b"F00\r", None
        if cmd == "Z" and line[1:] in ("0", "1"):
            return OK, None
        return ERROR, None
