"""One hexapod in one process: driver (lifecycle) + pose-command node (+ recorder), one executor.

With `sim=True` the simulated stepper driver is started as its own process first and the driver
opens its pseudo-terminal through python-can's slcan interface, exactly as it would an adapter.
"""
from __future__ import annotations

import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn

from hexapod_msgs_py.names import DEFAULT_HEXAPOD_NAMESPACE, Topics
from hexapod_msgs_py.qos import COMMAND_QOS
from hexapod_ros.nodes.driver_node import DriverNode
from hexapod_ros.nodes.pose_command_node import PoseCommandNode
from hexapod_ros.sim.process import SimDriverProcess


class BringupError(RuntimeError):
    """The bringup could not reach the active state; the message says which step failed."""


@dataclass
class BringupOptions:
    namespace: str = DEFAULT_HEXAPOD_NAMESPACE
    sim: bool = True
    hexapod_config: str | None = None
    driver_config: str | None = None
    pose_command_config: str | None = None
    record: bool = True
    record_dir: str | None = None
    sim_args: list[str] = field(default_factory=list)
    driver_overrides: dict = field(default_factory=dict)  # driver parameters, e.g. {"transport.channel": ...}


class HexapodBringup:
    """Owns the simulator (with --sim), the nodes, the executor and their orderly shutdown."""

    def __init__(self, options: BringupOptions):
        self.options = options
        self.sim: SimDriverProcess | None = None
        self.context = None
        self.executor: SingleThreadedExecutor | None = None
        self.driver: DriverNode | None = None
        self.pose_command: PoseCommandNode | None = None
        self.recorder = None
        self.bag_dir: Path | None = None

    def start(self) -> None:
        o = self.options
        overrides = dict(o.driver_overrides)
        if o.hexapod_config:
            overrides["hexapod_config"] = str(o.hexapod_config)
        if o.sim:
            # the link is a stable path across simulator restarts (the pty name is not)
            workdir = Path(tempfile.mkdtemp(prefix="hexapod-sim-"))
            extra = list(o.sim_args) + (["--hexapod-config", str(o.hexapod_config)] if o.hexapod_config else [])
            self.sim = SimDriverProcess(hexapod_ids="1", link=workdir / "tty", control=workdir / "control.sock",
                                        extra=tuple(extra)).start()
            overrides.update({"transport.interface": "slcan", "transport.channel": self.sim.channel,
                              "hexapod_id": 1})
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        # single-threaded: rclpy's MultiThreadedExecutor busy-polls its wait set and starved the
        # driver's CAN reader thread of the GIL; the callbacks here are short, and the bus I/O has
        # its own thread
        self.executor = SingleThreadedExecutor(context=self.context)
        if o.record:
            from hexapod_ros.bag.recorder_config import default_bag_directory
            from hexapod_ros.nodes.recorder_node import RecorderNode

            self.bag_dir = Path(o.record_dir) if o.record_dir else default_bag_directory("hexapod")
            # everything of this hexapod and the diagnostics, as `ros2 bag record` with a regex
            ns = o.namespace.rstrip("/")
            self.recorder = RecorderNode(self.bag_dir, regex=f"^({ns}/|/diagnostics$)", context=self.context)
            # pose commands often come from one-shot publishers (ros2 topic pub --once, pub-pose)
            self.recorder.expect(f"{ns}/{Topics.POSE_CMD}", "geometry_msgs/msg/PoseStamped", COMMAND_QOS)
            self.executor.add_node(self.recorder)
        self.driver = DriverNode(namespace=o.namespace, overrides=overrides, config_file=o.driver_config,
                                 context=self.context)
        params = []
        from rclpy.parameter import Parameter
        if o.hexapod_config:
            params.append(Parameter("hexapod_config", value=str(o.hexapod_config)))
        if o.pose_command_config:
            params.append(Parameter("pose_command_config", value=str(o.pose_command_config)))
        self.pose_command = PoseCommandNode(namespace=o.namespace, context=self.context, parameter_overrides=params)
        for node in (self.driver, self.pose_command):
            self.executor.add_node(node)
        self._spinner = threading.Thread(target=self._spin, name="bringup-executor", daemon=True)
        self._spinner.start()
        if self.driver.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise BringupError("driver configure failed (no heartbeat from the controllers? see the log)")
        if self.driver.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise BringupError("driver activate failed")

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def wait(self, duration: float | None = None) -> None:
        """Block until SIGINT/SIGTERM (or `duration` seconds)."""
        stop = threading.Event()
        previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            deadline = None if duration is None else time.monotonic() + duration
            while not stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                if self.sim is not None and self.sim.proc.poll() is not None:
                    # the driver's watchdog reports it; the bringup keeps running so that a
                    # restarted simulator can be recovered with ~/recover
                    pass
                stop.wait(0.1)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def shutdown(self) -> None:
        """Deactivate and clean up the driver, close the bag, stop the simulator: in that order."""
        try:
            if self.driver is not None:
                state = self.driver._state_machine.current_state[1] if hasattr(self.driver, "_state_machine") else ""
                if state == "active":
                    self.driver.trigger_deactivate()
                    state = "inactive"
                if state == "inactive":
                    self.driver.trigger_cleanup()
        finally:
            if self.executor is not None:
                self.executor.shutdown(timeout_sec=2.0)
                # the spinning thread must be gone before the nodes and the context are
                if getattr(self, "_spinner", None) is not None:
                    self._spinner.join(timeout=5.0)
            for node in (self.pose_command, self.driver, self.recorder):
                if node is not None:
                    node.destroy_node()
            if self.context is not None and self.context.ok():
                rclpy.shutdown(context=self.context)
            if self.sim is not None:
                self.sim.stop()
