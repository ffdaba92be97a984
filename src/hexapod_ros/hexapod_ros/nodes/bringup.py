"""One hexapod in one process: driver (lifecycle) + pose-command node (+ recorder), one executor.

With `sim=True` the simulated stepper driver is started as its own process first (it ends with
this one, however this one ends) and the driver opens its pseudo-terminal through python-can's
slcan interface, exactly as it would an adapter.

Everything that can fail is checked before anything starts (the namespace, every configuration
file), and a failure at any later step, or a signal at any moment, ends in the same orderly stop:
the driver's I/O first (deactivate, reader joined), then the nodes, the executor and the context,
the bag closed, the simulator stopped, its working directory removed.
"""
from __future__ import annotations

import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import rclpy
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.validate_namespace import validate_namespace

from hexapod_msgs_py.names import DEFAULT_HEXAPOD_NAMESPACE, Topics
from hexapod_ros.config_loading import ConfigError
from hexapod_ros.driver.config import DriverConfig
from hexapod_ros.kinematics.geometry import HexapodConfig
from hexapod_ros.motion.pose_commander import PoseCommandConfig
from hexapod_ros.nodes.graph import DuplicateNode, ensure_unique
from hexapod_ros.nodes.spinning import StopFlag, make_executor, stop_nodes
from hexapod_ros.sim.process import SimDriverProcess


class BringupError(RuntimeError):
    """The bringup could not reach the active state; the message says which step failed and why."""


@dataclass
class BringupOptions:
    namespace: str = DEFAULT_HEXAPOD_NAMESPACE
    sim: bool = True
    protocol: str = "hexapod_stepper"
    hexapod_config: str | None = None
    driver_config: str | None = None
    pose_command_config: str | None = None
    record: bool = True
    record_dir: str | None = None
    sim_args: list[str] = field(default_factory=list)
    driver_overrides: dict = field(default_factory=dict)  # driver parameters, e.g. {"transport.channel": ...}
    unique_timeout: float = 1.0  # [s] of discovery to look for a bringup already using the namespace


def check_options(o: BringupOptions) -> None:
    """Everything that can be checked before anything starts; BringupError naming the problem."""
    try:
        validate_namespace(o.namespace)
    except Exception as exc:  # rclpy's InvalidNamespaceException carries a multi-line explanation
        raise BringupError(f"--namespace {o.namespace!r}: {str(exc).splitlines()[0]}") from None
    try:
        HexapodConfig.from_yaml(o.hexapod_config)
        DriverConfig.from_yaml(o.driver_config)
        PoseCommandConfig.from_yaml(o.pose_command_config)
    except ConfigError as exc:
        raise BringupError(str(exc)) from None


class HexapodBringup:
    """Owns the simulator (with --sim), the nodes, the executor and their orderly shutdown."""

    def __init__(self, options: BringupOptions, stop: StopFlag | None = None):
        self.options = options
        self.stop_flag = stop or StopFlag()
        self.sim: SimDriverProcess | None = None
        self.workdir: Path | None = None
        self.context = None
        self.executor = None
        self.driver = None
        self.pose_command = None
        self.recorder = None
        self.bag_dir: Path | None = None
        self._spinner: threading.Thread | None = None
        self._spin_stop = threading.Event()

    def _interrupted(self) -> None:
        if self.stop_flag.is_set():
            raise BringupError("interrupted")

    def start(self) -> None:
        """Bring everything up to the active state; BringupError (one line) otherwise. Call
        `shutdown()` afterwards in every case."""
        from hexapod_ros.nodes.driver_node import DriverNode
        from hexapod_ros.nodes.pose_command_node import PoseCommandNode

        o = self.options
        check_options(o)
        overrides = dict(o.driver_overrides)
        if o.hexapod_config:
            overrides["hexapod_config"] = str(o.hexapod_config)
        if o.protocol != "hexapod_stepper":
            overrides["protocol"] = o.protocol
        if o.sim:
            # the link is a stable path across simulator restarts (the pty name is not)
            self.workdir = Path(tempfile.mkdtemp(prefix="hexapod-sim-"))
            extra = list(o.sim_args) + (["--hexapod-config", str(o.hexapod_config)] if o.hexapod_config else [])
            if o.protocol != "hexapod_stepper":
                extra += ["--protocol", o.protocol]
            sim = SimDriverProcess(hexapod_ids="1", link=self.workdir / "tty", control=self.workdir / "control.sock",
                                   extra=tuple(extra))
            self.sim = sim
            try:
                sim.start()
            except RuntimeError as exc:
                raise BringupError(str(exc)) from None
            overrides.update({"transport.interface": "slcan", "transport.channel": sim.channel, "hexapod_id": 1})
        self._interrupted()
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.executor = make_executor(self.context)
        ns = o.namespace.rstrip("/")
        if o.record:
            from hexapod_ros.bag.recorder_config import default_bag_directory
            from hexapod_ros.nodes.recorder_node import RecorderNode

            self.bag_dir = Path(o.record_dir) if o.record_dir else default_bag_directory("hexapod")
            # everything of this hexapod and the diagnostics, as `ros2 bag record` with a regex
            self.recorder = RecorderNode(self.bag_dir, regex=f"^({ns}/|/diagnostics$)", context=self.context)
        self.driver = DriverNode(namespace=o.namespace, overrides=overrides, config_file=o.driver_config,
                                 context=self.context)
        params = []
        if o.hexapod_config:
            params.append(Parameter("hexapod_config", value=str(o.hexapod_config)))
        if o.pose_command_config:
            params.append(Parameter("pose_command_config", value=str(o.pose_command_config)))
        self.pose_command = PoseCommandNode(namespace=o.namespace, context=self.context, parameter_overrides=params)
        if self.recorder is not None:
            # pose commands often come from one-shot publishers (ros2 topic pub --once, pub-pose):
            # the recorder subscribes at once rather than when discovery shows the topic, and after
            # the pose-command node, so that its reader is announced second. A `--once` publisher
            # (it waits for one matched reader) that matched the recorder's first published
            # before it knew the pose-command node's, which then never got the pose (volatile).
            from hexapod_msgs_py.qos import COMMAND_QOS

            self.recorder.expect(f"{ns}/{Topics.POSE_CMD}", "geometry_msgs/msg/PoseStamped", COMMAND_QOS)
        try:
            ensure_unique([self.driver, self.pose_command], o.unique_timeout)
        except DuplicateNode as exc:
            raise BringupError(str(exc)) from None
        self._interrupted()
        for node in self.nodes:
            self.executor.add_node(node)
        self._spinner = threading.Thread(target=self._spin, name="bringup-executor", daemon=True)
        self._spinner.start()
        if self.driver.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise BringupError(f"driver configure failed: {self.driver.last_error or 'see the log'}")
        self._interrupted()
        if self.driver.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise BringupError("driver activate failed")

    @property
    def nodes(self) -> list:
        return [n for n in (self.driver, self.pose_command, self.recorder) if n is not None]

    def _spin(self) -> None:
        while not self._spin_stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.1)

    def wait(self, duration: float | None = None) -> None:
        """Block until SIGINT/SIGTERM (or `duration` seconds)."""
        deadline = None if duration is None else time.monotonic() + duration
        while not self.stop_flag.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            # a dead simulator is the driver's business (watchdog, reconnect, ~/recover)
            self.stop_flag.event.wait(0.1)

    def shutdown(self) -> None:
        """Stop the driver's I/O, the nodes, the executor and the context, close the bag, stop
        the simulator and remove its working directory: in that order, each step attempted."""
        try:
            if self._spinner is not None:
                self._spin_stop.set()
                self._spinner.join(timeout=5.0)
            if self.context is not None:
                stop_nodes(self.nodes, self.executor, self.context)
        finally:
            if self.sim is not None:
                self.sim.stop()
            if self.workdir is not None:
                shutil.rmtree(self.workdir, ignore_errors=True)
