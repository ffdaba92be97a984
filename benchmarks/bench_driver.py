"""Driver node latency and throughput over the real slcan path, printed as JSON.

    .venv/bin/python benchmarks/bench_driver.py [--seconds S] [--rate HZ] [--status-rate HZ] [--fd]

Starts `hexapod-ros sim-driver` as its own process behind a pseudo-terminal, hosts a DriverNode
in this process (python-can slcan on the pty) and a probe node that publishes leg_cmd over DDS
(loopback only, a domain of its own). Reports:
  * leg_cmd received -> last of its six frames written (p50, p99) at `--rate`,
  * last status frame read -> joint_states published (p50, p99),
  * frames per second the node sustains: leg_cmd at rising rates while the node accepts >= 90 %
    of them and stays ready.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import threading
import time
from pathlib import Path

# DDS on loopback only, in a domain of this run's own, before rclpy is imported
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from hexapod_msgs_py.names import ACTUATOR_NAMES  # noqa: E402
from hexapod_msgs_py.qos import COMMAND_QOS  # noqa: E402
from hexapod_ros.nodes.driver_node import DriverNode  # noqa: E402
from hexapod_ros.sim.process import SimDriverProcess  # noqa: E402

H0, L0, STEP = 0.25, 0.15, 2e-6


def percentiles(values) -> dict:
    arr = np.asarray(values, dtype=float) * 1e3
    if arr.size == 0:
        return {"count": 0}
    return {"count": int(arr.size), "p50_ms": round(float(np.percentile(arr, 50)), 3),
            "p99_ms": round(float(np.percentile(arr, 99)), 3), "max_ms": round(float(arr.max()), 3)}


def wait(predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="duration of each phase [s]")
    parser.add_argument("--rate", type=float, default=100.0, help="leg_cmd rate of the latency phase [Hz]")
    parser.add_argument("--status-rate", type=float, default=100.0, help="simulator status rate [Hz]")
    parser.add_argument("--fd", action="store_true", help="send the six targets as one CAN FD frame")
    parser.add_argument("--throughput-rates", type=float, nargs="+", default=[200, 500, 1000, 1500, 2000, 3000],
                        help="leg_cmd rates tried in the throughput phase [Hz]")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "bus0"
        sim = SimDriverProcess(link=link, extra=("--status-rate", str(args.status_rate), "--max-speed", "0.1"))
        sim.start()
        rclpy.init()
        executor = SingleThreadedExecutor()
        node = probe = None
        try:
            # a long ack timeout: resends would count as throughput that no command asked for
            overrides = {"transport.channel": str(link), "ack_timeout": 5.0, "speed_limit": 0.1,
                         "stamp_tolerance": 5.0}
            if args.fd:
                overrides.update({"fd_targets": True, "transport.data_bitrate": 2_000_000})
            node = DriverNode(namespace="/bench", overrides=overrides)
            probe = rclpy.create_node("bench_probe", namespace="/bench")
            pub = probe.create_publisher(JointState, "leg_cmd", COMMAND_QOS)
            executor.add_node(node)
            executor.add_node(probe)
            spinner = threading.Thread(target=executor.spin, daemon=True)
            spinner.start()
            node.trigger_configure()
            node.trigger_activate()
            assert wait(lambda: pub.get_subscription_count() >= 1, 30)

            def publish(k: int) -> None:
                offset = 1e-4 * ((k % 20) - 10)  # +-1 mm zig-zag, well inside the strokes
                msg = JointState(name=list(ACTUATOR_NAMES), position=[H0 + offset] * 3 + [L0 - offset] * 3)
                msg.header.stamp = probe.get_clock().now().to_msg()
                pub.publish(msg)

            # phase 1: latency at a steady rate
            node.metrics.command_latency.clear()
            node.metrics.status_latency.clear()
            period = 1.0 / args.rate
            start = time.monotonic()
            k = 0
            while time.monotonic() - start < args.seconds:
                publish(k)
                k += 1
                time.sleep(max(0.0, start + k * period - time.monotonic()))
            time.sleep(0.3)
            command_latency = list(node.metrics.command_latency)
            status_latency = list(node.metrics.status_latency)
            published_latency_phase = k

            # phase 2: throughput, leg_cmd at rising rates until the node no longer keeps up
            # (paced publishing: an unpaced loop would only measure the GIL starving the reader)
            steps = []
            for rate in args.throughput_rates:
                before = node.snapshot()["stats"]
                start = time.monotonic()
                k = 0
                while time.monotonic() - start < args.seconds / 2:
                    publish(k)
                    k += 1
                    time.sleep(max(0.0, start + k / rate - time.monotonic()))
                elapsed = time.monotonic() - start
                time.sleep(0.3)
                after = node.snapshot()
                accepted = after["stats"]["commands_accepted"] - before["commands_accepted"]
                frames = after["stats"]["frames_sent"] - before["frames_sent"]
                kept_up = after["state"] == "ready" and accepted >= 0.9 * k
                rejected = after["stats"]["commands_rejected"] - before["commands_rejected"]
                steps.append({"target_rate_hz": rate, "published": k, "accepted": accepted, "rejected": rejected,
                              "leg_cmd_per_s": round(accepted / elapsed, 1),
                              "frames_sent_per_s": round(frames / elapsed, 1), "state": after["state"],
                              "kept_up": kept_up})
                if not kept_up:
                    break
            sustained = max((x["frames_sent_per_s"] for x in steps if x["kept_up"]), default=0.0)
            sustained_commands = max((x["leg_cmd_per_s"] for x in steps if x["kept_up"]), default=0.0)
            state = node.snapshot()["state"]
        finally:
            if node is not None and node.core is not None:
                node.on_shutdown(None)
            executor.shutdown()
            for n in (node, probe):
                if n is not None:
                    n.destroy_node()
            rclpy.shutdown()
            sim.stop()
    print(json.dumps({
        "benchmark": "driver",
        "transport": "python-can slcan over a pty to the sim-driver process",
        "command_frames": "one CAN FD frame per leg_cmd" if args.fd else "six classic frames per leg_cmd",
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "latency_phase": {"leg_cmd_rate_hz": args.rate, "seconds": args.seconds,
                          "published": published_latency_phase,
                          "leg_cmd_to_last_frame_written": percentiles(command_latency),
                          "status_frame_to_joint_states": percentiles(status_latency)},
        "throughput_phase": {"steps": steps, "sustained_frames_sent_per_s": sustained,
                             "sustained_leg_cmd_per_s": sustained_commands},
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "status_rate_hz": args.status_rate,
        "final_state": state,
    }, indent=2))


if __name__ == "__main__":
    main()
