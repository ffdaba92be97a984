"""Encode and decode the stepper protocol's frames through the DBC (cantools), as typed payloads.

All positions here are integer steps from home and speeds steps/s: the protocol is the one
place, besides the driver's conversion, where steps appear.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from functools import lru_cache
from importlib import resources

import can
import cantools

from hexapod_ros.protocol.ids import (
    AXIS_COUNT,
    BROADCAST_HEXAPOD,
    WHOLE_HEXAPOD_AXIS,
    FrameId,
    Function,
    make_id,
    parse_id,
)

DBC_NAME = "hexapod_stepper.dbc"


class ProtocolError(ValueError):
    """A frame cannot be decoded or a payload cannot be encoded; the text says why."""


class UnknownFrame(ProtocolError):
    """The identifier (or frame kind: extended, remote, FD) is not part of this protocol."""


class MalformedFrame(ProtocolError):
    """The identifier is known but the data does not fit the message (length, values)."""


class AxisState(IntEnum):
    """State an axis controller reports (AxisStatus.State)."""

    DISABLED = 0
    IDLE = 1
    MOVING = 2
    HOMING = 3
    FAULT = 4
    ESTOP = 5


class Fault(IntFlag):
    """Fault bits of AxisStatus (the signal names without the 'Fault' prefix)."""

    NONE = 0
    STALL = 1
    LIMIT = 2
    RESET = 4
    ESTOP = 8
    COMMAND = 16


_FAULT_SIGNALS = (("FaultStall", Fault.STALL), ("FaultLimit", Fault.LIMIT), ("FaultReset", Fault.RESET),
                  ("FaultEStop", Fault.ESTOP), ("FaultCommand", Fault.COMMAND))


class EStopReason(IntEnum):
    """EmergencyStop.Reason."""

    OPERATOR = 1
    WATCHDOG = 2
    DEACTIVATED = 3
    FAULT = 4


@dataclass(frozen=True)
class AxisCommand:
    """Absolute target [steps from home], speed limit [steps/s], sequence (0..255) and flags."""

    target_steps: int
    speed_limit: int
    sequence: int
    enable: bool = True
    home: bool = False
    stop: bool = False
    clear_fault: bool = False


@dataclass(frozen=True)
class HexapodTargets:
    """The optional CAN FD frame: six absolute targets [steps from home] and one set of flags."""

    targets: tuple[int, ...]
    speed_limit: int
    sequence: int
    enable: bool = True
    home: bool = False
    stop: bool = False
    clear_fault: bool = False

    def axis_command(self, axis: int) -> AxisCommand:
        """What axis `axis` (0..5) applies: the AxisCommand this frame stands for."""
        return AxisCommand(self.targets[axis], self.speed_limit, self.sequence, self.enable, self.home,
                           self.stop, self.clear_fault)


@dataclass(frozen=True)
class AxisStatus:
    """Measured position [steps from home], state, switches, faults and echoed sequence."""

    actual_steps: int
    state: AxisState
    homed: bool
    enabled: bool
    limit_low: bool = False
    limit_high: bool = False
    faults: Fault = Fault.NONE
    sequence_echo: int = 0
    counter: int = 0


@dataclass(frozen=True)
class Heartbeat:
    """Sign of life: boot count (changes on restart), counter, uptime [s] (both wrap)."""

    boot_count: int
    counter: int
    uptime_seconds: int


@dataclass(frozen=True)
class EmergencyStop:
    reason: EStopReason | int


Payload = AxisCommand | HexapodTargets | AxisStatus | Heartbeat | EmergencyStop


@dataclass(frozen=True)
class Decoded:
    """A decoded frame: its identifier fields and its typed payload."""

    frame_id: FrameId
    payload: Payload = field(compare=True)


@lru_cache(maxsize=1)
def load_database() -> cantools.database.can.Database:
    """The packaged DBC, parsed once."""
    path = resources.files("hexapod_ros.protocol") / DBC_NAME
    return cantools.database.load_string(path.read_text(encoding="utf-8"), database_format="dbc")


class StepperCodec:
    """Typed payload <-> python-can Message, through the DBC's message definitions."""

    def __init__(self) -> None:
        db = load_database()
        self._messages = {
            Function.EMERGENCY_STOP: db.get_message_by_name("EmergencyStop"),
            Function.AXIS_COMMAND: db.get_message_by_name("AxisCommand"),
            Function.AXIS_STATUS: db.get_message_by_name("AxisStatus"),
            Function.HEARTBEAT: db.get_message_by_name("Heartbeat"),
        }
        self._targets = db.get_message_by_name("HexapodTargets")

    def dlc(self, function: Function) -> int:
        """Data length [bytes] of a function's frame."""
        return self._messages[function].length

    def _frame(self, function: Function, hexapod: int, axis: int, signals: dict) -> can.Message:
        try:
            data = self._messages[function].encode(signals, strict=True)
        except (cantools.database.EncodeError, KeyError, TypeError) as exc:
            raise ProtocolError(f"cannot encode {function.name}: {exc}") from exc
        return can.Message(arbitration_id=make_id(function, hexapod, axis), data=data,
                           is_extended_id=False)

    def encode_command(self, hexapod: int, axis: int, command: AxisCommand) -> can.Message:
        return self._frame(Function.AXIS_COMMAND, hexapod, axis, {
            "TargetSteps": int(command.target_steps), "SpeedLimit": int(command.speed_limit),
            "Sequence": int(command.sequence), "Enable": int(command.enable), "Home": int(command.home),
            "Stop": int(command.stop), "ClearFault": int(command.clear_fault)})

    def encode_targets(self, hexapod: int, targets: HexapodTargets) -> can.Message:
        """The CAN FD frame with all six targets (bit rate switch on)."""
        if len(targets.targets) != AXIS_COUNT:
            raise ProtocolError(f"HexapodTargets needs {AXIS_COUNT} targets, got {len(targets.targets)}")
        signals = {f"Target{i}": int(t) for i, t in enumerate(targets.targets)}
        signals.update({"SpeedLimit": int(targets.speed_limit), "Sequence": int(targets.sequence),
                        "Enable": int(targets.enable), "Home": int(targets.home), "Stop": int(targets.stop),
                        "ClearFault": int(targets.clear_fault)})
        try:
            data = self._targets.encode(signals, strict=True)
        except (cantools.database.EncodeError, KeyError, TypeError) as exc:
            raise ProtocolError(f"cannot encode HexapodTargets: {exc}") from exc
        return can.Message(arbitration_id=make_id(Function.AXIS_COMMAND, hexapod, WHOLE_HEXAPOD_AXIS), data=data,
                           is_extended_id=False, is_fd=True, bitrate_switch=True)

    def encode_status(self, hexapod: int, axis: int, status: AxisStatus) -> can.Message:
        signals = {
            "ActualSteps": int(status.actual_steps), "State": int(status.state), "Homed": int(status.homed),
            "Enabled": int(status.enabled), "LimitLow": int(status.limit_low),
            "LimitHigh": int(status.limit_high), "SequenceEcho": int(status.sequence_echo),
            "StatusCounter": int(status.counter)}
        for name, bit in _FAULT_SIGNALS:
            signals[name] = int(bool(status.faults & bit))
        return self._frame(Function.AXIS_STATUS, hexapod, axis, signals)

    def encode_heartbeat(self, hexapod: int, axis: int, heartbeat: Heartbeat) -> can.Message:
        return self._frame(Function.HEARTBEAT, hexapod, axis, {
            "BootCount": int(heartbeat.boot_count), "Counter": int(heartbeat.counter),
            "UptimeSeconds": int(heartbeat.uptime_seconds)})

    def encode_estop(self, hexapod: int, reason: EStopReason | int = EStopReason.OPERATOR) -> can.Message:
        """E-stop of one hexapod, or of every hexapod on the bus with hexapod = 0."""
        return self._frame(Function.EMERGENCY_STOP, hexapod, WHOLE_HEXAPOD_AXIS, {"Reason": int(reason)})

    def decode(self, message: can.Message) -> Decoded:
        """python-can Message -> Decoded; UnknownFrame or MalformedFrame if it is not ours or broken."""
        if message.is_extended_id or message.is_remote_frame or message.is_error_frame:
            raise UnknownFrame(f"not an 11-bit data frame: id 0x{message.arbitration_id:X}")
        frame_id = parse_id(message.arbitration_id)
        if frame_id is None:
            raise UnknownFrame(f"unknown identifier 0x{message.arbitration_id:03X}")
        fd_targets = frame_id.function == Function.AXIS_COMMAND and frame_id.axis == WHOLE_HEXAPOD_AXIS
        if bool(message.is_fd) != fd_targets:
            kind = "CAN FD" if message.is_fd else "classic"
            raise UnknownFrame(f"{kind} frame with identifier 0x{message.arbitration_id:03X} is not in the protocol")
        definition = self._targets if fd_targets else self._messages[frame_id.function]
        data = bytes(message.data)
        if len(data) != definition.length:
            raise MalformedFrame(f"{definition.name} 0x{message.arbitration_id:03X}: {len(data)} data bytes,"
                                 f" expected {definition.length}")
        try:
            s = definition.decode(data, decode_choices=False, scaling=False)
        except cantools.database.DecodeError as exc:
            raise MalformedFrame(f"{definition.name}: {exc}") from exc
        function = frame_id.function
        if fd_targets:
            payload: Payload = HexapodTargets(tuple(s[f"Target{i}"] for i in range(AXIS_COUNT)), s["SpeedLimit"],
                                              s["Sequence"], bool(s["Enable"]), bool(s["Home"]), bool(s["Stop"]),
                                              bool(s["ClearFault"]))
        elif function == Function.AXIS_COMMAND:
            payload = AxisCommand(s["TargetSteps"], s["SpeedLimit"], s["Sequence"], bool(s["Enable"]),
                                           bool(s["Home"]), bool(s["Stop"]), bool(s["ClearFault"]))
        elif function == Function.AXIS_STATUS:
            try:
                state = AxisState(s["State"])
            except ValueError:
                raise MalformedFrame(f"AxisStatus 0x{message.arbitration_id:03X}: unknown state {s['State']}") from None
            faults = Fault.NONE
            for name, bit in _FAULT_SIGNALS:
                if s[name]:
                    faults |= bit
            payload = AxisStatus(s["ActualSteps"], state, bool(s["Homed"]), bool(s["Enabled"]),
                                 bool(s["LimitLow"]), bool(s["LimitHigh"]), faults, s["SequenceEcho"],
                                 s["StatusCounter"])
        elif function == Function.HEARTBEAT:
            payload = Heartbeat(s["BootCount"], s["Counter"], s["UptimeSeconds"])
        else:
            payload = EmergencyStop(s["Reason"])
        return Decoded(frame_id, payload)


__all__ = ["AxisCommand", "AxisState", "AxisStatus", "BROADCAST_HEXAPOD", "Decoded", "EStopReason",
           "EmergencyStop", "Fault", "Heartbeat", "HexapodTargets", "MalformedFrame", "ProtocolError", "StepperCodec",
           "UnknownFrame", "load_database"]
