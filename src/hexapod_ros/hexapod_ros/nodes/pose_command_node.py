"""Pose-command node: `pose_cmd` (PoseStamped) in -> validated, planned `leg_cmd` stream out,
for one hexapod (the bringup) or for every master of a surface sector.

Thin over one `hexapod_ros.motion.pose_commander.PoseCommander` per hexapod. Per hexapod NS
(the node's own namespace, or each of the `namespaces` parameter; `pose_command` is this node's
name and `driver` the `driver_node` parameter):
  sub  NS/pose_cmd       geometry_msgs/PoseStamped   target (frame: base, or home for relative moves)
  sub  NS/joint_states   sensor_msgs/JointState      measured lengths from the driver [m]
  sub  NS/driver_status  diagnostic_msgs/DiagnosticStatus   what the driver executes (DriverStatus)
  pub  NS/leg_cmd        sensor_msgs/JointState      commanded lengths [m], at the control rate
  pub  NS/pose           geometry_msgs/PoseStamped   platform pose by forward kinematics of joint_states
  pub  NS/target         geometry_msgs/PoseStamped   the accepted target (transient local)
  pub  NS/status         diagnostic_msgs/DiagnosticStatus   PoseCommandStatus (transient local)
  pub  /diagnostics      diagnostic_msgs/DiagnosticArray
  srv  NS/pose_command/stop (halt now: the axes stop at the last sample, at most one control
       period ahead), NS/pose_command/home, NS/pose_command/recover (also asks the driver's
       NS/driver/recover), all std_srvs/Trigger.
A driver that does not execute motion (disabled, inactive, not homed) makes the hexapod
`unavailable`, a stopped or faulted one `fault`: a pose_cmd is then rejected with the driver's
reason, and after the driver is back nothing moves until a new command (motion/pose_commander.py).
One timer at the control rate streams every hexapod's leg command and solves the forward
kinematics of every hexapod with new measurements in one batch.
"""
from __future__ import annotations

import json
import sys
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from hexapod_msgs_py.conversions import (
    MessageError,
    joint_state_to_lengths,
    lengths_to_joint_state,
    pose_msg_values,
    pose_to_stamped,
)
from hexapod_msgs_py.names import DEFAULT_HEXAPOD_NAMESPACE, DriverState, PoseStatus, Topics, join_topic
from hexapod_msgs_py.qos import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS, STATUS_QOS
from hexapod_msgs_py.status import DriverStatus, PoseCommandStatus
from hexapod_ros.driver.backend import CommandTimes
from hexapod_ros.errors import HexapodError
from hexapod_ros.kinematics import Hexapod
from hexapod_ros.motion.pose_commander import (
    CommandRejected,
    PoseCommandConfig,
    PoseCommander,
    describe_pose,
    plan_moves,
    target_from_message,
)
from hexapod_ros.nodes import local_link
from hexapod_ros.nodes.logs import ERROR, INFO, WARN, EventLog
from hexapod_ros.rotations import rpy_to_quaternion
from hexapod_ros.scheduling import ThreadTimes

#: Driver states whose refusal is latched until ~/recover (the hexapod goes to FAULT).
LATCHED_DRIVER_STATES = (DriverState.FAULT, DriverState.STOPPED)
TICK_TIMES_KEPT = 10_000  # control steps' durations kept for the benchmarks (~17 min at 10 Hz)
#: late control steps that ~/stats describes (the last ones: when, and where their time went)
LATE_STEPS_KEPT = 20


def _ro(text: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=True)


class _Hexapod:
    """The ROS side of one commanded hexapod."""

    def __init__(self, index: int, namespace: str, commander: PoseCommander) -> None:
        self.index = index
        self.namespace = namespace
        self.commander = commander
        self.new_lengths = False
        self.last_pose_time = -1e9
        self.published: PoseCommandStatus | None = None
        self.published_time = -1e9
        self.leg_pub = self.pose_pub = self.target_pub = self.status_pub = None
        self.driver_recover = None
        self.driver_rejection: str | None = None  # the driver's last refusal as last seen (None: none seen yet)
        self.joint_sub = None  # the DDS subscription of joint_states (None while the driver hands them over)
        self.joint_topic = ""
        self.link = None


class PoseCommandNode(Node):
    """See the module doc. Construct in-process (bringup, sector) or via `main()`."""

    def __init__(self, node_name: str = "pose_command", namespace: str = DEFAULT_HEXAPOD_NAMESPACE,
                 namespaces: list[str] | None = None, hexapod: Hexapod | None = None,
                 config: PoseCommandConfig | None = None, **kwargs):
        super().__init__(node_name, namespace=namespace, **kwargs)
        hexapod_path = self.declare_parameter("hexapod_config", "", _ro("hexapod YAML ('' = packaged default)")).value
        command_path = self.declare_parameter(
            "pose_command_config", "", _ro("pose-command YAML ('' = packaged default)")).value
        driver_name = self.declare_parameter(
            "driver_node", "driver", _ro("name of the driver node (for ~/recover)")).value
        listed = self.declare_parameter("namespaces", namespaces or [""], _ro(
            "namespaces of the hexapods commanded ('' = this node's own)")).value
        stats_period = float(self.declare_parameter("stats_period", 0.0, _ro(
            "[s] between ~/stats reports of the control step's timing (0 = none)")).value)
        self.hexapod = hexapod or Hexapod.from_config(hexapod_path or None)
        self.config = config or PoseCommandConfig.from_yaml(command_path or None)
        self._frames = self.hexapod.config.frames
        self._log = EventLog(self.get_logger())  # per-event lines, rate-limited (nodes/logs.py)
        own = self.get_namespace()
        self.hexapods: list[_Hexapod] = []
        for i, ns in enumerate(list(listed) or [""]):
            h = _Hexapod(i, ns or own, PoseCommander(self.hexapod, self.config))
            self._create_interfaces(h, driver_name)
            self.hexapods.append(h)
        self._diag_pub = self.create_publisher(DiagnosticArray, Topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.create_timer(self.config.control_period, self._on_tick)
        # [s] of the last control steps, for the benchmarks (bounded: a sector runs for days)
        self.tick_times: deque[float] = deque(maxlen=TICK_TIMES_KEPT)
        self.late_ticks = 0  # control steps that started more than one period late, or overran it
        self.ticks = 0
        self._next_tick = None
        self._window: list[float] = []
        # what kept the late steps: work, a wait for a CPU, or neither (scheduling.ThreadTimes)
        self.late_steps: deque[dict] = deque(maxlen=LATE_STEPS_KEPT)
        self._thread_times = ThreadTimes()
        self._after_last_step: tuple[float, float] | None = None
        self._pending: list[tuple[_Hexapod, np.ndarray]] = []  # pose_cmds for the next control step
        if stats_period > 0:
            self._stats_pub = self.create_publisher(String, "~/stats", STATUS_QOS)
            self.create_timer(stats_period, self._publish_stats)
        for h in self.hexapods:
            self._publish_status(h, force=True)
        first = self.hexapods[0].namespace.rstrip("/")
        more = f" and {len(self.hexapods) - 1} more" if len(self.hexapods) > 1 else ""
        self.get_logger().info(f"ready: {first}/{Topics.POSE_CMD}{more} in frame {self._frames.base!r} "
                               f"(absolute) or {self._frames.home!r} (from home)")

    def _create_interfaces(self, h: _Hexapod, driver_name: str) -> None:
        ns, i = h.namespace, h.index
        h.leg_pub = self.create_publisher(JointState, join_topic(ns, Topics.LEG_CMD), COMMAND_QOS)
        h.pose_pub = self.create_publisher(PoseStamped, join_topic(ns, Topics.POSE), STATE_QOS)
        h.target_pub = self.create_publisher(PoseStamped, join_topic(ns, Topics.TARGET), STATUS_QOS)
        h.status_pub = self.create_publisher(DiagnosticStatus, join_topic(ns, Topics.STATUS), STATUS_QOS)
        self.create_subscription(PoseStamped, join_topic(ns, Topics.POSE_CMD), lambda m: self._on_pose_cmd(h, m),
                                 COMMAND_QOS)
        # joint_states from DDS, or straight from the driver when it runs in this process
        h.joint_topic = join_topic(ns, Topics.JOINT_STATES)
        h.link = local_link.Consumer(lambda m: self._on_joint_states(h, m), lambda: self._unsubscribe(h),
                                     lambda: self._subscribe(h))
        if not local_link.consume(local_link.JOINT_STATES, self.context, ns, h.link):
            self._subscribe(h)
        local_link.produce(local_link.LEG_CMD, self.context, ns, self)
        self.create_subscription(DiagnosticStatus, join_topic(ns, Topics.DRIVER_STATUS),
                                 lambda m: self._on_driver_status(h, m), STATUS_QOS)
        services = f"{ns.rstrip('/')}/{self.get_name()}"
        self.create_service(Trigger, f"{services}/stop", lambda q, r: self._on_stop(h, r))
        self.create_service(Trigger, f"{services}/home", lambda q, r: self._on_home(h, r))
        self.create_service(Trigger, f"{services}/recover", lambda q, r: self._on_recover(h, r))
        h.driver_recover = self.create_client(Trigger, f"{ns.rstrip('/')}/{driver_name}/recover")
        del i

    def _subscribe(self, h: _Hexapod) -> None:
        if h.joint_sub is None:
            h.joint_sub = self.create_subscription(JointState, h.joint_topic, lambda m: self._on_joint_states(h, m),
                                                   STATE_QOS)

    def _unsubscribe(self, h: _Hexapod) -> None:
        if h.joint_sub is not None:
            self.destroy_subscription(h.joint_sub)
            h.joint_sub = None

    def destroy_node(self):
        for h in self.hexapods:
            local_link.withdraw(local_link.JOINT_STATES, self.context, h.namespace, h.link)
            local_link.retire(local_link.LEG_CMD, self.context, h.namespace, self)
        self._thread_times.close()
        return super().destroy_node()

    def commander(self, index: int = 0) -> PoseCommander:
        return self.hexapods[index].commander

    # ------------------------------------------------------------------ inputs
    def _on_pose_cmd(self, h: _Hexapod, msg: PoseStamped) -> None:
        now = time.monotonic()
        position, quaternion = pose_msg_values(msg.pose)
        try:
            target = target_from_message(self.hexapod, position, quaternion, msg.header.frame_id,
                                         self.config.quaternion_norm_tolerance)
            h.commander.admit()  # a state that refuses every command refuses it now, not later
        except (CommandRejected, HexapodError) as exc:
            self._rejected(h, exc)
            return
        if len(self.hexapods) > 1:
            # Many hexapods (a sector): the next control step plans every pose_cmd that came
            # meanwhile in one batch (motion.pose_commander.plan_moves), streams their first
            # samples with every other hexapod's (one batch per bus) and publishes the changed
            # statuses in one /diagnostics array, at most one period later. The manager commands
            # a whole sector at once: 81 pose_cmds each planned, written to the bus and published
            # on arrival held a sector's control step back by a fifth of its thread (profiled)
            self._pending.append((h, target))
            return
        move = plan_moves([(h.commander, target)], now)[0]
        if isinstance(move, CommandRejected):
            self._rejected(h, move)
            return
        self._stream(h, now)  # the first sample now, before anything not on the way to the bus
        # (rclpy's logger finds its caller with `inspect`, ~1 ms a call on an idle core: it comes
        # after the first sample, off the pose_cmd -> first frame path; profiled)
        self._accepted(h, target, move.duration)
        self._publish_status(h, force=True)

    def _rejected(self, h: _Hexapod, exc: Exception) -> None:
        h.commander.reject(str(exc))
        self._log(WARN, "rejected", f"{h.namespace}: pose_cmd rejected: {exc}")
        if len(self.hexapods) == 1:  # many: the control step publishes the changed statuses
            self._publish_status(h, force=True)

    def _accepted(self, h: _Hexapod, target: np.ndarray, duration: float,
                  publications: list | None = None) -> None:
        msg = pose_to_stamped(target[:3], rpy_to_quaternion(target[3:]), self._frames.base,
                              self.get_clock().now().to_msg())
        if publications is None:
            h.target_pub.publish(msg)
        else:
            publications.append((h.target_pub, msg))
        self._log(INFO, "moving", f"{h.namespace}: moving to {describe_pose(target)} in {duration:.3f} s")

    def _drop_pending(self, h: _Hexapod, why: str) -> None:
        """A stop, home or recover of `h`, or a change of what its driver executes, comes after
        the pose_cmds still waiting for the control step: they are dropped (said), never started
        after it."""
        kept = [(p, t) for p, t in self._pending if p is not h]
        if len(kept) != len(self._pending):
            dropped = len(self._pending) - len(kept)
            self._pending = kept
            self._log(WARN, "dropped", f"{h.namespace}: {dropped} pose_cmd(s) not started: {why}")

    def _start_pending(self, now: float, publications: list) -> None:
        """The pose_cmds since the last control step, planned in one batch (per hexapod in the
        order they came: a second one for the same hexapod is planned after the first)."""
        pending, self._pending = self._pending, []
        while pending:
            batch, later, seen = [], [], set()
            for h, target in pending:
                (later if h.index in seen else batch).append((h, target))
                seen.add(h.index)
            for (h, target), move in zip(batch, plan_moves([(h.commander, t) for h, t in batch], now)):
                if isinstance(move, CommandRejected):
                    self._rejected(h, move)
                else:
                    self._accepted(h, target, move.duration, publications)
            pending = later

    def _on_joint_states(self, h: _Hexapod, msg: JointState) -> None:
        try:
            lengths = joint_state_to_lengths(msg)
        except MessageError as exc:
            self._log(WARN, "joint_states", f"{h.namespace}: joint_states ignored: {exc}")
            return
        c = h.commander
        # the same lengths give the same pose: the forward kinematics runs only when they change
        h.new_lengths = h.new_lengths or c.last_lengths is None or not np.array_equal(lengths, c.last_lengths)
        c.measured(lengths, time.monotonic())

    def _on_driver_status(self, h: _Hexapod, msg: DiagnosticStatus) -> None:
        status = DriverStatus.from_msg(msg)
        refused, h.driver_rejection = (status.last_rejection != h.driver_rejection
                                       and bool(status.last_rejection)), status.last_rejection
        if refused and h.commander.state == PoseStatus.MOVING and status.accepts_motion:
            # the driver refused a leg command of this move: nothing more is streamed into refusals
            h.commander.fault(f"the driver refused a leg command: {status.last_rejection}")
            self._log(ERROR, "refused", f"{h.namespace}: fault: {h.commander.reason}")
            self._publish_status(h, force=True)
        latched = status.state in LATCHED_DRIVER_STATES or (not status.link_up and status.state != DriverState.INACTIVE)
        if h.commander.driver_changed(status.state, status.accepts_motion, status.refusal(), latched, status.link_up):
            self._drop_pending(h, f"the driver is {status.state} since")
            c = h.commander
            text = f"{h.namespace}: {c.state}: {c.reason}" if c.reason else f"{h.namespace}: {c.state}"
            self._log(ERROR if c.state == PoseStatus.FAULT else WARN, c.state, text)
            self._publish_status(h, force=True)

    # ------------------------------------------------------------------ control step
    def _flush_drivers(self, drivers: dict) -> tuple[float, CommandTimes | None] | None:
        """The local drivers have this step's leg commands: each sends them as one batch. Returns
        the slowest one's time and its own account of it (what its flush returned), or None."""
        slowest = None
        for driver in drivers.values():
            if driver.flush is not None:
                t = time.monotonic()
                times = driver.flush()
                took = time.monotonic() - t
                if slowest is None or took > slowest[0]:
                    slowest = (took, times)
        return slowest

    def _stream(self, h: _Hexapod, now: float, step: tuple[dict, list] | None = None) -> None:
        """The leg command of `h` at `now`, if any. A local driver gets it in hand and sends it
        before it is published for the observers (a publish is ~0.1-0.5 ms the bus need not wait
        for); with `step` (drivers, publications: one control step of many hexapods) the caller
        flushes every driver once, then publishes."""
        # a driver in this process says up to when it has delivered; over DDS, what arrived
        # while this process stalled waits in the middleware and is taken before this timer
        driver_node = local_link.producer_of(local_link.JOINT_STATES, self.context, h.namespace)
        lengths = h.commander.tick(now, driver_node.delivered_until() if driver_node is not None else None)
        if lengths is None:
            return
        msg = lengths_to_joint_state(lengths, self.get_clock().now().to_msg())
        driver = local_link.consumer_of(local_link.LEG_CMD, self.context, h.namespace)
        if driver is not None:  # the driver of this hexapod runs in this process: in hand
            driver.deliver(msg)
        if step is None:
            if driver is not None:
                self._flush_drivers({id(driver): driver})
            h.leg_pub.publish(msg)  # for every observer (and the driver, when it runs elsewhere)
        else:
            drivers, publications = step
            if driver is not None:
                drivers[id(driver)] = driver
            publications.append((h.leg_pub, msg))

    def _on_tick(self) -> None:
        """One control step: every hexapod's leg command, one batch of forward kinematics, the
        statuses due. Late: it started a whole period after it was due, or took longer than one."""
        t0 = time.monotonic()
        at_start = self._thread_times.read()
        period = self.config.control_period
        due = self._next_tick
        late = due is not None and t0 - due > period
        self._next_tick = (self._next_tick or t0) + period
        if self._next_tick < t0:  # fell behind: count it once, do not try to catch up
            self._next_tick = t0 + period
        drivers: dict = {}
        publications: list = []
        if self._pending:
            self._start_pending(t0, publications)
        planned = time.monotonic()
        for h in self.hexapods:
            self._stream(h, t0, (drivers, publications))
        streamed = time.monotonic()
        slowest_bus = self._flush_drivers(drivers)
        flushed = time.monotonic()  # this step's frames are written
        for publisher, msg in publications:
            publisher.publish(msg)
        self._estimate(t0)
        published = [m for m in (self._publish_status(h, diagnostics=False) for h in self.hexapods) if m is not None]
        self._publish_diagnostics(published)
        dt = time.monotonic() - t0
        at_end = self._thread_times.read()
        self.ticks += 1
        if late or dt > period:
            self.late_ticks += 1
            self.late_steps.append(self._describe_late(t0, dt, (planned, streamed, flushed), due, at_start, at_end,
                                                       slowest_bus))
        self._after_last_step = at_end
        self.tick_times.append(dt)
        self._window.append(dt)

    def _describe_late(self, t0: float, dt: float, phases: tuple[float, float, float], due: float | None,
                       at_start, at_end, slowest_bus: tuple[float, CommandTimes | None] | None) -> dict:
        """A late step for ~/stats: when (wall clock), how late it started, how long it took and its
        phases (the new moves planned, every hexapod's sample streamed, the drivers' frames
        written: `frames_written_after_s` is the sum), of its time (and of the gap before it)
        how much was on a CPU and how much waiting for one (the rest was asleep: the GIL, a lock,
        I/O), and its slowest bus write with that driver's parts of it."""
        planned, streamed, flushed = phases
        row = {"at": round(time.time() - (time.monotonic() - t0), 3),
               "started_late_s": round(max(0.0, t0 - due), 4) if due is not None else 0.0, "step_s": round(dt, 4),
               "planning_s": round(planned - t0, 4), "streaming_s": round(streamed - planned, 4),
               "writing_frames_s": round(flushed - streamed, 4), "frames_written_after_s": round(flushed - t0, 4)}
        if at_start is not None and at_end is not None:
            row["on_cpu_s"] = round(at_end[0] - at_start[0], 4)
            row["waiting_for_cpu_s"] = round(at_end[1] - at_start[1], 4)
            if self._after_last_step is not None:
                row["waiting_for_cpu_before_s"] = round(at_start[1] - self._after_last_step[1], 4)
        if slowest_bus is not None:
            took, times = slowest_bus
            row["slowest_bus_write"] = {"took_s": round(took, 4), **(times.parts() if times is not None else {})}
        return row

    def _publish_stats(self) -> None:
        """~/stats: JSON of `take_stats()`."""
        self._stats_pub.publish(String(data=json.dumps(self.take_stats())))

    def take_stats(self) -> dict:
        """The control steps since the last call (p50, p99, max; the window starts again), the
        totals, and the last late steps (`_describe_late`)."""
        window, self._window = sorted(self._window), []
        pick = lambda q: window[min(len(window) - 1, int(q * len(window)))] if window else 0.0  # noqa: E731
        moving = sum(1 for h in self.hexapods if h.commander.state == PoseStatus.MOVING)
        return {"node": self.get_fully_qualified_name(), "hexapods": len(self.hexapods), "moving": moving,
                "control_period_s": self.config.control_period, "steps_total": self.ticks, "late_total": self.late_ticks,
                "step_p50_s": pick(0.5), "step_p99_s": pick(0.99), "step_max_s": window[-1] if window else 0.0,
                "window_steps": len(window), "late_recent": list(self.late_steps)}

    def _estimate(self, now: float) -> None:
        """One forward-kinematics call for every hexapod whose measured lengths changed; poses are
        published when they change, and once per status period unchanged."""
        ready = [h for h in self.hexapods if h.new_lengths and h.commander.last_lengths is not None]
        stamp = None
        for h in self.hexapods:  # unchanged poses: refreshed at the status period
            c = h.commander
            if not h.new_lengths and c.estimate is not None and now - h.last_pose_time >= self.config.status_period \
                    and not (not c.driver_executes and c.driver_state == DriverState.NOT_HOMED):
                stamp = stamp or self.get_clock().now().to_msg()
                h.last_pose_time = now
                h.pose_pub.publish(pose_to_stamped(c.estimate[:3], rpy_to_quaternion(c.estimate[3:]),
                                                   self._frames.base, stamp))
        if not ready:
            return
        lengths = np.array([h.commander.last_lengths for h in ready])
        guesses = np.array([h.commander.estimate if h.commander.estimate is not None else self.hexapod.home_pose
                            for h in ready])
        sol = self.hexapod.forward_solve(lengths, guesses)
        stamp = stamp or self.get_clock().now().to_msg()
        for k, h in enumerate(ready):
            h.new_lengths = False
            c = h.commander
            if not sol.ok[k]:
                c.last_rejection = f"pose estimate failed: {sol.reasons[k]}"
                continue
            before = c.state
            pose = c.accept_estimate(sol.poses[k])
            if c.state != before:  # the first measured pose made it available
                self._log(INFO, c.state, f"{h.namespace}: {c.state}")
                self._publish_status(h, force=True)
            if not c.driver_executes and c.driver_state == DriverState.NOT_HOMED:
                continue  # counters without a zero: no pose to report
            h.last_pose_time = now
            h.pose_pub.publish(pose_to_stamped(pose[:3], rpy_to_quaternion(pose[3:]), self._frames.base, stamp))

    # ------------------------------------------------------------------ services
    def _on_stop(self, h: _Hexapod, response):
        self._drop_pending(h, "stop requested since")
        h.commander.stop(time.monotonic())
        response.success, response.message = True, "stopped"
        self._publish_status(h, force=True)
        return response

    def _on_home(self, h: _Hexapod, response):
        self._drop_pending(h, "home requested since")
        now = time.monotonic()
        try:
            move = h.commander.home(now)
        except (CommandRejected, HexapodError) as exc:
            response.success, response.message = False, str(exc)
            return response
        self._stream(h, now)
        response.success, response.message = True, f"homing, {move.duration:.3f} s"
        self._publish_status(h, force=True)
        return response

    def _on_recover(self, h: _Hexapod, response):
        self._drop_pending(h, "recover requested since")
        if h.driver_recover.service_is_ready():
            future = h.driver_recover.call_async(Trigger.Request())
            future.add_done_callback(lambda f: self._driver_recovered(h, f))
            response.success, response.message = True, "recovery requested from the driver"
        else:
            h.commander.recover()
            response.success, response.message = True, "recovered (no driver recover service)"
        self._publish_status(h, force=True)
        return response

    def _driver_recovered(self, h: _Hexapod, future) -> None:
        result = future.result()
        if result is not None and result.success:
            h.commander.recover()
        else:
            reason = result.message if result is not None else "no answer"
            h.commander.last_rejection = f"driver recovery failed: {reason}"
            self._log(ERROR, "recovery", f"{h.namespace}: driver recovery failed: {reason}")
        self._publish_status(h, force=True)

    # ------------------------------------------------------------------ outputs
    def status_of(self, index: int = 0) -> PoseCommandStatus:
        c = self.hexapods[index].commander
        return PoseCommandStatus(c.state, c.reason, c.last_rejection, c.driver_state)

    def _publish_status(self, h: _Hexapod, force: bool = False, diagnostics: bool = True) -> DiagnosticStatus | None:
        """Publish the hexapod's status if it changed or its period is due (or `force`); also in
        /diagnostics unless the caller gathers several into one array. Returns what it sent."""
        status = self.status_of(h.index)
        now = time.monotonic()
        if not force and status == h.published and now - h.published_time < self.config.status_period:
            return None
        h.published, h.published_time = status, now
        msg = status.to_msg(f"{h.namespace.rstrip('/')}/{self.get_name()}", h.namespace)
        h.status_pub.publish(msg)
        if diagnostics:
            self._publish_diagnostics([msg])
        return msg

    def _publish_diagnostics(self, statuses: list[DiagnosticStatus]) -> None:
        if statuses:
            array = DiagnosticArray(status=statuses)
            array.header.stamp = self.get_clock().now().to_msg()
            self._diag_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    """`ros2 run hexapod_ros pose_command_node [--ros-args ...]`."""
    from hexapod_ros.nodes.spinning import spin_node

    return spin_node(PoseCommandNode, args)


if __name__ == "__main__":
    sys.exit(main())
