"""The pose-command logic of one hexapod, without ROS: validate, plan, stream, estimate.

`PoseCommander` is a small state machine driven by its caller's clock (seconds, any monotonic
origin): `command()` validates a target and plans the move, `tick(now)` gives the actuator
lengths to send at that instant, `measured(lengths, now)` takes the driver's measured lengths and
decides when a move is done, `accept_estimate()` the pose the forward kinematics made of them
(batched over many hexapods by the node), `driver_changed()` what the driver says it executes.
The pose-command node hosts one per hexapod (one for the bringup, a sector's masters on the
surface).

Safety rules it keeps:
* a move is planned from where the actuators are: from the measured pose, or, while a stream is
  under way that the driver executes, from the pose it is streaming now; never from a setpoint
  the driver did not execute;
* a driver that does not execute motion (disabled, stopped, lifecycle-inactive, not homed,
  faulted, link down) is a state this commander knows: a move under way is abandoned at once,
  the state says why (UNAVAILABLE, or FAULT for the latched stop and fault), and a command is
  rejected with that reason instead of being streamed into refusals; when the driver executes
  again nothing moves until a new command.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexapod_msgs_py.names import PoseStatus
from hexapod_ros.config_loading import default_config_path, load_file, require
from hexapod_ros.errors import HexapodError
from hexapod_ros.kinematics import Hexapod
from hexapod_ros.kinematics.limits import format_number
from hexapod_ros.motion.trajectory import MotionLimits, StraightMove, plan_straight_move
from hexapod_ros.rotations import pose_values, rpy_of

#: control periods the stream may advance along a path in one control step (see _advance)
MAX_PATH_ADVANCE = 2.0


class CommandRejected(ValueError):
    """A pose command was refused before anything moved; the message is the reason."""


#: why a commander whose driver executes cannot take a command yet (UNAVAILABLE until the
#: first pose estimate: a move is planned from where the actuators are)
NO_MEASURED_POSE = "no measured pose yet (no joint_states from the driver)"


@dataclass(frozen=True)
class PoseCommandConfig:
    """config/pose_command.yaml (SI units)."""

    control_rate_hz: float = 50.0
    max_linear_speed: float = 0.005
    max_angular_speed: float = 0.02
    max_linear_acceleration: float = 0.02
    max_angular_acceleration: float = 0.08
    quaternion_norm_tolerance: float = 0.01
    settle_timeout: float = 3.0
    driver_timeout: float = 1.0
    status_period: float = 1.0

    def validate(self) -> None:
        require(1.0 <= self.control_rate_hz <= 1000.0, f"control_rate_hz must be in [1, 1000], got {self.control_rate_hz}")
        for name in ("max_linear_speed", "max_angular_speed", "max_linear_acceleration",
                     "max_angular_acceleration", "quaternion_norm_tolerance", "settle_timeout", "driver_timeout",
                     "status_period"):
            require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        require(self.quaternion_norm_tolerance < 0.5, "quaternion_norm_tolerance must be < 0.5")

    @classmethod
    def from_yaml(cls, path: str | Path | None = None) -> PoseCommandConfig:
        return load_file(cls, path if path is not None else default_config_path("pose_command.yaml"))

    @property
    def motion_limits(self) -> MotionLimits:
        return MotionLimits(self.max_linear_speed, self.max_angular_speed,
                            self.max_linear_acceleration, self.max_angular_acceleration)

    @property
    def control_period(self) -> float:
        return 1.0 / self.control_rate_hz


def target_from_message(hexapod: Hexapod, position, quaternion, frame_id: str,
                        quaternion_tolerance: float) -> np.ndarray:
    """A PoseStamped's content -> (6,) target pose in the base frame, or CommandRejected.

    `frame_id` must be the base frame (absolute) or the home frame (relative to home, whose axes
    are those of the base). A quaternion within `quaternion_tolerance` of unit norm is normalised.
    """
    frames = hexapod.config.frames
    try:
        (px, py, pz), q, norm = pose_values(position, quaternion)
    except ValueError as exc:
        raise CommandRejected(str(exc)) from None
    if abs(norm - 1.0) > quaternion_tolerance:
        raise CommandRejected(
            f"orientation quaternion norm {norm:.6g} is far from 1 (tolerance {quaternion_tolerance:g})")
    if frame_id == frames.base:
        ox = oy = oz = 0.0
    elif frame_id == frames.home:
        ox, oy, oz = (float(v) for v in hexapod.home_pose[:3])
    else:
        raise CommandRejected(
            f"frame_id {frame_id!r} is neither the base frame {frames.base!r} nor the home frame {frames.home!r}")
    return np.array([ox + px, oy + py, oz + pz, *rpy_of(q, norm)])


def describe_pose(pose) -> str:
    """(6,) pose [m, rad] -> text in mm and deg, each number of bounded width."""
    mm = [format_number(v * 1e3) for v in pose[:3]]
    deg = [format_number(math.degrees(v)) for v in pose[3:]]
    return (f"x={mm[0]} mm y={mm[1]} mm z={mm[2]} mm "
            f"roll={deg[0]} deg pitch={deg[1]} deg yaw={deg[2]} deg")


@dataclass
class PoseCommander:
    """One hexapod's pose-command state (see module doc). Times in seconds, poses (6,) [m, rad]."""

    hexapod: Hexapod
    config: PoseCommandConfig = field(default_factory=PoseCommandConfig)
    state: str = PoseStatus.UNAVAILABLE
    reason: str = "no driver status yet"
    last_rejection: str = ""
    target: np.ndarray | None = None
    estimate: np.ndarray | None = None  # the last forward-kinematics estimate from measurements
    move: StraightMove | None = None
    path_time: float = 0.0  # [s] how far along the move's path the stream has got
    _path_clock: float = 0.0  # when path_time was last advanced (the caller's clock)
    last_measurement: float | None = None
    last_lengths: np.ndarray | None = None  # the last measured lengths [m]
    driver_state: str = ""  # the driver's DriverState value as last reported ('' = none yet)
    driver_executes: bool = False  # the driver executes leg commands now (ready, link up, homed)
    _move_lengths: np.ndarray | None = None
    _move_times: np.ndarray | None = None
    _settle_deadline: float = math.inf
    _target_lengths: np.ndarray | None = None  # the last sample of the move [m]

    # ------------------------------------------------------------------ driver
    def driver_changed(self, state: str, executes: bool, refusal: str, latched: bool, link_up: bool = True) -> bool:
        """The driver reports `state` (DriverState value); `executes`: it executes leg commands;
        `refusal`: why not (names the way out); `latched`: a stop or fault that needs ~/recover;
        `link_up`: its bus is there. Returns True when this commander's state changed."""
        before = (self.state, self.reason)
        self.driver_state, self.driver_executes = state, executes
        if not link_up:
            # the bus may come back to other controllers, standing elsewhere: the next move
            # starts from a pose measured after the return, never from one measured before
            self.estimate = self.last_lengths = None
        if not executes:
            self._abandon()
            if latched:
                if self.state != PoseStatus.FAULT:
                    self._set(PoseStatus.FAULT, refusal)
            elif self.state != PoseStatus.FAULT:
                self._set(PoseStatus.UNAVAILABLE, refusal)
        elif self.state == PoseStatus.UNAVAILABLE:
            self._executing()
        return (self.state, self.reason) != before

    def _executing(self) -> None:
        """The driver executes motion (again): IDLE, and nothing moves until a new command; or,
        with no measured pose, UNAVAILABLE saying so (a command now could only be refused: say so
        before one comes)."""
        if self.estimate is None:
            self._set(PoseStatus.UNAVAILABLE, NO_MEASURED_POSE)
        else:
            self._set(PoseStatus.IDLE)

    def _abandon(self) -> None:
        """Stop streaming and forget the move: the next one is planned from the measured pose."""
        self.move = None
        self._settle_deadline = math.inf

    # ------------------------------------------------------------------ commands
    def command(self, target: np.ndarray, now: float) -> StraightMove:
        """Validate `target` (6,) and plan the move from where the actuators are; raise
        CommandRejected. Every sample of the move is inverse-solved and checked against the
        limits before the move is accepted, so a path that leaves the workspace on the way is
        refused whole. (`plan_moves` with one command: the same code for one hexapod and many.)"""
        result = plan_moves([(self, target)], now)[0]
        if isinstance(result, CommandRejected):
            raise result
        return result

    def admit(self) -> None:
        """The states in which no command is taken, whatever the target (CommandRejected)."""
        if self.state == PoseStatus.FAULT:
            raise CommandRejected(f"in fault ({self.reason}); call recover first")
        if not self.driver_executes:
            raise CommandRejected(self.reason or "the driver does not execute motion")

    def _start(self, move: StraightMove, times: np.ndarray, lengths: np.ndarray, target: np.ndarray,
               now: float) -> None:
        """Take a checked move: its samples' times and lengths stream from `now` on."""
        self.move = move
        self.path_time, self._path_clock = 0.0, now
        self._settle_deadline = math.inf
        self._move_times = times
        self._move_lengths = lengths
        self._target_lengths = lengths[-1]
        self.target = target
        self.last_rejection = ""
        self._set(PoseStatus.MOVING)

    def home(self, now: float) -> StraightMove:
        """Move to the home pose."""
        return self.command(self.hexapod.home_pose, now)

    def stop(self, now: float) -> None:
        """Halt now: no further leg command; the axes stop at the last sample streamed."""
        self._abandon()
        if self.state == PoseStatus.MOVING:
            self._set(PoseStatus.STOPPED, "stopped by request")

    def fault(self, reason: str) -> None:
        """Enter FAULT (latched until `recover`): streaming stops at once."""
        self._abandon()
        self._set(PoseStatus.FAULT, reason)

    def recover(self) -> None:
        """Leave FAULT (the driver recovered): IDLE if the driver executes, else UNAVAILABLE;
        the next move is planned from the measured pose."""
        if self.state == PoseStatus.FAULT:
            self._abandon()
            if self.driver_executes:
                self._executing()
            else:
                self._set(PoseStatus.UNAVAILABLE, "the driver does not execute motion yet")

    def reject(self, reason: str) -> None:
        """Record a rejected command. A motion under way continues, and a fault or an
        unavailable driver keeps its own reason (never lost): the rejection is kept as
        `last_rejection`; otherwise the state becomes REJECTED."""
        self.last_rejection = reason
        if self.state not in (PoseStatus.MOVING, PoseStatus.FAULT, PoseStatus.UNAVAILABLE):
            self._set(PoseStatus.REJECTED, reason)

    # ------------------------------------------------------------------ streaming
    def start_pose(self, now: float) -> np.ndarray | None:
        """Where a new move starts: the pose being streamed while a move is under way (the
        driver executes it), else the measured pose; None before any measurement."""
        if self.move is not None:
            return self._pose_at(now)
        return None if self.estimate is None else np.array(self.estimate, dtype=float)

    def _pose_at(self, now: float) -> np.ndarray:
        return self.move.at([self._advance(now, commit=False)])[0]

    def _advance(self, now: float, commit: bool = True) -> float:
        """The path time to stream at `now`: real time, but never more than MAX_PATH_ADVANCE
        control periods past what was streamed last. A control step that comes late (a loaded
        machine starved this process) resumes the path where the stream was instead of skipping
        ahead along it: the axes would otherwise be asked to cover the skipped part at once, a
        jump off the planned speed (the driver refuses one over max_target_jump and faults)."""
        step = min(max(now - self._path_clock, 0.0), MAX_PATH_ADVANCE * self.config.control_period)
        t = self.path_time + step
        if commit:
            self.path_time, self._path_clock = t, now
        return t

    def tick(self, now: float, observed: float | None = None) -> np.ndarray | None:
        """The (6,) actuator lengths [m] to send at `now`, or None when nothing is to be sent.

        Lengths come from the pre-checked samples (the one at or just past `now`), so nothing
        unchecked is ever sent. Also raises FAULT when the driver has gone silent mid-move:
        silent up to `observed` (the time up to which the driver has delivered what its bus
        brought, when it says so; default `now`)."""
        judged = now if observed is None else min(now, observed)
        if self.state == PoseStatus.MOVING and self.last_measurement is not None \
                and judged - self.last_measurement > self.config.driver_timeout:
            self.fault(f"no joint_states from the driver for {judged - self.last_measurement:.2f} s")
            return None
        if self.move is None:
            if self.state == PoseStatus.MOVING:
                self.check_settled(now)
            return None
        elapsed = self._advance(now)
        k = int(np.searchsorted(self._move_times, elapsed - 1e-9))
        if k >= self._move_times.size:
            self.move = None
            self._settle_deadline = now + self.config.settle_timeout
            return self._move_lengths[-1]
        return self._move_lengths[k]

    def check_settled(self, now: float) -> None:
        """MOVING after the last sample: IDLE once every measured actuator is on the step
        nearest its target, FAULT after the settle timeout."""
        if self._reached():
            self._set(PoseStatus.IDLE)
        elif now > self._settle_deadline:
            self.fault(f"target not reached within {self.config.settle_timeout:g} s after the last command")

    def _reached(self) -> bool:
        """Done when every measured actuator is on the step nearest its target length (the
        driver rounds to the nearest step, so nothing closer exists)."""
        if self.last_lengths is None or self._target_lengths is None:
            return False
        half_step = 0.5 * self.hexapod.step + 1e-9
        return bool(np.abs(self.last_lengths - self._target_lengths).max() <= half_step)

    # ------------------------------------------------------------------ measurements
    def measured(self, lengths, now: float) -> None:
        """The driver's measured (6,) lengths [m] at `now`: recorded, and the end of a move is
        checked (the pose estimate comes separately, see `accept_estimate`)."""
        self.last_measurement = now
        self.last_lengths = np.array(lengths, dtype=float)
        if self.state == PoseStatus.MOVING and self.move is None:
            self.check_settled(now)

    def accept_estimate(self, pose: np.ndarray) -> np.ndarray:
        """The forward kinematics of the last measured lengths (solved by the caller, batched
        over many hexapods): the pose new moves start from."""
        self.estimate = np.asarray(pose, dtype=float)
        if self.state == PoseStatus.UNAVAILABLE and self.reason == NO_MEASURED_POSE and self.driver_executes:
            self._set(PoseStatus.IDLE)  # the first measured pose: commands can be planned now
        return self.estimate

    def estimate_now(self) -> np.ndarray | None:
        """Solve the forward kinematics of the last measured lengths for this one hexapod
        (warm-started from the last estimate); None (reason kept) when it fails."""
        if self.last_lengths is None:
            return None
        guess = self.estimate if self.estimate is not None else self.hexapod.home_pose
        sol = self.hexapod.forward_solve(self.last_lengths, guess)
        if not sol.ok[0]:
            self.last_rejection = f"pose estimate failed: {sol.reasons[0]}"
            return None
        return self.accept_estimate(sol.poses[0])

    def _set(self, state: str, reason: str = "") -> None:
        self.state = state
        self.reason = reason


def plan_moves(commands: list[tuple[PoseCommander, np.ndarray]], now: float) -> list[StraightMove | CommandRejected]:
    """Validate and plan the commands (commander, (6,) target) of many hexapods at once: the
    accepted move or the CommandRejected of each, in order; accepted ones are streaming from `now`.

    The checks and their order are `PoseCommander.command`'s (it is this with one command): the
    commander's state, the target against the workspace, a measured start, then every sample of
    the path. The inverse kinematics and the limits of every target and of every sample of every
    path are one batch call each per hexapod model: a sector's masters commanded together (the
    manager's new elevation) cost one set of array operations instead of one per master (81
    masters: ~1 ms per master one by one, profiled). A commander must not appear twice."""
    results: list[StraightMove | CommandRejected | None] = [None] * len(commands)
    groups: dict[tuple[int, int], list[tuple[int, PoseCommander, np.ndarray]]] = {}
    for i, (c, target) in enumerate(commands):
        try:
            c.admit()
        except CommandRejected as exc:
            results[i] = exc
            continue
        groups.setdefault((id(c.hexapod), id(c.config)), []).append((i, c, np.asarray(target, dtype=float)))
    for group in groups.values():
        hexapod, config = group[0][1].hexapod, group[0][1].config
        try:
            _plan_group(hexapod, config, group, results, now)
        except HexapodError as exc:  # not attributable to one command: none of them moves
            for i, _, _ in group:
                if results[i] is None:
                    results[i] = CommandRejected(str(exc))
    return results  # type: ignore[return-value]


def _plan_group(hexapod: Hexapod, config: PoseCommandConfig, group, results: list, now: float) -> None:
    """plan_moves for commanders of one hexapod model and configuration. The targets are checked
    first, in one call (a target far outside would otherwise be sampled along a path of any
    length); then every sample of every path goes through the limits and the inverse kinematics
    in one more (one pass serves both)."""
    outside = (hexapod.limit_margins(np.stack([t for _, _, t in group])) < 0).any(axis=1)
    planned = []
    for (i, c, target), bad in zip(group, outside):
        if bad:
            results[i] = CommandRejected("target outside the workspace: "
                                         + "; ".join(v.describe() for v in hexapod.check(target)))
            continue
        start = c.start_pose(now)
        if start is None:
            results[i] = CommandRejected(NO_MEASURED_POSE)
            continue
        move = plan_straight_move(start, target, config.motion_limits)
        times, poses = move.samples(config.control_period)
        planned.append((i, c, target, move, times, poses))
    if not planned:
        return
    margins, lengths = hexapod.margins_and_lengths(np.concatenate([p for *_, p in planned]))
    at = 0
    for i, c, target, move, times, own in planned:
        span = slice(at, at + len(own))
        at = span.stop
        bad = np.flatnonzero((margins[span] < 0).any(axis=1))
        if bad.size:
            k = int(bad[0])
            results[i] = CommandRejected(f"path leaves the workspace {times[k]:.3f} s into the move: "
                                         + "; ".join(v.describe() for v in hexapod.check(own[k])))
            continue
        c._start(move, times, lengths[span], target, now)
        results[i] = move
