"""How every process of the suite runs its nodes: one executor, our own signal handling, and an
orderly stop that ends the threads that publish before the context goes.

rclpy's default SIGINT handler shuts the context down at once, while the driver's CAN reader
thread may be publishing and the executor may be waiting: that gave `RCLError: publisher's
context is invalid`, `failed to initialize wait set` and C++ aborts (`terminate called without
an active exception`) under `ros2 launch`. Here SIGINT and SIGTERM only set a flag; the loop then
stops the nodes' I/O (`stop_io()`: deactivate, join the reader), destroys the nodes, shuts the
executor and the context down, in that order, and the process exits 0.

The executor is rclpy's EventsExecutor (C++, shipped as rclpy.experimental in Jazzy): rclpy's
SingleThreadedExecutor rebuilds its wait set in Python on every wake, ~36 ms per wake with 300
entities and ~55 ms with 1400 (a surface sector has thousands), against ~0.3 ms.
"""
from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable

import rclpy
from rclpy.context import Context
from rclpy.node import Node

from hexapod_ros.interrupts import ctrl_c_seen
from hexapod_ros.nodes.graph import DuplicateNode, ensure_unique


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
    """The orderly end: stop every node's I/O threads, destroy the nodes, then the executor and
    the context (never raises: each step is attempted)."""
    for node in nodes:
        stop_io = getattr(node, "stop_io", None)
        if stop_io is not None:
            try:
                stop_io()
            except Exception as exc:  # a dead bus cannot be deactivated; the close still happens
                print(f"{node.get_name()}: stop: {exc}", file=sys.stderr)
    if executor is not None:
        for node in nodes:
            try:
                executor.remove_node(node)
            except Exception:
                pass
    for node in nodes:
        try:
            node.destroy_node()
        except Exception:
            pass
    if executor is not None:
        try:
            executor.shutdown()
        except Exception:
            pass
    if context.ok():
        rclpy.shutdown(context=context)


def run_nodes(build: Callable[[Context], tuple[list[Node], Callable[[], bool] | None]], argv: list[str] | None,
              prog: str) -> int:
    """Init rclpy with `argv` in a context of its own, `build(context)` the nodes (and an
    optional start-up step run once they spin, returning False to give up), spin until SIGINT,
    SIGTERM or an external shutdown, then stop everything in order; returns the exit code."""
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
        while code == 0 and not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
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
