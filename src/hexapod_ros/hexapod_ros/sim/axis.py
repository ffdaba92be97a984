"""One simulated stepper axis controller (pure: no I/O, time passed in explicitly).

Positions are float steps from the home reference (the mechanism's true position); the
controller reports `round(position - offset)`, where `offset` is zero after homing and equals
the position at the moment of a controller reset (a restarted controller has lost its zero).
The status reports the measured position, as from an encoder: a stall or missed steps are
visible in it, which is what lets the driver detect them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from hexapod_ros.protocol import AxisCommand, AxisState, AxisStatus, Fault

#: Integration substep of the motion [s]; motion is integrated lazily up to each event.
SUBSTEP = 1e-3


@dataclass(frozen=True)
class AxisParams:
    """Mechanics of one simulated axis, in steps."""

    max_speed: float = 20_000.0  # [steps/s] (40 mm/s at 2 um)
    acceleration: float = 400_000.0  # [steps/s^2]
    home_speed: float = 10_000.0  # [steps/s]
    low_switch: float = -13_000.0  # [steps] position of the low limit switch
    high_switch: float = 13_000.0  # [steps] position of the high limit switch

    def validate(self) -> None:
        if not (self.max_speed > 0 and self.acceleration > 0 and self.home_speed > 0):
            raise ValueError("speeds and acceleration must be > 0")
        if not self.low_switch < 0 < self.high_switch:
            raise ValueError("the limit switches must lie on either side of home")


class AxisSim:
    """State machine and motion of one axis. Call `advance(dt)` before reading or commanding."""

    def __init__(self, params: AxisParams, homed: bool = True) -> None:
        params.validate()
        self.params = params
        self.position = 0.0  # [steps], true position from the home reference
        self.velocity = 0.0  # [steps/s]
        self.target = 0.0  # [steps], true coordinates
        self.speed_limit = params.max_speed  # [steps/s] of the current move
        self.offset = 0.0  # [steps], reported = position - offset
        self.homed = homed
        self.enabled = False
        self.state = AxisState.DISABLED
        self.faults = Fault.NONE
        self.sequence_echo = 0
        self.status_counter = 0
        # injected faults
        self.stall_injected = False
        self.forced_switch: str | None = None  # "low" | "high"
        # what the controller was told, for tests ("nothing commanded behind the user's back")
        self.commands_received = 0
        self.last_command: AxisCommand | None = None
        self.moves_started = 0

    # -- reporting -----------------------------------------------------------------------------
    @property
    def reported_steps(self) -> int:
        return int(round(self.position - self.offset))

    @property
    def limit_low(self) -> bool:
        return self.position <= self.params.low_switch or self.forced_switch == "low"

    @property
    def limit_high(self) -> bool:
        return self.position >= self.params.high_switch or self.forced_switch == "high"

    def status(self) -> AxisStatus:
        self.status_counter = (self.status_counter + 1) & 0xFF
        return AxisStatus(self.reported_steps, self.state, self.homed, self.enabled, self.limit_low,
                          self.limit_high, self.faults, self.sequence_echo, self.status_counter)

    def snapshot(self) -> dict:
        """Plain-data view for the control channel and tests."""
        last = self.last_command
        return {
            "steps": self.reported_steps, "position": self.position, "target": round(self.target - self.offset),
            "state": self.state.name, "homed": self.homed, "enabled": self.enabled,
            "faults": [f.name for f in Fault if f and self.faults & f], "sequence_echo": self.sequence_echo,
            "limit_low": self.limit_low, "limit_high": self.limit_high,
            "commands_received": self.commands_received, "moves_started": self.moves_started,
            "last_command": None if last is None else {
                "target_steps": last.target_steps, "speed_limit": last.speed_limit, "sequence": last.sequence,
                "enable": last.enable, "home": last.home, "stop": last.stop, "clear_fault": last.clear_fault},
        }

    # -- commands ------------------------------------------------------------------------------
    def _halt(self) -> None:
        self.velocity = 0.0
        self.target = float(round(self.position))
        self.position = self.target

    def _fault(self, bit: Fault) -> None:
        self._halt()
        self.faults |= bit
        self.state = AxisState.FAULT

    def command(self, cmd: AxisCommand) -> None:
        """Apply one AxisCommand frame."""
        self.commands_received += 1
        self.last_command = cmd
        self.sequence_echo = cmd.sequence
        if cmd.stop:
            self._halt()
            if self.state in (AxisState.MOVING, AxisState.HOMING):
                self.state = AxisState.IDLE
        if cmd.clear_fault:
            self.faults = Fault.NONE
            if self.state in (AxisState.FAULT, AxisState.ESTOP):
                self.state = AxisState.IDLE if self.enabled else AxisState.DISABLED
        if self.state in (AxisState.FAULT, AxisState.ESTOP):
            if not cmd.enable:
                self.enabled = False  # disabling is always allowed; the latch stays
            return  # a faulted axis ignores motion until ClearFault
        self.enabled = cmd.enable
        if not cmd.enable:
            self._halt()
            self.state = AxisState.DISABLED
            return
        if cmd.stop:
            self.state = AxisState.IDLE
            return
        if cmd.home:
            self.target, self.speed_limit = 0.0, self.params.home_speed  # the home reference
            self.state = AxisState.HOMING
            self.moves_started += 1
            return
        target = float(cmd.target_steps) + self.offset
        # a pressed switch allows motion away from it only
        if (self.limit_high and target > self.position) or (self.limit_low and target < self.position):
            self._fault(Fault.LIMIT)
            return
        self.speed_limit = min(float(cmd.speed_limit) or self.params.max_speed, self.params.max_speed)
        if target != self.position:
            self.moves_started += 1
        self.target = target
        self.state = AxisState.MOVING if target != self.position or self.velocity else AxisState.IDLE

    def estop(self) -> None:
        """Emergency stop: halt at once and latch until ClearFault."""
        self._halt()
        self.faults |= Fault.ESTOP
        self.state = AxisState.ESTOP

    def reset(self) -> None:
        """Controller restart: disabled, zero lost (reports 0 where it stands), FaultReset set."""
        self.velocity = 0.0
        self.target = self.position
        self.offset = self.position
        self.homed = False
        self.enabled = False
        self.faults = Fault.RESET
        self.state = AxisState.DISABLED
        self.sequence_echo = 0
        self.status_counter = 0

    # -- injected faults -----------------------------------------------------------------------
    def inject_missed_steps(self, count: int) -> None:
        """The motor silently loses `count` steps: position and belief shift together, state unchanged."""
        self.position -= count
        self.target -= count

    def inject_switch(self, side: str) -> None:
        """Press a limit switch (side 'low' or 'high'): the axis stops with FaultLimit."""
        self.forced_switch = side
        self._fault(Fault.LIMIT)

    # -- motion --------------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        """Integrate the motion over `dt` [s] in substeps of at most SUBSTEP."""
        if self.state not in (AxisState.MOVING, AxisState.HOMING) or dt <= 0:
            return
        if self.stall_injected:
            self._fault(Fault.STALL)
            return
        steps = max(1, math.ceil(dt / SUBSTEP))
        h = dt / steps
        accel = self.params.acceleration
        for _ in range(steps):
            error = self.target - self.position
            if abs(error) < 0.5 and abs(self.velocity) <= accel * h:
                self.position, self.velocity = self.target, 0.0
                self._arrived()
                return
            # the speed from which the axis can still stop at the target, capped by the limit
            v_stop = math.copysign(math.sqrt(2.0 * accel * abs(error)), error)
            v_wanted = max(-self.speed_limit, min(self.speed_limit, v_stop))
            dv = max(-accel * h, min(accel * h, v_wanted - self.velocity))
            self.velocity += dv
            move = self.velocity * h
            if abs(move) >= abs(error) and move * error > 0:
                self.position, self.velocity = self.target, 0.0
            else:
                self.position += move
            if self.position >= self.params.high_switch and self.velocity >= 0:
                self.position = self.params.high_switch
                self._fault(Fault.LIMIT)
                return
            if self.position <= self.params.low_switch and self.velocity <= 0:
                self.position = self.params.low_switch
                self._fault(Fault.LIMIT)
                return

    def _arrived(self) -> None:
        if self.state == AxisState.HOMING:
            self.offset = 0.0
            self.homed = True
            self.faults &= ~Fault.RESET
        self.state = AxisState.IDLE
