"""The one record of a Ctrl-C seen before a program's own stop handling took over (pure).

`hexapod-ros` turns a Ctrl-C during its start-up into KeyboardInterrupt, and a library that
swallows the exception (an import guarded by a bare `except`) would make it vanish: the program
would then go on starting, and wait for a second Ctrl-C (seen in the tests: a bringup sent SIGINT
0.6 s after it started, still running a minute later). The CLI notes every Ctrl-C here, and
`nodes.spinning.StopFlag.install()` takes one noted before it as a stop request.
"""
from __future__ import annotations

import threading

_seen = threading.Event()


def note_ctrl_c() -> None:
    _seen.set()


def ctrl_c_seen() -> bool:
    return _seen.is_set()


def forget_ctrl_c() -> None:
    """The command that saw it has ended (main() called again in one process: the tests)."""
    _seen.clear()
