"""The surface over several hosts on DDS: hosts made of Linux network namespaces on a private
subnet (deploy/netns.py), a reduced surface (12 masters, 2 buses) with one sector host per bus,
the manager on a host of its own and the recorder on another, each host started with
`hexapod-ros surface host --deployment FILE --host NAME`. The test's operator (multihost_probe.py)
runs on the manager's host; the test reads the simulated axes through their control sockets
(Unix sockets in the file system, reachable from every namespace).

Every master reached; a sector host cut off mid-motion (its link down at the bridge) is `lost`,
its slaves flagged, the others re-fitted and tracking while the recorder records them; its
hexapods finish the move they had and hold; restored, they are re-integrated and move to their
new targets on a planned path, none of the commands queued during the cut replayed; a host killed
outright (SIGKILL of every process of it, by pid) likewise, and started again it rejoins; no
packet reached the machine's own interfaces."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from helpers import REPO_ROOT, wait_for, write_surface_config

from hexapod_ros.child_process import descendants
from hexapod_ros.deploy import netns

pytestmark = [pytest.mark.netns, pytest.mark.ros, pytest.mark.slow]

N_MASTERS = 12  # the 9 m layout
HOSTS = ["control", "sector-a", "sector-b", "recorder"]
STEP = 2.0e-6  # [m] of an actuator step (config/hexapod.yaml)
JUMP_SPEED = 0.010  # [m/s] twice the planned 5 mm/s; a jump runs at the axes' own 20 mm/s
# [m] Zernike piston commands. Moves under the driver's max_target_jump (2 mm): on this shared
# 2-core machine a pose-command node starved of the CPU for a second skips ahead along its path,
# which the driver then refuses as a jump of more than 2 mm (reported; not this test's subject)
PISTON_UP, PISTON_QUEUED, PISTON_BACK = 0.0018, 0.0036, 0.0006


class Probe:
    """The operator on the manager's host: commands in, the manager's summaries out."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                self.lines.append(json.loads(line))
            except json.JSONDecodeError:
                pass

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def summary(self) -> dict:
        for entry in reversed(self.lines):
            if "summary" in entry:
                return entry["summary"]
        return {}

    def until(self, predicate, timeout: float) -> bool:
        def check():
            if self.proc.poll() is not None:
                raise AssertionError(f"the probe exited with {self.proc.returncode}")
            return predicate(self.summary())
        return wait_for(check, timeout, interval=0.05)

    def first_time(self, predicate, after: float) -> float | None:
        """The time of the first summary after `after` for which `predicate` holds."""
        for entry in list(self.lines):
            if "summary" in entry and entry["t"] >= after and predicate(entry["summary"]):
                return entry["t"]
        return None


class Axes:
    """Every simulated hexapod's step counters, read every 0.1 s through the simulators' control
    sockets: (asked, answered, {master: steps (6,)}) samples."""

    def __init__(self, deployment, link_dir: Path) -> None:
        from hexapod_ros.sim.server import send_control

        self.send = send_control
        self.where = {}  # master -> (control socket, bus index in its simulator, hexapod id)
        for sim in deployment.simulators:
            for index, name in enumerate(sim.buses):
                bus = next(b for b in deployment.buses if b.name == name)
                control = Path(bus.transport.channel).parent / "control.sock"
                for k, hid in zip(bus.masters, bus.ids()):
                    self.where[k] = (control, index, hid)
        self.samples: list[tuple[float, float, dict[int, np.ndarray]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def read(self) -> dict[int, np.ndarray]:
        out = {}
        for control in {w[0] for w in self.where.values()}:
            for index in {w[1] for w in self.where.values() if w[0] == control}:
                try:
                    reply = self.send(control, f"steps bus={index}", timeout=2.0)
                except OSError:
                    continue  # a host killed: its simulator is gone
                if not reply.startswith("ok "):
                    continue
                steps = {int(h): np.array(v) for h, v in json.loads(reply[3:]).items()}
                for k, (c, i, hid) in self.where.items():
                    if c == control and i == index and hid in steps:
                        out[k] = steps[hid]
        return out

    def _poll(self) -> None:
        while not self._stop.is_set():
            asked = time.monotonic()
            steps = self.read()
            self.samples.append((asked, time.monotonic(), steps))
            self._stop.wait(0.1)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10)

    def since(self, t0: float, masters) -> list[tuple[float, float, np.ndarray]]:
        """Samples from monotonic time t0 on of the masters (M, 6), where all of them were read."""
        return [(a, b, np.array([s[k] for k in masters])) for a, b, s in list(self.samples)
                if a >= t0 and all(k in s for k in masters)]


def peak_speed(samples, window: float = 0.3) -> float:
    """A lower bound of the largest actuator speed [m/s] over any `window` [s] of the samples:
    each pair's displacement over the longest interval it can span (tests/test_motion_safety.py)."""
    best = 0.0
    for i, (asked0, answered0, s0) in enumerate(samples):
        for asked1, answered1, s1 in samples[i + 1:]:
            if asked1 - answered0 >= window:
                best = max(best, float(np.abs(s1 - s0).max()) * STEP / (answered1 - asked0))
                break
    return best


@pytest.fixture
def network():
    why = netns.unavailable()
    if why is not None:
        pytest.skip(f"no network namespaces here: {why}")
    before = netns.real_interfaces()
    net = netns.PrivateNetwork(HOSTS).create()
    try:
        yield net
    finally:
        net.delete()
    after = netns.real_interfaces()
    # nothing of the test's hosts left the namespaces (loopback is not among these)
    assert {n: c["tx_packets"] for n, c in after.items() if n in before} == \
        {n: c["tx_packets"] for n, c in before.items() if n in after}, (before, after)


# The restore fault once carried here as a known intermittent defect (the cut host's drivers
# faulted on their own watchdog after the link came back) had two causes, both fixed: a publish
# towards the cut host blocked the sector for seconds (asynchronous publication now), and a reader
# thread held up after an empty read vouched for the bus up to when it ran again, so the statuses
# that came meanwhile, still unread, read as silence (driver/stepper_backend.py, `observed`;
# tests/test_driver_node.py reproduces it deterministically).
def test_the_surface_over_hosts_survives_a_cut_and_a_killed_host(network, processes, tmp_path):
    from hexapod_ros.nodes.surface_manager_node import build_model
    from hexapod_ros.surface.deployment import simulated

    net = network
    config = write_surface_config(tmp_path, publish_period=0.25)
    model, _ = build_model(str(config), diameter=9.0)
    assert model.n_masters == N_MASTERS
    base = simulated(N_MASTERS, tmp_path / "links", control_rate=10.0, sectors=2, simulators=2, buses=2)
    deployment = replace(base.placed(
        {"sector0": "sector-a", "sim0": "sector-a", "sector1": "sector-b", "sim1": "sector-b"},
        addresses={h.name: h.address for h in net.hosts.values()},
        roles={"control": ("manager",), "recorder": ("recorder",)}), diameter=9.0, surface_config=str(config))
    deployment.validate()
    path = tmp_path / "deployment.yaml"
    path.write_text(deployment.to_yaml())
    bag = tmp_path / "bag"
    env = netns.PrivateNetwork.dds_env(os.environ, int(os.environ["ROS_DOMAIN_ID"]))
    cut_masters = deployment.masters_of("sector0")
    kept = deployment.masters_of("sector1")
    cli = [sys.executable, "-m", "hexapod_ros.cli.main", "surface", "host", "--deployment", str(path)]

    def host(name: str) -> subprocess.Popen:
        return processes.start(net.exec_args(name, [*cli, "--host", name, "--record", str(bag),
                                                         "--log-dir", str(tmp_path / "logs" / name)]), env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    hosts = {name: host(name) for name in HOSTS}
    probe = Probe(processes.start(net.exec_args("control", [sys.executable, str(REPO_ROOT / "tests" /
                                                                               "multihost_probe.py")]),
                                  env=env, stdin=subprocess.PIPE))
    axes = Axes(deployment, tmp_path / "links")
    try:
        def alive():
            for name, proc in hosts.items():
                assert proc.poll() is None, f"host {name} exited with {proc.returncode}"
            return True

        # 1. every master on every host heard of, then every master reached
        # (heard of is not ready: a master whose driver is not yet configured is `faulted`)
        assert probe.until(lambda s: alive() and s.get("lost_masters") == [] and s["faulted_masters"] == []
                           and s["counts"]["reached"] == N_MASTERS, 180), json.dumps(probe.summary())
        assert wait_for(lambda: any(e.get("ready") for e in probe.lines), 60)
        home_rms = probe.summary()["commanded_rms"]
        probe.send("elevation 45")
        assert probe.until(lambda s: s["commanded_rms"] != home_rms, 30), json.dumps(probe.summary())
        assert probe.until(lambda s: s["counts"]["reached"] == N_MASTERS, 120), json.dumps(probe.summary())

        # 2. mid-motion, sector-a's link is cut; a command goes out before the manager knows
        probe.send(f"piston {PISTON_UP}")
        assert probe.until(lambda s: set(cut_masters) <= set(s["moving_masters"]), 30), probe.summary()
        wall_cut, t_cut = time.time(), time.monotonic()
        net.cut("sector-a")
        probe.send(f"piston {PISTON_QUEUED}")  # queued for the cut masters: must never reach them
        assert probe.until(lambda s: s["lost_masters"] == cut_masters, 30), probe.summary()
        detection = probe.first_time(lambda s: s["lost_masters"] == cut_masters, wall_cut) - wall_cut
        print(f"cut: lost after {detection:.2f} s")
        s = probe.summary()
        assert s["affected_slaves"] == [i for i, sl in enumerate(model.layout.slaves) if set(sl.masters) & set(cut_masters)]
        # the others are re-fitted around them and keep tracking (each move ends before the next
        # command: a reversal mid-move is the pose-command node's business, not this test's)
        tracking = lambda s: s["counts"]["reached"] == len(kept) and s["lost_masters"] == cut_masters  # noqa: E731
        assert probe.until(tracking, 60), json.dumps(probe.summary())
        probe.send(f"piston {PISTON_BACK}")
        assert probe.until(lambda s: set(kept) <= set(s["moving_masters"]), 30), json.dumps(probe.summary())
        assert probe.until(tracking, 60), json.dumps(probe.summary())
        # the cut hexapods finished the move they had and hold where it ended
        hold = axes.since(t_cut, cut_masters)
        assert hold, "the cut host's simulators were not read"
        assert wait_for(lambda: len(axes.since(time.monotonic() - 1.0, cut_masters)) >= 3 and np.array_equal(
            axes.since(time.monotonic() - 1.0, cut_masters)[0][2], axes.since(time.monotonic() - 1.0, cut_masters)[-1][2]),
            30), "the cut hexapods did not come to rest"
        held = axes.since(time.monotonic() - 1.0, cut_masters)[-1][2]
        assert peak_speed(axes.since(t_cut, cut_masters)) < JUMP_SPEED

        # 3. the link returns: re-read, re-integrated, moved to the new target on a planned path
        wall_restore, t_restore = time.time(), time.monotonic()
        net.restore("sector-a")
        assert probe.until(lambda s: s["lost_masters"] == [] and s["counts"]["reached"] == N_MASTERS, 120), \
            json.dumps(probe.summary())
        final = axes.since(time.monotonic() - 0.5, cut_masters)[-1][2]
        after = axes.since(t_restore, cut_masters)
        # from where they stood to the new target: a replayed command (3.6 mm = 1 800 steps, the
        # other way) would first have taken them far beyond where they held, and so would a re-fit
        # with some of them back and the others still held (the manager admits them together, see
        # RejoinGroup). The margin (0.2 mm) is room for the planned path (measured: it went 0 steps beyond
        # the envelope)
        lo, hi = np.minimum(held, final) - 100, np.maximum(held, final) + 100
        outside = [(round(a - t_restore, 2), cut_masters[m], s[m].tolist(), lo[m].tolist(), hi[m].tolist())
                   for a, _, s in after for m in range(len(cut_masters)) if not ((lo[m] <= s[m]) & (s[m] <= hi[m])).all()]
        assert not outside, f"after the restore, outside held..final +-100 steps (s after, master, steps, lo, hi): " \
                            f"{outside[:4]} of {len(outside)}"
        assert not np.array_equal(held, final)
        assert peak_speed(after) < JUMP_SPEED
        beyond = max(int(np.maximum(np.minimum(held, final) - s, s - np.maximum(held, final)).max()) for _, _, s in after)
        print(f"restore: back after {probe.first_time(lambda s: s['lost_masters'] == [], wall_restore) - wall_restore:.2f} s, "
              f"at most {max(beyond, 0)} steps beyond held..final")

        # 4. sector-b killed outright: every process of the host, SIGKILL, by pid
        victim = hosts["sector-b"]
        for pid in [victim.pid, *descendants(victim.pid)]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        wall_kill = time.time()
        victim.wait(30)
        assert probe.until(lambda s: s["lost_masters"] == kept, 30), probe.summary()
        print(f"kill: lost after {probe.first_time(lambda s: s['lost_masters'] == kept, wall_kill) - wall_kill:.2f} s")
        probe.send("piston 0.0012")
        assert probe.until(lambda s: s["counts"]["reached"] == len(cut_masters) and s["lost_masters"] == kept, 60), \
            probe.summary()
        # started again (new simulators: the axes at home): it rejoins and is moved on a planned path
        wall_start, t_start = time.time(), time.monotonic()
        hosts["sector-b"] = host("sector-b")
        assert probe.until(lambda s: alive() and s["lost_masters"] == [] and s["counts"]["reached"] == N_MASTERS, 180), \
            probe.summary()
        print(f"restart: its masters part of the surface after "
              f"{probe.first_time(lambda s: s['lost_masters'] == [], wall_start) - wall_start:.1f} s")
        assert peak_speed(axes.since(t_start, kept)) < JUMP_SPEED
        wall_end = time.time()
    finally:
        axes.close()
        (tmp_path / "probe.jsonl").write_text("".join(json.dumps(e) + "\n" for e in probe.lines))
        if os.environ.get("HEXAPOD_MULTIHOST_KEEP"):  # for a post-mortem: the probe's lines, every host's logs
            keep = Path(os.environ["HEXAPOD_MULTIHOST_KEEP"])
            keep.mkdir(parents=True, exist_ok=True)
            (keep / "probe.jsonl").write_text((tmp_path / "probe.jsonl").read_text())
            for log in (tmp_path / "logs").rglob("*.log"):
                (keep / f"{log.parent.name}-{log.name}").write_bytes(log.read_bytes())
        try:
            probe.send("quit")
        except OSError:
            pass
        for name in ("control", "sector-a", "sector-b", "recorder"):  # the recorder last: it closes the bag
            processes.stop(hosts[name], timeout=30.0)

    # the recorder went on recording the masters it could reach while sector-a was cut off
    from mcap.reader import make_reader

    files = sorted(bag.glob("*.mcap"))
    assert files, list(bag.iterdir()) if bag.exists() else "no bag"
    during: dict[str, int] = {}
    with open(files[0], "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if wall_cut + 2.0 < message.log_time / 1e9 < wall_restore and channel.topic.endswith("/joint_states"):
                during[channel.topic] = during.get(channel.topic, 0) + 1
    assert {f"/surface/m{k:03d}/joint_states" for k in kept} <= set(during), during
    assert not {f"/surface/m{k:03d}/joint_states" for k in cut_masters} & set(during), during
    assert wall_end > wall_restore
