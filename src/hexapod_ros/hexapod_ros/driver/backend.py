"""What the driver node needs of a bus protocol: one CAN bus and the hexapods configured on it.

A backend owns the bus (python-can, opened from the bus's `TransportConfig`), its I/O thread and
the protocol state of every hexapod on it; the driver node (nodes/driver_node.py) owns the ROS
interfaces, one namespace per hexapod, and calls nothing but this interface. Two backends exist:
`driver.stepper_backend.StepperBackend` (the project's own stepper protocol, protocol/) and
`driver.cia402_backend.Cia402Backend` (CANopen CiA 402 drives, through the `canopen` library).
The shape is ros2_canopen's: one driver per bus, per-device configuration.

The contract every backend keeps, per hexapod (index = position in `hexapods`):
* Motion states are `hexapod_msgs_py.names.DriverState` values; only READY with every axis
  homed executes a leg command. STOPPED and FAULT are latched until `recover`; recovery and
  (re)activation command every axis to stay where it stands, so nothing moves until the next
  leg command, and a leg command whose targets are further than `max_target_jump` from where
  the axes stand is refused (a move always starts from where the actuators are).
* A fault, stall or silent controller on one hexapod faults that hexapod only; a lost bus faults
  every hexapod on it, and each recovers on its own (`recover` per hexapod, once the link is up).
* Requests never block on the bus for long and never raise: they return an `Outcome`.
* Times are seconds on the monotonic clock (`now`), lengths metres, in ACTUATOR_NAMES order;
  steps (or drive increments) exist only inside the backend.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

# diagnostic levels (the values of diagnostic_msgs/DiagnosticStatus; ints so the core needs no ROS)
OK, WARN, ERROR, STALE = 0, 1, 2, 3


class DriverError(RuntimeError):
    """The bus or its controllers could not be brought up; the message is one line naming why."""


class CommandTimes(NamedTuple):
    """Monotonic times [s] of one batch of leg commands through a backend: asked, the ordering
    lock taken, checked, written, announced. Kept raw at every control step; `parts()` only
    for a step that was late."""

    asked: float
    ordered: float
    checked: float
    sent: float
    done: float

    def parts(self) -> dict:
        return {"waiting_for_order_s": round(self.ordered - self.asked, 4),
                "checking_s": round(self.checked - self.ordered, 4), "sending_s": round(self.sent - self.checked, 4),
                "announcing_s": round(self.done - self.sent, 4)}


@dataclass(frozen=True)
class Outcome:
    """The answer to a request: accepted or not, and why (one line)."""

    ok: bool
    message: str


@dataclass(frozen=True)
class HexapodState:
    """What a backend reports of one hexapod (becomes hexapod_msgs_py.status.DriverStatus)."""

    state: str  # DriverState value
    homed: bool
    enabled: bool
    link_up: bool
    faults: tuple[str, ...] = ()
    last_rejection: str = ""


@dataclass(frozen=True)
class DiagnosticEntry:
    """One diagnostic_msgs/DiagnosticStatus to publish: `name` relative to the hexapod or bus."""

    name: str
    level: int
    message: str
    values: dict[str, str] = field(default_factory=dict)


class BackendListener(Protocol):
    """Callbacks a backend makes, possibly from its I/O thread; each returns quickly."""

    def on_measured(self, index: int, lengths: np.ndarray, raw: Sequence[int], stamp: float) -> None:
        """A full new set of the six positions of hexapod `index`: lengths (6,) [m], the raw
        counters (steps or drive increments), `stamp` = time.time() of the frames [s]."""

    def on_state(self, index: int) -> None:
        """The HexapodState of hexapod `index` changed (publish it now)."""

    def on_log(self, level: int, text: str) -> None:
        """A line for the node's log (level OK=info, WARN, ERROR)."""


class DriverBackend(ABC):
    """One bus and its hexapods (see the module text). Construct, then `open()`."""

    #: the names of the hexapods' positions the backend reports raw (for step_states' label)
    raw_unit: str = "steps"

    def observed(self) -> float | None:
        """Monotonic time [s] up to which everything on the bus has been read and handed to the
        listener, when the backend reads on a thread of its own (None: no such bound, now)."""
        return None

    @property
    @abstractmethod
    def hexapod_ids(self) -> list[int]:
        """The bus identifiers of the served hexapods, in index order."""

    # -- lifecycle (driver node: configure / cleanup / activate / deactivate) -----------------
    @abstractmethod
    def open(self, timeout: float) -> None:
        """Open the bus and wait up to `timeout` [s] until every controller of every hexapod is
        alive; raise DriverError naming what is missing or what failed (then nothing is open)."""

    @abstractmethod
    def close(self) -> None:
        """Stop the I/O thread and close the bus (idempotent; never raises)."""

    @abstractmethod
    def activate(self, now: float) -> None:
        """Enable motion: every hexapod holds where it stands (latched faults and stops stay)."""

    @abstractmethod
    def deactivate(self, now: float) -> None:
        """Stop and disable every axis; leg commands are refused until activate."""

    # -- per hexapod ---------------------------------------------------------------------------
    @abstractmethod
    def command(self, index: int, lengths: np.ndarray, stamp_age: float | None, now: float) -> Outcome:
        """A leg command: (6,) lengths [m], its stamp's age [s] (None if unstamped)."""

    @abstractmethod
    def stop(self, index: int, now: float) -> Outcome:
        """Emergency stop of this hexapod at once, latched until recover."""

    @abstractmethod
    def enable(self, index: int, on: bool, now: float) -> Outcome:
        """Enable (hold where it stands) or disable this hexapod's axes."""

    @abstractmethod
    def home(self, index: int, now: float) -> Outcome:
        """Run the homing procedure of this hexapod's axes."""

    @abstractmethod
    def recover(self, index: int, now: float) -> Outcome:
        """Clear the latched fault or stop; every axis holds where it stands."""

    def command_many(self, commands: list[tuple[int, np.ndarray, float | None]], now: float) -> list[Outcome]:
        """Leg commands (index, lengths, stamp age) of several hexapods at once; a backend that
        can send them in one write per bus does (the default takes them one by one)."""
        return [self.command(index, lengths, age, now) for index, lengths, age in commands]

    def counters(self) -> dict:
        """The bus's counters (frames sent and received, errors, ...) at this moment, by name."""
        return {}

    @abstractmethod
    def state(self, index: int) -> HexapodState:
        """The current HexapodState (thread-safe)."""

    @abstractmethod
    def measured(self, index: int) -> tuple[np.ndarray, list[int]] | None:
        """(6,) lengths [m] and raw positions, or None before every axis reported."""

    # -- periodic and diagnostics --------------------------------------------------------------
    @abstractmethod
    def tick(self, now: float) -> None:
        """Watchdog, heartbeat supervision, resends (call several times per watchdog period)."""

    @abstractmethod
    def diagnostics(self, index: int, now: float) -> list[DiagnosticEntry]:
        """Per axis and per hexapod entries of hexapod `index`."""

    @abstractmethod
    def bus_diagnostics(self, now: float) -> list[DiagnosticEntry]:
        """Bus statistics (frames, errors, load) since the last call."""

    def bus_load(self, now: float) -> dict:
        """JSON-ready measured and planned load of the bus since the last call (may be {})."""
        return {}
