"""Surface-manager node: elevation and corrections in, one PoseStamped per master out.

Thin over `hexapod_ros.surface.manager.SurfaceManager`. Topics (the node's namespace, default
`/surface`; master k lives in `/surface/mNNN`, e.g. `/surface/m042`):
  sub  elevation          std_msgs/Float64             elevation [deg] (selects the gravity deformation)
  sub  zernike_cmd        std_msgs/Float64MultiArray   commanded shape: data[i] = Noll i+1 coefficient [m]
  sub  panel_targets      geometry_msgs/PoseArray      P poses, one per panel in layout order: commanded
                                                       offset from the ideal pose in the panel frame
                                                       (x radial, y azimuthal, z normal [m]; orientation
                                                       = roll/pitch/yaw = tilt/tip/twist)
  sub  panel_errors       geometry_msgs/PoseArray      measured per-panel errors (masters at home), same form
  pub  mNNN/pose_cmd      geometry_msgs/PoseStamped    each master's target, absolute in its base frame
  sub  mNNN/pose          geometry_msgs/PoseStamped    each master's estimated pose
  sub  mNNN/status        diagnostic_msgs/DiagnosticStatus   PoseStatus state in values['state'], 'reason'
  pub  surface_state      std_msgs/Float64MultiArray   (P, 8) row-major, layout dims 'panel' and
                                                       'piston,tip,tilt,radial,azimuth,twist,panel_rms,flagged'
                                                       [m, rad, m, 0/1] from the poses the masters report
  pub  surface_summary    std_msgs/String              JSON: rms, rms_healthy, efficiency, commanded_rms,
                                                       mode, per-state master lists, affected slaves, reasons
  pub  /diagnostics       diagnostic_msgs/DiagnosticArray   one status for the surface, one per master
Services (std_srvs/Trigger): ~/hold (freeze commands), ~/park (all masters home), ~/resume.
"""
from __future__ import annotations

import json
import sys
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger

from hexapod_msgs_py.conversions import pose_array_msg_arrays, pose_msg_values, pose_to_stamped
from hexapod_msgs_py.names import SURFACE_NAMESPACE, Topics, join_topic, master_namespace
from hexapod_msgs_py.qos import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS, STATUS_QOS, SURFACE_COMMAND_QOS
from hexapod_msgs_py.status import PoseCommandStatus
from hexapod_ros.config_loading import ConfigError
from hexapod_ros.kinematics import Hexapod
from hexapod_ros.rotations import pose_from_quaternion, quaternion_to_rpy, rpy_to_quaternion
from hexapod_ros.surface.config import SurfaceConfig
from hexapod_ros.surface.layout import generate_layout, load_layout
from hexapod_ros.surface.manager import FAULTED, LOST, MOVING, REACHED, REJECTED, SurfaceManager
from hexapod_ros.surface.model import SurfaceModel

STATE_COLUMNS = "piston,tip,tilt,radial,azimuth,twist,panel_rms,flagged"
WATCH_PERIOD = 0.1  # [s] how often the lost / back masters are looked for
#: Update times kept for the benchmarks (the newest; ~17 minutes at 10 Hz): the manager runs for
#: days, and a list of every update's time grew by ~1 MB an hour at 10 Hz without bound.
UPDATE_TIMES_KEPT = 10_000
_LEVELS = {REACHED: DiagnosticStatus.OK, MOVING: DiagnosticStatus.OK, REJECTED: DiagnosticStatus.WARN,
           FAULTED: DiagnosticStatus.ERROR, LOST: DiagnosticStatus.STALE}


def _ro(text: str) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=True)


def build_model(surface_config: str = "", hexapod_config: str = "", layout_file: str = "",
                diameter: float = 0.0, central_hole_diameter: float = -1.0) -> tuple[SurfaceModel, SurfaceConfig]:
    """The node's model from its parameters ('' / 0 / -1 = the configuration's value)."""
    cfg = SurfaceConfig.from_yaml(surface_config or None)
    if layout_file or cfg.layout_file:
        layout = load_layout(layout_file or cfg.resolve(cfg.layout_file))
    else:
        from dataclasses import replace
        lay_cfg = cfg.layout
        if diameter > 0:
            lay_cfg = replace(lay_cfg, diameter=diameter)
        if central_hole_diameter >= 0:
            lay_cfg = replace(lay_cfg, central_hole_diameter=central_hole_diameter)
        layout = generate_layout(lay_cfg)
    return SurfaceModel.from_config(cfg, Hexapod.from_config(hexapod_config or None), layout), cfg


class SurfaceManagerNode(Node):
    """See the module doc. Construct in-process (tests, bringup) or via `main()`; `model` may be
    given directly (then the configuration parameters only supply the manager settings)."""

    def __init__(self, node_name: str = "surface_manager", namespace: str = SURFACE_NAMESPACE,
                 model: SurfaceModel | None = None, **kwargs):
        super().__init__(node_name, namespace=namespace, **kwargs)
        surface_path = self.declare_parameter("surface_config", "", _ro("surface YAML ('' = packaged default)")).value
        hexapod_path = self.declare_parameter("hexapod_config", "", _ro("hexapod YAML ('' = packaged default)")).value
        layout_file = self.declare_parameter("layout_file", "", _ro("saved layout file ('' = from the configuration)")).value
        diameter = self.declare_parameter("diameter", 0.0, _ro("override the layout diameter [m] (0 = configured)")).value
        hole = self.declare_parameter("central_hole_diameter", -1.0, _ro("override the central hole [m] (-1 = configured)")).value
        if model is None:
            model, cfg = build_model(surface_path, hexapod_path, layout_file, float(diameter), float(hole))
        else:
            cfg = SurfaceConfig.from_yaml(surface_path or None)
        self.model = model
        self.core = SurfaceManager(model, cfg.manager)
        self.frame_id = cfg.manager.frame_id
        ns = self.get_namespace()
        self._ns = ns
        self._cmd_pubs = []
        self._subs = []
        for k in range(model.n_masters):
            mns = master_namespace(k, root=ns)
            self._cmd_pubs.append(self.create_publisher(PoseStamped, join_topic(mns, Topics.POSE_CMD),
                                                      SURFACE_COMMAND_QOS))
            self._subs.append(self.create_subscription(
                PoseStamped, join_topic(mns, Topics.POSE), lambda msg, k=k: self._on_pose(k, msg), STATE_QOS))
            self._subs.append(self.create_subscription(
                DiagnosticStatus, join_topic(mns, Topics.STATUS), lambda msg, k=k: self._on_status(k, msg), STATUS_QOS))
            self._subs.append(self.create_subscription(
                PoseStamped, join_topic(mns, Topics.TARGET), lambda msg, k=k: self._on_target(k, msg), STATUS_QOS))
        self.create_subscription(Float64, Topics.ELEVATION, self._on_elevation, COMMAND_QOS)
        self.create_subscription(Float64MultiArray, Topics.ZERNIKE_CMD, self._on_zernike, COMMAND_QOS)
        self.create_subscription(PoseArray, Topics.PANEL_TARGETS, self._on_targets, COMMAND_QOS)
        self.create_subscription(PoseArray, Topics.PANEL_ERRORS, self._on_measured, COMMAND_QOS)
        self._state_pub = self.create_publisher(Float64MultiArray, Topics.SURFACE_STATE, STATE_QOS)
        self._summary_pub = self.create_publisher(String, Topics.SURFACE_SUMMARY, STATUS_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, Topics.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.create_service(Trigger, "~/hold", self._on_hold)
        self.create_service(Trigger, "~/park", self._on_park)
        self.create_service(Trigger, "~/resume", self._on_resume)
        self.create_timer(cfg.manager.publish_period, self._on_timer)
        # a master lost or back is acted on within this, not at the next publish period
        self.create_timer(min(cfg.manager.publish_period, WATCH_PERIOD), self._on_watch)
        self.last_state = None
        self._published_unavailable: frozenset[int] = frozenset()
        self.update_times: deque[float] = deque(maxlen=UPDATE_TIMES_KEPT)
        self.get_logger().info(
            f"ready: {model.n_masters} masters, {model.n_slaves} slaves, {model.n_panels} panels under {ns}")

    # ------------------------------------------------------------------ inputs
    def _apply(self, what: str, action) -> None:
        t0 = time.monotonic()
        try:
            action()
        except (ValueError, ConfigError) as exc:
            self.get_logger().warning(f"{what} ignored: {exc}")
            return
        self._send(self.core.update(t0))
        # input in -> every master's command out (fit, limits, publishing), for the benchmarks
        self.update_times.append(time.monotonic() - t0)

    def _on_elevation(self, msg: Float64) -> None:
        self._apply("elevation", lambda: self.core.set_elevation(float(msg.data)))

    def _on_zernike(self, msg: Float64MultiArray) -> None:
        self._apply("zernike_cmd", lambda: self.core.set_zernike(list(msg.data)))

    def _pose_array(self, msg: PoseArray) -> np.ndarray:
        positions, quaternions = pose_array_msg_arrays(msg)
        if positions.shape[0] != self.model.n_panels:
            raise ValueError(f"expected {self.model.n_panels} poses (one per panel), got {positions.shape[0]}")
        norms = np.linalg.norm(quaternions, axis=1)
        if not np.all(np.abs(norms - 1.0) < 0.01):
            raise ValueError("every orientation must be a unit quaternion")
        return np.concatenate([positions, quaternion_to_rpy(quaternions)], axis=1)

    def _on_targets(self, msg: PoseArray) -> None:
        self._apply("panel_targets", lambda: self.core.set_panel_targets(self._pose_array(msg)))

    def _on_measured(self, msg: PoseArray) -> None:
        self._apply("panel_errors", lambda: self.core.set_measured_errors(self._pose_array(msg)))

    # ------------------------------------------------------------------ feedback
    def _on_pose(self, k: int, msg: PoseStamped) -> None:
        pose = pose_from_quaternion(*pose_msg_values(msg.pose))
        if pose is not None:
            self.core.on_pose(k, pose, time.monotonic())

    def _on_target(self, k: int, msg: PoseStamped) -> None:
        pose = pose_from_quaternion(*pose_msg_values(msg.pose))
        if pose is not None:
            self.core.on_target(k, pose, time.monotonic())

    def _on_status(self, k: int, msg: DiagnosticStatus) -> None:
        status = PoseCommandStatus.from_msg(msg)
        self.core.on_status(k, status.state, status.reason, time.monotonic())

    # ------------------------------------------------------------------ outputs
    def unmatched_masters(self) -> list[int]:
        """Masters whose pose_cmd publisher no subscriber has matched yet: a command published to
        them now would reach nobody (the command QoS is volatile)."""
        return [k for k, pub in enumerate(self._cmd_pubs) if pub.get_subscription_count() == 0]

    def _send(self, commands: dict[int, np.ndarray]) -> None:
        stamp = self.get_clock().now().to_msg()
        for k, pose in commands.items():
            self._cmd_pubs[k].publish(pose_to_stamped(pose[:3], rpy_to_quaternion(pose[3:]), self.frame_id, stamp))

    def _on_timer(self) -> None:
        now = time.monotonic()
        if self.core.needs_refit(now):
            # a master went away or came back: re-fit the others around it, never wait for it
            self._send(self.core.update(now))
        self._send(self.core.resends(now))
        self.publish_state(now)

    def _on_watch(self) -> None:
        """Between state publications: a master lost or back (its host cut off, dead or
        reconnected) re-fits the others and is published at once."""
        now = time.monotonic()
        if self.core.unavailable(now) != self._published_unavailable:
            if self.core.needs_refit(now):
                self._send(self.core.update(now))
            self.publish_state(now)

    def publish_state(self, now: float | None = None) -> None:
        state = self.core.state(time.monotonic() if now is None else now)
        self.last_state = state
        self._published_unavailable = frozenset(state.unavailable_masters)
        table = np.concatenate([state.panel_errors, state.panel_rms[:, None], state.flagged[:, None].astype(float)], axis=1)
        msg = Float64MultiArray()
        p = table.shape[0]
        msg.layout.dim = [MultiArrayDimension(label="panel", size=p, stride=p * 8),
                          MultiArrayDimension(label=STATE_COLUMNS, size=8, stride=8)]
        msg.data = table.ravel().tolist()
        self._state_pub.publish(msg)
        summary = state.summary()
        self._summary_pub.publish(String(data=json.dumps(summary)))
        diag = DiagnosticArray()
        diag.header.stamp = self.get_clock().now().to_msg()
        worst = max([_LEVELS[s] for s in state.master_states] or [DiagnosticStatus.OK])
        # a lost master is stale, but for the surface as a whole it is an error
        surface = DiagnosticStatus(level=min(worst, DiagnosticStatus.ERROR), name=f"{self._ns}/surface", hardware_id=self._ns)
        counts = summary["counts"]
        surface.message = (f"{state.mode}: rms {state.rms * 1e6:.2f} um, efficiency {state.efficiency:.4f}, "
                           + ", ".join(f"{n} {s}" for s, n in counts.items() if n))
        surface.values = [KeyValue(key=key, value=str(summary[key])) for key in
                          ("mode", "rms", "rms_healthy", "efficiency", "commanded_rms", "faulted_masters",
                           "lost_masters", "rejected_masters", "affected_slaves")]
        diag.status = [surface]
        for k, s in enumerate(state.master_states):
            mns = master_namespace(k, root=self._ns)
            st = DiagnosticStatus(level=_LEVELS[s], name=f"{mns}/surface", hardware_id=mns,
                                  message=s + (f": {state.reasons[k]}" if state.reasons[k] else ""))
            st.values = [KeyValue(key="state", value=s), KeyValue(key="reason", value=state.reasons[k])]
            diag.status.append(st)
        self._diag_pub.publish(diag)

    # ------------------------------------------------------------------ services
    def _on_hold(self, request, response):
        self.core.hold()
        response.success, response.message = True, f"surface {self.core.mode}: commands frozen"
        return response

    def _on_park(self, request, response):
        self._send(self.core.park(time.monotonic()))
        response.success, response.message = True, f"parked: {self.model.n_masters} masters commanded home"
        return response

    def _on_resume(self, request, response):
        self._send(self.core.resume(time.monotonic()))
        response.success, response.message = True, "resumed: corrections re-fitted and sent"
        return response


def main(args: list[str] | None = None) -> int:
    from hexapod_ros.nodes.spinning import spin_node

    return spin_node(SurfaceManagerNode, args)


if __name__ == "__main__":
    sys.exit(main())
