"""11-bit CAN identifier layout of the stepper protocol (pure, no I/O).

    bit  10..8   7..3        2..0
         function hexapod id  axis

* function: 0 emergency stop, 1 axis command, 2 axis status, 3 heartbeat (4..7 reserved).
  It sits in the top bits so that arbitration ranks every e-stop above every command, and every
  command above every status, whatever the hexapod.
* hexapod id: 1..31 address one hexapod; 0 addresses every hexapod on the bus (only meaningful
  for the emergency stop, like CANopen's node 0). 31 hexapods share one bus.
* axis: 0..5 in ACTUATOR_NAMES order (v1 v2 v3 h1 h2 h3); 7 means the whole hexapod (the
  emergency stop, and the optional CAN FD frame with all six targets: function 1, axis 7).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

FUNCTION_SHIFT = 8
HEXAPOD_SHIFT = 3
HEXAPOD_MASK = 0x1F
AXIS_MASK = 0x7

#: Hexapod field value that addresses every hexapod on the bus.
BROADCAST_HEXAPOD = 0
MIN_HEXAPOD_ID = 1
MAX_HEXAPOD_ID = 31
AXIS_COUNT = 6
#: Axis field value that addresses the whole hexapod (used by the emergency stop).
WHOLE_HEXAPOD_AXIS = 7


class Function(IntEnum):
    """Top three identifier bits; lower value wins arbitration."""

    EMERGENCY_STOP = 0
    AXIS_COMMAND = 1
    AXIS_STATUS = 2
    HEARTBEAT = 3


@dataclass(frozen=True)
class FrameId:
    """A decoded identifier: what the frame is, for which hexapod and which axis."""

    function: Function
    hexapod: int
    axis: int


def check_hexapod_id(hexapod: int, allow_broadcast: bool = False) -> int:
    """Validate a hexapod id (1..31, or 0 if broadcast is allowed); returns it."""
    low = BROADCAST_HEXAPOD if allow_broadcast else MIN_HEXAPOD_ID
    if not isinstance(hexapod, int) or not low <= hexapod <= MAX_HEXAPOD_ID:
        raise ValueError(f"hexapod id must be an integer in {low}..{MAX_HEXAPOD_ID}, got {hexapod!r}")
    return hexapod


def make_id(function: Function, hexapod: int, axis: int) -> int:
    """Compose the 11-bit identifier; raises ValueError for fields out of range."""
    check_hexapod_id(hexapod, allow_broadcast=(function == Function.EMERGENCY_STOP))
    if function == Function.EMERGENCY_STOP:
        if axis != WHOLE_HEXAPOD_AXIS:
            raise ValueError("the emergency stop addresses the whole hexapod (axis 7)")
    elif function == Function.AXIS_COMMAND and axis == WHOLE_HEXAPOD_AXIS:
        pass  # the CAN FD frame carrying all six targets
    elif not 0 <= axis < AXIS_COUNT:
        raise ValueError(f"axis must be 0..{AXIS_COUNT - 1}, got {axis!r}")
    return (int(function) << FUNCTION_SHIFT) | (hexapod << HEXAPOD_SHIFT) | axis


def parse_id(arbitration_id: int) -> FrameId | None:
    """Split an 11-bit identifier; None if it is not a frame of this protocol."""
    if not 0 <= arbitration_id <= 0x7FF:
        return None
    code = arbitration_id >> FUNCTION_SHIFT
    hexapod = (arbitration_id >> HEXAPOD_SHIFT) & HEXAPOD_MASK
    axis = arbitration_id & AXIS_MASK
    try:
        function = Function(code)
    except ValueError:
        return None
    if function == Function.EMERGENCY_STOP:
        if axis != WHOLE_HEXAPOD_AXIS:
            return None
    elif hexapod == BROADCAST_HEXAPOD:
        return None
    elif axis >= AXIS_COUNT and not (function == Function.AXIS_COMMAND and axis == WHOLE_HEXAPOD_AXIS):
        return None
    return FrameId(function, hexapod, axis)
