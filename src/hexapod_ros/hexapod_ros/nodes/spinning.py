"""How every process of the suite runs its nodes: one executor, our own signal handling, and an
orderly stop that ends the threads that publish before the context goes.

rclpy's default SIGINT handler shuts the context down at once, while the driver's CAN reader
thread may be publishing and the executor may be waiting: that gave `RCLError: publisher's
context is invalid`, `failed to initialize wait set` and C++ aborts (`terminate called without
an active exception`) under `ros2 launch`. Here SIGINT and SIGTERM only set a flag; the loop then
stops the nodes' I/O (`stop_io()`: deactivate, join the reader), shuts the executor down (it
takes its callbacks off the timers, subscriptions and services while they still exist), destroys
the nodes, then the context, in that order, and the process exits 0.

A stop that hangs (in our code, rclpy, the middleware, or the interpreter's finalisation after
it) must not end in a silent SIGKILL from `ros2 launch` 10 s later, with nothing said: once the
stop begins, faulthandler's watchdog (a C thread, alive through finalisation) prints every
thread's stack to stderr after STOP_DEADLINE and exits 1 (one CI run saw a launched
pose_command_node killed -9 after its SIGINT, without a line of output, once in all our runs).

The executor is rclpy's EventsExecutor (C++, shipped as rclpy.experimental in Jazzy): rclpy's
SingleThreadedExecutor rebuilds its wait set in Python on every wake, ~36 ms per wake with 300
entities and ~55 ms with 1400 (a surface sector has thousands), against ~0.3 ms.
"""
from __future__ import annotations

import faulthandler
import signal
import sys
import threading
from collections.abc import Callable

import rclpy
from rclpy.context import Context
from rclpy.node import Node

from hexapod_ros.interrupts import ctrl_c_seen
from hexapod_ros.memory import freeze_startup_objects
from hexapod_ros.nodes.graph import DuplicateNode, ensure_unique

#: [s] from the stop request to the process's end, past which the stop counts as hung: above the
#: slowest stop measured (0.8 s beside `stress-ng --cpu 2`), below `ros2 launch`'s SIGKILL (10 s).
STOP_DEADLINE = 8.0


def make_executor(context: Context):
    """The executor of every process of the suite (see the module text)."""
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)


class StopFlag:
    """Set by SIGINT/SIGTERM (or by the program); `install()` replaces rclpy's handlers."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None
        self._previous: dict = {}

    def install(self) -> StopFlag:
        def handler(signum, frame):
            self.signal = signum
            self.event.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, handler)
        if ctrl_c_seen():  # a Ctrl-C came before this flag, and something swallowed its exception
            handler(signal.SIGINT, None)
        return self

    def restore(self) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    @staticmethod
    def ignore_from_now() -> None:
        """The process is ending: a further SIGINT/SIGTERM (a launch signals the group and each
        pid; an impatient second Ctrl-C) must not kill it while the interpreter finalises, which
        puts the default action back for every signal with a Python handler (exit -2); an ignored
        signal stays ignored."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)

    def is_set(self) -> bool:
        return self.event.is_set()


def stop_nodes(nodes: list[Node], executor, context: Context) -> None:
    """The orderly end: stop every node's I/O threads, shut the executor down, destroy the nodes,
    then the context (never raises: each step is attempted). The executor goes before the nodes:
    its shutdown unregisters its callbacks from every timer, subscription and service of its
    nodes, which must still exist then (destroyed first, the EventsExecutor was left to take its
    callbacks off finalised rcl handles)."""
    for node in nodes:
        stop_io = getattr(node, "stop_io", None)
        if stop_io is not None:
            try:
                stop_io()
            except Exception as exc:  # a dead bus cannot be deactivated; the close still happens
                print(f"{node.get_name()}: stop: {exc}", file=sys.stderr)
    if executor is not None:
        try:
            executor.shutdown()
        except Exception:
            pass
    for node in nodes:
        try:
            node.destroy_node()
        except Exception:
            pass
    if context.ok():
        rclpy.shutdown(context=context)


def run_nodes(build: Callable[[Context], tuple[list[Node], Callable[[], bool] | None]], argv: list[str] | None,
              prog: str, stop_deadline: float | None = STOP_DEADLINE) -> int:
    """Init rclpy with `argv` in a context of its own, `build(context)` the nodes (and an
    optional start-up step run once they spin, returning False to give up), spin until SIGINT,
    SIGTERM or an external shutdown, then stop everything in order; returns the exit code.
    For a process's main: a stop still running `stop_deadline` after it began (finalisation
    included) prints every thread's stack and ends the process with exit 1 (module text); None
    arms no watchdog (a caller that goes on living after the stop)."""
    stop = StopFlag().install()
    context = Context()
    try:
        rclpy.init(args=argv, context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    except Exception as exc:  # malformed --ros-args
        print(f"{prog}: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    nodes: list[Node] = []
    executor = None
    code = 0
    try:
        try:
            nodes, start = build(context)
        except Exception as exc:  # an invalid name or parameter: one line, no traceback
            print(f"{prog}: cannot start: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}",
                  file=sys.stderr)
            return 2
        try:
            ensure_unique(nodes)
        except DuplicateNode as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return 2
        executor = make_executor(context)
        for node in nodes:
            executor.add_node(node)
        if start is not None and not start():
            code = 1
        else:
            freeze_startup_objects()  # what was built lives as long as the process (hexapod_ros.memory)
        while code == 0 and not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        if stop_deadline is not None:
            faulthandler.dump_traceback_later(stop_deadline, exit=True, file=sys.stderr)
        stop_nodes(nodes, executor, context)
        stop.ignore_from_now()
    return code


def spin_node(factory: Callable[..., Node], args: list[str] | None = None) -> int:
    """`main()` of a node without start-up steps: build it with `context=` and run it."""
    prog = factory.__name__ if hasattr(factory, "__name__") else "node"
    return run_nodes(lambda context: ([factory(context=context)], None), args, prog)


def ros_arguments(argv: list[str]) -> list[str]:
    """The `--ros-args ...` part of argv (what `ros2 run` passes for rcl), nothing else."""
    return argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
