"""The project's own stepper protocol behind the driver node: `BusDriverCore` + one python-can bus.

`StepperBackend` opens the bus of `DriverConfig.transport` (the bulk reader of driver.transport:
one read takes every frame the adapter has, decoded in one batch), runs the reader thread, and
holds one lock around every call into the core. Frames the core returns go out in one write.
When the link dies the reader keeps trying to reopen it every `reconnect_period`, but only a
device the channel guard trusts (driver.channel_guard); after a reconnection nothing moves until
each hexapod is recovered.
"""
from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np

from hexapod_ros.driver.backend import (
    ERROR,
    OK,
    WARN,
    BackendListener,
    CommandTimes,
    DiagnosticEntry,
    DriverBackend,
    DriverError,
    HexapodState,
    Outcome,
)
from hexapod_ros.driver.channel_guard import ChannelGuard, UntrustedChannel
from hexapod_ros.driver.config import DriverConfig
from hexapod_ros.driver.core import BusDriverCore, BusStats, CoreOutcome
from hexapod_ros.driver.transport import is_link_error, open_bus
from hexapod_ros.kinematics.steps import StepConverter
from hexapod_ros.protocol import AXIS_COUNT
from hexapod_ros.protocol.busload import batch_bus_time, bus_load
from hexapod_ros.protocol.frames import FrameArray

#: [s] shortest window the measured bus load is taken over
MIN_LOAD_WINDOW = 0.5


class StepperBackend(DriverBackend):
    """One bus of stepper controllers (see the module text)."""

    raw_unit = "steps"

    def __init__(self, config: DriverConfig, converter: StepConverter, strokes, listener: BackendListener) -> None:
        self.config = config
        self.listener = listener
        self.core = BusDriverCore(config, converter, strokes)
        self.guard = ChannelGuard(config.transport.channel)
        self._lock = threading.RLock()  # around every call into the core
        self._send_lock = threading.Lock()  # around the bus object and its writes
        # around a core call and the write of its frames: frames leave in the order the core made
        # them. Without it a reader thread that latched a fault (its e-stop made, not yet written)
        # could be overtaken by a recover on the executor's thread: the ClearFault first, then the
        # e-stop, and the controllers stopped behind the driver's back. Taken before the others.
        self._order = threading.Lock()
        self._bus = None
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self._alive = threading.Event()
        self._published: list[HexapodState | None] = [None] * self.core.n
        self._announced_key = None
        self._last_load: dict = {}
        self._last_published = np.full((self.core.n, AXIS_COUNT), np.iinfo(np.int64).min)  # counters last published
        self._published_at = np.full(self.core.n, -np.inf)
        self._last_stats: BusStats | None = None
        self._meter_start = time.monotonic()
        self._bits = 0
        self._frames = 0
        self._warned_untrusted = ""
        self._observed: float | None = None  # monotonic [s] when the reader last had read everything
        #: where the last command_many's time went: waiting for `_order` (the reader holds it while
        #: it handles a read and writes its replies), checking, the write, the announcement
        self.last_command_times: CommandTimes | None = None

    @property
    def hexapod_ids(self) -> list[int]:
        return [int(i) for i in self.core.ids]

    # -- lifecycle -----------------------------------------------------------------------------
    def _open(self):
        device = self.guard.check()
        return open_bus(replace(self.config.transport, channel=device))

    def open(self, timeout: float) -> None:
        transport = self.config.transport
        try:
            bus = self._open()
        except UntrustedChannel as exc:
            raise DriverError(str(exc)) from None
        except Exception as exc:  # python-can raises CanError, OSError or ValueError here
            raise DriverError(f"cannot open {transport.interface} bus {transport.channel!r}: {exc}") from None
        self._bus = bus
        with self._lock:
            self.core.opened(time.monotonic())
        self._stop.clear()
        self._alive.clear()
        self._reader = threading.Thread(target=self._read_loop, name=f"can-reader {transport.channel}", daemon=True)
        self._reader.start()
        if not self._alive.wait(timeout):
            with self._lock:
                missing = self.core.heartbeats_missing()
            self.close()
            shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
            raise DriverError(f"no heartbeat from {shown} on {transport.interface} {transport.channel!r} "
                              f"within {timeout:g} s (controllers off, wrong channel or hexapod ids?)")

    def close(self) -> None:
        self._stop.set()
        reader = self._reader
        if reader is not None and reader is not threading.current_thread():
            reader.join(timeout=5.0)
        self._reader = None
        with self._send_lock:
            bus, self._bus = self._bus, None
        if bus is not None:
            _close_quietly(bus)

    def activate(self, now: float) -> None:
        self._run(lambda core: CoreOutcome(True, "active", core.activate(now)))

    def deactivate(self, now: float) -> None:
        self._run(lambda core: CoreOutcome(True, "inactive", core.deactivate(now)))

    # -- requests ------------------------------------------------------------------------------
    def _run(self, action) -> Outcome:
        """`action(core)` under the lock; its frames go out; state changes are announced."""
        with self._order:
            with self._lock:
                outcome = action(self.core)
            self._send(outcome.frames)
        self._announce()
        return Outcome(outcome.ok, outcome.message)

    def command(self, index: int, lengths: np.ndarray, stamp_age: float | None, now: float) -> Outcome:
        return self.command_many([(index, lengths, stamp_age)], now)[0]

    def command_many(self, commands, now: float) -> list[Outcome]:
        """Every command checked under one lock, their frames in one write, one announcement.
        `last_command_times` says where the call's time went (a late control step's record)."""
        asked = time.monotonic()
        with self._order:
            ordered = time.monotonic()
            with self._lock:
                results = [self.core.command_lengths(index, lengths, age, now) for index, lengths, age in commands]
            checked = time.monotonic()
            self._send(FrameArray.concat([r.frames for r in results if len(r.frames)]))
            sent = time.monotonic()
        self._announce()
        self.last_command_times = CommandTimes(asked, ordered, checked, sent, time.monotonic())
        return [Outcome(r.ok, r.message) for r in results]

    def stop(self, index: int, now: float) -> Outcome:
        return self._run(lambda core: core.stop(index, now))

    def enable(self, index: int, on: bool, now: float) -> Outcome:
        return self._run(lambda core: core.enable(index, on, now))

    def home(self, index: int, now: float) -> Outcome:
        return self._run(lambda core: core.home(index, now))

    def recover(self, index: int, now: float) -> Outcome:
        return self._run(lambda core: core.recover(index, now))

    def reject(self, index: int, reason: str) -> Outcome:
        """A leg command the node could not even parse (counted and reported like the others)."""
        return self._run(lambda core: core.reject(index, reason))

    def counters(self) -> dict:
        with self._lock:
            return dict(vars(self.core.stats))

    def state(self, index: int) -> HexapodState:
        with self._lock:
            return self.core.hexapod_state(index)

    def measured(self, index: int):
        with self._lock:
            return self.core.measured(index)

    def observed(self) -> float | None:
        return self._observed

    def tick(self, now: float) -> None:
        if self._bus is None:
            return
        observed = self._observed
        self._run(lambda core: CoreOutcome(True, "", core.tick(now, observed)))

    # -- bus I/O -------------------------------------------------------------------------------
    def _announce(self) -> None:
        """Log the core's events; tell the listener of every hexapod whose state changed."""
        with self._lock:
            events = self.core.drain_events()
            key = self.core.state_key()
            states = None
            if key != self._announced_key:  # the per-hexapod states only when something changed
                self._announced_key = key
                states = [self.core.hexapod_state(i) for i in range(self.core.n)]
        for level, text in events:
            self.listener.on_log(level, text)
        for i, state in enumerate(states or ()):
            if state != self._published[i]:
                self._published[i] = state
                self.listener.on_state(i)

    def _count(self, frames: FrameArray) -> None:
        """Bus time of frames sent or received (worst-case stuffing), for the measured load, kept
        as equivalent bits at the nominal rate."""
        if not len(frames):
            return
        t = self.config.transport
        _, seconds = batch_bus_time(frames, t.bitrate, t.data_bitrate)
        self._bits += int(round(seconds * t.bitrate))
        self._frames += len(frames)

    def _send(self, frames: FrameArray) -> None:
        if not len(frames):
            return
        lost: Exception | None = None
        with self._send_lock:
            bus = self._bus
            if bus is None:
                sent, failed = 0, len(frames)
            else:
                try:
                    bus.send_batch(frames)
                    sent, failed = len(frames), 0
                except Exception as exc:
                    sent, failed = 0, len(frames)
                    if is_link_error(exc):
                        lost = exc
            with self._lock:
                self.core.stats.frames_sent += sent
                self.core.stats.send_errors += failed
                if sent:
                    self._count(frames)
        if lost is not None:
            self._lose_link(f"send failed: {lost}")

    def _lose_link(self, reason: str) -> None:
        with self._send_lock:
            bus, self._bus = self._bus, None
            with self._lock:
                self.core.link_lost(reason, time.monotonic())
        if bus is not None:
            _close_quietly(bus)
        self._announce()

    def _try_reconnect(self) -> None:
        try:
            bus = self._open()
        except UntrustedChannel as exc:
            if str(exc) != self._warned_untrusted:  # once per distinct reason, not every period
                self._warned_untrusted = str(exc)
                self.listener.on_log(ERROR, f"reconnect refused: {exc}")
            return
        except Exception:
            return
        self._warned_untrusted = ""
        with self._send_lock:
            self._bus = bus
            with self._lock:
                self.core.link_restored(time.monotonic())
        self._announce()

    def _read_loop(self) -> None:
        """Reader thread: one batch per read; full status sets go to the listener."""
        while not self._stop.is_set():
            bus = self._bus
            if bus is None:
                self._observed = time.monotonic()  # nothing to read: the link's loss is the core's matter
                if self._stop.wait(self.config.reconnect_period):
                    break
                self._try_reconnect()
                continue
            read_at = time.monotonic()
            try:
                frames = bus.recv_batch(0.05)
                bad = bus.take_bad_lines()
            except Exception as exc:
                if self._stop.is_set():
                    break
                if is_link_error(exc):
                    self._lose_link(f"receive failed: {exc}")
                continue
            # `observed`: everything on the bus up to this moment has been read and handled, what
            # the watchdog may judge silence against (core.tick); a read that did not drain what
            # was waiting (a reader behind a backlog) does not advance it. An empty read vouches
            # for the bus up to when it began, not up to when this thread ran again: a thread
            # descheduled (or kept from the interpreter lock) after its wait ended finds the
            # statuses that came meanwhile still unread, and taking "now" for observed made the
            # watchdog fault healthy controllers (the multi-host restore fault)
            if not len(frames) and not bad:
                if getattr(bus, "drained", True):
                    self._observed = read_at
                continue
            now = time.monotonic()
            decoded = self.core.codec.decode_frames(frames)  # pure: outside the locks
            with self._order:
                with self._lock:
                    if bad:
                        self.core.on_bad_lines(bad)
                    replies, ready = self.core.on_frames(decoded, now)
                    self._count(frames)
                    measured = [(int(i), *self.core.measured(int(i))) for i in self._due(ready, now)]
                    if not self._alive.is_set() and not self.core.heartbeats_missing():
                        self._alive.set()
                self._send(replies)
            self._announce()
            for index, lengths, steps in measured:
                self.listener.on_measured(index, lengths, steps, frames.timestamp)
            if getattr(bus, "drained", True):
                self._observed = read_at

    def _due(self, ready: np.ndarray, now: float) -> np.ndarray:
        """Of the hexapods with a new full set of statuses, those to publish: all of them, or
        with `rest_publish_period`, those whose counters changed and those due a refresh."""
        period = self.config.rest_publish_period
        if period <= 0 or not ready.size:
            return ready
        core = self.core
        changed = (core.actual[ready] != self._last_published[ready]).any(axis=1)
        due = ready[changed | (now - self._published_at[ready] >= period)]
        self._last_published[due] = core.actual[due]
        self._published_at[due] = now
        return due

    # -- diagnostics ---------------------------------------------------------------------------
    def diagnostics(self, index: int, now: float) -> list[DiagnosticEntry]:
        with self._lock:
            entries = [self.core.axis_diagnostics(index, a, now) for a in range(AXIS_COUNT)]
            entries.append(self.core.driver_diagnostics(index))
        return entries

    def bus_diagnostics(self, now: float) -> list[DiagnosticEntry]:
        with self._lock:
            entry = self.core.bus_diagnostics(self._last_stats)
            self._last_stats = BusStats(**vars(self.core.stats))
        return [entry]

    def bus_load(self, now: float) -> dict:
        """Measured utilisation since the last call (over at least MIN_LOAD_WINDOW: a report
        delayed behind a busy executor then followed at once by the next must not turn a burst
        of frames read late into a load over 100 %), and the planned worst case of this bus."""
        with self._lock:
            window = now - self._meter_start
            if window < MIN_LOAD_WINDOW and self._last_load:
                return dict(self._last_load)
            window = max(window, 1e-9)
            bits, frames = self._bits, self._frames
            self._meter_start, self._bits, self._frames = now, 0, 0
        bitrate = self.config.transport.bitrate
        self._last_load = {"bits_per_second": bits / window, "utilisation": bits / window / bitrate, "frames": frames,
                           "frames_per_second": frames / window, "window_s": window, "bitrate": bitrate,
                           "hexapod_ids": self.hexapod_ids}
        return dict(self._last_load)

    def planned_load(self, update_rate: float, heartbeat_rate: float) -> float:
        """Worst-case utilisation with every hexapod of the bus updated at `update_rate` [Hz]."""
        return bus_load(self.core.n, update_rate, heartbeat_rate, self.config.transport.bitrate).utilisation


def _close_quietly(bus) -> None:
    try:
        bus.shutdown()
    except Exception:  # a dead link cannot take the close command; the port closes anyway
        try:
            bus.serialPortOrig.close()
        except Exception:
            pass


__all__ = ["StepperBackend", "OK", "WARN", "ERROR"]
