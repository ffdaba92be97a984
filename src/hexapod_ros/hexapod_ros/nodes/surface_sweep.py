"""An elevation sweep of a running surface: the surface manager in this process, a probe that
follows the sectors' control-step statistics and the buses' loads, and per elevation the RMS and
efficiency before and after correction, the cycle time (new elevation -> every master reached).

The surface itself (simulators, sector processes) is started by `deploy.host.HostProcesses`, the
recorder by the caller; this module only talks ROS.
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, String

from hexapod_msgs_py.qos import COMMAND_QOS, STATUS_QOS
from hexapod_ros.nodes.spinning import make_executor, stop_nodes
from hexapod_ros.nodes.surface_manager_node import SurfaceManagerNode
from hexapod_ros.nodes.surface_markers_node import SurfaceMarkersNode
from hexapod_ros.surface.manager import FAULTED, LOST, REACHED

#: Everything of the surface (every master's topics too) and /diagnostics.
RECORD_ALL = r"^/surface/|^/diagnostics$"
#: The surface's inputs and aggregate outputs only (a few topics instead of several per master).
RECORD_AGGREGATE = (r"^/surface/(elevation|zernike_cmd|panel_targets|panel_errors|surface_state|surface_summary"
                    r"|[a-z0-9_]+/(driver/bus_load|pose_command/stats))$|^/diagnostics$")


class RecorderWatch:
    """Which topics wanted by the recorder's regex (and with a publisher) have no subscription of
    the recorder node yet. `done()` polls the graph, at most every 0.5 s; a topic once seen
    recorded is not queried again, so the whole watch costs one query per topic."""

    def __init__(self, node, regex: str, recorder_name: str = "recorder") -> None:
        from hexapod_ros.bag.recorder_config import load_recorder_config
        from hexapod_ros.nodes.recorder_node import TopicSelection

        self.node = node
        self.selection = TopicSelection(regex=regex, exclude_regex=load_recorder_config().exclude_regex or None)
        self.recorder_name = recorder_name
        self.seen: set[str] = set()
        self.missing: set[str] = set()
        self.recorded = 0
        self._next = 0.0

    def done(self) -> bool:
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + 0.5
        missing = set()
        for topic, _ in self.node.get_topic_names_and_types():
            if topic in self.seen or not self.selection.wants(topic) or not self.node.count_publishers(topic):
                continue
            if any(i.node_name == self.recorder_name for i in self.node.get_subscriptions_info_by_topic(topic)):
                self.seen.add(topic)
            else:
                missing.add(topic)
        self.missing = missing
        self.recorded = len(self.seen)
        return bool(self.seen) and not missing


@dataclass
class Measurements:
    """What the probe collected while measuring (per sector and per bus, the last and peak values)."""

    stats_first: dict = field(default_factory=dict)
    stats_last: dict = field(default_factory=dict)
    step_max: float = 0.0
    step_p99_max: float = 0.0
    loads: dict = field(default_factory=dict)
    load_peak: dict = field(default_factory=dict)
    frames_per_second_peak: dict = field(default_factory=dict)
    #: {(sector, wall time of its start): what the sector said of a late step while measuring}
    late_steps: dict = field(default_factory=dict)
    measuring: bool = False


class SweepSession:
    """The manager (its model given) and the probe in one rclpy context of their own."""

    def __init__(self, model, surface_config_path: str, sectors: list[str], buses: list[str],
                 check: Callable[[], None] = lambda: None, log=print) -> None:
        self.model = model
        self.check = check
        self.log = log
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.manager = SurfaceManagerNode(context=self.context, model=model, parameter_overrides=[
            Parameter("surface_config", value=str(surface_config_path))])
        # the surface's markers beside the manager, from its layout: live viewers and the bag get them
        self.markers = SurfaceMarkersNode(context=self.context, layout=model.layout)
        self.probe = rclpy.create_node("surface_sweep_probe", namespace="/surface", context=self.context)
        self.m = Measurements()
        for sector in sectors:
            self.probe.create_subscription(String, f"/surface/{sector}/pose_command/stats",
                                           lambda msg, s=sector: self._on_stats(s, msg), STATUS_QOS)
        for bus in buses:
            self.probe.create_subscription(String, f"/surface/{bus}/driver/bus_load",
                                           lambda msg, b=bus: self._on_load(b, msg), STATUS_QOS)
        self.elevation_pub = self.probe.create_publisher(Float64, "elevation", COMMAND_QOS)
        self.executor = make_executor(self.context)
        self.executor.add_node(self.manager)
        self.executor.add_node(self.markers)
        self.executor.add_node(self.probe)
        self.core = self.manager.core

    # -- probe ---------------------------------------------------------------------------------
    def _on_stats(self, sector: str, msg: String) -> None:
        row = json.loads(msg.data)
        if not self.m.measuring:
            return
        first = self.m.stats_first.setdefault(sector, row)
        self.m.stats_last[sector] = row
        before = {late["at"] for late in first.get("late_recent", ())}  # late before the measurement
        for late in row.get("late_recent", ()):
            if late["at"] not in before:
                self.m.late_steps.setdefault((sector, late["at"]), late)
        if row.get("window_steps"):
            self.m.step_max = max(self.m.step_max, row["step_max_s"])
            self.m.step_p99_max = max(self.m.step_p99_max, row["step_p99_s"])

    def _on_load(self, bus: str, msg: String) -> None:
        row = json.loads(msg.data)[0]
        self.m.loads[bus] = row
        if self.m.measuring:
            self.m.load_peak[bus] = max(self.m.load_peak.get(bus, 0.0), row["utilisation"])
            self.m.frames_per_second_peak[bus] = max(self.m.frames_per_second_peak.get(bus, 0.0),
                                                     row.get("frames_per_second", 0.0))

    # -- driving -------------------------------------------------------------------------------
    def spin_until(self, pred, timeout: float, every: float = 0.05) -> bool:
        """Spin until `pred()` (asked at most every `every` [s]: the executor serves an event
        per spin, and the surface's predicates look at every master) or `timeout` [s]."""
        deadline = time.monotonic() + timeout
        asked = -1.0
        while True:
            now = time.monotonic()
            if now - asked >= every:
                asked = now
                if pred():
                    return True
            if now >= deadline:
                return pred()
            self.executor.spin_once(timeout_sec=0.02)
            self.check()

    def all_reached(self, excused: frozenset[int] = frozenset()) -> bool:
        """Every master reached its pose; those in `excused` may be faulted instead."""
        return all(s == REACHED or (k in excused and s == FAULTED)
                   for k, s in enumerate(self.core.states(time.monotonic())))

    def wait_for_masters(self, timeout: float) -> float:
        """Until the manager counts every master part of the surface (reported, and admitted
        with the others that came up: SurfaceManager's rejoin group) and every master subscribes
        the manager's commands (RuntimeError naming the missing ones); the time taken. A sweep
        that started while some were still waiting to join would have its first elevation
        fitted with them held at home, and uncommanded masters at rest count as reached."""
        t0 = time.monotonic()

        def missing() -> list[int]:
            lost = {k for k, s in enumerate(self.core.states(time.monotonic())) if s == LOST}
            return sorted(lost.union(self.manager.unmatched_masters()))

        if not self.spin_until(lambda: not missing(), timeout):
            gone = missing()
            raise RuntimeError(f"masters {gone[:10]}{'...' if len(gone) > 10 else ''} never joined the surface or never "
                               f"subscribed their commands within {timeout:g} s")
        return time.monotonic() - t0

    def wait_for_recorder(self, regex: str, timeout: float) -> dict:
        t0 = time.monotonic()
        watch = RecorderWatch(self.probe, regex)
        out = {"recorded_topics": 0}
        if self.spin_until(watch.done, timeout):
            out["recorder_subscribed_s"] = time.monotonic() - t0
            self.log(f"recorder subscribed to {watch.recorded} topics in {out['recorder_subscribed_s']:.1f} s")
        else:
            self.log(f"warning: the recorder did not subscribe to {len(watch.missing)} of "
                     f"{len(watch.missing) + watch.recorded} topics within {timeout:g} s, "
                     f"e.g. {sorted(watch.missing)[:5]}")
        out["recorded_topics"] = watch.recorded
        return out

    def elevation(self, el: float, settle_timeout: float, excused: frozenset[int] = frozenset()) -> dict:
        """Command elevation `el` [deg] and wait until every master reached its pose (those in
        `excused`, a fault injected on purpose, may be faulted instead)."""
        model = self.model
        d = model.deformation(float(el))
        expected = model.fit(d)
        before = model.rms(d)
        t0 = time.monotonic()
        sent = False
        # publish until the manager has the elevation (its commands match the fit), then wait
        while not sent and time.monotonic() - t0 < settle_timeout:
            self.elevation_pub.publish(Float64(data=float(el)))
            self.spin_until(lambda: self.core.elevation_deg == float(el), 0.5)
            sent = self.core.elevation_deg == float(el)
        t_commanded = time.monotonic()
        ok = self.spin_until(lambda: self.all_reached(excused), settle_timeout)
        t_done = time.monotonic()
        state = self.core.state(t_done)
        pending = [k for k, s in enumerate(state.master_states) if s != REACHED]
        return {"elevation_deg": float(el), "rms_before": before, "efficiency_before": model.efficiency(before),
                "rms_after": state.rms, "efficiency_after": state.efficiency, "rms_commanded": expected.rms,
                "all_reached": ok, "cycle_s": t_done - t0, "command_to_reached_s": t_done - t_commanded,
                "unavailable": state.unavailable_masters,
                "not_reached": {str(k): f"{state.master_states[k]}: {state.reasons[k] or self._why(k)}"
                                for k in pending[:10]}}

    def _why(self, k: int) -> str:
        """What the manager knows of a master that is not there (for a sweep that timed out)."""
        t = self.core.tracks[k]
        if t.pose is None or t.command is None:
            return "no pose reported" if t.pose is None else "no command"
        return (f"status {t.status or '-'}, pose {1e6 * abs(t.pose - t.command)[:3].max():.1f} um from the command"
                + ("" if t.reported_target is not None else ", no target reported"))

    def totals(self) -> dict:
        """Control steps and late steps during the measurement, over every sector."""
        first, last = self.m.stats_first, self.m.stats_last
        steps = sum(last[s]["steps_total"] - first[s]["steps_total"] for s in last)
        late = sum(last[s]["late_total"] - first[s]["late_total"] for s in last)
        return {"control_steps": steps, "late_steps": late, "step_time_max_s": self.m.step_max,
                "step_time_p99_max_s": self.m.step_p99_max,
                "per_sector": {s: {"steps": last[s]["steps_total"] - first[s]["steps_total"],
                                   "late": last[s]["late_total"] - first[s]["late_total"],
                                   "hexapods": last[s]["hexapods"]} for s in last},
                "late_step_detail": [{"sector": sector, **late} for (sector, _), late in
                                     sorted(self.m.late_steps.items(), key=lambda item: item[0][1])],
                "bus_utilisation_peak": self.m.load_peak, "bus_frames_per_second_peak": self.m.frames_per_second_peak,
                "bus_planned_worst_case": {b: r.get("planned_worst_case_utilisation") for b, r in self.m.loads.items()}}

    def close(self, ack_timeout: float = 3.0) -> None:
        """Stop the nodes, once the sweep's and the manager's reliable samples were acknowledged
        by their readers (at most `ack_timeout` [s] in all): a datagram a loaded reader dropped is
        repaired only at the writer's next heartbeat, and a writer destroyed before that loses the
        sample for good (measured: a recorder host's bag without the sweep's last elevation)."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + ack_timeout
        publishers = [p for node in (self.probe, self.manager) for p in node.publishers] if self.context.ok() else []
        for publisher in publishers:
            left = deadline - time.monotonic()
            if left <= 0 or not publisher.wait_for_all_acked(Duration(seconds=left)):
                break  # the deadline has passed
        stop_nodes([self.manager, self.markers, self.probe], self.executor, self.context)
