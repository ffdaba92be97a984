"""Whatever ends a bringup ends its children: Ctrl-C at any moment, SIGKILL, a bad argument, a
second bringup on the same names; and the driver never opens a device it was not configured for.

Children are found by what only they carry: each bringup here runs with a TMPDIR of its own, so
its simulator's command line names that directory (the processes are only looked at, never
signalled by name)."""
from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import Processes, ros_env, wait_for

from hexapod_ros.sim.process import SimDriverProcess

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def processes_naming(text: str) -> list[int]:
    """Pids of live processes whose command line contains `text`."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if text in cmdline and state != "Z":
            out.append(int(entry.name))
    return out


def start_bringup(processes: Processes, tmp_path: Path, *args: str, domain: int | None = None):
    tmp = tmp_path / f"tmp{len(processes.procs)}"
    tmp.mkdir()
    env = ros_env(TMPDIR=str(tmp))
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    proc = processes.hexapod_ros("bringup", "--sim", "--no-record", *args, env=env)
    return proc, str(tmp)


def wait_banner(proc, timeout=90.0) -> str:
    """Read stdout until the ready banner (or the end of the output); return what was read."""
    text = b""
    fd = proc.stdout.fileno()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and b"Ctrl-C stops everything" not in text:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            text += chunk
    return text.decode(errors="replace")


def _sim_dirs(tmp: str) -> list[Path]:
    return list(Path(tmp).glob("hexapod-sim-*"))


def test_a_ctrl_c_whose_exception_a_library_swallowed_still_stops_the_program():
    """Seen here: SIGINT 0.6 s into a bringup (the CLI's start-up, KeyboardInterrupt raised inside
    an import that caught it) and the bringup went on and waited for a second Ctrl-C. The CLI notes
    every Ctrl-C; the stop flag installed afterwards takes it as a stop request."""
    from hexapod_ros.cli import main as cli_main
    from hexapod_ros.interrupts import ctrl_c_seen, forget_ctrl_c
    from hexapod_ros.nodes.spinning import StopFlag

    guard = cli_main._CtrlC()
    guard.install()
    try:
        try:
            os.kill(os.getpid(), signal.SIGINT)
            wait_for(lambda: False, 0.5)  # the handler runs here and raises
        except KeyboardInterrupt:
            pass  # swallowed, as the library did
        assert ctrl_c_seen()
    finally:
        guard.uninstall(process_is_ending=False)
    stop = StopFlag().install()
    try:
        assert stop.is_set() and stop.signal == signal.SIGINT
    finally:
        stop.restore()
        forget_ctrl_c()
    stop = StopFlag().install()  # forgotten once the command that saw it ended
    try:
        assert not stop.is_set()
    finally:
        stop.restore()


#: the moments of the Ctrl-C: the stages a bringup goes through, each observed from outside
STAGES = {
    # at once: as soon as the program runs. Not earlier: between fork and exec the child still has
    # the test's own (Python) SIGINT handler, which takes the signal and loses it at the exec
    "at once": lambda proc, tmp: b"hexapod_ros.cli.main" in Path(f"/proc/{proc.pid}/cmdline").read_bytes(),
    "simulator starting": lambda proc, tmp: bool(processes_naming(tmp)),
    "simulator serving": lambda proc, tmp: any((d / "tty").is_symlink() for d in _sim_dirs(tmp)),
    "ready": None,
}


@pytest.mark.parametrize("stage", list(STAGES))
def test_ctrl_c_at_any_moment_of_a_bringup_ends_it_and_its_simulator_cleanly(processes, tmp_path, stage):
    proc, tmp = start_bringup(processes, tmp_path)
    if STAGES[stage] is None:
        assert "Ctrl-C stops everything" in wait_banner(proc)
    else:
        assert wait_for(lambda: STAGES[stage](proc, tmp), 60.0, interval=0.005)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole foreground group
    # 130: stopped in order; -SIGINT: before the interpreter had a handler (nothing started yet)
    assert proc.wait(60) in (0, 130, -signal.SIGINT)
    err = proc.stderr.read()
    assert "Traceback" not in err and "terminate called" not in err, err
    assert wait_for(lambda: not processes_naming(tmp), 15.0), "the simulator outlived its bringup"
    assert not _sim_dirs(tmp), "the simulator's directory was left behind"


def test_a_sigkilled_bringup_takes_its_simulator_with_it(processes, tmp_path):
    proc, tmp = start_bringup(processes, tmp_path)
    assert "Ctrl-C stops everything" in wait_banner(proc)
    assert processes_naming(tmp)
    proc.kill()
    proc.wait(10)
    assert wait_for(lambda: not processes_naming(tmp), 15.0), "orphaned simulator"


def test_a_bad_namespace_is_one_line_and_starts_nothing(processes, tmp_path):
    proc, tmp = start_bringup(processes, tmp_path, "--namespace", "bad name!")
    assert proc.wait(60) == 1
    err = proc.stderr.read()
    assert err.strip().splitlines() == [err.strip()] and "--namespace 'bad name!'" in err and "Traceback" not in err
    assert not processes_naming(tmp)


def test_an_invalid_hexapod_config_is_named_in_one_line(processes, tmp_path):
    bad = tmp_path / "hexapod.yaml"
    bad.write_text("limits:\n  vertical_stroke: -0.01\n")
    proc, tmp = start_bringup(processes, tmp_path, "--hexapod-config", str(bad))
    assert proc.wait(60) == 1
    err = proc.stderr.read().strip()
    assert len(err.splitlines()) == 1 and str(bad) in err and "vertical_stroke" in err, err
    assert not processes_naming(tmp)


def test_a_second_bringup_with_the_same_names_refuses_to_start(processes, tmp_path):
    domain = 200 + os.getpid() % 30
    first, _ = start_bringup(processes, tmp_path, domain=domain)
    assert "Ctrl-C stops everything" in wait_banner(first)
    second, tmp2 = start_bringup(processes, tmp_path, domain=domain)
    assert second.wait(90) == 1
    err = second.stderr.read()
    assert "already running on ROS_DOMAIN_ID" in err and "/hexapod/" in err and "Traceback" not in err, err
    assert wait_for(lambda: not processes_naming(tmp2), 15.0)
    assert first.poll() is None  # the first one is untouched


def test_the_simulator_launcher_reports_the_simulators_own_error():
    """EOF on stdout comes before the child is reapable: the launcher waits for it and reads its
    stderr, every time."""
    for _ in range(15):
        with pytest.raises(RuntimeError) as err:
            SimDriverProcess(hexapod_ids="40").start()
        assert "exited with 2" in str(err.value) and "hexapod id" in str(err.value), str(err.value)


def test_a_stale_link_to_a_foreign_device_is_never_opened(tmp_path):
    """After kill -9 of the simulator its link stays; a device another program opened under that
    name must not be written to (the driver's set-up lines would land in a stranger's terminal)."""
    from hexapod_ros.driver.channel_guard import ChannelGuard, UntrustedChannel

    link = tmp_path / "tty"
    sim = SimDriverProcess(link=link).start()
    guard = ChannelGuard(str(link))
    assert guard.check() == os.path.realpath(link)  # the simulator's published device: trusted
    sim.proc.kill()
    sim.proc.wait(10)
    sim.stop()
    assert link.is_symlink(), "SIGKILL leaves the link behind"
    master, slave = os.openpty()  # another program's terminal
    try:
        os.unlink(link)
        os.symlink(os.ttyname(slave), link)
        with pytest.raises(UntrustedChannel, match="no longer running"):
            guard.check()
        # a restarted simulator publishes afresh: trusted again
        sim2 = SimDriverProcess(link=link).start()
        try:
            assert guard.check() == os.path.realpath(link) != os.ttyname(slave)
        finally:
            sim2.stop()
    finally:
        os.close(master)
        os.close(slave)


def test_a_link_without_an_owner_is_trusted_only_while_it_names_the_same_device(tmp_path):
    from hexapod_ros.driver.channel_guard import ChannelGuard, UntrustedChannel

    a = os.openpty()
    b = os.openpty()
    link = tmp_path / "adapter"
    try:
        os.symlink(os.ttyname(a[1]), link)
        guard = ChannelGuard(str(link))
        assert guard.check() == os.ttyname(a[1])
        os.unlink(link)
        os.symlink(os.ttyname(b[1]), link)
        with pytest.raises(UntrustedChannel, match="foreign device"):
            guard.check()
    finally:
        for fd in (*a, *b):
            os.close(fd)


_HANGING_STOP = """
import sys, threading
from rclpy.node import Node
from hexapod_ros.nodes.spinning import run_nodes

class Stuck(Node):
    def stop_io(self):  # a stop that never ends: a reader thread that cannot be joined
        threading.Event().wait()

def build(context):
    node = Stuck("stuck_stop", context=context)
    return [node], lambda: print("spinning", flush=True) or True

sys.exit(run_nodes(build, ["stuck_stop"], "stuck_stop", stop_deadline=float(sys.argv[1])))
"""


def test_a_stop_that_hangs_prints_every_stack_and_exits_instead_of_waiting_for_a_sigkill(processes):
    """Under `ros2 launch` a node whose stop hung was SIGKILLed 10 s after the SIGINT without a
    word. The watchdog armed when the stop begins prints every thread's stack (the hung call in
    it) and ends the process with exit 1 at the deadline."""
    proc = processes.start([sys.executable, "-c", _HANGING_STOP, "1.5"])
    assert proc.stdout.readline().strip() == "spinning", proc.stderr.read()
    proc.send_signal(signal.SIGINT)
    try:
        code = proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("the hung stop was never ended by its watchdog")
    err = proc.stderr.read()
    assert code == 1, err
    assert "Timeout" in err and "stop_io" in err, err

