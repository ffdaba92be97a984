"""CANopen CiA 402 drives behind the driver node: `Cia402Backend` (protocol: cia402, docs/cia402.md).

Built on the `canopen` library: a `canopen.Network` over the python-can bus of
`driver.transport.open_bus`, one `canopen.profiles.p402.BaseNode402` per axis (its object
dictionary from the EDS/DCF), canopen's SDO client for the configuration, its PDO maps (mapping
written over SDO in CiA 301 order at open()), its NMT master, heartbeat consumer callbacks,
EMCY consumer and SYNC producer, and canopen's CiA 402 state tables for the drive states. Nothing
here builds a CANopen frame by hand. canopen's own CiA 402 helpers that wait for the drive
(`BaseNode402.state = ...`, `homing()`) block for up to seconds; the backend drives the same
state machine without waiting instead, one controlword per SYNC cycle, so that a request never
blocks: it changes what the next cycle sends and returns an Outcome.

Threads: a reader (python-can batches into `Network.notify`, where canopen dispatches SDO
answers, TPDOs, heartbeats and EMCYs), a cycle thread at `cia402.control_rate` (controlwords and
targets in RPDO1, then SYNC; the master heartbeat; supervision; reconnection) and a service
thread for SDO work after open() (a drive that rebooted, or every drive after a reconnection, is
configured again there while the others keep running). One lock guards the state.

Modes (`cia402.mode`): CSP, the backend interpolates each leg command into per-SYNC set-points
within `speed_limit` and `cia402.acceleration` (the drives apply RPDO1 at the SYNC); PP, each
leg command is one set-point (controlword bit 4 handshake against statusword bit 12, change set
immediately), the drive makes the profile. Homing is CiA 402 homing (mode 6, `homing_method`).

READY means leg commands are accepted: after activate, enable or recover the drives take a
few SYNC cycles through the state machine (switch on disabled -> ready to switch on -> switched
on -> operation enabled); a target accepted meanwhile is started from where the axes stand once
every drive is operation enabled, and drives that do not get there within `enable_timeout`
fault the hexapod.

Faults (each latches FAULT on that hexapod only; its other drives are quick-stopped): a drive
in FAULT (its error code 0x603F and EMCY with their CiA 301/402 meaning), a heartbeat lost, no
TPDO within the watchdog, a boot-up message (the drive rebooted: configured again, position
lost unless `homed_at_boot`), a drive leaving OPERATIONAL, not reaching OPERATION ENABLED within
`enable_timeout`, homing error or timeout, a PP set-point not acknowledged. A lost bus faults
every hexapod; after the reconnection every drive is configured again and each hexapod recovers
on its own.
"""
from __future__ import annotations

import concurrent.futures
import math
import threading
import time
from dataclasses import dataclass, field, replace

import can
import canopen
import numpy as np
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from hexapod_msgs_py.names import ACTUATOR_NAMES, DriverState
from hexapod_ros.driver.backend import (
    ERROR,
    OK,
    STALE,
    WARN,
    BackendListener,
    DiagnosticEntry,
    DriverBackend,
    DriverError,
    HexapodState,
    Outcome,
)
from hexapod_ros.driver.channel_guard import ChannelGuard, UntrustedChannel
from hexapod_ros.driver.cia402_config import Cia402Config
from hexapod_ros.driver.transport import is_link_error, open_bus
from hexapod_ros.kinematics.steps import StepConverter, StepMapping
from hexapod_ros.protocol import cia402 as co
from hexapod_ros.protocol.busload import frame_bits
from hexapod_ros.protocol.frames import FrameArray

AXES = len(ACTUATOR_NAMES)
_QUICK_STOP = "QUICK STOP"  # the wanted state of a latched hexapod's drives (not a drive state)


class _Listener:
    """Stands in when no listener is given (tests of the backend alone)."""

    def on_measured(self, index, lengths, raw, stamp) -> None:
        pass

    def on_state(self, index) -> None:
        pass

    def on_log(self, level, text) -> None:
        pass


@dataclass
class _Stats:
    frames_sent: int = 0
    frames_received: int = 0
    bits_sent: int = 0
    bits_received: int = 0
    send_errors: int = 0
    malformed_frames: int = 0
    link_errors: int = 0
    reconnects: int = 0
    syncs_sent: int = 0
    rpdos_sent: int = 0
    tpdos_received: int = 0
    emcy_received: int = 0
    boot_ups: int = 0
    sdo_errors: int = 0
    commands_accepted: int = 0
    commands_rejected: int = 0
    late_cycles: int = 0  # SYNC cycles that started more than one period late
    max_cycle_gap: float = 0.0  # [s] longest time between two SYNC cycles


@dataclass
class _Axis:
    """What the backend knows of one drive."""

    hexapod: int  # index of its hexapod
    axis: int  # 0..5
    node: BaseNode402
    name: str = ""
    identity: str = ""
    configured: bool = False
    needs_config: str = ""  # why it must be configured again ('' = it need not)
    configuring: bool = False
    pdo_ready: bool = False  # canopen's 402 PDO pointers and our callbacks are set up
    nmt: int = -1
    heartbeat_time: float | None = None
    boots: int = 0
    tpdo_time: float | None = None
    syncs_since_tpdo: int = 0  # SYNCs sent since its last TPDO1 (the watchdog counts our SYNCs, not our delays)
    fresh: bool = False
    statusword: int = 0
    position: int = 0
    error_code: int = 0
    mode_display: int = co.MODE_NONE
    homed: bool = True
    # what we send
    controlword: int = 0
    mode: int = co.MODE_NONE
    target: int = 0
    last_sent: tuple | None = None
    # CSP set-point generator [increments, increments/s]
    goal: int = 0
    setpoint: float = 0.0
    velocity: float = 0.0
    at_rest_since: float | None = None
    still_count: int = 0  # TPDOs in a row with the same position while at rest
    still_position: int = 0
    # PP set-point handshake
    pp_request: int | None = None
    pp_target: int | None = None
    pp_phase: str = "idle"  # idle | wait_ack | wait_clear
    pp_sent: float = 0.0
    pp_retries: int = 0
    # homing
    homing_phase: str = ""  # '' | mode | start | running | done
    emcy_active: list = field(default_factory=list)  # [(code, register)] since the last error reset
    last_emcy: str = ""
    latched: str = ""

    @property
    def node_id(self) -> int:
        return self.node.id

    @property
    def label(self) -> str:
        return f"{self.name} (node {self.node.id})"

    @property
    def drive_state(self) -> str:
        return co.drive_state(self.statusword) if self.tpdo_time is not None else "UNKNOWN"


@dataclass
class _Hexapod:
    index: int
    hexapod_id: int
    axes: list[_Axis]
    enabled: bool = True
    stopped: bool = False
    faults: list[str] = field(default_factory=list)
    homing: bool = False
    homing_since: float = 0.0
    enable_since: float | None = None
    last_rejection: str = ""
    accepted: int = 0
    rejected: int = 0


class _Network(canopen.Network):
    """canopen's Network, sending through the backend: every frame counted, a link error noticed."""

    def __init__(self, backend: Cia402Backend) -> None:
        super().__init__(None)
        self._backend = backend
        self._batch: list[can.Message] | None = None  # the cycle's frames, written at once by flush()

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        bus = self.bus
        if bus is None:
            raise can.CanOperationError("bus link down")
        message = can.Message(is_extended_id=can_id > 0x7FF, arbitration_id=can_id, data=bytes(data),
                              is_remote_frame=remote)
        batch = self._batch
        if batch is not None and threading.current_thread() is self._batch_thread:
            batch.append(message)
            return
        try:
            with self.send_lock:
                bus.send(message)
        except Exception as exc:
            self._backend._send_failed(exc)
            raise
        self._backend._count_sent(len(message.data))

    def collect(self) -> None:
        """From now on this thread's frames wait for `flush()` (one write for a SYNC cycle)."""
        self._batch_thread = threading.current_thread()
        self._batch = []

    def flush(self) -> None:
        """Write the collected frames in order, in one write where the bus can."""
        batch, self._batch = self._batch, None
        bus = self.bus
        if not batch or bus is None:
            return
        try:
            with self.send_lock:
                if hasattr(bus, "send_batch"):
                    bus.send_batch(FrameArray.from_messages(batch))
                else:
                    for message in batch:
                        bus.send(message)
        except Exception as exc:
            self._backend._send_failed(exc)
            return
        for message in batch:
            self._backend._count_sent(len(message.data))


def _interpolation_period(period: float) -> tuple[int, int]:
    """0x60C2 (value, index) with value * 10^index = period [s], value <= 255."""
    for index in (-3, -4, -5, -6, -2, -1):
        value = period / 10.0 ** index
        if value <= 255 and abs(value - round(value)) < 1e-6 and round(value) >= 1:
            return int(round(value)), index
    return max(1, min(255, int(round(period * 1e3)))), -3


class Cia402Backend(DriverBackend):
    """One bus of CiA 402 drives, six per hexapod (see the module text).

    `config` is the DriverConfig of the bus (transport, the hexapods and their axes, speed
    limit, timeouts); `converter` gives the home lengths (and the mechanism's step, against
    which the drives' resolution is reported); `strokes` (6,) [m]; `cia402` the CiA 402 section
    (default: `config.cia402`).
    """

    raw_unit = "increments"

    def __init__(self, config, converter: StepConverter, strokes, listener: BackendListener | None = None,
                 cia402: Cia402Config | None = None) -> None:
        cfg = cia402 if cia402 is not None else getattr(config, "cia402", None)
        if cfg is None:
            raise DriverError("protocol cia402 needs a cia402 section in the driver configuration")
        self.config = config
        self.cfg = cfg
        self.listener = listener or _Listener()
        entries = config.entries() if hasattr(config, "entries") else ()
        if not entries:
            raise DriverError("the driver configuration lists no hexapod")
        self.increment = cfg.increment  # [m]
        self.per_m = 1.0 / self.increment  # [inc/m]
        self.step = float(converter.step)
        self.period = 1.0 / cfg.control_rate
        if config.heartbeat_timeout <= cfg.heartbeat_period:
            raise DriverError(f"heartbeat_timeout ({config.heartbeat_timeout} s) must exceed cia402.heartbeat_period "
                              f"({cfg.heartbeat_period} s)")
        if config.watchdog_timeout < 2.0 * self.period:
            raise DriverError(f"watchdog_timeout ({config.watchdog_timeout} s) must cover two SYNC periods "
                              f"(cia402.control_rate {cfg.control_rate} Hz)")
        self.mapping = StepMapping(StepConverter(np.asarray(converter.home_lengths, dtype=float), self.increment),
                                   strokes, [e.axes.sign for e in entries], [e.axes.zero_offset for e in entries],
                                   [e.axes.backlash for e in entries])
        self.eds = cfg.eds_path()
        if not self.eds.is_file():
            raise DriverError(f"cia402.eds: {self.eds} not found")
        self.network = _Network(self)
        self.hexapods: list[_Hexapod] = []
        seen: dict[int, str] = {}
        for index, entry in enumerate(entries):
            try:
                node_ids = cfg.node_ids(entry.id)
            except ValueError as exc:
                raise DriverError(str(exc)) from None
            axes = []
            for a, node_id in enumerate(node_ids):
                label = f"{ACTUATOR_NAMES[a]} of hexapod {entry.id}"
                if node_id in seen or node_id == cfg.master_node_id:
                    other = seen.get(node_id, "the driver's own heartbeat (cia402.master_node_id)")
                    raise DriverError(f"node id {node_id} of {label} is also {other}")
                seen[node_id] = label
                try:
                    node = BaseNode402(node_id, canopen.import_od(str(self.eds), node_id))
                except Exception as exc:  # a broken EDS: configparser or canopen errors
                    raise DriverError(f"cia402.eds {self.eds}: cannot be read: {exc}") from None
                node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout
                self.network.add_node(node)
                axes.append(_Axis(index, a, node, name=ACTUATOR_NAMES[a], homed=cfg.homed_at_boot))
            self.hexapods.append(_Hexapod(index, int(entry.id), axes))
        self.axes = [a for h in self.hexapods for a in h.axes]
        for axis in self.axes:
            axis.node.nmt.add_heartbeat_callback(lambda state, axis=axis: self._on_heartbeat(axis, state))
            axis.node.emcy.add_callback(lambda entry, axis=axis: self._on_emcy(axis, entry))
        self.guard = ChannelGuard(config.transport.channel)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._bus = None
        self.link_up = False
        self.active = False
        self.stats = _Stats()
        self._last_stats = _Stats()
        self._meter = (time.monotonic(), 0, 0)  # (since, bits, frames) for bus_load()
        self._events: list[tuple[int, str]] = []
        self._dirty: set[int] = set()
        self._measured: list[tuple[int, np.ndarray, list[int], float]] = []
        self._published: dict[int, HexapodState] = {}
        self._service = threading.Event()
        self._reconnect_at = 0.0
        self._master_beat_at = 0.0
        self._opened = False  # open() completed: supervision runs
        # monotonic [s] up to which the reader had everything on the bus in hand (the start of its
        # last read that drained the adapter): silence is judged up to then (StepperBackend's rule)
        self._observed: float | None = None
        self._late_noted = -1e9
        self.resolution_note = self._resolution_note()

    # -- helpers -------------------------------------------------------------------------------
    @property
    def hexapod_ids(self) -> list[int]:
        return [h.hexapod_id for h in self.hexapods]

    def _resolution_note(self) -> str:
        um = self.increment * 1e6
        if self.increment <= self.step * (1 + 1e-9):
            return f"position unit {um:.4g} um ({self.cfg.increments_per_mm:g} increments/mm): the {self.step * 1e6:g} um step is kept"
        return (f"position unit {um:.4g} um ({self.cfg.increments_per_mm:g} increments/mm) is coarser than the "
                f"{self.step * 1e6:g} um step: achievable resolution {um:.4g} um")

    def _note(self, level: int, text: str) -> None:
        self._events.append((level, text))

    def _flush(self) -> None:
        """Tell the listener what changed (outside the lock)."""
        with self._lock:
            events, self._events = self._events, []
            measured, self._measured = self._measured, []
            dirty, self._dirty = self._dirty, set()
            states = {i: self._hexapod_state(self.hexapods[i]) for i in dirty}
        for level, text in events:
            self.listener.on_log(level, text)
        for index, state in states.items():
            if self._published.get(index) != state:
                self._published[index] = state
                self.listener.on_state(index)
        for index, lengths, raw, stamp in measured:
            self.listener.on_measured(index, lengths, raw, stamp)

    def _count_sent(self, data_bytes: int) -> None:
        self.stats.frames_sent += 1
        self.stats.bits_sent += frame_bits(data_bytes)

    def _send_failed(self, exc: Exception) -> None:
        self.stats.send_errors += 1
        if is_link_error(exc):
            self._lose_link(f"send failed: {exc}")

    def _transmit(self, action, what: str) -> bool:
        """Run one canopen send (`action()`); False if it could not be sent (counted, link checked)."""
        try:
            action()
            return True
        except Exception as exc:  # python-can or a link that is down; _Network counted it
            self._note(WARN, f"{what} not sent: {exc}")
            return False

    # -- lifecycle -----------------------------------------------------------------------------
    def _open_bus(self):
        device = self.guard.check()
        return open_bus(replace(self.config.transport, channel=device))

    def open(self, timeout: float) -> None:
        transport = self.config.transport
        deadline = time.monotonic() + timeout
        try:
            bus = self._open_bus()
        except UntrustedChannel as exc:
            raise DriverError(str(exc)) from None
        except Exception as exc:  # python-can raises CanError, OSError or ValueError here
            raise DriverError(f"cannot open {transport.interface} bus {transport.channel!r}: {exc}") from None
        self._bus = bus
        self.network.bus = bus
        self.link_up = True
        self._observed = None
        self._stop.clear()
        self._start_thread(self._read_loop, f"cia402-reader {transport.channel}")
        try:
            self._probe(deadline)
            self._configure_all(deadline)
            self._start_thread(self._cycle_loop, f"cia402-cycle {transport.channel}")
            self._start_thread(self._service_loop, f"cia402-service {transport.channel}")
            self._wait_alive(deadline)
        except DriverError:
            self.close()
            raise
        with self._lock:
            self._opened = True
            kept = self.increment <= self.step * (1 + 1e-9)
            self._note(OK if kept else WARN, f"CiA 402: {len(self.axes)} drives on {transport.interface} "
                                             f"{transport.channel!r}, {self.cfg.mode} at {self.cfg.control_rate:g} Hz; "
                                             f"{self.resolution_note}")
            self._dirty.update(range(len(self.hexapods)))
        self._flush()

    def _start_thread(self, target, name: str) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        self._threads.append(thread)
        thread.start()

    def _probe(self, deadline: float) -> None:
        """Every node answers an SDO read of its device type before the deadline, and is CiA 402."""
        def ask(axis: _Axis):
            while True:
                try:
                    return axis.node.sdo.upload(co.DEVICE_TYPE, 0)
                except (SdoCommunicationError, SdoAbortedError, can.CanError, RuntimeError) as exc:
                    if time.monotonic() >= deadline:
                        return exc
                    time.sleep(0.05)

        with concurrent.futures.ThreadPoolExecutor(max_workers=min(16, len(self.axes))) as pool:
            answers = list(pool.map(ask, self.axes))
        missing = [a for a, r in zip(self.axes, answers) if not isinstance(r, (bytes, bytearray))]
        if missing:
            shown = ", ".join(f"node {a.node_id} ({a.name} of hexapod {self.hexapods[a.hexapod].hexapod_id})"
                              for a in missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
            transport = self.config.transport
            raise DriverError(f"no SDO answer from {shown} on {transport.interface} {transport.channel!r} "
                              f"(drives off, wrong channel, bit rate or node ids?)")
        for axis, raw in zip(self.axes, answers):
            value = int.from_bytes(bytes(raw)[:4].ljust(4, b"\0"), "little")
            if value & 0xFFFF != co.PROFILE_402:
                raise DriverError(f"node {axis.node_id} ({axis.name}): device type 0x{value:08X} is not a CiA 402 "
                                  f"drive (profile {value & 0xFFFF})")

    def _configure_all(self, deadline: float) -> None:
        with concurrent.futures.ThreadPoolExecutor(max_workers=min(8, len(self.axes))) as pool:
            errors = [e for e in pool.map(self._configure, self.axes) if e]
        if errors:
            raise DriverError(errors[0] + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""))

    def _configure(self, axis: _Axis) -> str:
        """Configure one drive over SDO and start it; '' or the reason it failed (one line)."""
        cfg, node, per_m = self.cfg, axis.node, self.per_m
        current = "NMT pre-operational"
        with self._lock:
            axis.configuring = True
        try:
            node.nmt.send_command(co.NMT_ENTER_PRE_OPERATIONAL)
            current = "identity 0x1018"
            if co.IDENTITY in node.object_dictionary:
                ident = [node.sdo[co.IDENTITY][k].raw for k in (1, 2, 3, 4)]
                axis.identity = (f"vendor 0x{ident[0]:08X} product 0x{ident[1]:08X} revision 0x{ident[2]:08X} "
                                 f"serial 0x{ident[3]:08X}")
            current = "heartbeat 0x1017"
            node.sdo[co.PRODUCER_HEARTBEAT].raw = max(1, int(round(cfg.heartbeat_period * 1000)))
            if cfg.master_node_id and co.CONSUMER_HEARTBEAT in node.object_dictionary:
                current = "consumer heartbeat 0x1016"
                ms = int(round(cfg.drive_heartbeat_timeout * 1000))
                node.sdo[co.CONSUMER_HEARTBEAT][1].raw = (cfg.master_node_id << 16 | ms) if ms else 0
            current = "PDO mapping"
            self._configure_pdos(node)
            period_value, period_index = _interpolation_period(self.period)
            operating = co.MODE_CSP if cfg.mode == "csp" else co.MODE_PP
            writes = [
                ((co.MODES_OF_OPERATION, None), operating),
                ((co.PROFILE_VELOCITY, None), max(1, int(round(self.config.speed_limit * per_m)))),
                ((co.PROFILE_ACCELERATION, None), max(1, int(round(cfg.acceleration * per_m)))),
                ((co.PROFILE_DECELERATION, None), max(1, int(round(cfg.acceleration * per_m)))),
                ((co.QUICK_STOP_DECELERATION, None), max(1, int(round(cfg.quick_stop_deceleration * per_m)))),
                ((co.FOLLOWING_ERROR_WINDOW, None), max(1, int(round(cfg.following_error_window * per_m)))),
                ((co.FOLLOWING_ERROR_TIMEOUT, None), max(1, int(round(cfg.following_error_timeout * 1000)))),
                ((co.POSITION_WINDOW, None), int(round(cfg.position_window * per_m))),
                ((co.HOMING_METHOD, None), cfg.homing_method),
                ((co.HOMING_SPEEDS, 1), max(1, int(round(cfg.homing_speed * per_m)))),
                ((co.HOMING_SPEEDS, 2), max(1, int(round(cfg.homing_zero_speed * per_m)))),
                ((co.HOMING_ACCELERATION, None), max(1, int(round(cfg.homing_acceleration * per_m)))),
                ((co.HOME_OFFSET, None), int(round(cfg.home_offset * per_m))),
                ((co.INTERPOLATION_PERIOD, 1), period_value),
                ((co.INTERPOLATION_PERIOD, 2), period_index),
            ]
            optional = {co.HOMING_ACCELERATION, co.INTERPOLATION_PERIOD, co.FOLLOWING_ERROR_TIMEOUT, co.POSITION_WINDOW}
            for (index, sub), value in writes:
                if index not in node.object_dictionary and index in optional:
                    continue
                current = f"0x{index:04X}" + (f":{sub}" if sub is not None else "")
                entry = node.sdo[index] if sub is None else node.sdo[index][sub]
                entry.raw = value
            current = "statusword, position, error code"
            statusword = node.sdo[co.STATUSWORD].raw
            position = node.sdo[co.POSITION_ACTUAL].raw
            error_code = node.sdo[co.ERROR_CODE].raw if co.ERROR_CODE in node.object_dictionary else 0
            mode_display = node.sdo[co.MODES_DISPLAY].raw
            with self._lock:
                if not axis.pdo_ready:
                    node.setup_pdos(upload=False)  # canopen's 402 pointers into our maps
                    node.tpdo[1].add_callback(lambda m, axis=axis: self._on_tpdo1(axis, m))
                    node.tpdo[2].add_callback(lambda m, axis=axis: self._on_tpdo2(axis, m))
                    axis.pdo_ready = True
                axis.statusword, axis.position, axis.error_code = statusword, position, error_code
                axis.mode_display = mode_display
                axis.mode = operating
                axis.goal = axis.target = position
                axis.setpoint, axis.velocity = float(position), 0.0
                axis.controlword = 0
                axis.last_sent = None
                axis.pp_request = axis.pp_target = None
                axis.pp_phase = "idle"
            current = "NMT start"
            node.nmt.send_command(co.NMT_START)
        except (SdoAbortedError, SdoCommunicationError, can.CanError, RuntimeError, KeyError, ValueError) as exc:
            with self._lock:
                axis.configuring = False
                self.stats.sdo_errors += 1
            return f"node {axis.node_id} ({axis.name} of hexapod {self.hexapods[axis.hexapod].hexapod_id}): {current}: {exc}"
        with self._lock:
            axis.configuring = False
            axis.configured = True
            axis.needs_config = ""
            axis.nmt = -1  # its heartbeats say when the start took (one in flight may still say pre-operational)
        return ""

    def _configure_pdos(self, node: BaseNode402) -> None:
        """RPDO1, TPDO1, TPDO2 as protocol.cia402.PDO_LAYOUT; every other PDO invalidated."""
        sync_rpdo = self.cfg.mode == "csp"
        layout = {("r", 1): (co.RPDO1_MAP, co.TRANSMISSION_SYNC if sync_rpdo else co.TRANSMISSION_EVENT),
                  ("t", 1): (co.TPDO1_MAP, co.TRANSMISSION_SYNC),
                  ("t", 2): (co.TPDO2_MAP, co.TRANSMISSION_EVENT)}
        for kind, maps in (("r", node.rpdo), ("t", node.tpdo)):
            for number, pdo_map in maps.map.items():
                pdo_map.clear()
                pdo_map.cob_id = pdo_map.predefined_cob_id
                pdo_map.rtr_allowed = True
                pdo_map.inhibit_time = pdo_map.event_timer = pdo_map.sync_start_value = None
                if (kind, number) in layout:
                    entries, transmission = layout[(kind, number)]
                    for index, sub, bits in entries:
                        pdo_map.add_variable(index, sub, bits)
                    pdo_map.trans_type = transmission
                    pdo_map.enabled = True
                else:
                    pdo_map.trans_type = co.TRANSMISSION_EVENT
                    pdo_map.enabled = False
                pdo_map.save()

    def _wait_alive(self, deadline: float) -> None:
        while True:
            with self._lock:
                missing = [a for a in self.axes if a.tpdo_time is None or a.heartbeat_time is None]
            if not missing:
                return
            if time.monotonic() >= deadline:
                shown = ", ".join(f"node {a.node_id} ({'no TPDO' if a.tpdo_time is None else 'no heartbeat'})"
                                  for a in missing[:6])
                raise DriverError(f"configured, but {shown} (PDO or heartbeat not running)")
            time.sleep(0.01)

    def close(self) -> None:
        self._opened = False
        self._stop.set()
        self._service.set()
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=5.0)
        self._threads = []
        bus, self._bus = self._bus, None
        self.network.bus = None
        self.link_up = False
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:  # a dead link cannot take the close command; the port closes anyway
                try:
                    bus.serialPortOrig.close()
                except Exception:
                    pass

    def activate(self, now: float) -> None:
        with self._lock:
            self.active = True
            for h in self.hexapods:
                self._hold(h, now)
                self._dirty.add(h.index)
        self._flush()

    def deactivate(self, now: float) -> None:
        with self._lock:
            self.active = False
            for h in self.hexapods:
                h.homing = False
                for a in h.axes:
                    a.homing_phase = ""
                self._dirty.add(h.index)
        self._flush()

    # -- state ---------------------------------------------------------------------------------
    def _hold(self, h: _Hexapod, now: float) -> None:
        """Every axis of `h` stays where it stands; the drives are (re)enabled from `now`."""
        for a in h.axes:
            a.goal = a.target = a.position
            a.setpoint, a.velocity = float(a.position), 0.0
            a.pp_request = a.pp_target = None
            a.pp_phase = "idle"
            a.pp_retries = 0
            a.at_rest_since = None
        h.enable_since = now
        if all(a.tpdo_time is not None for a in h.axes):
            self.mapping.hold(h.index, [a.position for a in h.axes])

    def _latched(self, h: _Hexapod) -> bool:
        return bool(h.faults) or h.stopped

    def _wanted(self, h: _Hexapod) -> str:
        if not self.active or not h.enabled:
            return co.READY_TO_SWITCH_ON
        if self._latched(h):
            return _QUICK_STOP
        return co.OPERATION_ENABLED

    def _state_name(self, h: _Hexapod) -> str:
        if not self.active:
            return DriverState.INACTIVE
        if h.faults or not self.link_up:
            return DriverState.FAULT
        if h.stopped:
            return DriverState.STOPPED
        if not h.enabled:
            return DriverState.DISABLED
        if h.homing:
            return DriverState.HOMING
        if not all(a.homed for a in h.axes):
            return DriverState.NOT_HOMED
        return DriverState.READY

    def _hexapod_state(self, h: _Hexapod) -> HexapodState:
        faults = list(h.faults)
        if not self.link_up and not any(f.startswith("bus link lost") for f in faults):
            faults.append("bus link down")
        return HexapodState(self._state_name(h), all(a.homed for a in h.axes), h.enabled, self.link_up,
                            tuple(faults), h.last_rejection)

    def counters(self) -> dict:
        return dict(vars(self.stats))

    def state(self, index: int) -> HexapodState:
        with self._lock:
            return self._hexapod_state(self.hexapods[index])

    def measured(self, index: int):
        with self._lock:
            h = self.hexapods[index]
            if any(a.tpdo_time is None for a in h.axes):
                return None
            raw = [a.position for a in h.axes]
            return self.mapping.lengths_of(index, raw), raw

    def _latch(self, h: _Hexapod, reason: str, axis: _Axis | None = None) -> None:
        """FAULT on hexapod `h` (its other drives are quick-stopped by the next cycle)."""
        if axis is not None and not axis.latched:
            axis.latched = reason
        if reason in h.faults:
            return
        h.faults.append(reason)
        h.homing = False
        for a in h.axes:
            a.homing_phase = ""
            a.pp_request = None
        self._note(ERROR, f"hexapod {h.hexapod_id}: fault: {reason}")
        self._dirty.add(h.index)

    # -- requests ------------------------------------------------------------------------------
    def _refusal(self, h: _Hexapod) -> str:
        if not self.active:
            return "driver not active (lifecycle): command refused, not queued"
        if not self.link_up:
            return "bus link down"
        if h.faults:
            return f"fault latched ({'; '.join(h.faults)}): call ~/recover"
        if h.stopped:
            return "stopped by ~/stop: call ~/recover"
        if not h.enabled:
            return "disabled: call ~/enable true"
        if h.homing:
            return "homing in progress"
        return ""

    def _reject(self, h: _Hexapod, reason: str) -> Outcome:
        h.last_rejection = reason
        h.rejected += 1
        self.stats.commands_rejected += 1
        self._note(WARN, f"hexapod {h.hexapod_id}: leg command refused: {reason}")
        self._dirty.add(h.index)
        return Outcome(False, reason)

    def command(self, index: int, lengths: np.ndarray, stamp_age: float | None, now: float) -> Outcome:
        with self._lock:
            outcome = self._command(self.hexapods[index], np.asarray(lengths, dtype=float).reshape(-1), stamp_age, now)
        self._flush()
        return outcome

    def _command(self, h: _Hexapod, lengths: np.ndarray, stamp_age: float | None, now: float) -> Outcome:
        refusal = self._refusal(h)
        if refusal:
            return self._reject(h, refusal)
        if lengths.shape != (AXES,):
            return self._reject(h, f"expected 6 lengths, got {lengths.size}")
        missing = [a.name for a in h.axes if a.tpdo_time is None]
        if missing:
            return self._reject(h, f"no status yet from {missing}")
        unhomed = [a.name for a in h.axes if not a.homed]
        if unhomed:
            return self._reject(h, f"axes {unhomed} not homed: call ~/home")
        problems = self.mapping.problems(lengths)
        if problems:
            return self._reject(h, "; ".join(problems))
        cfg = self.config
        if stamp_age is None:
            if not cfg.accept_unstamped:
                return self._reject(h, "zero stamp (set header.stamp, or accept_unstamped: true)")
        elif stamp_age > cfg.stamp_tolerance:
            return self._reject(h, f"stale stamp: {stamp_age:.3f} s old (tolerance {cfg.stamp_tolerance} s)")
        elif stamp_age < -cfg.stamp_tolerance:
            return self._reject(h, f"stamp {-stamp_age:.3f} s in the future (tolerance {cfg.stamp_tolerance} s)")
        # where each axis stands or is going: its last target (every hold after an enable, a
        # recovery, an activation or homing sets it to the measured position), as for the steppers
        standing = self.mapping.lengths_of(h.index, [a.goal for a in h.axes])
        jump = np.abs(lengths - standing)
        if jump.max() > cfg.max_target_jump:
            k = int(np.argmax(jump))
            return self._reject(h, f"{ACTUATOR_NAMES[k]} target {1e3 * (lengths[k] - standing[k]):+.3f} mm from where "
                                   f"it stands (max_target_jump {1e3 * cfg.max_target_jump:g} mm): a move must start "
                                   f"from where the actuators are")
        targets = self.mapping.to_steps(h.index, lengths)
        if np.abs(targets).max() > 2**31 - 1:
            return self._reject(h, "target beyond the drives' int32 position range")
        for a, target in zip(h.axes, targets):
            a.goal = int(target)
            a.at_rest_since = None
            if self.cfg.mode == "pp":
                a.pp_request = int(target)
                self._pp_step(a, now)
        h.accepted += 1
        self.stats.commands_accepted += 1
        return Outcome(True, "accepted")

    def reject(self, index: int, reason: str) -> Outcome:
        """A leg command refused before it reached the backend (malformed message): counted here."""
        with self._lock:
            outcome = self._reject(self.hexapods[index], reason)
        self._flush()
        return outcome

    def stop(self, index: int, now: float) -> Outcome:
        with self._lock:
            h = self.hexapods[index]
            if not self.link_up:
                return Outcome(False, "bus link down: nothing can be sent")
            h.stopped = True
            h.homing = False
            for a in h.axes:
                a.homing_phase = ""
                a.pp_request = None
            self._note(WARN, f"hexapod {h.hexapod_id}: stopped by ~/stop")
            self._dirty.add(index)
            sent = sum(self._send_rpdo(a, *self._axis_output(h, a, now), force=True) for a in h.axes)
        self._flush()
        return Outcome(True, f"quick stop sent to {sent} drive(s)" + (
            "" if self.cfg.mode == "pp" else " (applied at the next SYNC)"))

    def enable(self, index: int, on: bool, now: float) -> Outcome:
        with self._lock:
            h = self.hexapods[index]
            if not self.active:
                return Outcome(False, "driver not active (lifecycle)")
            if not self.link_up:
                return Outcome(False, "bus link down")
            if on and self._latched(h):
                return Outcome(False, f"{self._state_name(h)}: call ~/recover first")
            if h.homing:
                return Outcome(False, "homing in progress")
            h.enabled = on
            self._hold(h, now)
            self._dirty.add(index)
        self._flush()
        return Outcome(True, "enabled (the drives are switched to operation enabled)" if on else "disabled")

    def home(self, index: int, now: float) -> Outcome:
        with self._lock:
            h = self.hexapods[index]
            refusal = self._refusal(h)
            if refusal:
                return Outcome(False, refusal)
            h.homing = True
            h.homing_since = now
            for a in h.axes:
                a.homing_phase = "mode"
                a.pp_request = None
            self._note(OK, f"hexapod {h.hexapod_id}: homing, CiA 402 method {self.cfg.homing_method}"
                           f" ({co.HOMING_METHODS.get(self.cfg.homing_method, 'drive specific')})")
            self._dirty.add(index)
        self._flush()
        return Outcome(True, f"homing (method {self.cfg.homing_method})")

    def recover(self, index: int, now: float) -> Outcome:
        with self._lock:
            outcome = self._recover(self.hexapods[index], now)
        self._flush()
        return outcome

    def _recover(self, h: _Hexapod, now: float) -> Outcome:
        if not self.active:
            return Outcome(False, "driver not active (lifecycle)")
        if not self.link_up:
            return Outcome(False, "bus link down")
        pending = [f"{a.label}: {a.needs_config}" for a in h.axes if a.needs_config or a.configuring or not a.configured]
        if pending:
            return Outcome(False, f"being configured again, try again shortly: {'; '.join(pending)}")
        stale = [a.name for a in h.axes if a.tpdo_time is None or now - a.tpdo_time > self.config.watchdog_timeout]
        if stale:
            return Outcome(False, f"no current status from {stale}")
        silent = [a.name for a in h.axes
                  if a.heartbeat_time is None or now - a.heartbeat_time > self.config.heartbeat_timeout]
        if silent:
            return Outcome(False, f"no heartbeat from {silent}")
        cleared = "; ".join(h.faults) or ("stop" if h.stopped else "nothing")
        for a in h.axes:
            if a.nmt != co.NMT_OPERATIONAL:
                self._transmit(lambda a=a: a.node.nmt.send_command(co.NMT_START), f"NMT start to node {a.node_id}")
            a.latched = ""
            a.homing_phase = ""
        h.faults.clear()
        h.stopped = False
        h.homing = False
        self._hold(h, now)
        self._note(OK, f"hexapod {h.hexapod_id}: recovered from: {cleared}")
        self._dirty.add(h.index)
        return Outcome(True, f"recovered from: {cleared}")

    # -- what each drive is sent ---------------------------------------------------------------
    def _axis_output(self, h: _Hexapod, a: _Axis, now: float) -> tuple[int, int, int]:
        """(controlword, target position, mode of operation) for drive `a` now."""
        wanted = self._wanted(h)
        current = a.drive_state
        operating = co.MODE_CSP if self.cfg.mode == "csp" else co.MODE_PP
        mode = co.MODE_HOMING if h.homing and a.homing_phase in ("mode", "start", "running", "done") else operating
        if h.homing and all(x.homing_phase == "done" for x in h.axes):
            mode = operating
        if wanted == _QUICK_STOP:
            cw = co.CW_QUICK_STOP
        else:
            step = co.transition_controlword(current, wanted, a.controlword)
            if step is not None:
                cw = step
            elif current == co.OPERATION_ENABLED:
                cw = co.CW_ENABLE_OPERATION
                if mode == co.MODE_PP and a.mode_display == co.MODE_PP:
                    cw |= co.CW_CHANGE_IMMEDIATELY | (co.CW_NEW_SETPOINT if a.pp_phase == "wait_ack" else 0)
                elif mode == co.MODE_HOMING and a.homing_phase in ("start", "running"):
                    cw |= co.CW_NEW_SETPOINT
            else:
                cw = co.CW_SHUTDOWN if wanted == co.READY_TO_SWITCH_ON else co.CW_ENABLE_OPERATION
        running = (wanted == co.OPERATION_ENABLED and current == co.OPERATION_ENABLED and not h.homing
                   and a.mode_display == operating)
        if self.cfg.mode == "csp":
            if running:
                target = self._csp_setpoint(a)
            else:  # the drive holds where it stands; a goal accepted meanwhile waits for operation enabled
                a.setpoint, a.velocity = float(a.position), 0.0
                target = a.position
        else:
            target = a.pp_target if (running and a.pp_target is not None) else a.position
        return cw, int(target), mode

    def _csp_setpoint(self, a: _Axis) -> int:
        """One SYNC period of the set-point generator toward `a.goal` (trapezoid, speed_limit and
        cia402.acceleration) [increments]."""
        dt = self.period
        vmax = self.config.speed_limit * self.per_m
        amax = self.cfg.acceleration * self.per_m
        error = a.goal - a.setpoint
        if error == 0 and a.velocity == 0:
            return a.goal
        v_stop = math.copysign(math.sqrt(2.0 * amax * abs(error)), error)
        v_wanted = max(-vmax, min(vmax, v_stop))
        a.velocity += max(-amax * dt, min(amax * dt, v_wanted - a.velocity))
        move = a.velocity * dt
        if (abs(move) >= abs(error) and move * error >= 0) or (abs(error) < 0.5 and abs(a.velocity) <= amax * dt):
            a.setpoint, a.velocity = float(a.goal), 0.0
        else:
            a.setpoint += move
        return int(round(a.setpoint))

    def _send_rpdo(self, a: _Axis, cw: int, target: int, mode: int, force: bool = False) -> bool:
        """RPDO1 to drive `a` (CSP: every cycle; PP: when it changed or `force`)."""
        if not (a.configured and a.pdo_ready and self.link_up) or a.configuring:
            return False
        values = (cw, target, mode)
        if not force and self.cfg.mode == "pp" and values == a.last_sent and a.drive_state == self._steady(a):
            return False
        rpdo = a.node.rpdo[1]
        rpdo[co.CONTROLWORD].raw = cw
        rpdo[co.TARGET_POSITION].raw = target
        rpdo[co.MODES_OF_OPERATION].raw = mode
        if not self._transmit(rpdo.transmit, f"RPDO1 to node {a.node_id}"):
            return False
        a.controlword, a.target, a.mode, a.last_sent = cw, target, mode, values
        self.stats.rpdos_sent += 1
        return True

    def _steady(self, a: _Axis) -> str:
        """The drive state `a` should be in (PP resends the controlword until it is)."""
        wanted = self._wanted(self.hexapods[a.hexapod])
        if wanted == _QUICK_STOP:
            return a.drive_state if a.drive_state in (co.QUICK_STOP_ACTIVE, co.SWITCH_ON_DISABLED, co.FAULT) else wanted
        return wanted

    def _pp_step(self, a: _Axis, now: float) -> None:
        """The PP set-point handshake: bit 4 up with the target, wait for bit 12, bit 4 down, wait."""
        h = self.hexapods[a.hexapod]
        if a.drive_state != co.OPERATION_ENABLED or a.mode_display != co.MODE_PP or h.homing or self._latched(h):
            return
        acknowledged = bool(a.statusword & co.SW_BIT12)
        if a.pp_phase == "wait_ack" and acknowledged:
            a.pp_phase = "wait_clear"
            a.pp_sent = now
            self._send_rpdo(a, *self._axis_output(h, a, now), force=True)
        elif a.pp_phase == "wait_clear" and not acknowledged:
            a.pp_phase = "idle"
            a.pp_retries = 0
        if a.pp_phase == "idle" and a.pp_request is not None:
            a.pp_target, a.pp_request = a.pp_request, None
            a.pp_phase = "wait_ack"
            a.pp_sent = now
            self._send_rpdo(a, *self._axis_output(h, a, now), force=True)

    # -- callbacks from canopen (reader thread) ------------------------------------------------
    def _on_tpdo1(self, a: _Axis, pdo_map) -> None:
        now = time.monotonic()
        with self._lock:
            self.stats.tpdos_received += 1
            previous = a.drive_state
            values = a.node.tpdo_values  # decoded by canopen's BaseNode402 callback, which runs first
            a.statusword = values[co.STATUSWORD]
            a.position = values[co.POSITION_ACTUAL]
            a.error_code = values[co.ERROR_CODE]
            a.tpdo_time = now
            a.syncs_since_tpdo = 0
            a.fresh = True
            h = self.hexapods[a.hexapod]
            if a.drive_state != previous:
                self._dirty.add(h.index)
            self._judge(h, a, previous, now)
            if self.cfg.mode == "pp":
                self._pp_step(a, now)
            if all(x.fresh for x in h.axes):
                for x in h.axes:
                    x.fresh = False
                raw = [x.position for x in h.axes]
                self._measured.append((h.index, self.mapping.lengths_of(h.index, raw), raw, time.time()))
        self._flush()

    def _on_tpdo2(self, a: _Axis, pdo_map) -> None:
        with self._lock:
            a.mode_display = pdo_map[co.MODES_DISPLAY].raw
            self._dirty.add(a.hexapod)
        self._flush()

    def _judge(self, h: _Hexapod, a: _Axis, previous: str, now: float) -> None:
        """Faults, homing progress and the at-rest check from drive `a`'s new statusword
        (`previous`: its drive state before). A drive entering FAULT latches; one still in FAULT
        after ~/recover is the enable timeout's business (the fault reset did not take)."""
        state = a.drive_state
        faulted = (co.FAULT, co.FAULT_REACTION_ACTIVE)
        if state in faulted and previous not in faulted and a.configured and not a.configuring:
            emcy = f"; EMCY {a.last_emcy}" if a.last_emcy else ""
            self._latch(h, f"{a.label}: drive fault {co.error_text(a.error_code)}{emcy}", a)
            return
        if not self.active or self._latched(h):
            return
        if h.homing and state == co.OPERATION_ENABLED:
            if a.homing_phase == "mode" and a.mode_display == co.MODE_HOMING:
                a.homing_phase = "start"
            elif a.homing_phase == "start" and a.controlword & co.CW_NEW_SETPOINT:
                a.homing_phase = "running"
            elif a.homing_phase == "running" and a.mode_display == co.MODE_HOMING:
                if a.statusword & co.SW_BIT13:
                    self._latch(h, f"{a.label}: homing error (CiA 402 method {self.cfg.homing_method})", a)
                    return
                if a.statusword & co.SW_BIT12 and a.statusword & co.SW_TARGET_REACHED:
                    a.homing_phase = "done"
                    a.homed = True
            if all(x.homing_phase == "done" for x in h.axes):
                operating = co.MODE_CSP if self.cfg.mode == "csp" else co.MODE_PP
                if all(x.mode_display == operating for x in h.axes):
                    h.homing = False
                    for x in h.axes:
                        x.homing_phase = ""
                    self._hold(h, now)
                    self._note(OK, f"hexapod {h.hexapod_id}: homing complete")
                    self._dirty.add(h.index)
            return
        # at rest, where it was sent: within following_error of the target. PP: the drive says it
        # reached the target (bit 10, its position window). CSP: the set-point has stood at the
        # goal for a second and the drive reports the same position ten SYNCs in a row (standing
        # still, not lagging behind a slow simulator or a busy bus); while moving, the drive's own
        # following error monitoring (0x6065/0x6066) is the judge.
        if state != co.OPERATION_ENABLED or h.homing:
            return
        if self.cfg.mode == "pp":
            at_rest = bool(a.pp_phase == "idle" and a.pp_target is not None and a.statusword & co.SW_TARGET_REACHED)
            target, settle, still = a.pp_target, 3 * self.period, 1
        else:
            at_rest = a.setpoint == a.goal and a.velocity == 0.0
            target, settle, still = a.goal, 1.0, 10
        if not at_rest:
            a.at_rest_since, a.still_count = None, 0
            return
        if a.at_rest_since is None:
            a.at_rest_since = now
        a.still_count = a.still_count + 1 if a.position == a.still_position else 1
        a.still_position = a.position
        error = (a.position - target) * self.increment
        if now - a.at_rest_since > settle and a.still_count >= still and abs(error) > self.config.following_error:
            self._latch(h, f"{a.label}: following error {a.position - target:+d} increments "
                           f"({error * 1e6:+.1f} um) at rest", a)

    def _on_heartbeat(self, a: _Axis, state: int) -> None:
        now = time.monotonic()
        with self._lock:
            a.heartbeat_time = now
            h = self.hexapods[a.hexapod]
            if state == co.NMT_BOOTUP:
                a.boots += 1
                self.stats.boot_ups += 1
                a.nmt = co.NMT_PRE_OPERATIONAL
                if a.configured and not a.configuring:
                    a.configured = False
                    lost = "" if self.cfg.homed_at_boot else ", position lost: ~/home after ~/recover"
                    if not self.cfg.homed_at_boot:
                        a.homed = False
                    a.needs_config = "rebooted"
                    self._latch(h, f"{a.label}: drive rebooted (boot-up message): configured again{lost}", a)
                    self._service.set()
            else:
                before, a.nmt = a.nmt, state
                if before != state:
                    self._dirty.add(h.index)
                if (state != co.NMT_OPERATIONAL and before == co.NMT_OPERATIONAL and a.configured
                        and not a.configuring and not a.needs_config):
                    self._latch(h, f"{a.label}: drive left OPERATIONAL "
                                   f"({co.NMT_STATE_NAMES.get(state, hex(state))})", a)
        self._flush()

    def _on_emcy(self, a: _Axis, entry) -> None:
        with self._lock:
            self.stats.emcy_received += 1
            if entry.code & 0xFF00 == 0:
                a.emcy_active.clear()
                self._note(OK, f"{a.label}: EMCY error reset")
            else:
                a.emcy_active.append((entry.code, entry.register))
                a.last_emcy = f"{co.error_text(entry.code)} (error register: {co.describe_register(entry.register)})"
                self._note(WARN, f"hexapod {self.hexapods[a.hexapod].hexapod_id}: {a.label}: EMCY {a.last_emcy}")
            self._dirty.add(a.hexapod)
        self._flush()

    # -- threads -------------------------------------------------------------------------------
    def _read_loop(self) -> None:
        while not self._stop.is_set():
            bus = self._bus
            if bus is None:
                self._stop.wait(0.05)
                continue
            read_at = time.monotonic()
            try:
                frames = bus.recv_batch(0.05)
            except Exception as exc:
                if self._stop.is_set():
                    break
                if is_link_error(exc):
                    self._lose_link(f"receive failed: {exc}")
                else:  # python-can parse errors on a broken adapter line
                    with self._lock:
                        self.stats.malformed_frames += 1
                continue
            bad = bus.take_bad_lines() if hasattr(bus, "take_bad_lines") else []
            if bad:
                with self._lock:
                    self.stats.malformed_frames += len(bad)
                    self._note(WARN, f"malformed data from the adapter ignored: {bad[0][:40]!r}")
            if not len(frames):
                if getattr(bus, "drained", True):
                    self._observed = read_at
                continue
            for message in frames.to_messages():
                self.stats.frames_received += 1
                self.stats.bits_received += frame_bits(min(8, len(message.data)))
                if message.is_remote_frame or message.is_error_frame:
                    continue
                self.network.notify(message.arbitration_id, bytearray(message.data), message.timestamp)
            self._flush()
            if getattr(bus, "drained", True):
                self._observed = read_at

    def _lose_link(self, reason: str) -> None:
        with self._lock:
            if not self.link_up:
                return
            self.link_up = False
            self.stats.link_errors += 1
            bus, self._bus = self._bus, None
            self.network.bus = None
            for h in self.hexapods:
                self._latch(h, f"bus link lost: {reason}")
            for a in self.axes:
                a.needs_config = "bus link lost" if a.configured else a.needs_config
                a.configured = False
                # what the drives reported is forgotten: the link may come back to other drives
                # (restarted, replaced), and a position from before, still within the watchdog
                # after a quick restart, would let a recovery hold them where they no longer stand
                a.tpdo_time = a.heartbeat_time = None
            self._reconnect_at = time.monotonic() + self.config.reconnect_period
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:
                pass
        self._flush()

    def _try_reconnect(self) -> None:
        try:
            bus = self._open_bus()
        except UntrustedChannel as exc:
            with self._lock:
                self._note(WARN, str(exc))
            return
        except Exception:
            return
        with self._lock:
            self._bus = bus
            self.network.bus = bus
            self.link_up = True
            self._observed = None
            self.stats.reconnects += 1
            self._note(WARN, "bus link restored: every drive is configured again; ~/recover each hexapod")
            self._dirty.update(range(len(self.hexapods)))
        self._service.set()
        self._flush()

    def _cycle_loop(self) -> None:
        next_at = time.monotonic()
        last = None
        while not self._stop.is_set():
            now = time.monotonic()
            if now < next_at:
                self._stop.wait(next_at - now)
                continue
            if last is not None:
                gap = now - last
                self.stats.max_cycle_gap = max(self.stats.max_cycle_gap, gap)
                if gap > 2 * self.period:
                    self.stats.late_cycles += 1
                if gap > max(0.25, 5 * self.period) and now - self._late_noted > 5.0:
                    self._late_noted = now
                    with self._lock:
                        self._note(WARN, f"SYNC cycle held up {gap:.2f} s (period {self.period * 1e3:g} ms): "
                                         f"a busy machine? the drives hold their last target meanwhile")
            last = now
            next_at += self.period
            if next_at < now:  # fell behind (machine busy): skip, do not burst
                next_at = now + self.period
            if not self.link_up:
                if now >= self._reconnect_at:
                    self._reconnect_at = now + self.config.reconnect_period
                    self._try_reconnect()
                continue
            with self._lock:
                self.network.collect()  # RPDOs, SYNC, heartbeat: one write
                for h in self.hexapods:
                    for a in h.axes:
                        output = self._axis_output(h, a, now)
                        self._send_rpdo(a, *output)
                if any(a.configured for a in self.axes) and self.link_up:
                    if self._transmit(self.network.sync.transmit, "SYNC"):
                        self.stats.syncs_sent += 1
                        for a in self.axes:
                            if a.configured and a.nmt in (co.NMT_OPERATIONAL, -1):
                                a.syncs_since_tpdo += 1
                if self.cfg.master_node_id and now >= self._master_beat_at and self.link_up:
                    self._master_beat_at = now + self.cfg.master_heartbeat_period
                    self._transmit(lambda: self.network.send_message(0x700 + self.cfg.master_node_id,
                                                                      bytes([co.NMT_OPERATIONAL])), "heartbeat")
                self.network.flush()
                self._supervise(now)
            self._flush()

    def _service_loop(self) -> None:
        """Drives to configure again (after a reboot, after a reconnection), one by one."""
        while not self._stop.is_set():
            self._service.wait(0.5)
            self._service.clear()
            if self._stop.is_set():
                break
            with self._lock:
                todo = [a for a in self.axes if a.needs_config and not a.configuring] if self.link_up else []
            if todo:  # in parallel, as at open(): each drive has its own SDO channel
                with concurrent.futures.ThreadPoolExecutor(max_workers=min(8, len(todo))) as pool:
                    errors = list(pool.map(self._configure, todo))
                with self._lock:
                    for a, error in zip(todo, errors):
                        if error:
                            self._note(WARN, f"configuring again failed, retried: {error}")
                        else:
                            self._note(OK, f"{a.label} configured again ({a.identity or 'identity unknown'})")
                        self._dirty.add(a.hexapod)
                self._flush()
            if any(a.needs_config for a in self.axes):
                self._stop.wait(0.5)
                self._service.set()

    # -- periodic ------------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        with self._lock:
            self._supervise(now)
        self._flush()

    def _supervise(self, now: float) -> None:
        if not self.link_up or not self._opened:
            return
        cfg = self.config
        # what the reader has not read yet is not silence: judged up to when it last had it all
        observed = self._observed
        seen = now if observed is None else min(now, observed)
        if now - seen > 5 * cfg.watchdog_timeout:  # one reason text, so that it latches once
            for h in self.hexapods:
                self._latch(h, f"the bus has not been read for over {5 * cfg.watchdog_timeout:g} s "
                               f"(the driver's reader is stalled)")
            return
        for h in self.hexapods:
            for a in h.axes:
                if not a.configured or a.configuring:
                    continue
                # TPDOs answer our SYNCs: silent only if it let the SYNCs of a whole watchdog period pass
                # (a cycle thread held up by a busy machine sent none, and that is no fault of the drive)
                if (a.tpdo_time is not None and seen - a.tpdo_time > cfg.watchdog_timeout
                        and a.syncs_since_tpdo >= max(3, int(cfg.watchdog_timeout * self.cfg.control_rate))):
                    self._latch(h, f"{a.label}: no status (TPDO1) to {a.syncs_since_tpdo} SYNCs "
                                   f"(watchdog {cfg.watchdog_timeout} s)", a)
                if a.heartbeat_time is not None and seen - a.heartbeat_time > cfg.heartbeat_timeout:
                    self._latch(h, f"{a.label}: heartbeat lost", a)
                if (self.cfg.mode == "pp" and a.pp_phase != "idle" and self.active and not self._latched(h)
                        and now - a.pp_sent > cfg.ack_timeout):
                    if a.pp_retries < cfg.max_retries:
                        a.pp_retries += 1
                        a.pp_request = a.pp_target
                        a.pp_phase = "idle"
                        self._note(WARN, f"{a.label}: set-point not acknowledged, sent again ({a.pp_retries})")
                        self._send_rpdo(a, a.controlword & ~co.CW_NEW_SETPOINT, a.target, a.mode, force=True)
                    else:
                        self._latch(h, f"{a.label}: set-point not acknowledged after {a.pp_retries} resends", a)
            if not self.active or self._latched(h):
                continue
            if h.enabled and h.enable_since is not None and now - h.enable_since > self.cfg.enable_timeout:
                stuck = [a for a in h.axes if a.drive_state != co.OPERATION_ENABLED]
                if stuck:
                    self._latch(h, "drives not operation enabled within "
                                   f"{self.cfg.enable_timeout} s: " + ", ".join(
                                       f"{a.label} {a.drive_state.lower()}" for a in stuck))
                else:
                    h.enable_since = None
            if h.homing and now - h.homing_since > self.cfg.homing_timeout:
                self._latch(h, f"homing not complete within {self.cfg.homing_timeout} s")

    # -- diagnostics ---------------------------------------------------------------------------
    def diagnostics(self, index: int, now: float) -> list[DiagnosticEntry]:
        with self._lock:
            h = self.hexapods[index]
            entries = [self._axis_diagnostics(h, a, now) for a in h.axes]
            entries.append(self._driver_diagnostics(h))
        return entries

    def _axis_diagnostics(self, h: _Hexapod, a: _Axis, now: float) -> DiagnosticEntry:
        name = f"axis {a.name}"
        values = {"hexapod_id": str(h.hexapod_id), "axis": a.name, "node_id": str(a.node_id),
                  "nmt": co.NMT_STATE_NAMES.get(a.nmt, str(a.nmt)), "identity": a.identity,
                  "resolution_um": f"{self.increment * 1e6:.4g}"}
        if a.tpdo_time is None:
            return DiagnosticEntry(name, STALE, "no status received", values)
        age = now - a.tpdo_time
        values.update({
            "drive_state": a.drive_state, "statusword": f"0x{a.statusword:04X}",
            "mode": co.MODE_NAMES.get(a.mode_display, str(a.mode_display)), "increments": str(a.position),
            "target_increments": str(a.target), "goal_increments": str(a.goal), "homed": str(a.homed),
            "error_code": co.error_text(a.error_code), "last_emcy": a.last_emcy,
            "emcy_active": ", ".join(co.error_text(c) for c, _ in a.emcy_active),
            "heartbeat_age": "" if a.heartbeat_time is None else f"{now - a.heartbeat_time:.3f}",
            "status_age": f"{age:.3f}", "boot_ups": str(a.boots), "controlword": f"0x{a.controlword:04X}"})
        if a.latched:
            return DiagnosticEntry(name, ERROR, a.latched, values)
        if a.needs_config or not a.configured:
            return DiagnosticEntry(name, ERROR, f"not configured ({a.needs_config or 'pending'})", values)
        if age > self.config.watchdog_timeout:
            return DiagnosticEntry(name, ERROR, f"no status for {age:.2f} s", values)
        if a.drive_state in (co.FAULT, co.FAULT_REACTION_ACTIVE):
            return DiagnosticEntry(name, ERROR, f"drive fault {co.error_text(a.error_code)}", values)
        if a.emcy_active:
            return DiagnosticEntry(name, WARN, f"EMCY {a.last_emcy}", values)
        if not a.homed:
            return DiagnosticEntry(name, WARN, "not homed", values)
        return DiagnosticEntry(name, OK, a.drive_state.lower(), values)

    def _driver_diagnostics(self, h: _Hexapod) -> DiagnosticEntry:
        state = self._state_name(h)
        reasons = "; ".join(h.faults)
        values = {"state": state, "hexapod_id": str(h.hexapod_id), "link_up": str(self.link_up), "faults": reasons,
                  "last_rejection": h.last_rejection, "enabled": str(h.enabled), "protocol": "cia402",
                  "mode": self.cfg.mode, "control_rate_hz": f"{self.cfg.control_rate:g}",
                  "resolution": self.resolution_note, "commands_accepted": str(h.accepted),
                  "commands_rejected": str(h.rejected)}
        if state == DriverState.FAULT:
            return DiagnosticEntry("driver", ERROR, f"fault: {reasons or 'bus link down'}", values)
        if state in (DriverState.STOPPED, DriverState.DISABLED, DriverState.NOT_HOMED, DriverState.INACTIVE):
            return DiagnosticEntry("driver", WARN, state, values)
        return DiagnosticEntry("driver", OK, state, values)

    def bus_diagnostics(self, now: float) -> list[DiagnosticEntry]:
        with self._lock:
            values = {k: str(v) for k, v in vars(self.stats).items()}
            previous, self._last_stats = self._last_stats, replace(self.stats)
        values["hexapods"] = " ".join(str(i) for i in self.hexapod_ids)
        values["protocol"] = "cia402"
        if not self.link_up:
            return [DiagnosticEntry("bus", ERROR, "link down", values)]
        if (self.stats.malformed_frames > previous.malformed_frames or self.stats.send_errors > previous.send_errors
                or self.stats.sdo_errors > previous.sdo_errors):
            return [DiagnosticEntry("bus", WARN, "malformed or unsent frames, or SDO errors, since the last report",
                                    values)]
        return [DiagnosticEntry("bus", OK, "ok", values)]

    def bus_load(self, now: float) -> dict:
        """Measured utilisation since the last call and the planned worst case of this bus."""
        with self._lock:
            since, bits0, frames0 = self._meter
            bits = self.stats.bits_sent + self.stats.bits_received
            frames = self.stats.frames_sent + self.stats.frames_received
            self._meter = (now, bits, frames)
        window = max(now - since, 1e-9)
        bitrate = self.config.transport.bitrate
        return {"bits_per_second": (bits - bits0) / window, "utilisation": (bits - bits0) / window / bitrate,
                "frames": frames - frames0, "frames_per_second": (frames - frames0) / window, "window_s": window,
                "bitrate": bitrate, "hexapod_ids": self.hexapod_ids,
                "planned_utilisation": planned_load(len(self.hexapods), self.cfg.control_rate, self.cfg.heartbeat_period,
                                                    self.cfg.master_heartbeat_period if self.cfg.master_node_id else 0.0,
                                                    bitrate)}


def planned_load(hexapods: int, control_rate: float, heartbeat_period: float, master_heartbeat_period: float = 0.0,
                 bitrate: int = 1_000_000) -> float:
    """Worst-case utilisation (0..1) of `hexapods` hexapods of CiA 402 drives at `control_rate`
    [Hz]: per SYNC one SYNC frame, per axis RPDO1 (7 bytes) and TPDO1 (8 bytes); heartbeats of
    every drive every `heartbeat_period` [s] and the master's (0 = none), worst-case stuffing."""
    per_cycle = frame_bits(co.SYNC_BYTES) + hexapods * AXES * (frame_bits(co.RPDO1_BYTES) + frame_bits(co.TPDO1_BYTES))
    beats = hexapods * AXES * frame_bits(co.HEARTBEAT_BYTES) / heartbeat_period
    if master_heartbeat_period > 0:
        beats += frame_bits(co.HEARTBEAT_BYTES) / master_heartbeat_period
    return (per_cycle * control_rate + beats) / bitrate


__all__ = ["Cia402Backend", "planned_load", "OK", "WARN", "ERROR"]
