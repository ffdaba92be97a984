"""Pose command end to end, printed as JSON:

    .venv/bin/python benchmarks/bench_pose_command.py [--moves N]

* latency from `pose_cmd` published to the first axis command frame on the bus, p50/p99/max over
  N moves, and where it goes, stage by stage:
  - `dds`: publish -> the pose-command node's callback (DDS on loopback, the executor's wake-up);
  - `plan`: callback -> the first command frame written to the adapter (check, plan, inverse
    kinematics, the driver core's step conversion, the SLCAN encoding and the write);
  - `bus`: written -> seen on the bus by another host (the simulator's adapter relays it).
  The other host is a process of its own (`--observe`, a raw TCP SLCAN client in listen-only
  mode), as a CAN analyser on the bus would be, and so is the operator that publishes the
  pose_cmds and watches the status (`--operate`, as `ros2 topic pub` would be): a thread of
  either in the bringup's process would take the interpreter lock from the nodes it measures.
  Times are CLOCK_MONOTONIC, one clock for every process of the machine.
* time to settle for a 10 mm move at the default speed limits: pose_cmd published -> status idle
  (measured pose within tolerance), and the planned move duration beside it.
DDS on loopback with a domain of its own; every process it starts is stopped by pid.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import selectors
import socket
import subprocess
import sys
import threading
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 30))

import numpy as np  # noqa: E402

from hexapod_ros.protocol.ids import Function, parse_id  # noqa: E402
from hexapod_ros.sim.process import SimDriverProcess  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _is_axis_command(line: bytes) -> bool:
    """An SLCAN frame line (`tIIIL..` classic, `dIIIL..`/`bIIIL..` FD) carrying an axis command."""
    if not line or line[:1] not in b"tdb":
        return False
    try:
        fid = parse_id(int(line[1:4], 16))
    except ValueError:
        return False
    return fid is not None and fid.function == Function.AXIS_COMMAND


def observe(port: int) -> int:
    """The other host: after each `K` line on stdin, print `K t` for the first axis command frame
    on the bus (t = time.monotonic() when its line arrived)."""
    sock = socket.create_connection(("127.0.0.1", port))
    sock.sendall(b"C\rS8\rL\r")  # listen-only: it sees the bus, it never sends
    sock.setblocking(False)
    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ, "bus")
    sel.register(sys.stdin.fileno(), selectors.EVENT_READ, "arm")
    armed: str | None = None
    pending = b""
    print("ready", flush=True)
    while True:
        for key, _ in sel.select():
            if key.data == "arm":
                line = os.read(sys.stdin.fileno(), 4096)
                if not line:
                    return 0
                armed = line.decode().split()[-1]
                continue
            chunk = sock.recv(1 << 16)
            if not chunk:
                return 1
            now = time.monotonic()
            pending += chunk
            *lines, pending = pending.split(b"\r")
            if armed is not None and any(_is_axis_command(line) for line in lines):
                print(armed, now, flush=True)
                armed = None


def operate() -> int:
    """The operator: `K Z` on stdin publishes pose_cmd z = Z [m] (home frame); `report` prints
    `pub K t` for every pose_cmd published since the last report, then `end`; every status the
    pose-command node publishes prints `status t state`. The publish times are reported only when
    asked: a line at each publish woke a thread of the measured process in the middle of what it
    measured. The executor spins in a thread of its own and stdin is read blocking (no polling)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseStamped
    from rclpy.experimental import EventsExecutor

    from hexapod_msgs_py.qos import COMMAND_QOS, STATUS_QOS

    rclpy.init()
    node = rclpy.create_node("bench_operator")
    pub = node.create_publisher(PoseStamped, "/hexapod/pose_cmd", COMMAND_QOS)
    node.create_subscription(DiagnosticStatus, "/hexapod/status",
                             lambda m: print("status", time.monotonic(), m.message.split(":")[0], flush=True),
                             STATUS_QOS)
    executor = EventsExecutor()
    executor.add_node(node)
    done = threading.Event()

    def spin() -> None:  # spin_once with a timeout blocks (EventsExecutor.spin() here kept a core busy)
        while not done.is_set():
            executor.spin_once(timeout_sec=0.1)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    published: list[tuple[int, float]] = []
    print("ready", flush=True)
    for line in sys.stdin:
        words = line.split()
        if words == ["report"]:
            print("".join(f"pub {k} {t}\n" for k, t in published) + "end", flush=True)
            published.clear()
            continue
        k, z = words
        msg = PoseStamped()
        msg.header.frame_id = "hexapod_home"
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.pose.position.z = float(z)
        msg.pose.orientation.w = 1.0
        t0 = time.monotonic()
        pub.publish(msg)
        published.append((int(k), t0))
    done.set()
    spinner.join(timeout=5)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    return 0


class _Helper:
    """A helper process of this script (`--operate`, `--observe`): lines in on stdin, lines out
    on stdout read by a thread; it says "ready" once it serves and ends when its stdin closes."""

    def __init__(self, *mode: str) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, *mode], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        if self.proc.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the {mode[0]} helper did not start")
        self._reader = threading.Thread(target=self._read, daemon=True)

    def _read(self) -> None:
        raise NotImplementedError

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def stop(self) -> None:
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class Operator(_Helper):
    """The `--operate` process: pose_cmds out, publish times and statuses back."""

    def __init__(self) -> None:
        super().__init__("--operate")
        self.published: dict[int, float] = {}
        self.states: list[tuple[float, str]] = []
        # the waits below sleep until a line comes instead of polling: a thread of this process
        # waking every millisecond took the interpreter lock from the bringup it measures
        self._changed = threading.Condition()
        self._reports = 0
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            kind, *rest = line.split()
            with self._changed:
                if kind == "pub":
                    self.published[int(rest[0])] = float(rest[1])
                elif kind == "status":
                    self.states.append((float(rest[0]), rest[1]))
                elif kind == "end":
                    self._reports += 1
                self._changed.notify_all()

    def publish(self, move: int, z: float) -> float:
        """Publish; returns a time just before it (the operator reports the exact one later)."""
        t = time.monotonic()
        self.send(f"{move} {z}")
        return t

    def report(self, timeout: float = 10.0) -> dict[int, float]:
        """The publish time of every pose_cmd so far."""
        with self._changed:
            seen = self._reports
            self.send("report")
            self._changed.wait_for(lambda: self._reports > seen, timeout)
            return dict(self.published)

    def _idle_since(self, since: float) -> float | None:
        moving = [t for t, s in self.states if t >= since and s == "moving"]
        idle = [t for t, s in self.states if moving and t > moving[0] and s == "idle"]
        return idle[0] if idle else None

    def wait_idle(self, since: float, timeout: float) -> float | None:
        with self._changed:
            self._changed.wait_for(lambda: self._idle_since(since) is not None, timeout)
            return self._idle_since(since)


class Observer(_Helper):
    """The `--observe` process, armed per move."""

    def __init__(self, port: int) -> None:
        super().__init__("--observe", str(port))
        self.seen: dict[int, float] = {}
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            k, t = line.split()
            self.seen[int(k)] = float(t)

    def arm(self, move: int) -> None:
        self.send(str(move))


def stats(values) -> dict:
    ms = np.asarray(values, dtype=float) * 1e3
    return {"p50": round(float(np.percentile(ms, 50)), 3), "p99": round(float(np.percentile(ms, 99)), 3),
            "max": round(float(ms.max()), 3)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--moves", type=int, default=50)
    parser.add_argument("--switch-interval", type=float, default=None, metavar="S",
                        help="the interpreter's thread switch interval in the bringup's process [s] "
                             "(sys.setswitchinterval; default: Python's, 0.005)")
    parser.add_argument("--observe", type=int, metavar="PORT", help=argparse.SUPPRESS)
    parser.add_argument("--operate", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.observe is not None:
        return observe(args.observe)
    if args.operate:
        return operate()
    from hexapod_ros.motion.trajectory import plan_straight_move
    from hexapod_ros.nodes.bringup import BringupOptions, HexapodBringup

    if args.switch_interval is not None:
        sys.setswitchinterval(args.switch_interval)
    port = free_port()
    sim = SimDriverProcess(hexapod_ids="1", pty=False, tcp_port=port).start()
    url = f"socket://127.0.0.1:{port}"
    bringup = HexapodBringup(BringupOptions(sim=False, record=False, driver_overrides={
        "transport.interface": "slcan", "transport.channel": url, "hexapod_id": 1}))
    observer = operator = None
    current = {"move": -1}
    callback_at: dict[int, float] = {}
    written_at: dict[int, float] = {}
    try:
        bringup.start()
        observer = Observer(port)
        # the stage marks: the pose-command callback's entry and the first command frame's write
        pose_node, backend = bringup.pose_command, bringup.driver.backend
        on_pose_cmd, send = pose_node._on_pose_cmd, backend._send

        def timed_on_pose_cmd(h, msg):
            callback_at.setdefault(current["move"], time.monotonic())
            return on_pose_cmd(h, msg)

        def timed_send(frames):
            send(frames)
            if current["move"] not in written_at and any(
                    (fid := parse_id(int(i))) is not None and fid.function == Function.AXIS_COMMAND for i in frames.ids):
                written_at[current["move"]] = time.monotonic()

        pose_node._on_pose_cmd, backend._send = timed_on_pose_cmd, timed_send
        operator = Operator()
        deadline = time.monotonic() + 30
        while pose_node.count_publishers("/hexapod/pose_cmd") == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # discovery both ways (the operator's reader of the status as well)

        for k in range(args.moves):
            time.sleep(0.3)  # the previous move's last frames are through the observer
            current["move"] = k
            observer.arm(k)
            operator.wait_idle(operator.publish(k, 0.0002 * ((k % 2) + 1)), 10)
        # settle: home (z = 0) -> 10 mm
        current["move"] = -2
        operator.wait_idle(operator.publish(-2, 0.0), 10)
        time.sleep(0.3)
        current["move"] = -3
        t_idle = operator.wait_idle(operator.publish(-3, 0.010), 20)
        published_at = operator.report()
        t0 = published_at.get(-3, math.nan)
        moves = [k for k in range(args.moves) if k in published_at and k in observer.seen and k in callback_at
                 and k in written_at]
        cfg = pose_node.config
        duration = plan_straight_move(np.zeros(6), [0, 0, 0.010, 0, 0, 0], cfg.motion_limits).duration
        print(json.dumps({
            "pose_cmd_to_first_step_frame_ms": {**stats([observer.seen[k] - published_at[k] for k in moves]),
                                                "moves": len(moves), "of": args.moves},
            "stages_ms": {
                "dds": stats([callback_at[k] - published_at[k] for k in moves]),
                "plan": stats([written_at[k] - callback_at[k] for k in moves]),
                "bus": stats([observer.seen[k] - written_at[k] for k in moves]),
            },
            "settle_10mm_move_s": None if t_idle is None else t_idle - t0,
            "planned_10mm_move_duration_s": duration,
            "limits": {"linear_speed_m_s": cfg.max_linear_speed, "linear_acceleration_m_s2": cfg.max_linear_acceleration},
            "switch_interval_s": sys.getswitchinterval(),
            "transport": "slcan over socket://127.0.0.1 to the simulator process; observer: another TCP host; "
                         "operator: a process of its own",
        }, indent=2))
    finally:
        for helper in (operator, observer):
            if helper is not None:
                helper.stop()
        bringup.shutdown()
        sim.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
