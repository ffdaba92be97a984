"""Child processes the one way the suite allows: stopped by their pid, escalating politely, and
ending with their parent whatever ends it.

`start_child()` starts a process in a session of its own (so that a Ctrl-C to the terminal's
process group reaches the parent, which stops its children in order) with Linux's
`PR_SET_PDEATHSIG`: when the parent dies, even by SIGKILL, the kernel sends the child SIGTERM, so
no simulator or sector process is ever orphaned.
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess

_PR_SET_PDEATHSIG = 1


def follow_parent(parent_pid: int | None = None) -> None:
    """In a child (preexec_fn): SIGTERM when the parent thread's process dies; if the parent is
    already gone (it died between fork and here), terminate at once."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if parent_pid is not None and os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGTERM)


def start_child(args: list[str], **kwargs) -> subprocess.Popen:
    """subprocess.Popen(args) in its own session, ending when this process ends (see above)."""
    parent = os.getpid()
    kwargs.setdefault("start_new_session", True)
    return subprocess.Popen(args, preexec_fn=lambda: follow_parent(parent), **kwargs)


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> int | None:
    """SIGINT (a clean shutdown, `timeout` s), then SIGTERM, then SIGKILL (3 s each), to this
    pid only; returns the exit code (None if it could not be reaped)."""
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        if proc.poll() is not None:
            break
        try:
            proc.send_signal(sig)
            proc.wait(wait)
            break
        except ProcessLookupError:
            break
        except subprocess.TimeoutExpired:
            continue
    return proc.poll()


def descendants(pid: int) -> list[int]:
    """Every process below `pid`, from /proc's children lists (Linux), parents before children."""
    from pathlib import Path

    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                children = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            out += children
            todo += children
    return out
