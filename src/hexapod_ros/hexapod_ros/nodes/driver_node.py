"""Driver node: one CAN bus and every hexapod on it. `leg_cmd` (metres) -> command frames;
status frames -> `joint_states` (metres), `driver_status` and /diagnostics. A managed lifecycle
node, thin over a `driver.backend.DriverBackend` (the project's stepper protocol, or CiA 402).

The one-hexapod bringup is the case of one hexapod in the node's own namespace; a sector of the
surface runs one of these per bus, each hexapod in its own namespace (`/surface/m042`). Per
hexapod NS (topics and services relative to it; `driver` is this node's name):
  sub  NS/leg_cmd        sensor_msgs/JointState      commanded lengths [m], ACTUATOR_NAMES
  pub  NS/joint_states   sensor_msgs/JointState      measured lengths [m] from the status frames
  pub  NS/step_states    std_msgs/Int32MultiArray    raw step counters (v1 v2 v3 h1 h2 h3)
  pub  NS/driver_status  diagnostic_msgs/DiagnosticStatus   motion state (hexapod_msgs_py.status.DriverStatus),
                                                     transient local, on every change and every diagnostics period
  srv  NS/driver/home, NS/driver/stop, NS/driver/recover (std_srvs/Trigger), NS/driver/enable (SetBool)
Per bus: pub `/diagnostics` (per axis, per hexapod, bus statistics), `~/bus_load` (std_msgs/String,
JSON: measured and planned utilisation, frames/s).

Lifecycle: configure opens the bus and waits for every controller's heartbeat (FAILURE with one
line naming what is missing), activate enables motion (every axis where it stands), deactivate
stops and disables, cleanup closes the bus. Commands while not active are refused, never queued.
`ros2 run hexapod_ros driver_node` starts unconfigured like every managed node (`ros2 lifecycle set
/hexapod/driver configure`, then `activate`); `--ros-args -p autostart:=true` configures and
activates at start.

In-process: `DriverNode(namespace="/hexapod", overrides={"transport.channel": "/dev/pts/3"},
context=ctx)` or `DriverNode(config=DriverConfig(...))`, add it to an executor, then
`trigger_configure()` and `trigger_activate()`.
"""
from __future__ import annotations

import json
import math
import re
import sys
import threading
import time
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import Node as LifecycleNode
from rclpy.lifecycle import State, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Int32MultiArray, MultiArrayDimension, String
from std_srvs.srv import SetBool, Trigger

from hexapod_msgs_py.conversions import MessageError, joint_state_to_lengths, lengths_to_joint_state
from hexapod_msgs_py.names import DEFAULT_HEXAPOD_NAMESPACE, Topics, join_topic
from hexapod_msgs_py.qos import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS, STATUS_QOS
from hexapod_msgs_py.status import DriverStatus
from hexapod_ros.config_loading import ConfigError
from hexapod_ros.driver.backend import ERROR, OK, STALE, WARN, CommandTimes, DriverBackend, DriverError, Outcome
from hexapod_ros.driver.config import (
    PARAMETER_DESCRIPTIONS,
    PARAMETER_RANGES,
    DriverConfig,
    config_from_flat,
    flatten,
    leaf_types,
)
from hexapod_ros.kinematics import Hexapod
from hexapod_ros.nodes import local_link
from hexapod_ros.nodes.logs import EventLog

#: [s] between refreshes of an unchanged driver_status (every change is published at once)
STATUS_REFRESH = 2.0
#: every how many /diagnostics reports the axes that are OK are included too
AXIS_REPORT_EVERY = 5
#: [s] a measurement older than this when published is stamped this old (a clock step between
#: the read's time.time() and the node's clock must not stamp it hours off)
MAX_MEASUREMENT_AGE = 10.0

_DIGITS = re.compile(r"\d+")

_LEVEL_BYTES = {OK: DiagnosticStatus.OK, WARN: DiagnosticStatus.WARN, ERROR: DiagnosticStatus.ERROR,
                STALE: DiagnosticStatus.STALE}


def _as_declared(name: str, value: Any) -> Any:
    """An override in the type its parameter is declared with (2 -> 2.0 for a double), so that
    in-process callers need not mind Python's int/float distinction."""
    hint = leaf_types().get(name)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint == tuple[float, ...] and isinstance(value, (list, tuple)):
        return [float(v) for v in value]
    if hint == tuple[int, ...] and isinstance(value, (list, tuple)):
        return [int(v) for v in value]
    return value


def make_backend(config: DriverConfig, hexapod: Hexapod, listener) -> DriverBackend:
    """The backend of the bus's protocol (imported on demand: each pulls its own libraries)."""
    if config.protocol == "cia402":
        from hexapod_ros.driver.cia402_backend import Cia402Backend

        return Cia402Backend(config, hexapod.steps, hexapod.strokes, listener)
    from hexapod_ros.driver.stepper_backend import StepperBackend

    return StepperBackend(config, hexapod.steps, hexapod.strokes, listener)


#: latencies a driver keeps by default: what benchmarks/bench_driver.py reads from a driver in its
#: own process (a sector's drivers keep fewer: nodes/sector.py)
LATENCIES_KEPT = 100_000


class DriverMetrics:
    """Latencies the benchmark reads (seconds, the most recent `kept` of each)."""

    def __init__(self, kept: int = LATENCIES_KEPT) -> None:
        from collections import deque

        self.command_latency = deque(maxlen=kept)  # leg_cmd callback -> frames written
        self.status_latency = deque(maxlen=kept)  # last status frame read -> joint_states published


class _Hexapod:
    """The ROS side of one hexapod of the bus: its namespace, publishers and last status."""

    def __init__(self, index: int, namespace: str, hexapod_id: int) -> None:
        self.index = index
        self.namespace = namespace
        self.hexapod_id = hexapod_id
        self.joint_pub = self.step_pub = self.status_pub = None
        self.joint_msg = None  # the JointState published, reused
        self.leg_sub = None  # the DDS subscription of leg_cmd (None while its pose-command node hands them over)
        self.link = None


class DriverNode(LifecycleNode):
    """See the module doc. `overrides` maps parameter names (e.g. 'transport.channel') to values;
    `config` gives the whole configuration in-process (its `hexapods` included)."""

    def __init__(self, namespace: str | None = DEFAULT_HEXAPOD_NAMESPACE, overrides: dict[str, Any] | None = None,
                 *, node_name: str = "driver", config_file: str | None = None, config: DriverConfig | None = None,
                 latencies_kept: int = LATENCIES_KEPT, **kwargs) -> None:
        parameter_overrides = list(kwargs.pop("parameter_overrides", []) or [])
        values = dict(flatten(config)) if config is not None else {}
        values.update(overrides or {})
        parameter_overrides += [Parameter(k, value=_as_declared(k, v)) for k, v in values.items()]
        if config_file is not None:
            parameter_overrides.append(Parameter("config_file", value=str(config_file)))
        super().__init__(node_name, namespace=namespace, parameter_overrides=parameter_overrides, **kwargs)
        path = self.declare_parameter("config_file", "", ParameterDescriptor(
            description="driver YAML (section 'driver'); '' = packaged config/driver.yaml", read_only=True)).value
        self.autostart = bool(self.declare_parameter("autostart", False, ParameterDescriptor(
            description="configure and activate at start (ros2 run / launch without a lifecycle manager)",
            read_only=True)).value)
        self.bus_load_period = float(self.declare_parameter("bus_load_period", 1.0, ParameterDescriptor(
            description="[s] between ~/bus_load reports", read_only=True)).value)
        self.planned_rate = float(self.declare_parameter("planned_update_rate", 0.0, ParameterDescriptor(
            description="[Hz] update rate the bus is planned for (0 = not reported)", read_only=True)).value)
        file_config = DriverConfig.from_yaml(path or None)
        self._hexapod_entries = config.hexapods if config is not None and config.hexapods else file_config.hexapods
        self._parameter_names = []
        for name, value in flatten(file_config).items():
            self.declare_parameter(name, value, self._descriptor(name, value))
            self._parameter_names.append(name)
        self.metrics = DriverMetrics(latencies_kept)
        self.config: DriverConfig | None = None
        self.backend: DriverBackend | None = None
        self.hexapods: list[_Hexapod] = []
        self._entities: list = []
        self._publish_lock = threading.Lock()  # publishers are created and destroyed under it
        self._diag_prefix = self.get_fully_qualified_name()
        self.last_error = ""  # the one-line reason of the last failed configure
        self._log = EventLog(self.get_logger())  # per-event lines, rate-limited (nodes/logs.py)
        self._status_refreshed = -1e9
        self._diagnostics_count = 0
        from collections import deque

        self._outbox: deque = deque()  # what the reader thread hands to the executor's thread
        self._delivered_until = -math.inf  # see delivered_until()
        self._pending_leg_cmds: list = []  # handed over by a local pose-command node, sent at its flush
        self._flush_scheduled = threading.Event()

    @staticmethod
    def _descriptor(name: str, value: Any) -> ParameterDescriptor:
        descriptor = ParameterDescriptor(description=PARAMETER_DESCRIPTIONS.get(name, name), read_only=True)
        if name in PARAMETER_RANGES and not isinstance(value, bool):
            low, high = PARAMETER_RANGES[name]
            if isinstance(value, int):
                descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high),
                                                                      step=0.0)]
        return descriptor

    # -- public read-outs ----------------------------------------------------------------------
    def snapshot(self, index: int = 0) -> dict[str, Any]:
        """Thread-safe copy of one hexapod's state, fault reasons and the bus statistics."""
        backend = self.backend
        if backend is None:
            return {"state": "inactive", "faults": [], "stats": {}, "link_up": False, "last_rejection": "",
                    "homed": False}
        state = backend.state(index)
        stats = backend.counters()
        return {"state": state.state, "faults": list(state.faults), "stats": stats, "link_up": state.link_up,
                "last_rejection": state.last_rejection, "homed": state.homed}

    @property
    def motion_state(self) -> str:
        return self.snapshot()["state"]

    # -- lifecycle -----------------------------------------------------------------------------
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        try:
            values = {name: self.get_parameter(name).value for name in self._parameter_names}
            config = config_from_flat(values, self._hexapod_entries)
            hexapod = Hexapod.from_config(config.hexapod_config or None)
            backend = make_backend(config, hexapod, self)
        except (ConfigError, ValueError) as exc:
            return self._failed(f"invalid configuration: {exc}")
        except ImportError as exc:
            return self._failed(f"protocol {values.get('protocol')!r} not available: {exc}")
        self.config = config
        own = self.get_namespace()
        self.hexapods = [_Hexapod(i, e.namespace or own, e.id) for i, e in enumerate(config.entries())]
        self._create_interfaces()
        self.backend = backend
        try:
            backend.open(config.configure_timeout)
        except DriverError as exc:
            self.backend = None
            self._destroy_interfaces()
            return self._failed(str(exc))
        t = config.transport
        ids = ", ".join(str(h.hexapod_id) for h in self.hexapods)
        self.get_logger().info(f"configured: {config.protocol} bus {t.interface} {t.channel!r}, hexapod(s) {ids}, "
                               f"every controller alive")
        self._publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def _failed(self, reason: str) -> TransitionCallbackReturn:
        self.last_error = reason
        self.get_logger().error(f"configure: {reason}")
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        if self.backend is not None:
            self.backend.activate(time.monotonic())
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        if self.backend is not None:
            self.backend.deactivate(time.monotonic())
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        if self.backend is not None:
            self.backend.deactivate(time.monotonic())
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: State) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def stop_io(self) -> None:
        """Deactivate (every axis stopped and disabled) and close the bus, joining the reader
        thread: after this nothing publishes from another thread (call before the context goes)."""
        backend = self.backend
        if backend is not None:
            try:
                backend.deactivate(time.monotonic())
            finally:
                backend.close()

    def destroy_node(self):
        self._teardown()
        return super().destroy_node()

    # -- set-up and tear-down ------------------------------------------------------------------
    def _create_interfaces(self) -> None:
        config = self.config
        name = self.get_name()
        # ~/stop in its own callback group: in a multi-threaded executor it never waits behind leg_cmd
        stop_group = MutuallyExclusiveCallbackGroup()
        with self._publish_lock:
            for h in self.hexapods:
                ns, i = h.namespace, h.index
                h.joint_pub = self.create_publisher(JointState, join_topic(ns, Topics.JOINT_STATES), STATE_QOS)
                h.step_pub = self.create_publisher(Int32MultiArray, join_topic(ns, Topics.STEP_STATES), STATE_QOS)
                h.status_pub = self.create_publisher(DiagnosticStatus, join_topic(ns, Topics.DRIVER_STATUS), STATUS_QOS)
                services = f"{ns.rstrip('/')}/{name}"
                self._entities += [
                    h.joint_pub, h.step_pub, h.status_pub,
                    self.create_service(Trigger, f"{services}/home", lambda q, r, i=i: self._on_home(i, r)),
                    self.create_service(Trigger, f"{services}/stop", lambda q, r, i=i: self._on_stop(i, r),
                                        callback_group=stop_group),
                    self.create_service(SetBool, f"{services}/enable", lambda q, r, i=i: self._on_enable(i, q, r)),
                    self.create_service(Trigger, f"{services}/recover", lambda q, r, i=i: self._on_recover(i, r)),
                ]
            for h in self.hexapods:
                local_link.produce(local_link.JOINT_STATES, self.context, h.namespace, self)
                h.link = local_link.Consumer(lambda msg, i=h.index: self._hand_leg_cmd(i, msg),
                                             lambda h=h: self._unsubscribe_leg_cmd(h),
                                             lambda h=h: self._subscribe_leg_cmd(h), self._flush_leg_cmds)
                if not local_link.consume(local_link.LEG_CMD, self.context, h.namespace, h.link):
                    self._subscribe_leg_cmd(h)
            self._diag_pub = self.create_publisher(DiagnosticArray, Topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
            self._load_pub = self.create_publisher(String, "~/bus_load", STATUS_QOS)
            # the watchdog checks several times per timeout so that it trips within ~1.25 timeouts
            period = min(0.1, config.watchdog_timeout / 4, config.ack_timeout / 2)
            self._entities += [
                self._diag_pub, self._load_pub,
                self.create_timer(period, self._on_tick),
                self.create_timer(config.diagnostics_period, self._publish_diagnostics),
                self.create_timer(self.bus_load_period, self._publish_bus_load),
            ]

    def _subscribe_leg_cmd(self, h: _Hexapod) -> None:
        if h.leg_sub is None:
            h.leg_sub = self.create_subscription(JointState, join_topic(h.namespace, Topics.LEG_CMD),
                                                 lambda msg, i=h.index: self._on_leg_cmd(i, msg), COMMAND_QOS)

    def _unsubscribe_leg_cmd(self, h: _Hexapod) -> None:
        if h.leg_sub is not None:
            self.destroy_subscription(h.leg_sub)
            h.leg_sub = None

    def _destroy_interfaces(self) -> None:
        for h in self.hexapods:
            local_link.retire(local_link.JOINT_STATES, self.context, h.namespace, self)
            if h.link is not None:
                local_link.withdraw(local_link.LEG_CMD, self.context, h.namespace, h.link)
            self._unsubscribe_leg_cmd(h)
        with self._publish_lock:
            for entity in self._entities:
                kind = type(entity).__name__
                destroy = {"Publisher": self.destroy_publisher, "Subscription": self.destroy_subscription,
                           "Service": self.destroy_service, "Timer": self.destroy_timer}.get(kind)
                if destroy is not None:
                    destroy(entity)
            self._entities = []
            for h in self.hexapods:
                h.joint_pub = h.step_pub = h.status_pub = None

    def _teardown(self) -> None:
        backend, self.backend = self.backend, None
        if backend is not None:
            backend.close()  # joins the reader thread: nothing publishes from it after this
        self._destroy_interfaces()

    # -- backend listener (possibly on the reader thread) --------------------------------------
    # What the reader thread learns is published by the executor's thread: publishing from
    # several threads at once cost ~3x the CPU and ~20x the latency (GIL convoys in rclpy's
    # publish: 1600 JointState/s from 4 threads took 66 % of a core, p99 0.68 s, against 25 %,
    # p99 35 ms from the executor thread), so the reader hands its results over in a queue.
    def _hand_over(self, item) -> None:
        self._outbox.append(item)
        if not self._flush_scheduled.is_set():
            executor = self.executor
            if executor is None:  # not spun by an executor (a bare unit test): publish here
                self._flush_outbox()
                return
            self._flush_scheduled.set()
            executor.create_task(self._flush_outbox)

    def delivered_until(self) -> float | None:
        """Monotonic time [s] up to which every measurement the bus brought has been delivered
        (published, and handed to a local pose-command node); None: no bound, now. A pose-command
        node in this process judges the driver's silence up to this time, not up to its own clock:
        after this process stalled (a loaded machine), its timer may run before the reader thread
        has caught up with what arrived meanwhile, and that is not silence."""
        backend = self.backend
        observed = backend.observed() if backend is not None else None
        if observed is None:
            return None
        if self._outbox or self._flush_scheduled.is_set():
            return min(observed, self._delivered_until)
        return observed

    def _flush_outbox(self) -> None:
        self._flush_scheduled.clear()
        backend = self.backend
        observed = backend.observed() if backend is not None else None  # what the reader had handed over by now
        while self._outbox:
            item = self._outbox.popleft()
            if item[0] == "measured":
                self._publish_measured(*item[1:])
            else:
                self._publish_status(item[1])
        if observed is not None:
            self._delivered_until = observed

    def on_measured(self, index: int, lengths, raw, stamp: float) -> None:
        self._hand_over(("measured", index, lengths, raw, stamp))

    def on_state(self, index: int) -> None:
        self._hand_over(("state", index))

    def _publish_measured(self, index: int, lengths, raw, stamp: float) -> None:
        h = self.hexapods[index]
        # stamped when the bus brought it, on the node's clock: the read's age (`stamp` is its
        # time.time()) taken off now. Measurements that waited for a held-up executor are published
        # in a burst, each at its own time, not all at the burst's (robot_state_publisher, TF)
        age = min(max(time.time() - stamp, 0.0), MAX_MEASUREMENT_AGE)
        sec, nanosec = divmod(max(0, self.get_clock().now().nanoseconds - int(age * 1e9)), 1_000_000_000)
        with self._publish_lock:
            if h.joint_pub is None:
                return
            if h.joint_msg is None:
                h.joint_msg = lengths_to_joint_state(lengths, TimeMsg(sec=sec, nanosec=nanosec))
            else:  # the names stay: only the stamp and the positions change (message building is costly)
                h.joint_msg.header.stamp.sec, h.joint_msg.header.stamp.nanosec = sec, nanosec
                h.joint_msg.position = [float(v) for v in lengths]
            consumer = local_link.consumer_of(local_link.JOINT_STATES, self.context, h.namespace)
        if consumer is not None:  # its pose-command node runs in this process (nodes/local_link.py)
            consumer.deliver(h.joint_msg)
        with self._publish_lock:
            if h.joint_pub is None:
                return
            h.joint_pub.publish(h.joint_msg)  # for every other subscriber, after the local hand
            if self.config.publish_step_states:
                msg = Int32MultiArray()
                msg.layout.dim = [MultiArrayDimension(label="v1 v2 v3 h1 h2 h3", size=6, stride=6)]
                msg.data = [int(s) for s in raw]
                h.step_pub.publish(msg)
        # python-can's slcan stamps a read with time.time()
        self.metrics.status_latency.append(time.time() - stamp)

    def on_log(self, level: int, text: str) -> None:
        # warnings rate-limited per kind of event (what follows the hexapod's name: "leg_cmd
        # refused", ...); every distinct fault is logged (each is latched once anyway)
        head = text.split(": ", 2)
        kind = text if level >= ERROR else _DIGITS.sub("#", head[1] if len(head) > 1 else text)[:60]
        self._log({ERROR: 2, WARN: 1}.get(level, 0), kind, text)

    # -- outputs -------------------------------------------------------------------------------
    def _driver_status(self, index: int) -> DriverStatus:
        s = self.backend.state(index)
        return DriverStatus(s.state, s.homed, s.enabled, s.link_up, "; ".join(s.faults), s.last_rejection,
                            self.hexapods[index].hexapod_id)

    def _publish_status(self, index: int) -> None:
        backend = self.backend
        if backend is None:
            return
        h = self.hexapods[index]
        msg = self._driver_status(index).to_msg(f"{h.namespace.rstrip('/')}/{self.get_name()}", h.namespace)
        with self._publish_lock:
            if h.status_pub is not None:
                h.status_pub.publish(msg)

    def _status(self, prefix: str, entry, hardware_id: str) -> DiagnosticStatus:
        return DiagnosticStatus(level=_LEVEL_BYTES[entry.level], name=f"{prefix}: {entry.name}", message=entry.message,
                                hardware_id=hardware_id, values=[KeyValue(key=k, value=v) for k, v in entry.values.items()])

    def _publish_diagnostics(self) -> None:
        backend = self.backend
        if backend is None:
            return
        now = time.monotonic()
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        name = self.get_name()
        # every entry every AXIS_REPORT_EVERY reports; in between the hexapods' own entries and
        # the axes that are not OK (a bus of 26 hexapods has 182 entries of ~12 values each)
        full = self._diagnostics_count % AXIS_REPORT_EVERY == 0
        self._diagnostics_count += 1
        for h in self.hexapods:
            prefix = f"{h.namespace.rstrip('/')}/{name}"
            array.status += [self._status(prefix, e, h.namespace) for e in backend.diagnostics(h.index, now)
                             if full or e.level != OK or not e.name.startswith("axis ")]
        array.status += [self._status(self._diag_prefix, e, self._diag_prefix) for e in backend.bus_diagnostics(now)]
        with self._publish_lock:
            if self._entities:
                self._diag_pub.publish(array)
        if now - self._status_refreshed >= STATUS_REFRESH:  # transient local: kept for late joiners, refreshed
            self._status_refreshed = now
            for h in self.hexapods:
                self._publish_status(h.index)

    def _publish_bus_load(self) -> None:
        backend = self.backend
        if backend is None:
            return
        row = backend.bus_load(time.monotonic())
        row.update(bus=self.get_fully_qualified_name(), namespaces=[h.namespace for h in self.hexapods])
        if self.planned_rate > 0 and hasattr(backend, "planned_load"):
            row["planned_update_rate_hz"] = self.planned_rate
            row["planned_worst_case_utilisation"] = backend.planned_load(self.planned_rate, 5.0)
        with self._publish_lock:
            if self._entities:
                self._load_pub.publish(String(data=json.dumps([row])))

    # -- callbacks -----------------------------------------------------------------------------
    def _on_leg_cmd(self, index: int, msg: JointState) -> None:
        self._command([(index, msg, self.get_clock().now().nanoseconds)])

    def _hand_leg_cmd(self, index: int, msg: JointState) -> None:
        """A local pose-command node's leg command: kept until its flush, its stamp's age taken
        now (the age is the command's way here; the rest of the step is this process's own time)."""
        self._pending_leg_cmds.append((index, msg, self.get_clock().now().nanoseconds))

    def _flush_leg_cmds(self) -> CommandTimes | None:
        """The leg commands a local pose-command node handed over in one control step, as one
        batch; where the backend's time went, where it says (`StepperBackend.last_command_times`)."""
        pending, self._pending_leg_cmds = self._pending_leg_cmds, []
        return self._command(pending) if pending else None

    def _command(self, commands: list[tuple[int, JointState, int]]) -> CommandTimes | None:
        """Leg commands (hexapod index, JointState, received [ns]) checked and sent by the
        backend in one batch."""
        backend = self.backend
        if backend is None:
            return None
        started = time.perf_counter()
        batch = []
        for index, msg, now_ns in commands:
            try:
                lengths = joint_state_to_lengths(msg)
            except MessageError as exc:
                backend.reject(index, str(exc))
                continue
            stamp = msg.header.stamp
            if stamp.sec == 0 and stamp.nanosec == 0:
                age = None
            else:
                age = (now_ns - (stamp.sec * 1_000_000_000 + stamp.nanosec)) * 1e-9
            batch.append((index, lengths, age))
        if not batch:
            return None
        outcomes = backend.command_many(batch, time.monotonic())
        elapsed = time.perf_counter() - started
        self.metrics.command_latency.extend(elapsed for outcome in outcomes if outcome.ok)
        return getattr(backend, "last_command_times", None)

    def _on_tick(self) -> None:
        backend = self.backend
        if backend is not None:
            backend.tick(time.monotonic())

    def _answer(self, response, outcome: Outcome, what: str):
        response.success = bool(outcome.ok)
        response.message = outcome.message
        if not outcome.ok:
            self._log(1, f"{what} refused", f"{what} refused: {outcome.message}")
        return response

    def _request(self, index: int, response, what: str, call):
        backend = self.backend
        if backend is None:
            return self._answer(response, Outcome(False, "driver not configured"), what)
        return self._answer(response, call(backend, time.monotonic()), f"{self.hexapods[index].namespace} {what}")

    def _on_home(self, index: int, response):
        return self._request(index, response, "~/home", lambda b, now: b.home(index, now))

    def _on_stop(self, index: int, response):
        return self._request(index, response, "~/stop", lambda b, now: b.stop(index, now))

    def _on_enable(self, index: int, request, response):
        return self._request(index, response, "~/enable", lambda b, now: b.enable(index, bool(request.data), now))

    def _on_recover(self, index: int, response):
        return self._request(index, response, "~/recover", lambda b, now: b.recover(index, now))


def autostart(node: DriverNode) -> bool:
    """Configure and activate `node`; False (logged) if a transition failed."""
    if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
        node.get_logger().error("autostart: configure failed")
        return False
    if node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
        node.get_logger().error("autostart: activate failed")
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    """`ros2 run hexapod_ros driver_node [--autostart] [--ros-args ...]` (see the module doc)."""
    import argparse

    import rclpy

    from hexapod_ros.nodes.spinning import run_nodes

    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="driver_node", description="The driver node: one CAN bus and every hexapod on it (a managed lifecycle node).",
        epilog="Starts unconfigured, like every managed node: `ros2 lifecycle set /hexapod/driver configure`, then "
               "`activate`; --autostart (or `--ros-args -p autostart:=true`) does both at start.")
    parser.add_argument("--autostart", action="store_true", help="configure and activate at start")
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])

    def build(context):
        node = DriverNode(context=context)
        return [node], (lambda: autostart(node)) if (args.autostart or node.autostart) else None

    return run_nodes(build, [a for a in argv if a != "--autostart"], "driver_node")


if __name__ == "__main__":
    sys.exit(main())
