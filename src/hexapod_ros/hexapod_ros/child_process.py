"""Stopping a child process the one way the suite allows: by its pid, escalating politely."""
from __future__ import annotations

import signal
import subprocess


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
