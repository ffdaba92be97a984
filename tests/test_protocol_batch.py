"""The batch protocol layer: the DBC compiled to numpy (bit-identical to cantools), the batch codec
(equal to the per-frame one on mixed batches of good, unknown, malformed, FD and remote frames),
FrameArray, and SLCAN batch lines (equal to python-can's own slcan line format)."""
from __future__ import annotations

import can
import cantools
import numpy as np
import pytest
from can.interfaces.slcan import slcanBus

from hexapod_ros.protocol import (
    AxisCommand,
    AxisState,
    AxisStatus,
    EStopReason,
    Fault,
    Heartbeat,
    HexapodTargets,
    MalformedFrame,
    ProtocolError,
    StepperCodec,
    UnknownFrame,
)
from hexapod_ros.protocol.codec import load_database
from hexapod_ros.protocol.compiled import CompiledMessage, compile_database
from hexapod_ros.protocol.frames import FrameArray
from hexapod_ros.protocol.slcan import (
    FD_DLC_BYTES,
    SMALL_BATCH,
    SMALL_READ,
    _format_arrays,
    _format_rows,
    _parse_arrays,
    _parse_rows,
    format_frame,
    format_frames,
    parse_frame,
    parse_lines,
)

codec = StepperCodec()
ROWS = 400

# A DBC beyond the shipped one: signals at odd start bits, crossing bytes and 64-bit words, 64 bits
# signed and unsigned, 1 bit, a 64-byte FD message, scaling and a value table outside the range.
EDGE_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 Odd: 8 A
 SG_ S1 : 0|1@1+ (1,0) [0|1] "" B
 SG_ S3 : 1|3@1- (1,0) [-4|3] "" B
 SG_ S13 : 4|13@1- (1,0) [-4096|4095] "" B
 SG_ U47 : 17|47@1+ (1,0) [0|140737488355327] "" B
BO_ 101 Wide: 64 A
 SG_ Cross : 60|10@1+ (1,0) [0|1023] "" B
 SG_ U64 : 70|64@1+ (1,0) [0|18446744073709551615] "" B
 SG_ I64 : 134|64@1- (1,0) [-9223372036854775808|9223372036854775807] "" B
 SG_ I33 : 250|33@1- (1,0) [-4294967296|4294967295] "" B
 SG_ Tail : 500|12@1+ (1,0) [0|4095] "" B
BO_ 102 Scaled: 4 A
 SG_ Temp : 0|12@1+ (0.5,-40) [-40|100] "degC" B
 SG_ Mode : 12|4@1+ (1,0) [0|3] "" B
{frame_formats}
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "VFrameFormat" BO_ 101 14;
VAL_ 102 Mode 0 "OFF" 1 "ON" 15 "INVALID" ;
""".format(frame_formats='BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN",' + '"reserved",' * 12
           + '"StandardCAN_FD","ExtendedCAN_FD";')


def _databases():
    return [("shipped", load_database()), ("edge", cantools.database.load_string(EDGE_DBC, database_format="dbc"))]


def _random_raw(rng, compiled: CompiledMessage, n: int) -> dict[str, np.ndarray]:
    """Raw values over each signal's strict range, its extremes and 0 included in every batch."""
    values = {}
    for s in compiled.signals:
        lo, hi = s.raw_min, s.raw_max
        if hi >= 1 << 63:  # unsigned 64 bit: random 64-bit patterns as uint64
            v = rng.integers(0, 1 << 63, n, dtype=np.uint64) * np.uint64(2) + rng.integers(0, 2, n, dtype=np.uint64)
            v[:3] = [lo, hi, 0]
        else:
            v = rng.integers(lo, hi, n, dtype=np.int64, endpoint=True)
            v[:3] = [lo, hi, 0 if lo <= 0 <= hi else lo]
        values[s.name] = v
    return values


@pytest.mark.parametrize("which", ["shipped", "edge"])
def test_compiled_encode_is_bit_identical_to_cantools_on_every_message_and_signal(which):
    db = dict(_databases())[which]
    rng = np.random.default_rng(11)
    compiled = compile_database(db)
    assert set(compiled) == {m.name for m in db.messages}
    for message in db.messages:
        c = compiled[message.name]
        assert c.signal_names == tuple(s.name for s in message.signals)
        raw = _random_raw(rng, c, ROWS)
        batch = c.encode(raw)
        assert batch.shape == (ROWS, message.length) and batch.dtype == np.uint8
        for row in range(ROWS):
            values = {name: int(v[row]) for name, v in raw.items()}
            expected = message.encode(values, scaling=False, strict=True)
            assert batch[row].tobytes() == expected, (message.name, values)
            assert c.encode_one(values) == expected


@pytest.mark.parametrize("which", ["shipped", "edge"])
def test_compiled_decode_is_bit_identical_to_cantools_on_random_payloads(which):
    db = dict(_databases())[which]
    rng = np.random.default_rng(12)
    compiled = compile_database(db)
    for message in db.messages:
        c = compiled[message.name]
        payloads = rng.integers(0, 256, (ROWS, message.length), dtype=np.uint8)
        payloads[0], payloads[1] = 0, 0xFF  # every signal at 0 and at all ones
        decoded = c.decode(payloads)
        assert set(decoded) == set(c.signal_names)
        for row in range(ROWS):
            expected = message.decode(payloads[row].tobytes(), scaling=False, decode_choices=False)
            assert {name: int(v[row]) for name, v in decoded.items()} == expected, message.name
            assert c.decode_one(payloads[row].tobytes()) == expected
        # a wider batch (the FD width of a FrameArray): the bytes beyond the message are ignored
        wide = np.concatenate([payloads, rng.integers(0, 256, (ROWS, 64), dtype=np.uint8)], axis=1)
        for name, v in c.decode(wide).items():
            assert np.array_equal(v, decoded[name])


@pytest.mark.parametrize("which", ["shipped", "edge"])
def test_compiled_strict_ranges_match_cantools(which):
    db = dict(_databases())[which]
    compiled = compile_database(db)
    for message in db.messages:
        c = compiled[message.name]
        base = {s.name: max(s.raw_min, min(0, s.raw_max)) for s in c.signals}
        for s in c.signals:
            for value in (s.raw_min - 1, s.raw_max + 1):
                cantools_refuses = True
                try:
                    message.encode({**base, s.name: value}, scaling=False, strict=True)
                    cantools_refuses = False
                except (cantools.database.EncodeError, ValueError, OverflowError, Exception):
                    pass
                choice = value in s.choice_values
                assert cantools_refuses != choice, (message.name, s.name, value)
                if choice:
                    continue
                with pytest.raises(ValueError, match=s.name):
                    c.encode_one({**base, s.name: value})
                column = np.zeros(5, np.uint64 if value > (1 << 63) - 1 else np.int64) + base[s.name]
                if value > (1 << 64) - 1 or value < -(1 << 63):
                    continue  # not representable in a 64-bit array at all
                column[3] = value
                with pytest.raises(ValueError, match=rf"{s.name} = {value}\b.*\(frame 3\)"):
                    c.encode({**base, s.name: column})
        with pytest.raises(ValueError, match="missing"):
            c.encode_one({})
        with pytest.raises(ValueError, match="unknown signal"):
            c.encode_one({**base, "Nope": 0})


def test_compiled_value_table_entries_outside_the_range_are_encodable_like_cantools():
    db = cantools.database.load_string(EDGE_DBC, database_format="dbc")
    message = db.get_message_by_name("Scaled")
    c = compile_database(db)["Scaled"]
    assert c.signal("Mode").choice_values == (15,)
    assert c.encode_one({"Temp": 0, "Mode": 15}) == message.encode({"Temp": 0, "Mode": 15}, scaling=False)
    assert c.encode({"Temp": np.array([0, 280]), "Mode": np.array([15, 3])}).shape == (2, 4)
    assert c.signal("Temp").raw_max == 280  # (100 - -40) / 0.5


def test_big_endian_signals_are_refused_by_name():
    motorola = 'BO_ 103 Motorola: 2 A\n SG_ Word : 7|16@0+ (1,0) [0|65535] "" B\n'
    db = cantools.database.load_string(EDGE_DBC.replace("BO_ 102 ", motorola + "BO_ 102 "), database_format="dbc")
    with pytest.raises(NotImplementedError, match="Word of message Motorola.*big-endian"):
        compile_database(db)


def test_non_integer_values_are_refused():
    c = compile_database(load_database())["Heartbeat"]
    with pytest.raises(ValueError, match="Counter = nan"):
        c.encode({"BootCount": 1, "Counter": np.array([1.0, np.nan]), "UptimeSeconds": 0})
    with pytest.raises(ValueError, match="Counter = 1.5"):
        c.encode_one({"BootCount": 1, "Counter": 1.5, "UptimeSeconds": 0})
    assert c.encode({"BootCount": 1, "Counter": np.array([2.0]), "UptimeSeconds": 0}).tolist() == [[1, 2, 0, 0]]


# ------------------------------------------------------------------------ the batch codec
def _random_fields(rng, n):
    return dict(hexapods=rng.integers(1, 32, n), axes=rng.integers(0, 6, n))


def test_batch_encoders_equal_the_per_frame_encoders():
    rng = np.random.default_rng(3)
    n = 300
    f = _random_fields(rng, n)
    target = rng.integers(-2**31, 2**31, n)
    target[:2] = [-2**31, 2**31 - 1]
    speed, seq = rng.integers(0, 65536, n), rng.integers(0, 256, n)
    flags = [rng.integers(0, 2, n).astype(bool) for _ in range(4)]
    batch = codec.encode_axis_commands(f["hexapods"], f["axes"], target, speed, seq, *flags)
    per_frame = [codec.encode_command(int(h), int(a), AxisCommand(int(t), int(s), int(q), *(bool(x[i]) for x in flags)))
                 for i, (h, a, t, s, q) in enumerate(zip(f["hexapods"], f["axes"], target, speed, seq))]
    assert batch == FrameArray.from_messages(per_frame)

    state = rng.choice([int(s) for s in AxisState], n)
    faults = rng.integers(0, 32, n)
    sw = [rng.integers(0, 2, n).astype(bool) for _ in range(4)]
    echo, counter = rng.integers(0, 256, n), rng.integers(0, 256, n)
    batch = codec.encode_axis_statuses(f["hexapods"], f["axes"], target, state, sw[0], sw[1], sw[2], sw[3], faults, echo,
                                       counter)
    per_frame = [codec.encode_status(int(f["hexapods"][i]), int(f["axes"][i]), AxisStatus(
        int(target[i]), AxisState(int(state[i])), bool(sw[0][i]), bool(sw[1][i]), bool(sw[2][i]), bool(sw[3][i]),
        Fault(int(faults[i])), int(echo[i]), int(counter[i]))) for i in range(n)]
    assert batch == FrameArray.from_messages(per_frame)

    boot, up = rng.integers(0, 256, n), rng.integers(0, 65536, n)
    batch = codec.encode_heartbeats(f["hexapods"], f["axes"], boot, counter, up)
    per_frame = [codec.encode_heartbeat(int(f["hexapods"][i]), int(f["axes"][i]),
                                        Heartbeat(int(boot[i]), int(counter[i]), int(up[i]))) for i in range(n)]
    assert batch == FrameArray.from_messages(per_frame)
    assert batch.data.shape == (n, 8) and set(batch.length.tolist()) == {4}

    hexapods = rng.integers(0, 32, n)
    reasons = rng.choice([int(r) for r in EStopReason], n)
    batch = codec.encode_estops(hexapods, reasons)
    assert batch == FrameArray.from_messages([codec.encode_estop(int(h), int(r)) for h, r in zip(hexapods, reasons)])

    targets = rng.integers(-2**31, 2**31, (n, 6))
    batch = codec.encode_hexapod_targets(f["hexapods"], targets, speed, seq, *flags)
    per_frame = [codec.encode_targets(int(f["hexapods"][i]), HexapodTargets(
        tuple(int(t) for t in targets[i]), int(speed[i]), int(seq[i]), *(bool(x[i]) for x in flags))) for i in range(n)]
    assert batch == FrameArray.from_messages(per_frame)
    assert batch.fd.all() and batch.brs.all() and batch.data.shape == (n, 32)


def test_batch_encoders_broadcast_scalars():
    frames = codec.encode_axis_commands(3, np.arange(6), np.arange(6) * 100, 500, 9, True)
    assert len(frames) == 6 and frames.ids.tolist() == [0x118 + a for a in range(6)]
    assert codec.decode(frames.to_messages()[5]).payload == AxisCommand(500, 500, 9, True)
    one = codec.encode_hexapod_targets(2, [1, 2, 3, 4, 5, 6], 10, 1, True)
    assert len(one) == 1 and codec.decode(one.to_messages()[0]).payload.targets == (1, 2, 3, 4, 5, 6)
    assert len(codec.encode_estops(0)) == 1


@pytest.mark.parametrize("call, text", [
    (lambda: codec.encode_axis_commands(1, 0, 0, np.array([1, 2, 70000]), 0, True), r"SpeedLimit = 70000 .*\(frame 2\)"),
    (lambda: codec.encode_axis_commands(1, 0, 2**31, 0, 0, True), "TargetSteps = 2147483648"),
    (lambda: codec.encode_axis_commands(1, 0, 0, 0, 256, True), "Sequence = 256"),
    (lambda: codec.encode_axis_commands(1, 0, 0, 0, 0, 2), "Enable = 2"),
    (lambda: codec.encode_axis_commands(1, 0, np.array([0.0, np.nan]), 0, 0, True), "TargetSteps = nan"),
    (lambda: codec.encode_axis_commands(0, 0, 0, 0, 0, True), "hexapod id 0 outside 1..31"),
    (lambda: codec.encode_axis_commands(32, 0, 0, 0, 0, True), "hexapod id 32"),
    (lambda: codec.encode_axis_commands(1, 6, 0, 0, 0, True), "axis 6 outside 0..5"),
    (lambda: codec.encode_axis_commands(1, [0, 1], [0, 1, 2], 0, 0, True), "different lengths"),
    (lambda: codec.encode_axis_statuses(1, 0, 0, 16, True, True), "State = 16"),
    (lambda: codec.encode_axis_statuses(1, 0, 0, 1, True, True, faults=32), "faults = 32"),
    (lambda: codec.encode_heartbeats(1, 0, 0, 0, 65536), "UptimeSeconds = 65536"),
    (lambda: codec.encode_estops(32), "hexapod id 32 outside 0..31"),
    (lambda: codec.encode_estops(1, 256), "Reason = 256"),
    (lambda: codec.encode_hexapod_targets(1, [0] * 5, 0, 0, True), "targets must be"),
    (lambda: codec.encode_hexapod_targets(1, [[0] * 5 + [2**31]], 0, 0, True), "Target5 = 2147483648"),
])
def test_batch_encoders_refuse_values_naming_the_signal(call, text):
    with pytest.raises(ProtocolError, match=text):
        call()


def _mixed_batch(rng, n=1500) -> FrameArray:
    """Good frames of every message, and unknown, malformed, FD, remote and extended ones."""
    good = FrameArray.concat([
        codec.encode_axis_statuses(rng.integers(1, 32, 200), rng.integers(0, 6, 200), rng.integers(-2**31, 2**31, 200),
                                   rng.integers(0, 6, 200), 1, 0, 1, 0, rng.integers(0, 32, 200), 7, 9),
        codec.encode_heartbeats(rng.integers(1, 32, 100), rng.integers(0, 6, 100), 1, 2, 3),
        codec.encode_axis_commands(rng.integers(1, 32, 100), rng.integers(0, 6, 100), -5, 6, 7, True, False, True),
        codec.encode_hexapod_targets(rng.integers(1, 32, 50), rng.integers(-9, 9, (50, 6)), 1, 2, False, True),
        codec.encode_estops(rng.integers(0, 32, 50), 2)])
    random = []
    for _ in range(n - len(good)):
        fd = rng.random() < 0.15
        remote = not fd and rng.random() < 0.05
        extended = rng.random() < 0.05
        length = int(rng.choice(FD_DLC_BYTES)) if fd else int(rng.integers(0, 9))
        ident = int(rng.integers(0, 0x20000000 if extended else 0x800))
        data = bytes(rng.integers(0, 256, length, dtype=np.uint8)) if not remote else None
        if remote:
            random.append(can.Message(arbitration_id=ident, is_extended_id=extended, is_remote_frame=True, dlc=length))
        else:
            random.append(can.Message(arbitration_id=ident, is_extended_id=extended, is_fd=fd,
                                      bitrate_switch=fd and rng.random() < 0.5, data=data))
    frames = FrameArray.concat([good, FrameArray.from_messages(random)])
    return frames.select(rng.permutation(len(frames)))


_GROUP_OF = {AxisStatus: "statuses", Heartbeat: "heartbeats", AxisCommand: "commands", HexapodTargets: "targets"}


def _row_payload(decoded, group: str, position: int):
    g = getattr(decoded, group)
    v = {k: (g[k][position].tolist() if k != "targets" else tuple(g[k][position].tolist())) for k in g}
    if group == "statuses":
        return AxisStatus(v["actual_steps"], AxisState(v["state"]), v["homed"], v["enabled"], v["limit_low"],
                          v["limit_high"], Fault(v["faults"]), v["sequence_echo"], v["counter"])
    if group == "heartbeats":
        return Heartbeat(v["boot_count"], v["counter"], v["uptime_seconds"])
    if group == "commands":
        return AxisCommand(v["target_steps"], v["speed_limit"], v["sequence"], v["enable"], v["home"], v["stop"],
                           v["clear_fault"])
    if group == "targets":
        return HexapodTargets(v["targets"], v["speed_limit"], v["sequence"], v["enable"], v["home"], v["stop"],
                              v["clear_fault"])
    return v["reason"]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_batch_decode_equals_per_frame_decode_on_mixed_batches(seed):
    rng = np.random.default_rng(seed)
    frames = _mixed_batch(rng)
    decoded = codec.decode_frames(frames)
    problems = dict(decoded.problems)
    assert len(problems) == len(decoded.problems)
    position = {}  # row -> (group, position in the group)
    for group in ("statuses", "heartbeats", "commands", "targets", "estops"):
        for p, row in enumerate(getattr(decoded, group)["index"].tolist()):
            assert row not in position
            position[row] = (group, p)
    kinds = {0: 0, 1: 0, 2: 0}
    for row, message in enumerate(frames.to_messages()):
        kinds[int(decoded.kind[row])] += 1
        try:
            expected = codec.decode(message)
        except UnknownFrame as exc:
            assert decoded.kind[row] == 1 and problems[row] == str(exc)
            assert decoded.function[row] == decoded.hexapod[row] == decoded.axis[row] == -1 and row not in position
            continue
        except MalformedFrame as exc:
            assert decoded.kind[row] == 2 and problems[row] == str(exc) and row not in position
            assert decoded.function[row] >= 0
            continue
        assert decoded.kind[row] == 0 and row not in problems
        fid = expected.frame_id
        assert (decoded.function[row], decoded.hexapod[row], decoded.axis[row]) == (fid.function, fid.hexapod, fid.axis)
        group, p = position[row]
        assert getattr(decoded, group)["hexapod"][p] == fid.hexapod and getattr(decoded, group)["axis"][p] == fid.axis
        if group == "estops":
            assert _row_payload(decoded, group, p) == expected.payload.reason
        else:
            assert group == _GROUP_OF[type(expected.payload)]
            assert _row_payload(decoded, group, p) == expected.payload
    assert len(position) == kinds[0] and all(count > 20 for count in kinds.values()), kinds


def test_batch_decode_of_an_empty_batch_and_bad_states():
    empty = codec.decode_frames(FrameArray.empty())
    assert len(empty) == 0 and empty.statuses["index"].size == 0 and empty.targets["targets"].shape == (0, 6)
    frames = codec.encode_axis_statuses(1, [0, 1, 2], 0, [1, 15, 2], True, True)
    decoded = codec.decode_frames(frames)
    assert decoded.kind.tolist() == [0, 2, 0] and decoded.statuses["index"].tolist() == [0, 2]
    assert decoded.problems == [(1, "AxisStatus 0x209: unknown state 15")]


def test_decoded_fields_have_array_types():
    d = codec.decode_frames(codec.encode_axis_statuses([1, 2], 3, [-7, 8], 2, True, False, faults=[0, 9]))
    assert d.statuses["actual_steps"].dtype == np.int64 and d.statuses["homed"].dtype == bool
    assert d.statuses["faults"].tolist() == [0, int(Fault.STALL | Fault.ESTOP)]
    assert d.statuses["hexapod"].tolist() == [1, 2] and d.kind.dtype == np.int8


# ------------------------------------------------------------------------ FrameArray
def test_frame_array_messages_round_trip_concat_and_select():
    msgs = [can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDEF, data=bytes(range(8)), is_extended_id=True),
            can.Message(arbitration_id=0x10F, data=bytes(range(12)), is_fd=True, bitrate_switch=True, is_extended_id=False),
            can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=5, is_extended_id=False)]
    frames = FrameArray.from_messages(msgs)
    assert frames.data.shape == (4, 12) and frames.length.tolist() == [2, 8, 12, 5]
    assert frames.data[3].tolist() == [0] * 12 and frames.data[0, 2:].tolist() == [0] * 10
    back = frames.to_messages()
    for a, b in zip(msgs, back):
        assert a.equals(b, timestamp_delta=None)
    classic = FrameArray.classic([1, 2], [[9], [8]])
    both = FrameArray.concat([classic, frames])
    assert len(both) == 6 and both.data.shape == (6, 12) and both.payload(1) == b"\x08" and both.payload(4) == msgs[2].data
    assert both.select(both.fd) == frames.select([2])
    assert both.select(np.array([5, 0])).ids.tolist() == [0x7FF, 1]
    assert FrameArray.concat([]) == FrameArray.empty() and len(FrameArray.empty()) == 0
    with pytest.raises(ValueError, match="at most 8"):
        FrameArray.classic([1], [[0] * 9])


# ------------------------------------------------------------------------ SLCAN lines
class _FakeSerial:
    """Enough of a pyserial port for python-can's slcanBus.send/_recv_internal."""

    def __init__(self, incoming: bytes = b"") -> None:
        self.written = bytearray()
        self.incoming = bytearray(incoming)
        self.write_timeout = None

    def write(self, data: bytes) -> int:
        self.written += data
        return len(data)

    def flush(self) -> None:
        pass

    @property
    def in_waiting(self) -> int:
        return len(self.incoming)

    def read(self, size: int = 1) -> bytes:
        out = bytes(self.incoming[:size])
        del self.incoming[:size]
        return out


def _python_can_bus(incoming: bytes = b"") -> slcanBus:
    from queue import SimpleQueue

    bus = slcanBus.__new__(slcanBus)  # no serial port opened: only the line formatting/parsing is used
    bus.serialPortOrig = _FakeSerial(incoming)
    bus._buffer = bytearray()
    bus._queue = SimpleQueue()
    return bus


def _random_messages(rng, n: int) -> list[can.Message]:
    msgs = []
    for _ in range(n):
        extended = bool(rng.random() < 0.3)
        ident = int(rng.integers(0, 0x20000000 if extended else 0x800))
        r = rng.random()
        if r < 0.1:
            msgs.append(can.Message(arbitration_id=ident, is_extended_id=extended, is_remote_frame=True,
                                    dlc=int(rng.integers(0, 9))))
        elif r < 0.35:
            data = bytes(rng.integers(0, 256, int(rng.choice(FD_DLC_BYTES)), dtype=np.uint8))
            msgs.append(can.Message(arbitration_id=ident, is_extended_id=extended, is_fd=True,
                                    bitrate_switch=bool(rng.random() < 0.5), data=data))
        else:
            data = bytes(rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8))
            msgs.append(can.Message(arbitration_id=ident, is_extended_id=extended, data=data))
    msgs[0] = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\xff" * 8)
    msgs[1] = can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, is_fd=True, data=b"\xab" * 64)
    return msgs


def test_slcan_format_equals_python_can_slcan_send():
    rng = np.random.default_rng(5)
    msgs = _random_messages(rng, 1000)
    bus = _python_can_bus()
    for m in msgs:
        bus.send(m)
    oracle = bytes(bus.serialPortOrig.written)
    assert format_frames(FrameArray.from_messages(msgs)) == oracle
    assert b"".join(format_frame(m) for m in msgs) == oracle


def test_slcan_hand_written_lines():
    msgs = [can.Message(arbitration_id=0x2AB, data=b"\xde\xad", is_extended_id=False),
            can.Message(arbitration_id=0x12345678, data=b"", is_extended_id=True),
            can.Message(arbitration_id=0x10F, data=bytes(12), is_fd=True, bitrate_switch=True, is_extended_id=False),
            can.Message(arbitration_id=0x10F, data=b"\x01" * 64, is_fd=True, is_extended_id=True),
            can.Message(arbitration_id=0x001, is_remote_frame=True, dlc=8, is_extended_id=False)]
    lines = b"t2AB2DEAD\rT123456780\rb10F9" + b"00" * 12 + b"\rD0000010FF" + b"01" * 64 + b"\rr0018\r"
    assert format_frames(FrameArray.from_messages(msgs)) == lines
    assert parse_lines(lines).frames == FrameArray.from_messages(msgs)


def test_slcan_parse_equals_python_can_slcan_reader_and_round_trips():
    rng = np.random.default_rng(6)
    msgs = _random_messages(rng, 1000)
    lines = format_frames(FrameArray.from_messages(msgs))
    read = parse_lines(lines, timestamp=12.5)
    assert read.bad_lines == [] and read.other_lines == [] and read.rest == b"" and read.frames.timestamp == 12.5
    assert read.frames == FrameArray.from_messages(msgs)
    assert format_frames(read.frames) == lines
    bus = _python_can_bus(lines)
    oracle = [bus._recv_internal(0)[0] for _ in msgs]
    assert read.frames == FrameArray.from_messages(oracle)
    # hex digits are read in either case (the kind letters are case sensitive)
    mixed = parse_lines(b"t2ab2deAD\rT0a0b0c0d1fF\r")
    assert mixed.frames.ids.tolist() == [0x2AB, 0x0A0B0C0D] and mixed.frames.payload(0) == b"\xde\xad"
    assert mixed.frames.payload(1) == b"\xff"


def test_slcan_batch_and_single_line_forms_agree():
    rng = np.random.default_rng(8)
    lines = format_frames(FrameArray.from_messages(_random_messages(rng, 300))).split(b"\r")[:-1]
    for line in lines:
        assert format_frame(parse_frame(line.decode())) == line + b"\r"


BAD_LINES = [b"t2Z8XYZ", b"t12", b"t1238", b"t12380011", b"t123900", b"t8002AABB", b"t123A" + b"00" * 10,
             b"T1234567", b"T2000000000", b"T1234567z2AABB", b"r1239", b"r12320011", b"d1239" + b"00" * 11,
             b"b123G", b"b123", b"D1234567F" + b"00" * 63, b"t 122AABB", b"t12_2AABB", b"t1232+AAB",
             b"t1232AA BB", b"b" + b"1" * 200]


@pytest.mark.parametrize("bad", BAD_LINES)
def test_malformed_lines_are_bad_in_both_forms(bad):
    with pytest.raises(ValueError):
        parse_frame(bad.decode())
    read = parse_lines(b"t1230\r" + bad + b"\rt4561AA\r")
    assert read.bad_lines == [bad + b"\r"] and read.frames.ids.tolist() == [0x123, 0x456]
    assert read.frames.payload(1) == b"\xaa"


def test_replies_and_commands_are_other_lines_and_the_tail_is_kept():
    read = parse_lines(b"\r\x07V1013\rt1230\rF00\rx123\rt12")
    assert read.other_lines == [b"\r", b"\x07", b"V1013\r", b"F00\r", b"x123\r"]
    assert read.frames.ids.tolist() == [0x123] and read.rest == b"t12" and read.bad_lines == []
    assert parse_lines(b"t12").rest == b"t12" and len(parse_lines(b"").frames) == 0
    # a frame line cut short by BEL is not a frame
    assert parse_lines(b"t1232AA\x07").bad_lines == [b"t1232AA\x07"]


def test_a_buffer_split_anywhere_parses_the_same():
    rng = np.random.default_rng(9)
    msgs = _random_messages(rng, 40)
    lines = format_frames(FrameArray.from_messages(msgs)) + b"V1013\r" + b"t2Z8XYZ\r"
    whole = parse_lines(lines)
    for cut in range(len(lines) + 1):
        first = parse_lines(lines[:cut])
        second = parse_lines(first.rest + lines[cut:])
        assert FrameArray.concat([first.frames, second.frames]) == whole.frames
        assert first.bad_lines + second.bad_lines == whole.bad_lines == [b"t2Z8XYZ\r"]
        assert first.other_lines + second.other_lines == whole.other_lines
        assert second.rest == b""


def test_format_refuses_frames_without_a_line():
    with pytest.raises(ValueError, match="frame 1 has no SLCAN line: identifier 0x800"):
        format_frames(FrameArray.classic([1, 0x800], [[0], [0]]))
    frames = FrameArray.from_messages([can.Message(arbitration_id=1, data=bytes(10), is_fd=True, is_extended_id=False)])
    with pytest.raises(ValueError, match="CAN FD frame of 10 bytes"):
        format_frames(frames)
    with pytest.raises(ValueError):
        format_frame(can.Message(arbitration_id=1, data=bytes(10), is_fd=True, is_extended_id=False))
    assert format_frames(FrameArray.empty()) == b""


def _same_read(a, b) -> bool:
    return (a.frames == b.frames and a.bad_lines == b.bad_lines and a.other_lines == b.other_lines
            and a.rest == b.rest and a.frames.data.shape[1] == b.frames.data.shape[1])


@pytest.mark.parametrize("seed", range(4))
def test_the_line_by_line_and_the_array_forms_parse_every_buffer_alike(seed):
    """Small reads are parsed line by line, large ones with numpy (slcan.SMALL_READ): the same
    frames, bad lines, other lines and tail for random mixes of good, malformed, reply and cut lines."""
    rng = np.random.default_rng(40 + seed)
    pool = [format_frame(m) for m in _random_messages(rng, 60)] + [b + b"\r" for b in BAD_LINES] + [
        b"\r", b"\x07", b"V1013\r", b"F00\r", b"x123\r", b"t1232AA\x07", b"t2ab2deAD\r", b"T0a0b0c0d1fF\r"]
    for _ in range(150):
        picks = rng.integers(0, len(pool), int(rng.integers(0, 12)))
        buffer = b"".join(pool[int(k)] for k in picks)
        buffer = buffer[:int(rng.integers(0, len(buffer) + 1))] if rng.random() < 0.3 else buffer
        rows, arrays = _parse_rows(buffer, 3.0), _parse_arrays(buffer, 3.0)
        assert _same_read(rows, arrays), buffer
    big = b"".join(pool) * 3
    assert len(big) > SMALL_READ and _same_read(parse_lines(big), _parse_rows(big, 0.0))


@pytest.mark.parametrize("seed", range(4))
def test_the_line_by_line_and_the_array_forms_format_every_batch_alike(seed):
    """Small batches are formatted line by line, large ones with numpy (slcan.SMALL_BATCH): the
    same bytes, and the same refusal naming the same frame."""
    rng = np.random.default_rng(50 + seed)
    for _ in range(60):
        frames = FrameArray.from_messages(_random_messages(rng, int(rng.integers(2, 2 * SMALL_BATCH))))
        assert _format_rows(frames) == _format_arrays(frames)
        row = int(rng.integers(0, len(frames)))
        if rng.random() < 0.5:
            frames.ids[row] = int(rng.choice([-1, 0x800 if not frames.extended[row] else 0x20000000]))
        else:
            frames.length[row] = int(rng.choice([9, 10, 65, -1])) if frames.fd[row] or rng.random() < 0.5 else 9
        with pytest.raises(ValueError) as rows_error:
            _format_rows(frames)
        with pytest.raises(ValueError) as arrays_error:
            _format_arrays(frames)
        assert str(rows_error.value) == str(arrays_error.value)
