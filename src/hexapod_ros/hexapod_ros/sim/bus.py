"""The simulated controllers of one or several hexapods on one CAN bus (pure: time passed in).

`SimBus.receive()` takes the frames the host sends, `SimBus.poll()` returns the frames the
controllers send that are due (statuses at `status_rate`, heartbeats at `heartbeat_rate`, frames
held back by an injected delay), and `SimBus.control()` executes one line of the fault-injection
language (docs/driver.md, "Fault injection"). The SLCAN front end in `server` drives it.
"""
from __future__ import annotations

import heapq
import itertools
import json
import shlex
from dataclasses import dataclass, field

import can

from hexapod_msgs_py.names import ACTUATOR_NAMES
from hexapod_ros.protocol import (
    AXIS_COUNT,
    BROADCAST_HEXAPOD,
    AxisCommand,
    EmergencyStop,
    Function,
    Heartbeat,
    HexapodTargets,
    ProtocolError,
    StepperCodec,
    check_hexapod_id,
)
from hexapod_ros.protocol.ids import make_id
from hexapod_ros.sim.axis import AxisParams, AxisSim

FAULT_KINDS = ("stall", "missed-steps", "limit", "reset", "heartbeat-loss", "silence", "drop-commands",
               "drop-status", "delay", "malformed", "unknown-frame", "short-frame")


class ControlError(ValueError):
    """A control line cannot be executed; the text says why."""


@dataclass
class HexapodSim:
    """The six axis controllers of one hexapod and the faults injected into them."""

    hexapod_id: int
    axes: list[AxisSim]
    boot_time: float
    boot_counts: list[int] = field(default_factory=lambda: [0] * AXIS_COUNT)
    heartbeat_counter: int = 0
    heartbeat_lost: bool = False
    silent: bool = False
    drop_commands: int = 0
    drop_status: int = 0
    commands_dropped: int = 0
    statuses_dropped: int = 0
    estops_received: int = 0
    fd_frames_received: int = 0

    def advance(self, dt: float) -> None:
        for axis in self.axes:
            axis.advance(dt)

    def snapshot(self) -> dict:
        return {
            "hexapod": self.hexapod_id, "heartbeat_lost": self.heartbeat_lost, "silent": self.silent,
            "drop_commands": self.drop_commands, "drop_status": self.drop_status,
            "commands_dropped": self.commands_dropped, "statuses_dropped": self.statuses_dropped,
            "estops_received": self.estops_received, "fd_frames_received": self.fd_frames_received,
            "boot_counts": list(self.boot_counts),
            "axes": {name: axis.snapshot() for name, axis in zip(ACTUATOR_NAMES, self.axes)},
        }


def default_axis_params(vertical_stroke_steps: int = 12_500, horizontal_stroke_steps: int = 15_000,
                        switch_margin_steps: int = 250, **mechanics) -> list[AxisParams]:
    """Axis parameters in ACTUATOR_NAMES order, limit switches `switch_margin_steps` beyond the strokes."""
    out = []
    for index in range(AXIS_COUNT):
        stroke = vertical_stroke_steps if index < 3 else horizontal_stroke_steps
        out.append(AxisParams(low_switch=-(stroke + switch_margin_steps), high_switch=stroke + switch_margin_steps,
                              **mechanics))
    return out


class SimBus:
    """Controllers of `hexapod_ids` sharing one bus."""

    def __init__(self, hexapod_ids, axis_params: list[AxisParams], status_rate: float = 100.0,
                 heartbeat_rate: float = 5.0, homed: bool = True, now: float = 0.0) -> None:
        ids = [check_hexapod_id(int(h)) for h in hexapod_ids]
        if not ids or len(set(ids)) != len(ids):
            raise ValueError(f"hexapod ids must be distinct and at least one, got {ids}")
        if len(axis_params) != AXIS_COUNT:
            raise ValueError("six axis parameter sets")
        if not (status_rate > 0 and heartbeat_rate > 0):
            raise ValueError("status_rate and heartbeat_rate must be > 0 Hz")
        self.codec = StepperCodec()
        self.axis_params = list(axis_params)
        self.initially_homed = homed
        self.hexapods = {h: self._new_hexapod(h, now) for h in ids}
        self.status_period = 1.0 / status_rate
        self.heartbeat_period = 1.0 / heartbeat_rate
        # deadlines as start + k * period (integer k), so that they do not drift by rounding
        self._clock_start = now
        self._status_count = 1
        self._heartbeat_count = 0
        self.next_status = now + self.status_period
        self.next_heartbeat = now
        self.delay = 0.0  # [s] added to every frame sent
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._order = itertools.count()
        self.raw_lines: list[bytes] = []  # SLCAN bytes to write verbatim (malformed-frame injection)
        self.last_time = now
        self.frames_received = 0
        self.unknown_received = 0
        self.frames_sent = 0

    def _new_hexapod(self, hexapod_id: int, now: float) -> HexapodSim:
        return HexapodSim(hexapod_id, [AxisSim(p, homed=self.initially_homed) for p in self.axis_params], now)

    # -- time ----------------------------------------------------------------------------------
    def advance(self, now: float) -> None:
        """Integrate every axis up to `now` [s, monotonic]."""
        dt = now - self.last_time
        if dt > 0:
            for hexapod in self.hexapods.values():
                hexapod.advance(dt)
            self.last_time = now

    def next_deadline(self) -> float:
        """Monotonic time [s] by which poll() should be called next."""
        deadline = min(self.next_status, self.next_heartbeat)
        if self._delayed:
            deadline = min(deadline, self._delayed[0][0])
        return deadline

    # -- host -> controllers -------------------------------------------------------------------
    def _commanded_hexapod(self, hexapod_id: int):
        """The served hexapod a command frame is for, or None if it is not served or the frame
        is lost to an injected `drop-commands` fault (counted)."""
        hexapod = self.hexapods.get(hexapod_id)
        if hexapod is not None and hexapod.drop_commands > 0:
            hexapod.drop_commands -= 1
            hexapod.commands_dropped += 1
            return None
        return hexapod

    def receive(self, message: can.Message, now: float) -> None:
        """One frame from the host; frames not addressed to a served hexapod are ignored."""
        self.advance(now)
        self.frames_received += 1
        try:
            decoded = self.codec.decode(message)
        except ProtocolError:
            self.unknown_received += 1
            return
        fid = decoded.frame_id
        if fid.function == Function.EMERGENCY_STOP and isinstance(decoded.payload, EmergencyStop):
            targets = self.hexapods.values() if fid.hexapod == BROADCAST_HEXAPOD else (
                [self.hexapods[fid.hexapod]] if fid.hexapod in self.hexapods else [])
            for hexapod in targets:
                hexapod.estops_received += 1
                for axis in hexapod.axes:
                    axis.estop()
        elif fid.function == Function.AXIS_COMMAND:
            hexapod = self._commanded_hexapod(fid.hexapod)
            if hexapod is None:
                return
            if isinstance(decoded.payload, AxisCommand):
                hexapod.axes[fid.axis].command(decoded.payload)
            elif isinstance(decoded.payload, HexapodTargets):
                hexapod.fd_frames_received += 1
                for index, axis in enumerate(hexapod.axes):
                    axis.command(decoded.payload.axis_command(index))
        # statuses and heartbeats of other controllers on the bus are not for us

    # -- controllers -> host -------------------------------------------------------------------
    def _emit(self, out: list[can.Message], message: can.Message, now: float) -> None:
        if self.delay > 0:
            heapq.heappush(self._delayed, (now + self.delay, next(self._order), message))
        else:
            out.append(message)

    def poll(self, now: float) -> list[can.Message]:
        """Frames due at `now` [s, monotonic], in the order they go on the bus."""
        self.advance(now)
        out: list[can.Message] = []
        if now >= self.next_status:
            for hexapod in self.hexapods.values():
                if hexapod.silent:
                    continue
                for index, axis in enumerate(hexapod.axes):
                    status = axis.status()
                    if hexapod.drop_status > 0:
                        hexapod.drop_status -= 1
                        hexapod.statuses_dropped += 1
                        continue
                    self._emit(out, self.codec.encode_status(hexapod.hexapod_id, index, status), now)
            self._status_count += 1
            self.next_status = self._clock_start + self._status_count * self.status_period
            if self.next_status <= now:  # fell behind (machine busy): skip, do not burst
                self._status_count = int((now - self._clock_start) / self.status_period) + 1
                self.next_status = self._clock_start + self._status_count * self.status_period
        if now >= self.next_heartbeat:
            for hexapod in self.hexapods.values():
                if hexapod.silent or hexapod.heartbeat_lost:
                    continue
                hexapod.heartbeat_counter = (hexapod.heartbeat_counter + 1) & 0xFF
                uptime = int(now - hexapod.boot_time) & 0xFFFF
                for index in range(AXIS_COUNT):
                    beat = Heartbeat(hexapod.boot_counts[index] & 0xFF, hexapod.heartbeat_counter, uptime)
                    self._emit(out, self.codec.encode_heartbeat(hexapod.hexapod_id, index, beat), now)
            self._heartbeat_count += 1
            self.next_heartbeat = self._clock_start + self._heartbeat_count * self.heartbeat_period
            if self.next_heartbeat <= now:
                self._heartbeat_count = int((now - self._clock_start) / self.heartbeat_period) + 1
                self.next_heartbeat = self._clock_start + self._heartbeat_count * self.heartbeat_period
        while self._delayed and self._delayed[0][0] <= now:
            out.append(heapq.heappop(self._delayed)[2])
        self.frames_sent += len(out)
        return out

    # -- fault injection -----------------------------------------------------------------------
    def _hexapod(self, args: dict) -> HexapodSim:
        if "hexapod" not in args:
            return next(iter(self.hexapods.values()))
        try:
            hexapod_id = int(args["hexapod"])
        except ValueError:
            raise ControlError(f"hexapod={args['hexapod']!r} is not an integer") from None
        if hexapod_id not in self.hexapods:
            raise ControlError(f"hexapod {hexapod_id} is not simulated here (serving {sorted(self.hexapods)})")
        return self.hexapods[hexapod_id]

    @staticmethod
    def _axes(args: dict, hexapod: HexapodSim, required: bool) -> list[int]:
        if "axis" not in args:
            if required:
                raise ControlError("axis=NAME required (v1 v2 v3 h1 h2 h3 or 0..5)")
            return list(range(AXIS_COUNT))
        value = args["axis"]
        if value in ACTUATOR_NAMES:
            return [ACTUATOR_NAMES.index(value)]
        if value.isdigit() and int(value) < AXIS_COUNT:
            return [int(value)]
        raise ControlError(f"axis={value!r}: expected one of {list(ACTUATOR_NAMES)} or 0..5")

    @staticmethod
    def _number(args: dict, key: str, kind=int):
        if key not in args:
            raise ControlError(f"{key}= required")
        try:
            value = kind(args[key])
        except ValueError:
            raise ControlError(f"{key}={args[key]!r} is not a number") from None
        if value < 0:
            raise ControlError(f"{key} must be >= 0")
        return value

    def control(self, line: str, now: float) -> str:
        """Execute one control line; returns 'ok ...' or 'error ...' (never raises)."""
        try:
            return "ok " + self._control(line, now)
        except ControlError as exc:
            return f"error {exc}"

    def _control(self, line: str, now: float) -> str:
        self.advance(now)
        try:
            words = shlex.split(line)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        if not words:
            raise ControlError("empty command")
        verb, rest = words[0], words[1:]
        positional = [w for w in rest if "=" not in w]
        args = dict(w.split("=", 1) for w in rest if "=" in w)
        if verb == "ping":
            return "pong"
        if verb == "state":
            if "hexapod" in args:
                return json.dumps(self._hexapod(args).snapshot())
            return json.dumps({"delay": self.delay, "frames_received": self.frames_received,
                               "unknown_received": self.unknown_received, "frames_sent": self.frames_sent,
                               "hexapods": {str(h): x.snapshot() for h, x in self.hexapods.items()}})
        if verb == "fault":
            if len(positional) != 1 or positional[0] not in FAULT_KINDS:
                raise ControlError(f"fault KIND [key=value...], KIND one of {', '.join(FAULT_KINDS)}")
            return self._fault(positional[0], args, now)
        if verb == "clear":
            kind = positional[0] if positional else "all"
            return self._clear(kind, args)
        raise ControlError(f"unknown command {verb!r} (ping, state, fault, clear)")

    def _fault(self, kind: str, args: dict, now: float) -> str:
        if kind == "delay":
            self.delay = self._number(args, "seconds", float)
            return f"delay {self.delay} s"
        if kind in ("malformed", "unknown-frame", "short-frame"):
            hexapod = self._hexapod(args)
            if kind == "malformed":
                self.raw_lines.append(b"t2Z8XYZ\r")  # not hexadecimal: a broken adapter line
            elif kind == "unknown-frame":
                self.raw_lines.append(b"t7F00\r")  # function 7 is reserved
            else:
                ident = make_id(Function.AXIS_STATUS, hexapod.hexapod_id, 0)
                self.raw_lines.append(f"t{ident:03X}3010203\r".encode())
            return kind
        hexapod = self._hexapod(args)
        if kind == "stall":
            for i in self._axes(args, hexapod, True):
                hexapod.axes[i].stall_injected = True
        elif kind == "missed-steps":
            count = self._number(args, "count")
            for i in self._axes(args, hexapod, True):
                hexapod.axes[i].inject_missed_steps(count)
        elif kind == "limit":
            side = args.get("side", "high")
            if side not in ("low", "high"):
                raise ControlError("side must be low or high")
            for i in self._axes(args, hexapod, True):
                hexapod.axes[i].inject_switch(side)
        elif kind == "reset":
            for i in self._axes(args, hexapod, False):
                hexapod.axes[i].reset()
                hexapod.boot_counts[i] += 1
            hexapod.boot_time = now
        elif kind == "heartbeat-loss":
            hexapod.heartbeat_lost = True
        elif kind == "silence":
            hexapod.silent = True
        elif kind == "drop-commands":
            hexapod.drop_commands = self._number(args, "count")
        elif kind == "drop-status":
            hexapod.drop_status = self._number(args, "count")
        return f"{kind} hexapod {hexapod.hexapod_id}"

    def _clear(self, kind: str, args: dict) -> str:
        if kind == "delay" or kind == "all" and "hexapod" not in args:
            self.delay = 0.0
        if kind == "delay":
            return "delay cleared"
        hexapods = [self._hexapod(args)] if "hexapod" in args or kind != "all" else list(self.hexapods.values())
        if kind not in FAULT_KINDS + ("all",):
            raise ControlError(f"clear KIND|all, KIND one of {', '.join(FAULT_KINDS)}")
        for hexapod in hexapods:
            axes = self._axes(args, hexapod, False)
            if kind in ("stall", "all"):
                for i in axes:
                    hexapod.axes[i].stall_injected = False
            if kind in ("limit", "all"):
                for i in axes:
                    hexapod.axes[i].forced_switch = None
            if kind in ("heartbeat-loss", "all"):
                hexapod.heartbeat_lost = False
            if kind in ("silence", "all"):
                hexapod.silent = False
            if kind in ("drop-commands", "all"):
                hexapod.drop_commands = 0
            if kind in ("drop-status", "all"):
                hexapod.drop_status = 0
        return f"{kind} cleared"
