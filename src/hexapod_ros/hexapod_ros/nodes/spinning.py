"""What every node's `main()` shares: init, spin until Ctrl-C or shutdown, clean up."""
from __future__ import annotations

from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


def spin_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Initialise rclpy with `args`, build the node, spin it until Ctrl-C or an external
    shutdown, then destroy it and shut rclpy down; returns the exit code (0)."""
    rclpy.init(args=args)
    node = factory()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def ros_arguments(argv: list[str]) -> list[str]:
    """The `--ros-args ...` part of argv (what `ros2 run` passes for rcl), nothing else."""
    return argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
