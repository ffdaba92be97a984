"""The stepper driver's logic without ROS or I/O, for every hexapod of one CAN bus at once.

`BusDriverCore` is fed decoded frame batches and requests with an explicit monotonic time `now`
[s] and returns the frames to send (`FrameArray`); it never touches a bus. State is kept in
(H, 6) arrays over the H hexapods of the bus and their six axes, so that one read of a busy bus
(hundreds of statuses) is one vectorised update; only rare events (a fault, a refusal) take a
Python path per hexapod. `driver.stepper_backend.StepperBackend` owns the bus, the reader thread
and the lock around every call into the core.

Per hexapod, motion states (hexapod_msgs_py.names.DriverState): INACTIVE (lifecycle not active)
-> READY (accepts leg commands) <-> HOMING; DISABLED via enable(false); STOPPED after stop();
FAULT after any fault of that hexapod, the watchdog, or a lost bus. STOPPED and FAULT are
latched: only recover() leaves them, and recovery commands every axis to stay where it stands, so
nothing moves until the next leg command. NOT_HOMED is READY with an axis that lost its zero
(controller reset): it refuses motion until home(). A leg command whose targets are further than
`max_target_jump` from where the axes stand (their last target: every hold sets it to the
measured position) is refused, so that a move always starts from where the actuators are,
whatever happened before.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hexapod_msgs_py.names import ACTUATOR_NAMES, DriverState
from hexapod_ros.driver.backend import ERROR, OK, STALE, WARN, DiagnosticEntry, HexapodState
from hexapod_ros.driver.config import DriverConfig, steps_per_second
from hexapod_ros.kinematics.steps import StepConverter, StepMapping
from hexapod_ros.protocol import AXIS_COUNT, AxisState, EStopReason, Fault, Function, StepperCodec
from hexapod_ros.protocol.frames import FrameArray

__all__ = ["BusDriverCore", "BusStats", "CoreOutcome", "DriverState", "ERROR", "OK", "STALE", "WARN"]

_SEQ = 256  # sequence numbers wrap at 8 bits
_FAULT_TEXTS = ((Fault.STALL, "stall"), (Fault.LIMIT, "limit switch hit"),
                (Fault.RESET, "controller reset: position lost, home required"),
                (Fault.COMMAND, "command refused by the controller"))
_UNSET = -1


@dataclass
class BusStats:
    """Counters of the bus since it was opened."""

    frames_sent: int = 0
    frames_received: int = 0
    send_errors: int = 0
    unknown_frames: int = 0
    malformed_frames: int = 0
    foreign_frames: int = 0  # well-formed frames of hexapods not served here, or other hosts' commands
    link_errors: int = 0
    reconnects: int = 0
    commands_accepted: int = 0
    commands_rejected: int = 0
    retries: int = 0


@dataclass
class CoreOutcome:
    """The answer to a request: accepted or not, why, and the frames to send."""

    ok: bool
    message: str
    frames: FrameArray = field(default_factory=FrameArray.empty)


class BusDriverCore:
    """The hexapods of one bus (see the module text); every method takes `now` [s, monotonic].

    `config.entries()` are the hexapods, in index order; `converter` the mechanism's counters
    (home lengths, step); `strokes` (6,) [m] the allowed travel around home per axis."""

    def __init__(self, config: DriverConfig, converter: StepConverter, strokes) -> None:
        self.config = config
        entries = config.entries()
        self.entries = entries
        self.ids = np.array([e.id for e in entries], dtype=np.int64)
        n = len(entries)
        self.n = n
        self.index_of = np.full(32, _UNSET, dtype=np.int64)  # hexapod id -> index here
        self.index_of[self.ids] = np.arange(n)
        self.codec = StepperCodec()
        self.mapping = StepMapping(converter, strokes, [e.axes.sign for e in entries],
                                   [e.axes.zero_offset for e in entries], [e.axes.backlash for e in entries])
        self.step = converter.step
        self.speed = steps_per_second(config.speed_limit, converter.step)
        self.following_steps = config.following_error / converter.step
        self.jump_steps = config.max_target_jump / converter.step
        shape = (n, AXIS_COUNT)
        # what the controllers report (the last status of each axis)
        self.known = np.zeros(shape, dtype=bool)
        self.actual = np.zeros(shape, dtype=np.int64)
        self.axis_state = np.zeros(shape, dtype=np.int64)
        self.homed = np.zeros(shape, dtype=bool)
        self.axis_enabled = np.zeros(shape, dtype=bool)
        self.limit_low = np.zeros(shape, dtype=bool)
        self.limit_high = np.zeros(shape, dtype=bool)
        self.axis_faults = np.zeros(shape, dtype=np.int64)
        self.echo = np.zeros(shape, dtype=np.int64)
        self.status_time = np.full(shape, np.nan)
        self.heartbeat_time = np.full(shape, np.nan)
        self.boot_count = np.full(shape, _UNSET, dtype=np.int64)
        self.reset_seen = np.zeros(shape, dtype=bool)  # a FaultReset status: the coming boot change is that restart
        self.fresh = np.zeros(shape, dtype=bool)  # a status arrived since the last full set
        # what was commanded (the last command set of each hexapod, for acknowledgement and resend)
        self.sequence = np.zeros(n, dtype=np.int64)  # last sequence used per hexapod
        self.sent_at = np.full((n, _SEQ), np.nan)  # send time of each sequence per hexapod
        self.target = np.zeros(shape, dtype=np.int64)
        self.has_target = np.zeros(shape, dtype=bool)
        self.hold_owed: set[int] = set()  # hexapods whose last hold found an axis not yet reported
        self.flags = np.zeros((n, 4), dtype=bool)  # enable, home, stop, clear_fault of the last command set
        self.outstanding = np.zeros(shape, dtype=bool)  # the last command set not yet echoed
        self.first_unacked = np.full(shape, _UNSET, dtype=np.int64)  # oldest sequence not acknowledged since
        self.last_sent = np.zeros(shape)
        self.retries = np.zeros(shape, dtype=np.int64)
        self.clear_pending = np.zeros(shape, dtype=bool)  # a ClearFault command the axis has not echoed yet
        self.clear_seq = np.zeros(n, dtype=np.int64)
        # per hexapod
        self.mode = [DriverState.INACTIVE] * n  # stored state; NOT_HOMED is derived (see state_of)
        self.watch_since = -math.inf  # [s] the watchdog's start for an axis never heard from
        self.enabled = [True] * n
        self.estop_expected = [False] * n  # we sent the e-stop, so FaultEStop in statuses is ours
        self.fault_reasons: list[list[str]] = [[] for _ in range(n)]
        self.axis_latched: list[list[str]] = [[""] * AXIS_COUNT for _ in range(n)]
        self.last_rejection = [""] * n
        self.accepted = np.zeros(n, dtype=np.int64)
        self.rejected = np.zeros(n, dtype=np.int64)
        self.link_up = False
        self.stats = BusStats()
        self.events: list[tuple[int, str]] = []  # (level, text) for the node to log, drained by it

    # -- helpers -------------------------------------------------------------------------------
    def name(self, index: int) -> str:
        """How the log names hexapod `index`: its namespace, else its bus id."""
        entry = self.entries[index]
        return entry.namespace or f"hexapod {entry.id}"

    def _note(self, level: int, text: str) -> None:
        self.events.append((level, text))

    def drain_events(self) -> list[tuple[int, str]]:
        events, self.events = self.events, []
        return events

    def _commands(self, index: int, targets, now: float, enable: bool = True, home: bool = False,
                  stop: bool = False, clear_fault: bool = False) -> FrameArray:
        """One command set for hexapod `index` with a fresh sequence; remembered for
        acknowledgement and resend."""
        seq = int(self.sequence[index] + 1) % _SEQ
        self.sequence[index] = seq
        self.sent_at[index, seq] = now
        targets = np.asarray(targets, dtype=np.int64)
        self.target[index] = targets
        self.has_target[index] = True
        self.flags[index] = (enable, home, stop, clear_fault)
        newly = ~self.outstanding[index]
        self.first_unacked[index] = np.where(newly & (self.first_unacked[index] == _UNSET), seq,
                                             self.first_unacked[index])
        self.outstanding[index] = True
        self.last_sent[index] = now
        self.retries[index] = 0
        if clear_fault:
            self.clear_pending[index] = True
            self.clear_seq[index] = seq
        return self._encode(index, np.arange(AXIS_COUNT))

    def _encode(self, index: int, axes: np.ndarray) -> FrameArray:
        """The frames of hexapod `index`'s last command set for `axes` (the FD frame covers all)."""
        enable, home, stop, clear = (bool(v) for v in self.flags[index])
        hexapod = int(self.ids[index])
        seq = int(self.sequence[index])
        if self.config.fd_targets:
            return self.codec.encode_hexapod_targets(hexapod, self.target[index][None, :], self.speed, seq,
                                                     enable, home, stop, clear)
        return self.codec.encode_axis_commands(hexapod, axes, self.target[index, axes], self.speed, seq,
                                               enable, home, stop, clear)

    def _measured_steps(self, index: int) -> np.ndarray | None:
        if not self.known[index].all():
            return None
        return self.actual[index].copy()

    def _hold_frames(self, index: int, now: float, **flags) -> FrameArray:
        """Commands that keep every axis of hexapod `index` where it stands, with `flags`."""
        steps = self._measured_steps(index)
        if steps is None:
            self.hold_owed.add(index)
            return FrameArray.empty()
        self.hold_owed.discard(index)
        self.mapping.hold(index, steps)
        return self._commands(index, steps, now, **flags)

    def _forget_commands(self, index: int) -> None:
        """Nothing of hexapod `index` is outstanding any more (nothing is resent)."""
        self.outstanding[index] = False
        self.first_unacked[index] = _UNSET
        self.retries[index] = 0

    def _latch(self, index: int, reason: str, now: float, axis: int | None = None) -> FrameArray:
        """Enter FAULT (or add a reason); the first fault e-stops that hexapod."""
        if axis is not None and not self.axis_latched[index][axis]:
            self.axis_latched[index][axis] = reason
        reasons = self.fault_reasons[index]
        if reason in reasons:
            return FrameArray.empty()
        reasons.append(reason)
        self._note(ERROR, f"{self.name(index)}: fault: {reason}")
        first = self.mode[index] != DriverState.FAULT
        if self.mode[index] != DriverState.INACTIVE:
            self.mode[index] = DriverState.FAULT
        self._forget_commands(index)
        if first and self.link_up:
            self.estop_expected[index] = True
            return self.codec.encode_estops(int(self.ids[index]), int(EStopReason.FAULT))
        return FrameArray.empty()

    # -- bus events ----------------------------------------------------------------------------
    def on_frames(self, decoded, now: float) -> tuple[FrameArray, np.ndarray]:
        """A decoded read (protocol.codec.DecodedFrames) -> (frames to send, indices of the
        hexapods whose six statuses are all new since their last full set)."""
        n_frames = len(decoded.function)
        self.stats.frames_received += n_frames
        for row, problem in decoded.problems:
            if decoded.kind[row] == 2:
                self.stats.malformed_frames += 1
                self._note(WARN, f"malformed frame ignored: {problem}")
            else:
                self.stats.unknown_frames += 1
                self._note(WARN, f"unknown frame ignored: {problem}")
        out: list[FrameArray] = []
        hexapod = decoded.hexapod
        served = (hexapod >= 0) & (hexapod < 32)
        mine = np.where(served, self.index_of[np.clip(hexapod, 0, 31)], _UNSET)
        ok = decoded.kind == 0
        commands = ok & (decoded.function == int(Function.AXIS_COMMAND))
        estops = ok & (decoded.function == int(Function.EMERGENCY_STOP))
        replies = ok & ((decoded.function == int(Function.AXIS_STATUS)) | (decoded.function == int(Function.HEARTBEAT)))
        self.stats.foreign_frames += int(np.count_nonzero(commands | (replies & (mine == _UNSET))))
        for row in np.flatnonzero(estops):
            if hexapod[row] == 0 or mine[row] != _UNSET:
                self._note(WARN, f"emergency stop frame from another host on the bus (hexapod {hexapod[row]})")
            else:
                self.stats.foreign_frames += 1
        beats = decoded.heartbeats
        if len(beats.get("index", ())):
            out.append(self._on_heartbeats(mine[beats["index"]], decoded.axis[beats["index"]], beats, now))
        statuses = decoded.statuses
        if len(statuses.get("index", ())):
            out.append(self._on_statuses(mine[statuses["index"]], decoded.axis[statuses["index"]], statuses, now))
            # a hold that found an axis not yet reported (an activation at a slow status rate)
            # goes out as soon as they all have, so that no controller is left disabled
            # (unpowered); a set looked at only while not empty: nothing on the busy path after
            for i in sorted(self.hold_owed):
                if self.known[i].all() and self.mode[i] in (DriverState.READY, DriverState.DISABLED):
                    out.append(self._hold_frames(i, now, enable=self.enabled[i]))
        ready = np.flatnonzero(self.fresh.all(axis=1))
        if ready.size:
            self.fresh[ready] = False
        return FrameArray.concat(out), ready

    def on_bad_lines(self, lines: list[bytes]) -> None:
        """The transport could not parse what it read (e.g. a broken SLCAN line)."""
        self.stats.malformed_frames += len(lines)
        if lines:
            self._note(WARN, f"malformed data from the adapter ignored ({len(lines)} line(s), e.g. {lines[0][:40]!r})")

    def _on_heartbeats(self, h: np.ndarray, a: np.ndarray, beats: dict, now: float) -> FrameArray:
        keep = h != _UNSET
        h, a, boot = h[keep], a[keep], beats["boot_count"][keep]
        self.heartbeat_time[h, a] = now
        unknown = self.boot_count[h, a] == _UNSET
        self.boot_count[h[unknown], a[unknown]] = boot[unknown]
        changed = ~unknown & (self.boot_count[h, a] != boot)
        out = []
        for i, k, b in zip(h[changed], a[changed], boot[changed]):
            old = int(self.boot_count[i, k])
            self.boot_count[i, k] = b
            if self.reset_seen[i, k]:  # already latched (or recovered) from the status's FaultReset
                self.reset_seen[i, k] = False
                continue
            out.append(self._latch(int(i), f"{ACTUATOR_NAMES[k]}: controller restarted (boot count {old} -> {int(b)})",
                                   now, int(k)))
        return FrameArray.concat(out)

    def _on_statuses(self, h: np.ndarray, a: np.ndarray, s: dict, now: float) -> FrameArray:
        keep = h != _UNSET
        h, a = h[keep], a[keep]
        if not h.size:
            return FrameArray.empty()
        echo = s["sequence_echo"][keep]
        faults = s["faults"][keep]
        state = s["state"][keep]
        self.known[h, a] = True
        self.actual[h, a] = s["actual_steps"][keep]
        self.axis_state[h, a] = state
        self.homed[h, a] = s["homed"][keep].astype(bool)
        self.axis_enabled[h, a] = s["enabled"][keep].astype(bool)
        self.limit_low[h, a] = s["limit_low"][keep].astype(bool)
        self.limit_high[h, a] = s["limit_high"][keep].astype(bool)
        self.axis_faults[h, a] = faults
        self.echo[h, a] = echo
        self.status_time[h, a] = now
        self.fresh[h, a] = True
        # acknowledgement: an echo of the last command set clears it; an echo of an older one
        # (sent after the oldest unacknowledged) moves the oldest unacknowledged on
        last = self.sequence[h]
        latest = echo == last
        age_echo = (last - echo) % _SEQ
        first = self.first_unacked[h, a]
        age_first = np.where(first == _UNSET, -1, (last - first) % _SEQ)
        newer = ~latest & (age_echo < age_first) & ~np.isnan(self.sent_at[h, echo % _SEQ])
        self.outstanding[h[latest], a[latest]] = False
        self.first_unacked[h[latest], a[latest]] = _UNSET
        self.retries[h[latest], a[latest]] = 0
        self.first_unacked[h[newer], a[newer]] = (echo[newer] + 1) % _SEQ
        # a status that predates our ClearFault still carries the faults it clears. Each status
        # is judged by its own echo: a read of several rounds (a reader behind a loaded machine)
        # holds statuses from before the ClearFault beside those after it, and the flag the later
        # ones clear must not make the earlier ones count
        pending = self.clear_pending[h, a]
        seen_clear = pending & ((last - echo) % _SEQ <= (last - self.clear_seq[h]) % _SEQ)
        self.clear_pending[h[seen_clear], a[seen_clear]] = False
        active = np.array([self.mode[i] != DriverState.INACTIVE for i in h], dtype=bool)
        judge = active & (~pending | seen_clear)
        estop_alarm = judge & ((faults & int(Fault.ESTOP)) != 0)
        other = judge & ((faults & int(Fault.STALL | Fault.LIMIT | Fault.RESET | Fault.COMMAND)) != 0)
        moving_modes = np.array([self.mode[i] in (DriverState.READY, DriverState.HOMING) for i in h], dtype=bool)
        following = (judge & moving_modes & latest & (state == int(AxisState.IDLE)) & self.axis_enabled[h, a]
                     & self.has_target[h, a] & (np.abs(self.actual[h, a] - self.target[h, a]) > self.following_steps))
        out = []
        for row in np.flatnonzero(estop_alarm | other | following):
            i, k = int(h[row]), int(a[row])
            name = ACTUATOR_NAMES[k]
            if estop_alarm[row] and not self.estop_expected[i]:
                out.append(self._latch(i, f"{name}: emergency stop (not requested by this driver)", now, k))
            for bit, text in _FAULT_TEXTS:
                if faults[row] & int(bit):
                    if bit == Fault.RESET:
                        self.reset_seen[i, k] = True
                    side = ""
                    if bit == Fault.LIMIT:
                        side = " (low)" if self.limit_low[i, k] else " (high)" if self.limit_high[i, k] else ""
                    out.append(self._latch(i, f"{name}: {text}{side}", now, k))
            if following[row]:
                off = int(self.actual[i, k] - self.target[i, k])
                out.append(self._latch(i, f"{name}: following error {off:+d} steps at rest", now, k))
        for i in set(h.tolist()):
            if (self.mode[i] == DriverState.HOMING and not self.outstanding[i].any() and self.homed[i].all()
                    and (self.axis_state[i] == int(AxisState.IDLE)).all()):
                self.mode[i] = DriverState.READY
                self.mapping.hold(i, self.actual[i])
                self._note(OK, f"{self.name(i)}: homing complete")
        return FrameArray.concat(out)

    def link_lost(self, reason: str, now: float) -> None:
        """The bus is gone: every hexapod on it faults (each recovers on its own), and what its
        controllers reported is forgotten: the link may come back to other controllers (restarted,
        replaced, a simulator started again), whose axes stand elsewhere. Only their own statuses
        and heartbeats, after the return, may allow a recovery and say where a hold holds:
        positions from before, still within the watchdog after a quick restart, would command
        the new controllers to move there."""
        self.link_up = False
        self.stats.link_errors += 1
        for i in range(self.n):
            self._latch(i, f"bus link lost: {reason}", now)
        self.known[:] = False
        self.fresh[:] = False
        self.status_time[:] = np.nan
        self.heartbeat_time[:] = np.nan

    def link_restored(self, now: float) -> None:
        self.link_up = True
        self.watch_since = now
        self.stats.reconnects += 1
        self._note(WARN, "bus link restored; ~/recover required before moving")

    def opened(self, now: float) -> None:
        """The bus was opened (configure)."""
        self.link_up = True

    def heartbeats_missing(self) -> list[str]:
        """'<hexapod> <axis>' of every controller that has not sent a heartbeat yet."""
        rows = np.argwhere(np.isnan(self.heartbeat_time))
        return [f"{self.name(int(i))} {ACTUATOR_NAMES[int(k)]}" for i, k in rows]

    # -- periodic ------------------------------------------------------------------------------
    def tick(self, now: float, observed: float | None = None) -> FrameArray:
        """Watchdog, heartbeat supervision, acknowledgement and resends of every hexapod; call a
        few times per watchdog period. `observed` [s]: until when the bus was really read (a
        reader thread starved of the CPU has not looked since): silence is judged up to then, so
        that a late read is not mistaken for silent controllers."""
        if not self.link_up:
            return FrameArray.empty()
        seen = now if observed is None else min(now, observed)
        active = np.array([m != DriverState.INACTIVE for m in self.mode], dtype=bool)
        if not active.any():
            return FrameArray.empty()
        cfg = self.config
        live = active[:, None]
        # an axis never heard from is judged from the activation (or the link's return): at a
        # low status rate its first status may come after the first look
        stale = live & (seen - np.where(np.isnan(self.status_time), self.watch_since, self.status_time)
                        > cfg.watchdog_timeout)
        silent = live & (seen - np.where(np.isnan(self.heartbeat_time), self.watch_since, self.heartbeat_time)
                         > cfg.heartbeat_timeout)
        # an axis that acknowledged none of the commands sent to it for ack_timeout x max_retries
        # faults then, however many newer commands keep arriving
        first = self.first_unacked
        waiting = live & (first != _UNSET)
        first_sent = np.where(waiting, self.sent_at[np.arange(self.n)[:, None], np.clip(first, 0, _SEQ - 1)], np.nan)
        deaf = waiting & (seen - np.nan_to_num(first_sent, nan=seen) > cfg.ack_timeout * max(cfg.max_retries, 1))
        due = live & self.outstanding & (seen - self.last_sent > cfg.ack_timeout)
        exhausted = due & (self.retries >= cfg.max_retries)
        out = []
        if now - seen > 5 * cfg.watchdog_timeout:  # our own reader has not looked for that long
            for i in np.flatnonzero(active):  # one reason text, so that it latches once, not every tick
                out.append(self._latch(int(i), f"the bus has not been read for over {5 * cfg.watchdog_timeout:g} s "
                                               f"(the driver's reader is stalled)", now))
        for i, k in np.argwhere(stale):
            out.append(self._latch(int(i), f"{ACTUATOR_NAMES[k]}: no status within the watchdog "
                                           f"({cfg.watchdog_timeout} s)", now, int(k)))
        for i, k in np.argwhere(silent):
            out.append(self._latch(int(i), f"{ACTUATOR_NAMES[k]}: heartbeat lost", now, int(k)))
        for i, k in np.argwhere(deaf):
            waited = seen - first_sent[i, k]
            out.append(self._latch(int(i), f"{ACTUATOR_NAMES[k]}: no command acknowledged for {waited:.2f} s "
                                           f"(ack_timeout {cfg.ack_timeout} s x max_retries {cfg.max_retries})",
                                   now, int(k)))
        for i, k in np.argwhere(exhausted & self.outstanding):
            out.append(self._latch(int(i), f"{ACTUATOR_NAMES[k]}: command not acknowledged after "
                                           f"{int(self.retries[i, k])} resends", now, int(k)))
        resend = due & ~exhausted & self.outstanding
        for i in np.flatnonzero(resend.any(axis=1)):
            axes = np.flatnonzero(resend[i])
            self.retries[i, axes] += 1
            self.last_sent[i, axes] = now
            self.stats.retries += len(axes)
            self._note(WARN, f"{self.name(int(i))}: command {int(self.sequence[i])} not acknowledged by "
                             f"{', '.join(ACTUATOR_NAMES[k] for k in axes)}, resent")
            out.append(self._encode(int(i), axes if not self.config.fd_targets else np.arange(AXIS_COUNT)))
        return FrameArray.concat(out)

    # -- requests ------------------------------------------------------------------------------
    def reject(self, index: int, reason: str) -> CoreOutcome:
        self.stats.commands_rejected += 1
        self.rejected[index] += 1
        self.last_rejection[index] = reason
        self._note(WARN, f"{self.name(index)}: leg_cmd refused: {reason}")
        return CoreOutcome(False, reason)

    def _state_refusal(self, index: int) -> str:
        mode = self.mode[index]
        if mode == DriverState.INACTIVE:
            return "driver not active (lifecycle): command refused, not queued"
        if not self.link_up:
            return "bus link down"
        if mode == DriverState.FAULT:
            return f"fault latched ({'; '.join(self.fault_reasons[index])}): call ~/recover"
        if mode == DriverState.STOPPED:
            return "stopped by ~/stop: call ~/recover"
        if mode == DriverState.DISABLED:
            return "disabled: call ~/enable true"
        if mode == DriverState.HOMING:
            return "homing in progress"
        return ""

    def command_lengths(self, index: int, lengths, stamp_age: float | None, now: float) -> CoreOutcome:
        """A leg command for hexapod `index`: (6,) lengths [m] in ACTUATOR_NAMES order, its stamp
        age [s] (now - stamp; None if unstamped) -> its command frames, or a refusal with
        nothing to send."""
        refusal = self._state_refusal(index)
        if refusal:
            return self.reject(index, refusal)
        missing = [n for n, k in zip(ACTUATOR_NAMES, self.known[index]) if not k]
        if missing:
            return self.reject(index, f"no status yet from {missing}")
        unhomed = [n for n, k in zip(ACTUATOR_NAMES, self.homed[index]) if not k]
        if unhomed:
            return self.reject(index, f"axes {unhomed} not homed: call ~/home")
        lengths = np.asarray(lengths, dtype=float)
        problems = self.mapping.problems(lengths)
        if problems:
            return self.reject(index, "; ".join(problems))
        cfg = self.config
        if stamp_age is None:
            if not cfg.accept_unstamped:
                return self.reject(index, "zero stamp (set header.stamp, or accept_unstamped: true)")
        elif stamp_age > cfg.stamp_tolerance:
            return self.reject(index, f"stale stamp: {stamp_age:.3f} s old (tolerance {cfg.stamp_tolerance} s)")
        elif stamp_age < -cfg.stamp_tolerance:
            return self.reject(index, f"stamp {-stamp_age:.3f} s in the future (tolerance {cfg.stamp_tolerance} s)")
        # where each axis stands or is going: its last target (every hold after an enable, a
        # recovery or an activation sets it to the measured position), else its measured position
        steps = np.where(self.has_target[index], self.target[index], self.actual[index])
        standing = self.mapping.lengths_of(index, steps)
        jump = np.abs(lengths - standing)
        if jump.max() > cfg.max_target_jump:
            k = int(np.argmax(jump))
            return self.reject(index, f"{ACTUATOR_NAMES[k]} target {1e3 * (lengths[k] - standing[k]):+.3f} mm from "
                                      f"where it stands (max_target_jump {1e3 * cfg.max_target_jump:g} mm): a move "
                                      f"must start from where the actuators are")
        targets = self.mapping.to_steps(index, lengths)
        self.stats.commands_accepted += 1
        self.accepted[index] += 1
        return CoreOutcome(True, "accepted", self._commands(index, targets, now, enable=True))

    def activate(self, now: float) -> FrameArray:
        """Lifecycle activate: every hexapod holds where it stands. A fault latched or a stop
        sent while inactive still holds (FAULT / STOPPED) until recover."""
        out = []
        self.watch_since = now
        for i in range(self.n):
            if self.fault_reasons[i]:
                self.mode[i] = DriverState.FAULT
            elif self.estop_expected[i]:
                self.mode[i] = DriverState.STOPPED
            else:
                self.mode[i] = DriverState.READY if self.enabled[i] else DriverState.DISABLED
            out.append(self._hold_frames(i, now, enable=self.enabled[i]))
        return FrameArray.concat(out)

    def deactivate(self, now: float) -> FrameArray:
        """Lifecycle deactivate: stop and disable every axis of every hexapod."""
        out = []
        for i in range(self.n):
            self.mode[i] = DriverState.INACTIVE
            if self.link_up:
                out.append(self._hold_frames(i, now, enable=False, stop=True))
            self._forget_commands(i)
        return FrameArray.concat(out)

    def stop(self, index: int, now: float) -> CoreOutcome:
        """Emergency stop frame for hexapod `index` at once, whatever the state; latched."""
        if not self.link_up:
            return CoreOutcome(False, "bus link down: nothing can be sent")
        self.estop_expected[index] = True
        self._forget_commands(index)
        if self.mode[index] not in (DriverState.INACTIVE, DriverState.FAULT):
            self.mode[index] = DriverState.STOPPED
        self._note(WARN, f"{self.name(index)}: stopped by ~/stop")
        return CoreOutcome(True, "emergency stop sent",
                           self.codec.encode_estops(int(self.ids[index]), int(EStopReason.OPERATOR)))

    def enable(self, index: int, on: bool, now: float) -> CoreOutcome:
        """True enables every axis where it stands; false disables (always allowed)."""
        mode = self.mode[index]
        if mode == DriverState.INACTIVE:
            return CoreOutcome(False, "driver not active (lifecycle)")
        if not self.link_up:
            return CoreOutcome(False, "bus link down")
        if on and mode in (DriverState.FAULT, DriverState.STOPPED):
            return CoreOutcome(False, f"{mode}: call ~/recover first")
        if mode == DriverState.HOMING:
            return CoreOutcome(False, "homing in progress")
        self.enabled[index] = on
        if mode in (DriverState.READY, DriverState.DISABLED):
            self.mode[index] = DriverState.READY if on else DriverState.DISABLED
        return CoreOutcome(True, "enabled" if on else "disabled", self._hold_frames(index, now, enable=on))

    def home(self, index: int, now: float) -> CoreOutcome:
        """Every axis of hexapod `index` homes; READY again when all report homed and idle."""
        refusal = "" if self.mode[index] == DriverState.READY else self._state_refusal(index)
        if refusal:
            return CoreOutcome(False, refusal)
        if self._measured_steps(index) is None:
            return CoreOutcome(False, "no status yet from every axis")
        self.mode[index] = DriverState.HOMING
        return CoreOutcome(True, "homing", self._commands(index, np.zeros(AXIS_COUNT, dtype=np.int64), now,
                                                           enable=True, home=True))

    def recover(self, index: int, now: float) -> CoreOutcome:
        """Clear the faults and the stop latch of hexapod `index`; every axis stays where it is."""
        if self.mode[index] == DriverState.INACTIVE:
            return CoreOutcome(False, "driver not active (lifecycle)")
        if not self.link_up:
            return CoreOutcome(False, "bus link down")
        cfg = self.config
        stale = [n for n, t in zip(ACTUATOR_NAMES, self.status_time[index])
                 if math.isnan(t) or now - t > cfg.watchdog_timeout]
        if stale:
            return CoreOutcome(False, f"no current status from {stale}")
        silent = [n for n, t in zip(ACTUATOR_NAMES, self.heartbeat_time[index])
                  if math.isnan(t) or now - t > cfg.heartbeat_timeout]
        if silent:
            return CoreOutcome(False, f"no heartbeat from {silent}")
        reasons = self.fault_reasons[index]
        cleared = "; ".join(reasons) or ("stop" if self.mode[index] == DriverState.STOPPED else "nothing")
        reasons.clear()
        self.estop_expected[index] = False
        self.axis_latched[index] = [""] * AXIS_COUNT
        self.mode[index] = DriverState.READY if self.enabled[index] else DriverState.DISABLED
        frames = self._hold_frames(index, now, enable=self.enabled[index], clear_fault=True)
        self._note(OK, f"{self.name(index)}: recovered from: {cleared}")
        return CoreOutcome(True, f"recovered from: {cleared}", frames)

    # -- read-outs -----------------------------------------------------------------------------
    def state_of(self, index: int) -> str:
        """The DriverState of hexapod `index`: its stored mode, NOT_HOMED for a READY hexapod
        with an axis that reports no zero."""
        mode = self.mode[index]
        if mode == DriverState.READY and self.known[index].all() and not self.homed[index].all():
            return DriverState.NOT_HOMED
        return mode

    def state_key(self) -> tuple:
        """A value that changes whenever some hexapod's HexapodState may have (cheap to compare:
        the reader calls it after every read)."""
        return (tuple(self.mode), self.link_up, (self.known.all(axis=1) & self.homed.all(axis=1)).tobytes(),
                tuple(self.enabled), tuple(r[-1] if r else "" for r in self.fault_reasons),
                tuple(len(r) for r in self.fault_reasons), tuple(self.last_rejection))

    def hexapod_state(self, index: int) -> HexapodState:
        return HexapodState(self.state_of(index), bool(self.known[index].all() and self.homed[index].all()),
                            self.enabled[index], self.link_up, tuple(self.fault_reasons[index]),
                            self.last_rejection[index])

    def measured(self, index: int) -> tuple[np.ndarray, list[int]] | None:
        """(6,) measured lengths [m] and the raw counters of hexapod `index`, or None before
        every axis reported."""
        steps = self._measured_steps(index)
        if steps is None:
            return None
        return self.mapping.lengths_of(index, steps), [int(s) for s in steps]

    def axis_diagnostics(self, index: int, axis: int, now: float) -> DiagnosticEntry:
        """One axis of hexapod `index`."""
        name = f"axis {ACTUATOR_NAMES[axis]}"
        values = {"hexapod_id": str(int(self.ids[index])), "axis": ACTUATOR_NAMES[axis]}
        if not self.known[index, axis]:
            return DiagnosticEntry(name, STALE, "no status received", values)
        age = now - self.status_time[index, axis]
        faults = int(self.axis_faults[index, axis])
        fault_names = ",".join(f.name for f in Fault if f and faults & f) or "none"
        values.update({
            "state": AxisState(int(self.axis_state[index, axis])).name, "steps": str(int(self.actual[index, axis])),
            "target_steps": str(int(self.target[index, axis])) if self.has_target[index, axis] else "",
            "homed": str(bool(self.homed[index, axis])), "enabled": str(bool(self.axis_enabled[index, axis])),
            "faults": fault_names, "limit_low": str(bool(self.limit_low[index, axis])),
            "limit_high": str(bool(self.limit_high[index, axis])), "status_age": f"{age:.3f}",
            "sequence_echo": str(int(self.echo[index, axis])), "retries": str(int(self.retries[index, axis]))})
        latched = self.axis_latched[index][axis]
        if latched:
            return DiagnosticEntry(name, ERROR, latched, values)
        if age > self.config.watchdog_timeout:
            return DiagnosticEntry(name, ERROR, f"no status for {age:.2f} s", values)
        if faults:
            return DiagnosticEntry(name, ERROR, f"faults: {fault_names}", values)
        if not self.homed[index, axis]:
            return DiagnosticEntry(name, WARN, "not homed", values)
        if self.outstanding[index, axis] and self.retries[index, axis]:
            return DiagnosticEntry(name, WARN, f"command not acknowledged, resent {int(self.retries[index, axis])}x",
                                   values)
        if self.limit_low[index, axis] or self.limit_high[index, axis]:
            return DiagnosticEntry(name, WARN, "limit switch pressed", values)
        return DiagnosticEntry(name, OK, AxisState(int(self.axis_state[index, axis])).name.lower(), values)

    def driver_diagnostics(self, index: int) -> DiagnosticEntry:
        """The driver's state for hexapod `index`."""
        state = self.state_of(index)
        reasons = "; ".join(self.fault_reasons[index])
        values = {"state": state, "hexapod_id": str(int(self.ids[index])), "link_up": str(self.link_up),
                  "faults": reasons, "last_rejection": self.last_rejection[index],
                  "enabled": str(self.enabled[index]), "commands_accepted": str(int(self.accepted[index])),
                  "commands_rejected": str(int(self.rejected[index]))}
        if state == DriverState.FAULT:
            return DiagnosticEntry("driver", ERROR, f"fault: {reasons}", values)
        if not self.link_up:
            return DiagnosticEntry("driver", ERROR, "bus link down", values)
        if state in (DriverState.STOPPED, DriverState.DISABLED, DriverState.NOT_HOMED, DriverState.INACTIVE):
            return DiagnosticEntry("driver", WARN, state, values)
        return DiagnosticEntry("driver", OK, state, values)

    def bus_diagnostics(self, previous: BusStats | None) -> DiagnosticEntry:
        values = {k: str(v) for k, v in vars(self.stats).items()}
        values["hexapods"] = " ".join(str(int(i)) for i in self.ids)
        if not self.link_up:
            return DiagnosticEntry("bus", ERROR, "link down", values)
        if previous is not None and (self.stats.malformed_frames > previous.malformed_frames
                                     or self.stats.unknown_frames > previous.unknown_frames
                                     or self.stats.send_errors > previous.send_errors):
            return DiagnosticEntry("bus", WARN, "malformed, unknown or unsent frames since the last report", values)
        return DiagnosticEntry("bus", OK, "ok", values)
