"""Fixtures shared by the tests (the helpers they use live in helpers.py)."""
from __future__ import annotations

import signal

import pytest
from helpers import Processes


@pytest.fixture
def processes():
    """Child processes of one test, every one stopped by its pid at the end, pass or fail."""
    group = Processes()
    try:
        yield group
    finally:
        group.stop_all()


@pytest.fixture
def rclpy_context():
    """An initialised rclpy context of this test's own, shut down at the end."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


@pytest.fixture(autouse=True)
def _ctrl_c_reaches_children():
    """Every test starts with this process's SIGINT caught, never ignored: an ignored SIGINT is
    inherited across a child's exec, and a program's first Ctrl-C would then be lost (a test of
    an in-process command that ends ignoring signals, as a process that is ending does, left it
    so: the bringup Ctrl-C test then waited for an exit that could not come)."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
