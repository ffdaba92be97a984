"""The driver node end to end: real rclpy over DDS (loopback, own domain), the real python-can
`slcan` interface, and `hexapod-ros sim-driver` as its own process behind a pseudo-terminal.

Expected step counts come from the formula n = sign * round((q - q0 - offset) / step) written
here; the simulator's control socket tells what the controllers were really commanded."""
from __future__ import annotations

import json
import math
import select
import sys
import threading
import time

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from helpers import Spinner, wait_for
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Int32MultiArray
from std_srvs.srv import SetBool, Trigger

from hexapod_msgs_py.names import ACTUATOR_NAMES
from hexapod_msgs_py.qos import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS, STATUS_QOS
from hexapod_ros.nodes.driver_node import DriverNode
from hexapod_ros.sim.server import send_control

pytestmark = pytest.mark.ros

NS = "/hx"
H0, L0, STEP = 0.25, 0.15, 2e-6  # config/hexapod.yaml defaults
HOME = [H0] * 3 + [L0] * 3
TIMEOUT = 15.0  # [s] generous bound for events on a busy 2-core machine

FAST = {  # supervision times short enough for the fault paths to resolve quickly, long enough for a
    # simulator process of its own on a loaded 2-core machine (stress-ng beside the suite)
    # (ack_timeout x max_retries beyond the watchdog: total silence trips the watchdog first)
    "watchdog_timeout": 1.0, "heartbeat_timeout": 2.0, "ack_timeout": 0.4, "max_retries": 3,
    "diagnostics_period": 0.2, "reconnect_period": 0.2, "configure_timeout": 10.0,
    "max_target_jump": 0.05,  # these tests send single leg commands far from where the axes stand
}


def read_line(proc, timeout=30.0):
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    assert ready, "no output from the process"
    line = proc.stdout.readline()
    assert line, f"process exited: {proc.stderr.read() if proc.poll() is not None else ''}"
    return line.strip()


class Rig:
    """A simulator process, an in-process DriverNode and a probe node, spun in one thread."""

    def __init__(self, processes, tmp_path, context, sim_args=(), overrides=None, start=True):
        self.processes, self.context = processes, context
        self.link = tmp_path / "bus0"
        self.control = tmp_path / "ctl.sock"
        self.sim_args = ["--status-rate", "50", *sim_args]
        self.sim = self.start_sim()
        params = {"transport.channel": str(self.link), **FAST, **(overrides or {})}
        self.node = DriverNode(namespace=NS, overrides=params, context=context)
        self.probe = rclpy.create_node("probe", namespace=NS, context=context)
        self.lock = threading.Lock()
        self.joint_states: list[JointState] = []
        self.steps: list[list[int]] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.driver_status: list[DiagnosticStatus] = []
        self.leg_pub = self.probe.create_publisher(JointState, "leg_cmd", COMMAND_QOS)
        self.probe.create_subscription(JointState, "joint_states", self._keep(self.joint_states), STATE_QOS)
        self.probe.create_subscription(Int32MultiArray, "step_states",
                                       lambda m: self._keep(self.steps)(list(m.data)), STATE_QOS)
        self.probe.create_subscription(DiagnosticArray, "/diagnostics", self._keep(self.diagnostics),
                                       DIAGNOSTICS_QOS)
        self.probe.create_subscription(DiagnosticStatus, "driver_status", self._keep(self.driver_status),
                                       STATUS_QOS)
        self.clients = {name: self.probe.create_client(kind, f"{NS}/driver/{name}")
                        for name, kind in (("home", Trigger), ("stop", Trigger), ("recover", Trigger),
                                           ("enable", SetBool))}
        self.spinner = Spinner(context, self.node, self.probe)
        if start:
            assert self.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert self.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
            self.wait_connected()
            # activation enabled every axis; let those commands land before the test begins
            assert wait_for(lambda: all(a["enabled"] for a in self.sim_state()["axes"].values()), TIMEOUT)

    def start_sim(self, *extra):
        proc = self.processes.hexapod_ros("sim-driver", "--link", str(self.link), "--control", str(self.control),
                                          *self.sim_args, *extra)
        assert read_line(proc) == str(self.link)
        return proc

    def _keep(self, store):
        def callback(msg):
            with self.lock:
                store.append(msg)
                del store[:-200]
        return callback

    def wait_connected(self):
        assert wait_for(lambda: self.leg_pub.get_subscription_count() >= 1, TIMEOUT)
        assert wait_for(lambda: len(self.joint_states) > 0, TIMEOUT)

    def close(self):
        try:
            self.node.stop_io()
        finally:
            self.spinner.stop()
            self.node.destroy_node()
            self.probe.destroy_node()

    # -- helpers -------------------------------------------------------------------------------
    def sim_state(self, hexapod=1) -> dict:
        reply = send_control(self.control, f"state hexapod={hexapod}")
        assert reply.startswith("ok "), reply
        return json.loads(reply[3:])

    def ctl(self, line: str) -> str:
        reply = send_control(self.control, line)
        assert reply.startswith("ok"), reply
        return reply

    def send(self, lengths, names=ACTUATOR_NAMES, stamp="now"):
        msg = JointState()
        msg.name = list(names)
        msg.position = [float(v) for v in lengths]
        if stamp == "now":
            msg.header.stamp = self.probe.get_clock().now().to_msg()
        elif stamp is not None:
            msg.header.stamp = stamp
        self.leg_pub.publish(msg)

    def call(self, name, data=None):
        client = self.clients[name]
        assert client.wait_for_service(timeout_sec=TIMEOUT)
        request = client.srv_type.Request()
        if data is not None:
            request.data = data
        future = client.call_async(request)
        assert wait_for(future.done, TIMEOUT)
        return future.result()

    def state(self) -> str:
        return self.node.snapshot()["state"]

    def wait_state(self, state: str, timeout=TIMEOUT) -> bool:
        return wait_for(lambda: self.state() == state, timeout)

    def commands_received(self) -> list[int]:
        return [a["commands_received"] for a in self.sim_state()["axes"].values()]

    def wait_steps(self, expected, timeout=TIMEOUT) -> bool:
        def done():
            axes = self.sim_state()["axes"]
            return all(axes[n]["steps"] == e and axes[n]["state"] == "IDLE" for n, e in zip(ACTUATOR_NAMES, expected))
        return wait_for(done, timeout, interval=0.05)

    def latest_joint_state(self) -> list[float]:
        with self.lock:
            return list(self.joint_states[-1].position)

    def driver_diag(self) -> DiagnosticStatus | None:
        with self.lock:
            for array in reversed(self.diagnostics):
                for status in array.status:
                    if status.name.endswith(": driver"):
                        return status
        return None

    def diag(self, suffix: str) -> DiagnosticStatus | None:
        with self.lock:
            for array in reversed(self.diagnostics):
                for status in array.status:
                    if status.name.endswith(suffix):
                        return status
        return None


@pytest.fixture
def rig(processes, tmp_path, rclpy_context):
    made = []

    def make(**kwargs):
        made.append(Rig(processes, tmp_path, rclpy_context, **kwargs))
        return made[-1]

    try:
        yield make
    finally:
        for r in made:
            r.close()


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_lengths_arrive_as_step_counts_and_come_back_as_joint_states(rig):
    r = rig()
    q = [H0 + 0.0012345, H0 - 0.0007, H0 + 0.0000031, L0 + 0.004, L0 - 0.0051, L0]
    expected = [round((qk - q0) / STEP) for qk, q0 in zip(q, HOME)]
    r.send(q)
    assert r.wait_steps(expected)
    axes = r.sim_state()["axes"]
    assert [axes[n]["last_command"]["target_steps"] for n in ACTUATOR_NAMES] == expected
    assert {axes[n]["last_command"]["speed_limit"] for n in ACTUATOR_NAMES} == {math.floor(0.02 / STEP)}
    measured = [q0 + n * STEP for q0, n in zip(HOME, expected)]
    assert wait_for(lambda: all(abs(a - b) < 1e-12 for a, b in zip(r.latest_joint_state(), measured)), TIMEOUT)
    assert wait_for(lambda: r.steps and r.steps[-1] == expected, TIMEOUT)
    with r.lock:
        assert list(r.joint_states[-1].name) == list(ACTUATOR_NAMES)
    assert wait_for(lambda: r.diag(": axis v1") is not None and r.diag(": axis v1").level == DiagnosticStatus.OK,
                    TIMEOUT)
    bus = values(r.diag(": bus"))
    assert int(bus["frames_sent"]) >= 12 and int(bus["frames_received"]) > 0 and bus["commands_accepted"] == "1"


def test_joint_states_are_stamped_when_the_bus_brought_them_even_when_published_late(rig):
    """Measurements that waited for a held-up executor go out in a burst: each is stamped with the
    time of its read (on the node's clock), not with the time of the burst."""
    r = rig()
    marked: list[JointState] = []
    r.probe.create_subscription(JointState, "joint_states",
                                lambda m: marked.append(m) if abs(m.position[0] - 0.2) < 0.01 else None, STATE_QOS)
    assert wait_for(lambda: r.node.count_subscribers(f"{NS}/joint_states") >= 2, TIMEOUT)
    read_at = time.time() - 0.8  # two rounds read 0.8 s and 0.5 s ago, handed over only now
    r.node.on_measured(0, [0.2] * 3 + [0.1] * 3, [0] * 6, read_at)
    r.node.on_measured(0, [0.201] * 3 + [0.1] * 3, [1] * 6, read_at + 0.3)
    assert wait_for(lambda: len(marked) == 2, TIMEOUT)
    first, second = (m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in marked)
    assert abs(first - read_at) < 0.1 and abs(second - first - 0.3) < 0.1  # not both at the burst's time
    with r.lock:  # and the live ones: stamped no later than they arrived, and recent
        latest = r.joint_states[-1].header.stamp
    assert 0.0 <= time.time() - (latest.sec + 1e-9 * latest.nanosec) < TIMEOUT


def test_sign_and_zero_offset_per_axis(rig):
    signs = [-1, 1, 1, 1, 1, -1]
    offsets = [1e-4, 0, -2e-5, 0, 0, 3e-4]  # ints among the doubles are taken as doubles
    r = rig(overrides={"axes.sign": signs, "axes.zero_offset": offsets, "heartbeat_timeout": 1})
    q = [H0 + 0.002, H0 + 0.001, H0, L0 - 0.003, L0, L0 + 0.0011]
    expected = [s * round((qk - q0 - off) / STEP) for s, qk, q0, off in zip(signs, q, HOME, offsets)]
    r.send(q)
    assert r.wait_steps(expected)
    assert wait_for(lambda: all(abs(a - b) <= STEP / 2 for a, b in zip(r.latest_joint_state(), q)), TIMEOUT)


def test_commands_while_inactive_are_refused_never_queued(rig):
    r = rig(start=False)
    assert r.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    r.wait_connected()
    r.send([H0 + 0.003] * 3 + [L0] * 3)
    assert wait_for(lambda: r.node.snapshot()["stats"].get("commands_rejected") == 1, TIMEOUT)
    assert "not active" in r.node.snapshot()["last_rejection"]
    assert r.commands_received() == [0] * 6
    assert r.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    # activation enables every axis where it stands; the refused command never fires later
    assert wait_for(lambda: r.commands_received() == [1] * 6, TIMEOUT)
    axes = r.sim_state()["axes"]
    assert all(a["last_command"]["target_steps"] == 0 and a["enabled"] for a in axes.values())
    assert r.call("stop").success  # still answered (and latched) after activation
    assert r.node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert wait_for(lambda: not any(a["enabled"] for a in r.sim_state()["axes"].values()), TIMEOUT)
    r.send([H0] * 3 + [L0] * 3)
    assert wait_for(lambda: r.node.snapshot()["stats"]["commands_rejected"] == 2, TIMEOUT)
    assert r.node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    # cleanup closed the bus: the simulator's adapter channel is closed again
    assert wait_for(lambda: not json.loads(r.ctl("hosts")[3:])[0]["open"], TIMEOUT)


def test_bad_inputs_are_refused_with_a_reason_and_nothing_is_sent(rig):
    r = rig()
    before = r.commands_received()
    now = r.probe.get_clock().now()
    stale = (now - rclpy.duration.Duration(seconds=2.0)).to_msg()
    future = (now + rclpy.duration.Duration(seconds=2.0)).to_msg()
    cases = [
        ([math.nan, H0, H0, L0, L0, L0], ACTUATOR_NAMES, "now", "non-finite"),
        ([H0, H0, H0, math.inf, L0, L0], ACTUATOR_NAMES, "now", "non-finite"),
        ([H0 + 0.026, H0, H0, L0, L0, L0], ACTUATOR_NAMES, "now", "outside its stroke"),
        ([H0, H0, H0, L0, L0, L0 - 0.031], ACTUATOR_NAMES, "now", "outside its stroke"),
        ([H0, H0, H0, L0, L0, L0], ["v1", "v2", "v3", "h1", "h2", "x9"], "now", "unknown name"),
        ([H0, H0, H0, L0, L0], ACTUATOR_NAMES[:5], "now", "missing"),
        ([H0, H0, H0, L0, L0, L0, L0], list(ACTUATOR_NAMES) + ["h4"], "now", "unknown name"),
        ([H0, H0, H0, L0, L0], ACTUATOR_NAMES, "now", "names but"),
        ([H0, H0, H0, L0, L0, L0], ACTUATOR_NAMES, stale, "stale stamp"),
        ([H0, H0, H0, L0, L0, L0], ACTUATOR_NAMES, future, "in the future"),
        ([H0, H0, H0, L0, L0, L0], ACTUATOR_NAMES, None, "zero stamp"),
    ]
    for count, (lengths, names, stamp, reason) in enumerate(cases, start=1):
        r.send(lengths, names=names, stamp=stamp)
        assert wait_for(lambda count=count: r.node.snapshot()["stats"]["commands_rejected"] == count, TIMEOUT), reason
        assert reason in r.node.snapshot()["last_rejection"]
        assert wait_for(lambda reason=reason: r.driver_diag() is not None and reason in values(r.driver_diag())["last_rejection"],
                        TIMEOUT)
    assert r.commands_received() == before
    assert r.state() == "ready"


def test_emergency_stop_while_moving_then_recover_holds_position(rig):
    r = rig(overrides={"speed_limit": 0.002})  # 1000 steps/s: a 10 mm move takes 5 s
    r.send([H0 + 0.01] * 3 + [L0 + 0.01] * 3)
    assert wait_for(lambda: all(a["state"] == "MOVING" and a["steps"] > 50
                                for a in r.sim_state()["axes"].values()), TIMEOUT)
    response = r.call("stop")
    assert response.success
    assert wait_for(lambda: all(a["state"] == "ESTOP" for a in r.sim_state()["axes"].values()), TIMEOUT)
    held = [a["steps"] for a in r.sim_state()["axes"].values()]
    assert all(0 < s < 5000 for s in held)
    assert r.state() == "stopped"
    r.send([H0] * 3 + [L0] * 3)
    assert wait_for(lambda: "~/stop" in r.node.snapshot()["last_rejection"], TIMEOUT)
    assert r.call("recover").success and r.state() == "ready"
    assert wait_for(lambda: all(a["state"] == "IDLE" for a in r.sim_state()["axes"].values()), TIMEOUT)
    axes = r.sim_state()["axes"]
    # recovery told every axis to stay where it stopped: nothing resumed the old move
    assert [a["steps"] for a in axes.values()] == held
    assert [a["last_command"]["target_steps"] for a in axes.values()] == held
    q = [H0 + 0.001] * 3 + [L0] * 3
    r.send(q)
    assert r.wait_steps([500] * 3 + [0] * 3)


@pytest.mark.parametrize("fault, reason, axis", [
    ("stall axis=v2", "v2: stall", "v2"),
    ("limit axis=h1 side=high", "h1: limit switch hit (high)", "h1"),
])
def test_axis_faults_stop_the_hexapod_and_need_recover(rig, fault, reason, axis):
    r = rig()
    r.ctl(f"fault {fault}")
    r.send([H0 + 0.002] * 3 + [L0 + 0.002] * 3)
    assert r.wait_state("fault")
    assert reason in r.node.snapshot()["faults"]
    assert wait_for(lambda: r.sim_state()["estops_received"] >= 1, TIMEOUT)
    assert wait_for(lambda: all(a["state"] in ("ESTOP", "FAULT") for a in r.sim_state()["axes"].values()), TIMEOUT)
    assert wait_for(lambda: r.diag(f": axis {axis}") is not None
                    and r.diag(f": axis {axis}").level == DiagnosticStatus.ERROR, TIMEOUT)
    assert r.driver_diag().level == DiagnosticStatus.ERROR or wait_for(
        lambda: r.driver_diag().level == DiagnosticStatus.ERROR, TIMEOUT)
    received = r.commands_received()
    r.send([H0] * 3 + [L0] * 3)
    assert wait_for(lambda: "~/recover" in r.node.snapshot()["last_rejection"], TIMEOUT)
    assert r.commands_received() == received
    r.ctl("clear all")
    held = [a["steps"] for a in r.sim_state()["axes"].values()]
    assert r.call("recover").success and r.state() == "ready"
    assert wait_for(lambda: all(a["state"] == "IDLE" and not a["faults"] for a in r.sim_state()["axes"].values()),
                    TIMEOUT)
    assert [a["steps"] for a in r.sim_state()["axes"].values()] == held


def test_missed_steps_show_as_following_error(rig):
    r = rig()
    r.send([H0 + 0.001] * 3 + [L0] * 3)
    assert r.wait_steps([500] * 3 + [0] * 3)
    r.ctl("fault missed-steps axis=v3 count=40")
    assert r.wait_state("fault")
    assert "v3: following error -40 steps at rest" in r.node.snapshot()["faults"]


def test_controller_reset_requires_recover_then_homing(rig):
    r = rig()
    r.send([H0 + 0.001] * 3 + [L0] * 3)
    assert r.wait_steps([500] * 3 + [0] * 3)
    r.ctl("fault reset")
    assert r.wait_state("fault")
    faults = " ".join(r.node.snapshot()["faults"])
    assert "restarted" in faults or "controller reset" in faults
    assert r.call("recover").success
    r.send([H0] * 3 + [L0] * 3)
    assert wait_for(lambda: "not homed" in r.node.snapshot()["last_rejection"], TIMEOUT)
    assert r.call("home").success
    assert r.wait_state("ready")
    axes = r.sim_state()["axes"]
    assert all(a["homed"] and a["steps"] == 0 and a["position"] == 0.0 for a in axes.values())
    r.send([H0 + 0.0002] * 3 + [L0] * 3)
    assert r.wait_steps([100] * 3 + [0] * 3)


def test_lost_heartbeat_faults_and_recover_waits_for_it(rig):
    r = rig()
    r.ctl("fault heartbeat-loss")
    assert r.wait_state("fault")
    assert any("heartbeat lost" in f for f in r.node.snapshot()["faults"])
    response = r.call("recover")
    assert not response.success and "heartbeat" in response.message
    r.ctl("clear heartbeat-loss")
    assert wait_for(lambda: r.call("recover").success, TIMEOUT)
    assert r.state() == "ready"


def test_silent_controllers_trip_the_watchdog_and_reconnection_needs_recover(rig):
    r = rig()
    r.ctl("fault silence")
    assert r.wait_state("fault")
    assert any("watchdog" in f for f in r.node.snapshot()["faults"])
    assert wait_for(lambda: r.diag(": axis h3") is not None and r.diag(": axis h3").level == DiagnosticStatus.ERROR,
                    TIMEOUT)
    r.ctl("clear silence")
    count = len(r.joint_states)
    assert wait_for(lambda: len(r.joint_states) > count + 5, TIMEOUT)  # statuses flow again ...
    assert r.state() == "fault"  # ... and the latch holds
    received = r.commands_received()
    r.send([H0 + 0.001] * 3 + [L0] * 3)
    assert wait_for(lambda: "~/recover" in r.node.snapshot()["last_rejection"], TIMEOUT)
    assert r.commands_received() == received
    assert r.call("recover").success


def test_dropped_command_frames_are_resent(rig):
    r = rig()
    r.ctl("fault drop-commands count=2")
    r.send([H0 + 0.0004] * 3 + [L0 + 0.0004] * 3)
    assert r.wait_steps([200] * 6)
    assert r.node.snapshot()["stats"]["retries"] >= 2
    assert r.sim_state()["commands_dropped"] == 2
    assert r.state() == "ready"


def test_a_few_dropped_statuses_change_nothing(rig):
    r = rig()
    r.ctl("fault drop-status count=6")
    assert wait_for(lambda: r.sim_state()["statuses_dropped"] == 6, TIMEOUT)
    r.send([H0 + 0.0004] * 3 + [L0] * 3)
    assert r.wait_steps([200] * 3 + [0] * 3)
    assert r.state() == "ready"


def test_delay_beyond_the_watchdog_faults(rig):
    r = rig()
    r.ctl(f"fault delay seconds={2.5 * FAST['watchdog_timeout']:g}")
    assert r.wait_state("fault")
    assert any("watchdog" in f for f in r.node.snapshot()["faults"])


def test_a_reader_held_up_after_an_empty_read_does_not_take_the_statuses_it_has_not_read_for_silence(rig):
    """The reader's wait ends with nothing there, and the thread runs again only a second later
    (descheduled, or kept from the interpreter lock by another thread's long call): the statuses
    that came meanwhile are unread. `observed` may vouch for the bus up to when the read began,
    never up to when the thread ran again, or the watchdog faults healthy controllers (it did,
    after a multi-host restore)."""
    from hexapod_ros.protocol.frames import FrameArray

    r = rig()
    backend = r.node.backend
    bus = backend._bus
    real_recv = bus.recv_batch
    held = {"began": None, "observed_after": None, "calls": 0}

    def recv_batch(timeout):
        held["calls"] += 1
        if held["calls"] == 1:  # the wait that ends empty, and the thread held up after it
            held["began"] = time.monotonic()
            time.sleep(1.5 * FAST["watchdog_timeout"])
            bus.drained = True
            return FrameArray.empty()
        if held["calls"] == 2:
            held["observed_after"] = backend.observed()
        return real_recv(timeout)

    bus.recv_batch = recv_batch
    assert wait_for(lambda: held["observed_after"] is not None, TIMEOUT)
    assert held["observed_after"] <= held["began"], held
    assert wait_for(lambda: held["calls"] > 20, TIMEOUT)  # the statuses read since
    assert r.state() == "ready" and not r.node.snapshot()["faults"], r.node.snapshot()


def test_frames_leave_in_the_order_the_driver_made_them_even_across_threads(rig):
    """The reader thread latches a fault and makes its e-stop; before it writes it, a recover
    comes on the executor's thread. The recover's ClearFault must not overtake that e-stop (the
    controllers would end stopped behind the driver's back, which then reads its own e-stop as
    one it did not request): the recover waits for the write."""
    from hexapod_ros.protocol import Function, parse_id

    r = rig(overrides={"watchdog_timeout": 5.0, "heartbeat_timeout": 6.0})
    backend = r.node.backend
    bus = backend._bus
    written: list[str] = []
    real_write, real_send = bus.send_batch, backend._send
    held = threading.Event()
    recover_waits = threading.Event()  # the recover (this thread) is at the ordering lock

    class WatchedLock:
        """The backend's ordering lock, saying when the test's thread comes to take it."""

        def __init__(self, lock):
            self.lock = lock

        def __enter__(self):
            if threading.current_thread() is threading.main_thread():
                recover_waits.set()
            self.lock.acquire()

        def __exit__(self, *exc):
            self.lock.release()

    def names(frames):
        return {Function(parse_id(int(i)).function).name for i in frames.ids}

    def send_batch(frames, timeout=None):
        written.extend(sorted(names(frames)))
        return real_write(frames, timeout)

    def send(frames):
        if threading.current_thread() is backend._reader and "EMERGENCY_STOP" in names(frames) and not held.is_set():
            mark = len(written)
            held.set()
            # the reader thread descheduled between making the e-stop and writing it, until the
            # recover is waiting for it (or, were nothing ordering them, has written its frames)
            wait_for(lambda: recover_waits.is_set() or "AXIS_COMMAND" in written[mark:], TIMEOUT)
        return real_send(frames)

    backend._order = WatchedLock(backend._order)
    bus.send_batch, backend._send = send_batch, send
    r.ctl("fault stall axis=v2")
    r.send([H0 + 0.002] * 3 + [L0 + 0.002] * 3)  # the stall shows once the axis moves
    assert wait_for(held.is_set, TIMEOUT)
    r.ctl("clear all")
    outcome = backend.recover(0, time.monotonic())
    assert outcome.ok, outcome.message
    assert "EMERGENCY_STOP" in written and "AXIS_COMMAND" in written[written.index("EMERGENCY_STOP"):], written
    assert r.wait_state("ready")
    assert wait_for(lambda: all(a["state"] == "IDLE" for a in r.sim_state()["axes"].values()), TIMEOUT), r.sim_state()


def test_a_batch_of_commands_says_where_its_time_went(rig):
    """A late control step's record names the slowest bus's parts: how long the batch waited for
    the ordering lock (the reader thread holds it while it handles a read), checked, wrote and
    announced."""
    import numpy as np

    r = rig()
    backend = r.node.backend
    taken, release = threading.Event(), threading.Event()

    def reader_like():
        with backend._order:
            taken.set()
            release.wait(0.2)  # the lock held for this long: the time to be accounted

    holder = threading.Thread(target=reader_like)
    holder.start()
    try:
        assert taken.wait(TIMEOUT)
        q = np.array([H0 + 0.001] * 3 + [L0 + 0.001] * 3)
        outcomes = backend.command_many([(0, q, 0.0)], time.monotonic())  # a command of age 0
    finally:
        release.set()
        holder.join()
    assert outcomes[0].ok, outcomes[0].message
    parts = backend.last_command_times.parts()
    assert set(parts) == {"waiting_for_order_s", "checking_s", "sending_s", "announcing_s"}
    assert parts["waiting_for_order_s"] >= 0.15 and min(parts.values()) >= 0
    assert r.wait_steps([round(0.001 / STEP)] * 6)


def test_malformed_and_unknown_frames_are_counted_and_ignored(rig):
    r = rig()
    for kind in ("malformed", "unknown-frame", "short-frame", "malformed"):
        r.ctl(f"fault {kind}")
    assert wait_for(lambda: r.node.snapshot()["stats"]["malformed_frames"] >= 3
                    and r.node.snapshot()["stats"]["unknown_frames"] >= 1, TIMEOUT)
    count = len(r.joint_states)
    assert wait_for(lambda: len(r.joint_states) > count + 5, TIMEOUT)
    assert r.state() == "ready"
    r.send([H0 + 0.0002] * 3 + [L0] * 3)
    assert r.wait_steps([100] * 3 + [0] * 3)


def test_enable_service_disables_and_reenables(rig):
    r = rig()
    assert r.call("enable", False).success and r.state() == "disabled"
    assert wait_for(lambda: not any(a["enabled"] for a in r.sim_state()["axes"].values()), TIMEOUT)
    r.send([H0 + 0.001] * 3 + [L0] * 3)
    assert wait_for(lambda: "~/enable" in r.node.snapshot()["last_rejection"], TIMEOUT)
    assert r.call("enable", True).success and r.state() == "ready"
    assert wait_for(lambda: all(a["enabled"] for a in r.sim_state()["axes"].values()), TIMEOUT)
    r.send([H0 + 0.001] * 3 + [L0] * 3)
    assert r.wait_steps([500] * 3 + [0] * 3)


def test_simulator_restart_needs_recover_and_nothing_moves_behind_the_users_back(rig, processes):
    r = rig()
    r.send([H0 + 0.001] * 3 + [L0] * 3)
    assert r.wait_steps([500] * 3 + [0] * 3)
    processes.stop(r.sim)
    assert r.wait_state("fault")
    assert wait_for(lambda: not r.node.snapshot()["link_up"], TIMEOUT)
    assert any("link lost" in f for f in r.node.snapshot()["faults"])
    r.sim = r.start_sim()
    assert wait_for(lambda: r.node.snapshot()["link_up"], TIMEOUT)
    assert r.node.snapshot()["stats"]["reconnects"] == 1
    count = len(r.joint_states)
    assert wait_for(lambda: len(r.joint_states) > count + 3, TIMEOUT)
    assert r.state() == "fault"
    assert r.commands_received() == [0] * 6  # the new controllers were told nothing
    r.send([H0 + 0.002] * 3 + [L0] * 3)
    assert wait_for(lambda: "~/recover" in r.node.snapshot()["last_rejection"], TIMEOUT)
    # the new controllers' first heartbeats may still be on their way
    assert wait_for(lambda: r.call("recover").success, TIMEOUT) and r.state() == "ready"
    assert wait_for(lambda: r.commands_received() == [1] * 6, TIMEOUT)
    axes = r.sim_state()["axes"]
    assert all(a["last_command"]["target_steps"] == 0 and a["last_command"]["clear_fault"] for a in axes.values())
    assert all(a["steps"] == 0 and a["moves_started"] == 0 for a in axes.values())
    r.send([H0 + 0.0006] * 3 + [L0] * 3)
    assert r.wait_steps([300] * 3 + [0] * 3)


def test_a_recovery_as_soon_as_the_link_returns_holds_the_new_controllers_where_they_stand(rig, processes):
    """A simulator restarted within the watchdog (here 30 s: every restart is): the old
    controllers' last statuses still look current, but they are not these controllers'. Recovered
    as soon as the link is up, the driver waits for the new statuses and holds the axes at 0, where
    they stand; it used to hold them at the old 500 steps, and they moved there."""
    r = rig(overrides={"watchdog_timeout": 30.0, "heartbeat_timeout": 30.0})
    r.send([H0 + 0.001] * 3 + [L0] * 3)
    assert r.wait_steps([500] * 3 + [0] * 3)
    processes.stop(r.sim)
    assert wait_for(lambda: not r.node.snapshot()["link_up"], TIMEOUT)
    # the new simulator's statuses 2 a second: its first comes up to 0.5 s after the link returns,
    # the window in which only the old controllers' statuses are known
    r.sim_args += ["--status-rate", "2"]
    r.sim = r.start_sim()
    assert wait_for(lambda: r.node.snapshot()["link_up"], TIMEOUT)
    assert wait_for(lambda: r.call("recover").success, TIMEOUT) and r.state() == "ready"
    assert wait_for(lambda: r.commands_received() == [1] * 6, TIMEOUT)
    axes = r.sim_state()["axes"]
    assert all(a["last_command"]["target_steps"] == 0 for a in axes.values()), axes
    assert all(a["steps"] == 0 and a["moves_started"] == 0 for a in axes.values()), axes


def test_configure_fails_without_heartbeat(rig):
    r = rig(sim_args=["--fault", "heartbeat-loss"], overrides={"configure_timeout": 0.5}, start=False)
    assert r.node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert r.node.backend is None and 'no heartbeat from' in r.node.last_error
    assert wait_for(lambda: not json.loads(r.ctl("hosts")[3:])[0]["open"], TIMEOUT)  # bus closed again


def test_configure_fails_cleanly_for_a_missing_device(rig, tmp_path):
    r = rig(overrides={"transport.channel": str(tmp_path / "no-such-tty")}, start=False)
    assert r.node.trigger_configure() == TransitionCallbackReturn.FAILURE


def test_driver_node_main_as_its_own_process(processes, tmp_path, rclpy_context):
    link, control = tmp_path / "bus0", tmp_path / "ctl.sock"
    sim = processes.hexapod_ros("sim-driver", "--link", str(link), "--control", str(control), "--status-rate", "50")
    assert read_line(sim) == str(link)
    driver = processes.start([sys.executable, "-m", "hexapod_ros.nodes.driver_node", "--ros-args",
                              "-r", "__ns:=/proc", "-p", f"transport.channel:={link}"])
    probe = rclpy.create_node("probe_main", namespace="/proc", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(probe)
    received: list[JointState] = []
    probe.create_subscription(JointState, "joint_states", received.append, STATE_QOS)
    pub = probe.create_publisher(JointState, "leg_cmd", COMMAND_QOS)
    change = probe.create_client(ChangeState, "/proc/driver/change_state")
    get_state = probe.create_client(GetState, "/proc/driver/get_state")
    try:
        spin = lambda: executor.spin_once(timeout_sec=0.05)  # noqa: E731

        def call(client, request):
            assert wait_for(lambda: client.service_is_ready(), 60.0, spin=spin)
            future = client.call_async(request)
            assert wait_for(future.done, TIMEOUT, spin=spin)
            return future.result()

        # the standard lifecycle services drive it (as `ros2 lifecycle set` does)
        for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            assert call(change, ChangeState.Request(transition=Transition(id=transition))).success
        assert call(get_state, GetState.Request()).current_state.label == "active"
        assert wait_for(lambda: received and pub.get_subscription_count() >= 1, 60.0, spin=spin)
        msg = JointState(name=list(ACTUATOR_NAMES), position=[H0 + 0.0008] * 3 + [L0 - 0.0004] * 3)
        msg.header.stamp = probe.get_clock().now().to_msg()
        pub.publish(msg)
        target = [H0 + 400 * STEP] * 3 + [L0 - 200 * STEP] * 3
        assert wait_for(lambda: all(abs(a - b) < 1e-12 for a, b in zip(received[-1].position, target)), TIMEOUT,
                        spin=spin)
    finally:
        executor.shutdown()
        probe.destroy_node()
    processes.stop(driver)
    assert driver.returncode == 0
    # a clean shutdown deactivates: every axis stopped and disabled
    axes = json.loads(send_control(control, "state hexapod=1")[3:])["axes"]
    assert all(not a["enabled"] for a in axes.values())


def test_two_hexapods_share_one_simulated_bus_over_tcp(processes, tmp_path, rclpy_context):
    """The surface layout: several driver nodes in one executor, one bus (one TCP endpoint)."""
    control = tmp_path / "ctl.sock"
    sim = processes.hexapod_ros("sim-driver", "--no-pty", "--tcp-port", "0", "--hexapod-ids", "1-2",
                                "--control", str(control), "--status-rate", "50")
    url = read_line(sim)
    assert url.startswith("socket://127.0.0.1:")
    nodes = [DriverNode(namespace=f"/m{h}", overrides={"transport.channel": url, "hexapod_id": h, **FAST},
                        context=rclpy_context) for h in (1, 2)]
    probe = rclpy.create_node("probe_two", context=rclpy_context)
    pubs = {h: probe.create_publisher(JointState, f"/m{h}/leg_cmd", COMMAND_QOS) for h in (1, 2)}
    stop_m1 = probe.create_client(Trigger, "/m1/driver/stop")
    spinner = Spinner(rclpy_context, *nodes, probe)

    def state(h):
        return json.loads(send_control(control, f"state hexapod={h}")[3:])["axes"]

    try:
        for n in nodes:
            assert n.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert n.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert wait_for(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), TIMEOUT)
        assert wait_for(lambda: all(a["enabled"] for h in (1, 2) for a in state(h).values()), TIMEOUT)
        for h, offset in ((1, 0.001), (2, -0.0004)):
            msg = JointState(name=list(ACTUATOR_NAMES), position=[H0 + offset] * 3 + [L0] * 3)
            msg.header.stamp = probe.get_clock().now().to_msg()
            pubs[h].publish(msg)
        expected = {1: round(0.001 / STEP), 2: round(-0.0004 / STEP)}
        assert wait_for(lambda: all(state(h)[n]["steps"] == expected[h] for h in (1, 2) for n in ("v1", "v2", "v3")),
                        TIMEOUT)
        # each driver saw the other's frames on the shared bus and ignored them
        assert all(n.snapshot()["stats"]["foreign_frames"] > 0 for n in nodes)
        assert stop_m1.wait_for_service(timeout_sec=TIMEOUT)
        future = stop_m1.call_async(Trigger.Request())
        assert wait_for(future.done, TIMEOUT) and future.result().success
        assert wait_for(lambda: all(a["state"] == "ESTOP" for a in state(1).values()), TIMEOUT)
        assert all(a["state"] == "IDLE" for a in state(2).values())
        assert nodes[1].snapshot()["state"] == "ready" and nodes[0].snapshot()["state"] == "stopped"
    finally:
        for n in nodes:
            n.stop_io()
        spinner.stop()
        for n in (*nodes, probe):
            n.destroy_node()


def test_fd_targets_send_one_frame_per_command_over_slcan(rig):
    r = rig(overrides={"fd_targets": True, "transport.data_bitrate": 2_000_000})
    q = [H0 + 0.0005, H0 - 0.0005, H0 + 0.0001, L0 + 0.002, L0 - 0.002, L0 + 0.0003]
    expected = [round((qk - q0) / STEP) for qk, q0 in zip(q, HOME)]
    sent_before, fd_before = r.node.snapshot()["stats"]["frames_sent"], r.sim_state()["fd_frames_received"]
    assert fd_before >= 1  # the activation went out as one FD frame (more only if resent)
    r.send(q)
    assert r.wait_steps(expected)
    state = r.sim_state()
    # every command the axes got came in FD frames, and every frame the driver sent was one
    assert all(a["commands_received"] == state["fd_frames_received"] for a in state["axes"].values())
    assert r.node.snapshot()["stats"]["frames_sent"] - sent_before == state["fd_frames_received"] - fd_before >= 1
    assert wait_for(lambda: all(abs(a - (q0 + n * STEP)) < 1e-12
                                for a, q0, n in zip(r.latest_joint_state(), HOME, expected)), TIMEOUT)


def test_parameters_are_declared_with_descriptions_and_ranges(rclpy_context):
    from rclpy.exceptions import InvalidParameterValueException

    from hexapod_ros.driver.config import DriverConfig, flatten

    node = DriverNode(namespace="/params", context=rclpy_context)
    try:
        defaults = flatten(DriverConfig.from_yaml())
        for name, value in defaults.items():  # every YAML key is a parameter, with the YAML value
            assert node.get_parameter(name).value == value
        descriptor = node.describe_parameter("watchdog_timeout")
        assert descriptor.read_only and "no status" in descriptor.description
        assert (descriptor.floating_point_range[0].from_value, descriptor.floating_point_range[0].to_value) == \
            (0.02, 60.0)
        assert node.describe_parameter("hexapod_id").integer_range[0].to_value == 31
    finally:
        node.destroy_node()
    with pytest.raises(InvalidParameterValueException):
        DriverNode(namespace="/params2", overrides={"hexapod_id": 40}, context=rclpy_context)
