"""Surface-manager node over real DDS, against stand-in master nodes that follow the topic
contract (pose_cmd in; pose and status out): echoing, rejecting, faulted and lost (silent) masters."""
from __future__ import annotations

import json

import numpy as np
import pytest
import rclpy  # noqa: E402,F401  (a missing rclpy fails the suite, never skips it)
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from helpers import wait_for, write_surface_config
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import Float64, Float64MultiArray, String  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from hexapod_msgs_py.qos import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS, STATUS_QOS  # noqa: E402
from hexapod_ros.rotations import quaternion_to_rpy, rpy_to_quaternion  # noqa: E402
from hexapod_ros.surface.config import SurfaceConfig  # noqa: E402
from hexapod_ros.surface.layout import generate_layout  # noqa: E402
from hexapod_ros.surface.model import SurfaceModel  # noqa: E402

pytestmark = pytest.mark.ros

DIAMETER = 6.0  # a reduced surface: 13 panels, 7 masters, 6 slaves (no central hole)
NS = "/surface"


class StandInMaster(Node):
    """Follows the pose-command contract: 'echo' reaches every command at once, 'reject' refuses
    it, 'fault' reports a fault, 'silent' never says anything."""

    def __init__(self, k: int, behaviour: str, context):
        super().__init__(f"standin_m{k:03d}", namespace=f"{NS}/m{k:03d}", context=context)
        self.behaviour = behaviour
        self.commands: list[np.ndarray] = []
        self.frames: list[str] = []
        self.create_subscription(PoseStamped, "pose_cmd", self._on_cmd, COMMAND_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, "pose", STATE_QOS)
        self.status_pub = self.create_publisher(DiagnosticStatus, "status", STATUS_QOS)
        self.state = {"echo": "idle", "reject": "idle", "fault": "fault", "silent": ""}[behaviour]
        self.reason = "driver reports a stall on h2" if behaviour == "fault" else ""
        self.pose: PoseStamped | None = None
        if behaviour != "silent":
            self.create_timer(0.2, self._publish)

    def _on_cmd(self, msg: PoseStamped) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        self.commands.append(np.concatenate([[p.x, p.y, p.z], quaternion_to_rpy(np.array([o.x, o.y, o.z, o.w]))]))
        self.frames.append(msg.header.frame_id)
        if self.behaviour == "echo":
            self.pose = msg
            self.state = "idle"
        elif self.behaviour == "reject":
            self.state, self.reason = "rejected", "target outside the limits: v1 vertical_stroke"
        self._publish()

    def _publish(self) -> None:
        if self.behaviour == "silent":
            return
        if self.pose is not None:
            self.pose_pub.publish(self.pose)
        st = DiagnosticStatus(message=self.state, name=self.get_namespace())
        st.values = [KeyValue(key="state", value=self.state), KeyValue(key="reason", value=self.reason)]
        self.status_pub.publish(st)


class Probe(Node):
    def __init__(self, context):
        super().__init__("probe", namespace=NS, context=context)
        self.elevation = self.create_publisher(Float64, "elevation", COMMAND_QOS)
        self.summaries: list[dict] = []
        self.states: list[Float64MultiArray] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.create_subscription(String, "surface_summary", lambda m: self.summaries.append(json.loads(m.data)), STATUS_QOS)
        self.create_subscription(Float64MultiArray, "surface_state", self.states.append, STATE_QOS)
        self.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, DIAGNOSTICS_QOS)
        self.trigger_clients = {name: self.create_client(Trigger, f"{NS}/surface_manager/{name}") for name in ("hold", "park", "resume")}


@pytest.fixture
def surface_config(tmp_path):
    return write_surface_config(tmp_path, status_timeout=1.5, publish_period=0.2)


def _reference_model(path) -> SurfaceModel:
    cfg = SurfaceConfig.from_yaml(path)
    from dataclasses import replace
    layout = generate_layout(replace(cfg.layout, diameter=DIAMETER, central_hole_diameter=0.0))
    return SurfaceModel.from_config(cfg, layout=layout)


def _start(rclpy_context, surface_config, behaviours):
    from hexapod_ros.nodes.surface_manager_node import SurfaceManagerNode

    manager = SurfaceManagerNode(context=rclpy_context, parameter_overrides=[
        Parameter("surface_config", value=str(surface_config)), Parameter("diameter", value=DIAMETER),
        Parameter("central_hole_diameter", value=0.0)])
    masters = [StandInMaster(k, b, rclpy_context) for k, b in enumerate(behaviours)]
    probe = Probe(rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    for node in [manager, probe, *masters]:
        executor.add_node(node)
    # the manager commands only masters it has heard from: begin once it heard from every one
    # that speaks
    silent = [k for k, b in enumerate(behaviours) if b == "silent"]
    assert wait_for(lambda: probe.summaries and probe.summaries[-1]["lost_masters"] == silent, 20.0,
                    spin=_spin(executor)), probe.summaries[-1:]
    return manager, masters, probe, executor


def _spin(executor):
    return lambda: executor.spin_once(timeout_sec=0.05)


def _call(probe, executor, name):
    client = probe.trigger_clients[name]
    assert wait_for(lambda: client.service_is_ready(), 10.0, spin=_spin(executor))
    future = client.call_async(Trigger.Request())
    assert wait_for(future.done, 10.0, spin=_spin(executor))
    assert future.result().success
    return future.result()


def _send_elevation(probe, executor, masters, degrees):
    # until the manager is matched with the probe, a message may be lost: re-send until commanded.
    # A master that never reported or reports a fault is not commanded (surface/manager.py)
    before = [len(m.commands) for m in masters]

    def commanded():
        return all(len(m.commands) > b for m, b in zip(masters, before) if m.behaviour not in ("silent", "fault"))

    for _ in range(50):
        probe.elevation.publish(Float64(data=float(degrees)))
        if wait_for(commanded, 0.5, spin=_spin(executor)):
            return
    raise AssertionError("masters were not commanded")


def _teardown(nodes, executor):
    for node in nodes:
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown()


def test_every_master_gets_its_fitted_pose_and_reaches_it(rclpy_context, surface_config):
    ref = _reference_model(surface_config)
    assert ref.n_masters == 7 and ref.n_slaves == 6
    manager, masters, probe, executor = _start(rclpy_context, surface_config, ["echo"] * 7)
    try:
        _send_elevation(probe, executor, masters, 80.0)
        d = ref.deformation(80.0)
        expected = ref.fit(d)
        # a master heard from after the first fit is held at home in it; the re-fit once every
        # master has reported gives each its pose of the full fit
        assert wait_for(lambda: all(np.allclose(m.commands[-1], expected.master_poses[k], atol=1e-9)
                                    for k, m in enumerate(masters)), 10.0, spin=_spin(executor))
        assert all(m.frames[-1] == "hexapod_base" for m in masters)
        assert wait_for(lambda: probe.summaries[-1]["counts"]["reached"] == 7
                        and probe.summaries[-1]["rms"] == pytest.approx(expected.rms, rel=1e-6, abs=1e-12), 10.0,
                        spin=_spin(executor)), probe.summaries[-1]
        s = probe.summaries[-1]
        assert s["rms"] < 0.1 * ref.rms(d)  # the uncorrected surface
        assert s["efficiency"] == pytest.approx(np.exp(-(4 * np.pi * s["rms"] / ref.ruze.wavelength) ** 2))
        assert s["faulted_masters"] == [] and s["affected_slaves"] == []
        # the state table once it is published after the summary above (earlier ones, while the
        # masters were moving, are in the history)
        count = len(probe.states)
        assert wait_for(lambda: len(probe.states) > count, 5.0, spin=_spin(executor))
        state = probe.states[-1]
        assert [d.size for d in state.layout.dim] == [13, 8]
        table = np.array(state.data).reshape(13, 8)
        assert table[:, 7].sum() == 0  # nothing flagged
        assert table[:, 6] == pytest.approx(ref.panel_rms(expected.panel_errors), abs=1e-12)
    finally:
        _teardown([manager, probe, *masters], executor)


def test_faulted_silent_and_rejecting_masters_degrade_the_state_and_nothing_else_stops(rclpy_context, surface_config):
    ref = _reference_model(surface_config)
    behaviours = ["echo"] * 7
    faulted, silent, rejecting = 1, 4, 6
    behaviours[faulted], behaviours[silent], behaviours[rejecting] = "fault", "silent", "reject"
    manager, masters, probe, executor = _start(rclpy_context, surface_config, behaviours)
    try:
        _send_elevation(probe, executor, masters, 80.0)
        healthy = [k for k, b in enumerate(behaviours) if b == "echo"]
        bad = sorted([faulted, silent, rejecting])
        # the healthy masters are re-fitted around the unavailable ones (held at home, where
        # they were last seen: they never reported a pose) and reach their new poses
        d = ref.deformation(80.0)
        refit = ref.fit(d, fixed={k: np.zeros(6) for k in bad})

        def settled():
            if not probe.summaries:
                return False
            s = probe.summaries[-1]
            # the master that rejects does so after its first command: the re-fit around it follows
            return (s["faulted_masters"] == [faulted] and s["lost_masters"] == [silent]
                    and s["rejected_masters"] == [rejecting] and s["counts"]["reached"] == len(healthy)
                    and all(masters[k].commands and np.allclose(masters[k].commands[-1], refit.master_poses[k],
                                                                atol=1e-9) for k in healthy))

        assert wait_for(settled, 20.0, spin=_spin(executor))
        s = probe.summaries[-1]
        # the slaves resting on any of them, from the layout's own support lists
        expected_slaves = [i for i, sl in enumerate(ref.layout.slaves) if set(sl.masters) & set(bad)]
        assert s["affected_slaves"] == expected_slaves
        flagged = {ref.layout.masters[k].panel for k in bad} | {ref.layout.slaves[i].panel for i in expected_slaves}
        assert set(s["flagged_panels"]) == flagged
        assert "stall" in s["reasons"][str(faulted)] and "limits" in s["reasons"][str(rejecting)]
        assert s["rms"] == pytest.approx(refit.rms, rel=1e-6)  # what is really there
        assert s["rms"] > ref.fit(d).rms  # worse than with every master working
        assert wait_for(lambda: any(len(a.status) == 8 for a in probe.diagnostics[-3:]), 5.0, spin=_spin(executor))
        diag = next(a for a in reversed(probe.diagnostics) if len(a.status) == 8)
        levels = {st.hardware_id: st.level for st in diag.status}
        assert levels[f"{NS}/m{faulted:03d}"] == DiagnosticStatus.ERROR
        assert levels[f"{NS}/m{silent:03d}"] == DiagnosticStatus.STALE
        assert levels[f"{NS}/m{rejecting:03d}"] == DiagnosticStatus.WARN
        assert all(levels[f"{NS}/m{k:03d}"] == DiagnosticStatus.OK for k in healthy)
        assert levels[NS] == DiagnosticStatus.ERROR
        # a new elevation still reaches every healthy master
        _send_elevation(probe, executor, [masters[k] for k in healthy], 20.0)
        refit20 = ref.fit(ref.deformation(20.0), fixed={k: np.zeros(6) for k in bad})
        for k in healthy:
            assert masters[k].commands[-1] == pytest.approx(refit20.master_poses[k], abs=1e-9)
    finally:
        _teardown([manager, probe, *masters], executor)


def test_hold_park_resume(rclpy_context, surface_config):
    ref = _reference_model(surface_config)
    manager, masters, probe, executor = _start(rclpy_context, surface_config, ["echo"] * 7)
    try:
        _send_elevation(probe, executor, masters, 80.0)
        at80 = ref.fit(ref.deformation(80.0))
        assert "frozen" in _call(probe, executor, "hold").message
        probe.elevation.publish(Float64(data=10.0))
        # the manager took the new elevation (the reported surface is now judged against it) ...
        held_rms = ref.evaluate(ref.deformation(10.0), at80.corrections).rms
        assert wait_for(lambda: probe.summaries and probe.summaries[-1]["mode"] == "held"
                        and probe.summaries[-1]["rms"] == pytest.approx(held_rms, rel=1e-6), 10.0, spin=_spin(executor))
        # ... but sent nothing new: every master still has the 80 deg pose
        for k, m in enumerate(masters):
            assert m.commands[-1] == pytest.approx(at80.master_poses[k], abs=1e-9)
        _call(probe, executor, "park")
        home = ref.hexapod.home_pose
        assert wait_for(lambda: all(np.allclose(m.commands[-1], home, atol=1e-12) for m in masters), 10.0, spin=_spin(executor))
        assert wait_for(lambda: probe.summaries[-1]["mode"] == "parked", 10.0, spin=_spin(executor))
        _call(probe, executor, "resume")
        at10 = ref.fit(ref.deformation(10.0))
        assert wait_for(lambda: all(np.allclose(m.commands[-1], at10.master_poses[k], atol=1e-9)
                                    for k, m in enumerate(masters)), 10.0, spin=_spin(executor))
        assert wait_for(lambda: probe.summaries[-1]["mode"] == "active", 10.0, spin=_spin(executor))
    finally:
        _teardown([manager, probe, *masters], executor)


def test_zernike_and_panel_target_commands(rclpy_context, surface_config):
    from geometry_msgs.msg import Pose, PoseArray


    ref = _reference_model(surface_config)
    manager, masters, probe, executor = _start(rclpy_context, surface_config, ["echo"] * 7)
    zernike = probe.create_publisher(Float64MultiArray, "zernike_cmd", COMMAND_QOS)
    targets = probe.create_publisher(PoseArray, "panel_targets", COMMAND_QOS)
    try:
        coeffs = [0.0, 0.0, 0.0, 2e-5, 0.0, 1e-5]  # Noll 4 (defocus) and 6 (astigmatism) [m]
        want = ref.fit(ref.deformation(zernike={4: 2e-5, 6: 1e-5}))

        def commanded(solution):
            return lambda: all(m.commands and np.allclose(m.commands[-1], solution.master_poses[k], atol=1e-9)
                               for k, m in enumerate(masters))

        for _ in range(40):
            zernike.publish(Float64MultiArray(data=coeffs))
            if wait_for(commanded(want), 0.5, spin=_spin(executor)):
                break
        assert commanded(want)()
        # per-panel targets: 0.1 mm piston on panel 0, a 50 urad tip on panel 5, in their frames
        offsets = np.zeros((ref.n_panels, 6))
        offsets[0, 2], offsets[5, 4] = 1e-4, 5e-5
        msg = PoseArray()
        for row in offsets:
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in row[:3])
            q = rpy_to_quaternion(row[3:])
            pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in q)
            msg.poses.append(pose)
        want2 = ref.fit(ref.deformation(zernike={4: 2e-5, 6: 1e-5}, targets=offsets))
        targets.publish(msg)
        assert wait_for(commanded(want2), 10.0, spin=_spin(executor))
        short = PoseArray(poses=msg.poses[:3])  # not one pose per panel: ignored
        targets.publish(short)
        assert wait_for(lambda: probe.summaries and probe.summaries[-1]["commanded_rms"] == pytest.approx(want2.rms),
                        10.0, spin=_spin(executor))
    finally:
        _teardown([manager, probe, *masters], executor)
