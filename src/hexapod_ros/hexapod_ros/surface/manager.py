"""Coordination of every master of the surface, without ROS: the surface-manager node's core.

`SurfaceManager` keeps the inputs (elevation, commanded Zernike shape, per-panel targets and
measured errors), the commands it sent, and what each master reported (pose and status, with
their arrival times on the caller's clock [s]). From those it classifies every master:

  reached   its reported pose is within tolerance of its command
  moving    commanded, not yet there (or its status says moving)
  rejected  its last status says the command was refused
  faulted   its status says fault
  lost      neither pose nor status for `status_timeout` (its host cut off or dead, or a
            process that stopped), or none yet: a master not heard from is not assumed to be
            anywhere or able to move; back (or there for the first time) once either arrives
            and no other master has come back for `rejoin_period` (see `RejoinGroup`)

and evaluates the surface from the reported poses (a master that never reported counts at home,
a faulted or lost one at its last reported pose), so the RMS accounts for what is really there.
Faulted, lost and rejected masters are *unavailable*: with `refit_on_fault` the healthy ones are
re-fitted around them (they are held at their last known pose in the coupled fit), and their own
panels and every slave resting on them are flagged. Nothing here waits for any master.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hexapod_msgs_py.names import PoseStatus
from hexapod_ros.surface.config import ManagerConfig
from hexapod_ros.surface.model import RIGID_ERROR_NAMES, SurfaceModel, SurfaceSolution, to_rigid

REACHED, MOVING, REJECTED, FAULTED, LOST = "reached", "moving", "rejected", "faulted", "lost"
MASTER_STATES = (REACHED, MOVING, REJECTED, FAULTED, LOST)
UNAVAILABLE = (REJECTED, FAULTED, LOST)
#: [m, rad] a reported target is the command when they agree this closely (a PoseStamped's float
#: round trip, quaternion included, is ~1e-15; the reach tolerances are micrometres)
TARGET_MATCH = 1e-9
#: a group of returning masters is admitted at the latest this many rejoin periods after its
#: first one came back, however the others trickle in (masters that keep flapping in and out
#: must not keep the ones that came back out of the surface for ever)
REJOIN_LIMIT_PERIODS = 5
#: Surface modes: commands follow the inputs (active), are frozen (held), or all masters home (parked).
ACTIVE, HELD, PARKED = "active", "held", "parked"


class TrackTable:
    """What is known of every master, as arrays (M masters): NaN where nothing is known yet.
    The surface's classification runs over them at once (a Python loop over 162 masters with
    small numpy calls cost ~5 ms, and it runs at every event of a sweep)."""

    def __init__(self, n: int) -> None:
        self.pose = np.full((n, 6), np.nan)
        self.pose_time = np.full(n, np.nan)
        self.command = np.full((n, 6), np.nan)
        self.command_time = np.full(n, np.nan)
        self.reported_target = np.full((n, 6), np.nan)
        self.status_time = np.full(n, np.nan)
        self.status = [""] * n
        self.reason = [""] * n
        self.status_code = np.zeros(n, dtype=np.int64)  # index into STATUS_CODES

    def last_heard(self) -> np.ndarray:
        """(M,) when each master last reported a pose or status; NaN: never."""
        return np.fmax(self.pose_time, self.status_time)


#: PoseStatus states as codes of TrackTable.status_code ('' = no status yet)
STATUS_CODES = ("",) + PoseStatus.ALL
_CODE = {s: i for i, s in enumerate(STATUS_CODES)}


def _optional(row: np.ndarray) -> np.ndarray | None:
    return None if np.isnan(row).any() else row.copy()


def _time(value: float) -> float | None:
    return None if np.isnan(value) else float(value)


class RejoinGroup:
    """The masters that came back from lost (or were heard for the first time) and are not yet
    admitted: they join the surface together, once no other master has come back for
    `period` [s] (at the latest REJOIN_LIMIT_PERIODS periods after the group's first).

    Why a group: a cut host's masters come back one by one (each at its first refresh after the
    link returns, over up to the sectors' 0.5 s refresh period). Re-fitting at each return
    commands the ones back with the others still held at their stale poses, and the coupled
    fit can send them far off (up to 2,600 steps, a 9 m surface with a 1.2 mm piston step), only
    to bring them back at the next return. Admitting them together makes one fit, with all of
    them free, and every move goes from where they stood to where they end."""

    def __init__(self, n: int, period: float) -> None:
        self.period = period
        self.waiting = np.zeros(n, dtype=bool)
        self.first = -np.inf
        self.last = -np.inf

    def open(self, now: float) -> bool:
        return (now - self.last < self.period
                and now - self.first < REJOIN_LIMIT_PERIODS * self.period)

    def back(self, master: int, now: float) -> None:
        if not self.open(now):
            self.waiting[:] = False
            self.first = now
        self.waiting[master] = True
        self.last = now

    def held_out(self, now: float) -> np.ndarray:
        """(M,) the masters back but not yet admitted at `now`."""
        return self.waiting & self.open(now)


class MasterTrack:
    """One master's entries of the TrackTable, read and written as attributes (times on the
    caller's clock [s], poses (6,) [m, rad]; None = unknown)."""

    def __init__(self, table: TrackTable, k: int) -> None:
        self._t, self._k = table, k

    pose = property(lambda self: _optional(self._t.pose[self._k]))
    pose_time = property(lambda self: _time(self._t.pose_time[self._k]))
    status = property(lambda self: self._t.status[self._k])
    reason = property(lambda self: self._t.reason[self._k])
    status_time = property(lambda self: _time(self._t.status_time[self._k]))
    reported_target = property(lambda self: _optional(self._t.reported_target[self._k]))

    @property
    def command(self) -> np.ndarray | None:
        return _optional(self._t.command[self._k])

    @command.setter
    def command(self, pose) -> None:
        self._t.command[self._k] = np.nan if pose is None else pose

    @property
    def command_time(self) -> float | None:
        return _time(self._t.command_time[self._k])

    @command_time.setter
    def command_time(self, now) -> None:
        self._t.command_time[self._k] = np.nan if now is None else now


@dataclass
class SurfaceState:
    """One evaluation of the surface (see the module text). Arrays: panel_errors (P,6) in the
    paper's order (piston, tip, tilt, radial, azimuth, twist), panel_rms (P,) [m], flagged (P,)."""

    time: float
    mode: str
    master_states: list[str]
    reasons: list[str]
    panel_errors: np.ndarray
    panel_rms: np.ndarray
    flagged: np.ndarray
    rms: float
    rms_healthy: float
    efficiency: float
    commanded_rms: float
    commanded_efficiency: float
    unavailable_masters: list[int]
    affected_slaves: list[int]
    counts: dict = field(default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready summary (the node publishes it as a std_msgs/String)."""
        by_state = {s: [i for i, v in enumerate(self.master_states) if v == s] for s in MASTER_STATES}
        return {
            "time": self.time, "mode": self.mode, "rms": self.rms, "rms_healthy": self.rms_healthy,
            "efficiency": self.efficiency, "commanded_rms": self.commanded_rms,
            "commanded_efficiency": self.commanded_efficiency,
            "counts": {s: len(v) for s, v in by_state.items()},
            "faulted_masters": by_state[FAULTED], "lost_masters": by_state[LOST],
            "rejected_masters": by_state[REJECTED], "moving_masters": by_state[MOVING],
            "affected_slaves": self.affected_slaves,
            "affected_slave_panels": self.counts.get("affected_slave_panels", []),
            "flagged_panels": [int(i) for i in np.flatnonzero(self.flagged)],
            "reasons": {str(i): r for i, r in enumerate(self.reasons) if r},
            "rigid_error_names": list(RIGID_ERROR_NAMES),
        }


class SurfaceManager:
    """See the module text. `now` arguments are seconds on any monotonic clock."""

    def __init__(self, model: SurfaceModel, config: ManagerConfig | None = None):
        self.model = model
        self.config = config or ManagerConfig()
        self.n_masters = model.n_masters
        self.home = model.hexapod.home_pose.copy()
        self.table = TrackTable(self.n_masters)
        self.tracks = [MasterTrack(self.table, k) for k in range(self.n_masters)]
        self.mode = ACTIVE
        self.elevation_deg: float | None = None
        self.zernike: dict[int, float] = {}
        self.targets: np.ndarray | None = None
        self.measured: np.ndarray | None = None
        self.solution: SurfaceSolution | None = None
        self._fitted_unavailable: frozenset[int] = frozenset()
        self._fitted_held: dict[int, np.ndarray] = {}
        self.rejoining = RejoinGroup(self.n_masters, self.config.rejoin_period)

    # ------------------------------------------------------------------ inputs
    def set_elevation(self, degrees: float) -> None:
        if not np.isfinite(degrees) or not -5.0 <= degrees <= 95.0:
            raise ValueError(f"elevation must be a finite angle in [-5, 95] deg, got {degrees}")
        self.elevation_deg = float(degrees)

    def set_zernike(self, coefficients) -> None:
        """Coefficients [m]: entry i is Noll index i + 1 (so entry 0 is piston)."""
        arr = np.asarray(coefficients, dtype=float).ravel()
        if not np.isfinite(arr).all() or np.abs(arr).max(initial=0.0) > 0.1:
            raise ValueError("Zernike coefficients must be finite and below 0.1 m")
        self.zernike = {i + 1: float(c) for i, c in enumerate(arr) if c != 0.0}

    def set_panel_targets(self, offsets) -> None:
        """(P,6) commanded per-panel offsets from the ideal pose (pose order, panel frame)."""
        self.targets = self.model.panel_array(offsets, "panel targets")

    def set_measured_errors(self, errors) -> None:
        """(P,6) measured per-panel errors with the masters at home (pose order, panel frame)."""
        self.measured = self.model.panel_array(errors, "measured errors")

    def deformation(self) -> np.ndarray:
        return self.model.deformation(self.elevation_deg, self.zernike or None, self.measured, self.targets)

    # ------------------------------------------------------------------ feedback
    def _heard(self, master: int, now: float) -> None:
        """A pose or status arrives: a master lost until now (or never heard) is back."""
        t = self.table  # this master's entries only: it runs for every message of every master
        last = np.fmax(t.pose_time[master], t.status_time[master])
        if np.isnan(last) or now - last > self.config.status_timeout:
            self.rejoining.back(master, now)

    def on_pose(self, master: int, pose: np.ndarray, now: float) -> None:
        self._heard(master, now)
        self.table.pose[master] = pose
        self.table.pose_time[master] = now

    def on_status(self, master: int, state: str, reason: str, now: float) -> None:
        """A status: its PoseStatus state and reason."""
        self._heard(master, now)
        t = self.table
        t.status[master], t.reason[master], t.status_time[master] = state, reason, now
        t.status_code[master] = _CODE.get(state, _CODE[PoseStatus.FAULT])

    def on_target(self, master: int, target, now: float) -> None:
        """The target (6,) [m, rad] the master says it accepted."""
        self.table.reported_target[master] = target

    @staticmethod
    def _differences(poses: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """(M,6) |pose - command|, the angles wrapped to [0, pi] (NaN where either is NaN)."""
        d = np.abs(poses - commands)
        d[:, 3:] = np.abs(np.angle(np.exp(1j * (poses[:, 3:] - commands[:, 3:]))))
        return d

    def _within(self, poses: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """(M,) whether each pose (M,6) is within tolerance of its command (NaN: not)."""
        d = self._differences(poses, commands)
        with np.errstate(invalid="ignore"):
            return ((d[:, :3].max(axis=1) <= self.config.position_tolerance)
                    & (d[:, 3:].max(axis=1) <= self.config.angle_tolerance))

    def _within_tolerance(self, pose: np.ndarray, command: np.ndarray) -> bool:
        return bool(self._within(np.asarray(pose, float)[None], np.asarray(command, float)[None])[0])

    def resends(self, now: float) -> dict[int, np.ndarray]:
        """Commands to send again: a command can be lost (a subscriber not yet matched, a
        dropped sample), so a master that after `resend_period` neither reached its command
        nor reports it as its target gets it again. Unavailable masters are left alone, and so
        is every master the current fit holds: its command is from before it went away (e.g.
        one published while its host was cut off) and must not reach it when it is back."""
        t = self.table
        with np.errstate(invalid="ignore"):
            due = ~np.isnan(t.command_time) & (now - t.command_time >= self.config.resend_period)
        if not due.any():
            return {}
        states = np.array(self.states(now), dtype=object)
        # "reports it as its target" means this very command (to the float round trip of a
        # PoseStamped), not one within the reach tolerance: a master idle at an earlier target
        # 4 um from a command it never got is 5.3 um from that command once quantised to steps,
        # never reached and, judged with the tolerance, never sent the command again (a 30-minute
        # soak: one master stuck off its command until the settle timeout)
        with np.errstate(invalid="ignore"):
            accepted = self._differences(t.reported_target, t.command).max(axis=1) <= TARGET_MATCH
        due &= ~np.isin(states, UNAVAILABLE + (REACHED,)) & ~accepted
        due[list(self._fitted_unavailable)] = False
        out = {}
        for k in np.flatnonzero(due):
            t.command_time[k] = now
            out[int(k)] = t.command[k].copy()
        return out

    def master_state(self, master: int, now: float) -> str:
        return self.states(now)[master]

    def states(self, now: float) -> list[str]:
        """Every master's state (module text), at once."""
        t = self.table
        last = t.last_heard()
        code = t.status_code
        has_command = ~np.isnan(t.command[:, 0])
        within = has_command & ~np.isnan(t.pose[:, 0]) & self._within(t.pose, t.command)
        moving_status = code == _CODE[PoseStatus.MOVING]
        at_rest = np.isin(code, (_CODE[PoseStatus.IDLE], _CODE[PoseStatus.STOPPED], _CODE[""]))
        state = np.full(self.n_masters, MOVING, dtype=object)
        state[(within & ~moving_status) | (~has_command & at_rest)] = REACHED
        state[code == _CODE[PoseStatus.REJECTED]] = REJECTED
        # it cannot move (its driver is faulted, stopped, disabled or not homed)
        state[np.isin(code, (_CODE[PoseStatus.FAULT], _CODE[PoseStatus.UNAVAILABLE]))] = FAULTED
        # never heard from, or not for status_timeout (NaN compares false: the first term), or
        # back and waiting for the rest of its group
        state[np.isnan(last) | (now - last > self.config.status_timeout) | self.rejoining.held_out(now)] = LOST
        return state.tolist()

    def unavailable(self, now: float) -> frozenset[int]:
        return frozenset(k for k, s in enumerate(self.states(now)) if s in UNAVAILABLE)

    def _last_known_corrections(self) -> np.ndarray:
        """(M,6) where every master is believed to be: its reported pose, else home."""
        pose = self.table.pose
        return np.where(np.isnan(pose), 0.0, pose - self.home)

    # ------------------------------------------------------------------ commands
    def update(self, now: float) -> dict[int, np.ndarray]:
        """Re-fit for the current inputs and availability; returns {master: pose (6,)} to send
        (empty while held or parked). Unavailable masters get no command; the fit holds them
        where they were last seen."""
        if self.mode != ACTIVE:
            return {}
        unavailable = self.unavailable(now) if self.config.refit_on_fault else frozenset()
        known = self._last_known_corrections()
        held = {k: known[k] for k in unavailable}
        self.solution = self.model.fit(self.deformation(), fixed=held)
        self._fitted_unavailable = unavailable
        self._fitted_held = {k: self.home + v for k, v in held.items()}
        out = {}
        for k in range(self.n_masters):
            if k in unavailable:
                continue
            pose = self.solution.master_poses[k].copy()
            self.table.command[k] = pose
            self.table.command_time[k] = now
            out[k] = pose
        return out

    def needs_refit(self, now: float) -> bool:
        """True when the set of unavailable masters changed since the last fit, or one of them
        was seen to move since (e.g. still decelerating when its fault was reported)."""
        if not (self.mode == ACTIVE and self.config.refit_on_fault and self.solution is not None):
            return False
        if self.unavailable(now) != self._fitted_unavailable:
            return True
        known = self._last_known_corrections()
        return any(not self._within_tolerance(self.home + known[k], pose) for k, pose in self._fitted_held.items())

    def hold(self) -> None:
        """Freeze the commands: inputs are still taken, nothing is sent until resume()."""
        if self.mode == ACTIVE:
            self.mode = HELD

    def park(self, now: float | None = None) -> dict[int, np.ndarray]:
        """Every master home (the nominal paraboloid without corrections); stays parked."""
        self.mode = PARKED
        self.table.command[:] = self.home
        self.table.command_time[:] = np.nan if now is None else now
        return {k: self.home.copy() for k in range(self.n_masters)}

    def resume(self, now: float) -> dict[int, np.ndarray]:
        self.mode = ACTIVE
        return self.update(now)

    # ------------------------------------------------------------------ state
    def state(self, now: float) -> SurfaceState:
        model = self.model
        states = self.states(now)
        bad = [k for k, s in enumerate(states) if s in UNAVAILABLE]
        d = self.deformation()
        actual = model.panel_errors(d, self._last_known_corrections())
        flagged = model.affected_panels(bad)
        rms = model.rms(actual)
        commanded = self.solution.rms if self.solution is not None else model.rms(d)
        slaves = model.layout.slaves_of_masters(bad)
        reasons = [t.reason if s in UNAVAILABLE else "" for t, s in zip(self.tracks, states)]
        last = self.table.last_heard()
        waiting = self.rejoining.held_out(now)
        for k, s in enumerate(states):
            if s != LOST:
                continue
            if np.isnan(last[k]):
                reasons[k] = reasons[k] or "not heard from yet"
            elif now - last[k] > self.config.status_timeout:
                reasons[k] = reasons[k] or f"no pose or status for more than {self.config.status_timeout:g} s"
            elif waiting[k]:  # heard now: its driver's reason is not why it is out
                reasons[k] = f"back; joins once no other master has come back for {self.config.rejoin_period:g} s"
        return SurfaceState(
            time=now, mode=self.mode, master_states=states, reasons=reasons,
            panel_errors=to_rigid(actual), panel_rms=model.panel_rms(actual), flagged=flagged,
            rms=rms, rms_healthy=model.rms(actual, ~flagged), efficiency=model.efficiency(rms),
            commanded_rms=commanded, commanded_efficiency=model.efficiency(commanded),
            unavailable_masters=bad, affected_slaves=[int(s) for s in slaves],
            counts={"affected_slave_panels": [int(p) for p in model.layout.slave_panels[slaves]]},
        )
