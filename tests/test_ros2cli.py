"""What the README promises to `ros2` users, with the real ROS 2 Jazzy CLI and `ros2 launch`
(../shared/tools/ros2cli, built into /tmp by its setup.sh): the kit's own check of the README's
lines, and the launched nodes stopping cleanly (exit 0, no traceback) on SIGINT and on SIGTERM,
20 times out of 20. Marked `ros2cli`; skipped with the reason when the kit is not beside the
repository."""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import pytest
import yaml
from helpers import REPO_ROOT, SHARED_DIR, Processes, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.ros2cli]

KIT = SHARED_DIR / "tools" / "ros2cli"
KIT_VENV = Path(os.environ.get("ROS2CLI_VENV", "/tmp/ros2cli-venv"))
DOMAIN = 210 + os.getpid() % 20  # its own, away from the suite's 10..99 and the kit's 120


def kit_env(**extra: str) -> dict:
    """This process's environment without what the project venv's ROS bootstrap put in it (its
    LD_LIBRARY_PATH and marker): the kit's own venv sets up its libraries itself."""
    env = {k: v for k, v in os.environ.items() if k not in ("LD_LIBRARY_PATH", "_ROS_WHEELS_BOOTSTRAP_COMPLETE",
                                                           "AMENT_PREFIX_PATH", "PYTHONPATH")}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def kit():
    if not (KIT / "setup.sh").is_file():
        pytest.skip(f"the ros2 CLI kit is not at {KIT} (it comes with shared/ beside the repository)")
    setup = subprocess.run(["bash", str(KIT / "setup.sh"), str(REPO_ROOT)], capture_output=True, text=True,
                           timeout=1200, env=kit_env())
    assert setup.returncode == 0, setup.stdout[-2000:] + setup.stderr[-2000:]
    return KIT_VENV


def test_the_readme_ros2_lines_work_with_the_real_ros2_cli(kit, tmp_path):
    """The kit's check: the bringup with `ros2 node/topic/service/lifecycle/param`, the README's
    `ros2 topic pub` line to the inverse kinematics, the documented service calls, colcon and
    `ros2 launch` (a clean shutdown included)."""
    env = kit_env(CHECK_WORK=str(tmp_path / "check"), ROS2CLI_VENV=str(kit))
    proc = subprocess.run(["bash", str(KIT / "check.sh"), str(REPO_ROOT)], capture_output=True, text=True,
                          timeout=1200, env=env)
    lines = proc.stdout.strip().splitlines()
    summary = lines[-1] if lines else ""
    problems = "\n".join(line for line in lines if line.startswith(("FAIL", "WARN"))) + "\n" + summary
    assert proc.returncode == 0, proc.stdout[-4000:]
    assert summary.startswith("ros2cli-check: PASS") and " 0 failed" in summary, problems
    # an unclean launch stop: the launch log has the nodes' own last words (a hung stop's stacks)
    launch_log = tmp_path / "check" / "logs" / "launch.log"
    tail = launch_log.read_text(errors="replace")[-6000:] if launch_log.is_file() else "(no launch.log)"
    assert "unclean" not in summary, problems + "\n--- launch.log (end) ---\n" + tail


@pytest.fixture(scope="module")
def workspace(kit, tmp_path_factory):
    """The packages built by colcon, as a ros2 user has them (install/setup.bash)."""
    ws = tmp_path_factory.mktemp("colcon-ws")
    shutil.copytree(REPO_ROOT / "src", ws / "src")
    shutil.copytree(REPO_ROOT / "config", ws / "config")
    venv_bin = REPO_ROOT / ".venv" / "bin"
    build = subprocess.run([str(venv_bin / "colcon"), "build", "--base-paths", "src", "--build-base", "build",
                            "--install-base", "install", "--event-handlers", "console_direct-"],
                           cwd=ws, capture_output=True, text=True, timeout=900,
                           env=dict(os.environ, PATH=f"{venv_bin}:{os.environ['PATH']}"))
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return ws


def _launch_env(kit: Path) -> dict:
    env = kit_env(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", AMENT_PREFIX_PATH=str(kit),
                  PYTHONUNBUFFERED="1")
    env["PATH"] = f"{kit / 'bin'}:{env['PATH']}"
    return env


@pytest.mark.parametrize("sig", [signal.SIGINT] * 10 + [signal.SIGTERM] * 10,
                         ids=[f"SIGINT-{k}" for k in range(10)] + [f"SIGTERM-{k}" for k in range(10)])
def test_launched_nodes_stop_cleanly_on_sigint_and_sigterm(kit, workspace, tmp_path, sig):
    """`ros2 launch hexapod_ros hexapod.launch.py` on the simulator; then the signal to the launch
    and to every node it started, at once (what a terminal's Ctrl-C does): every node exits 0, no
    traceback, no RCLError, nothing left running."""
    processes = Processes()
    try:
        link = tmp_path / "sim-tty"
        sim = processes.hexapod_ros("sim-driver", "--link", str(link), "--control", str(tmp_path / "ctl.sock"),
                                    env=_launch_env(kit))
        assert wait_for(link.exists, 30), sim.stderr.read() if sim.poll() is not None else "no link"
        config = yaml.safe_load((REPO_ROOT / "config" / "driver.yaml").read_text())
        config["driver"]["transport"].update(interface="slcan", channel=str(link))
        driver_yaml = tmp_path / "driver.yaml"
        driver_yaml.write_text(yaml.safe_dump(config))
        log = tmp_path / "launch.log"
        script = (f"source '{workspace}/install/setup.bash' && export PATH='{kit}/bin':$PATH && "
                  f"exec ros2 launch hexapod_ros hexapod.launch.py driver_config:={driver_yaml}")
        with open(log, "w") as out:
            launch = processes.start(["bash", "-c", script], stdout=out, stderr=subprocess.STDOUT,
                                     env=_launch_env(kit), text=True)
        assert wait_for(lambda: "configured:" in log.read_text() and "ready:" in log.read_text(), 90), \
            log.read_text()[-3000:]
        # the driver active (it configures and activates itself: autostart)
        assert wait_for(lambda: _sim_enabled(tmp_path / "ctl.sock"), 60), log.read_text()[-2000:]
        node_pids = [int(p) for p in re.findall(r"process started with pid \[(\d+)\]", log.read_text())]
        assert len(node_pids) == 2
        # SIGINT like a terminal's Ctrl-C: the launch and its nodes together; SIGTERM like a
        # service manager: the nodes (a SIGTERMed launch exits without waiting to log their exits)
        for pid in ([launch.pid] if sig == signal.SIGINT else []) + node_pids:
            os.kill(pid, sig)
        assert wait_for(lambda: len(re.findall(r"process (has finished cleanly|has died)", log.read_text())) >= 2, 60), \
            log.read_text()[-3000:]
        # with both nodes gone the launch has nothing left and ends by itself (it holds no ROS
        # entity of its own): a SIGINT sent now would hit its own exit (a KeyboardInterrupt in
        # its atexit logging shutdown, seen in CI), so none is sent
        assert launch.wait(60) is not None
        text = log.read_text()
        exits = re.findall(r"\[(\w+)-\d+\]: process (has finished cleanly|has died)[^\n]*", text)
        assert len(exits) == 2 and all(kind == "has finished cleanly" for _, kind in exits), text[-3000:]
        assert "Traceback" not in text and "RCLError" not in text and "terminate called" not in text, text[-3000:]
        assert wait_for(lambda: not any(_alive(p) for p in node_pids), 15)
    finally:
        processes.stop_all()


def _sim_enabled(control: Path) -> bool:
    import json

    from hexapod_ros.sim.server import send_control

    try:
        reply = send_control(control, "state hexapod=1", timeout=2.0)
    except OSError:
        return False
    return reply.startswith("ok ") and all(a["enabled"] for a in json.loads(reply[3:])["axes"].values())


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_an_unconfigured_driver_started_by_ros2_run_says_how_to_start_it(kit, workspace):
    script = (f"source '{workspace}/install/setup.bash' && export PATH='{kit}/bin':$PATH && "
              f"ros2 run hexapod_ros driver_node --help")
    out = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=120, env=_launch_env(kit))
    assert out.returncode == 0 and "--autostart" in out.stdout and "ros2 lifecycle set" in out.stdout, out.stdout
