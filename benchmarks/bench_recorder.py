"""Recorder benchmark: prints one JSON document.

1. `writer`: the bag writer alone (our BagWriter vs the rosbags Writer, both writing rosbag2
   MCAP bags, zstd chunks and uncompressed) on the same pre-serialized suite messages in the
   same run: messages/s and MB/s of payload.
2. `live`: the whole recorder (`hexapod-ros record` in its own process, serialized
   subscriptions over DDS on loopback) against a publisher stepping up its rate; for each step
   the number recorded is compared with the number published, and the highest step with no drop
   is the sustained rate (messages/s and MB/s of payload).

Run: .venv/bin/python benchmarks/bench_recorder.py [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 90))

from hexapod_msgs_py.names import ACTUATOR_NAMES  # noqa: E402

JOINTS = "sensor_msgs/msg/JointState"
TOPICS = ("/hexapod/leg_cmd", "/hexapod/joint_states", "/surface/m000/leg_cmd", "/surface/m001/joint_states")


def suite_payloads(count: int) -> list[tuple[str, bytes]]:
    """`count` JointState payloads (six actuators, positions and velocities) over four topics,
    serialized by rclpy. The writers copy payload bytes without parsing them, so the same
    bytes give both the same work."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    out = []
    for i in range(count):
        msg = JointState(name=list(ACTUATOR_NAMES), position=[0.25 + 1e-6 * i + 1e-3 * k for k in range(6)],
                         velocity=[1e-4 * k for k in range(6)])
        msg.header.stamp.sec, msg.header.stamp.nanosec = i // 1000, (i % 1000) * 1_000_000
        out.append((TOPICS[i % len(TOPICS)], serialize_message(msg)))
    return out


def bench_ours(payloads, directory: Path, compression: str) -> float:
    from hexapod_ros.bag.rosbag2_bag import BagWriter
    from hexapod_ros.bag.rosbag2_metadata import QosProfile

    start = time.perf_counter()
    writer = BagWriter(directory, compression=compression)
    for topic in TOPICS:
        writer.add_topic(topic, JOINTS, [QosProfile()])
    t = 1_797_000_000_000_000_000
    for i, (topic, data) in enumerate(payloads):
        writer.write(topic, t + i * 100_000, data, t + i * 100_000 - 50_000, i)
    writer.close()
    return time.perf_counter() - start


def bench_rosbags(payloads, directory: Path, compression: str) -> float:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    start = time.perf_counter()
    writer = Writer(directory, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression == "zstd":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    connections = {topic: writer.add_connection(topic, JOINTS, typestore=store) for topic in TOPICS}
    t = 1_797_000_000_000_000_000
    for i, (topic, data) in enumerate(payloads):
        writer.write(connections[topic], t + i * 100_000, data)
    writer.close()
    return time.perf_counter() - start


def writer_benchmark(count: int, repeats: int) -> dict:
    payloads = suite_payloads(count)
    megabytes = sum(len(d) for _, d in payloads) / 1e6
    results = {"messages": count, "payload_MB": round(megabytes, 3), "payload_bytes_per_message": len(payloads[0][1])}
    for compression in ("zstd", ""):
        label = compression or "none"
        for name, fn in (("hexapod_ros", bench_ours), ("rosbags", bench_rosbags)):
            best = float("inf")
            for _ in range(repeats):
                directory = Path(tempfile.mkdtemp(prefix="bench_bag_")) / "bag"
                try:
                    best = min(best, fn(payloads, directory, compression))
                    size = sum(f.stat().st_size for f in directory.glob("*.mcap"))
                finally:
                    shutil.rmtree(directory.parent, ignore_errors=True)
            results[f"{name}_{label}"] = {"msgs_per_s": round(count / best), "MB_per_s": round(megabytes / best, 1),
                                          "file_MB": round(size / 1e6, 3)}
        results[f"speedup_vs_rosbags_{label}"] = round(
            results[f"hexapod_ros_{label}"]["msgs_per_s"] / results[f"rosbags_{label}"]["msgs_per_s"], 2)
    return results


def live_benchmark(rates: list[int], big_rates: list[int], step_seconds: float) -> dict:
    """Step the publish rate of suite-sized JointStates (`rates`) and of 8 kB arrays
    (`big_rates`, std_msgs/Float64MultiArray of 1000 doubles); one recorder process for all."""
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from hexapod_ros.bag.rosbag2_bag import Bag

    workdir = Path(tempfile.mkdtemp(prefix="bench_rec_"))
    bag_dir = workdir / "bag"
    recorder = subprocess.Popen([sys.executable, "-m", "hexapod_ros.cli.main", "record", "-o", str(bag_dir),
                                 "--regex", "^/bench/"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True, env=dict(os.environ))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("bench_publisher", context=context)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    steps = []
    try:
        small = JointState(name=list(ACTUATOR_NAMES), position=[0.25] * 6, velocity=[0.0] * 6)
        big = Float64MultiArray(data=[0.5] * 1000)
        plan = [("joint_state", small, r) for r in rates] + [("array_8k", big, r) for r in big_rates]
        for kind, msg, rate in plan:
            topic = f"/bench/{kind}_{rate}"
            pub = node.create_publisher(type(msg), topic, qos)
            deadline = time.monotonic() + 30
            while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            if pub.get_subscription_count() == 0:
                raise RuntimeError(f"recorder never subscribed to {topic}")
            count = int(rate * step_seconds)
            start = time.perf_counter()
            for i in range(count):
                pub.publish(msg)
                # pace to the target rate (busy-wait free: sleep only when ahead of schedule)
                ahead = start + (i + 1) / rate - time.perf_counter()
                if ahead > 0:
                    time.sleep(ahead)
            elapsed = time.perf_counter() - start
            steps.append({"topic": topic, "kind": kind, "payload_bytes": len(serialize_message(msg)),
                          "target_rate": rate, "published": count, "achieved_publish_rate": round(count / elapsed)})
            time.sleep(1.0)  # let the recorder drain before the next step
        time.sleep(1.0)
    finally:
        recorder.send_signal(signal.SIGINT)
        try:
            recorder.wait(timeout=60)
        except subprocess.TimeoutExpired:
            recorder.kill()
            recorder.wait()
        node.destroy_node()
        rclpy.shutdown(context=context)
    bag = Bag(bag_dir)
    result: dict = {"steps": steps}
    for step in steps:
        step["recorded"] = bag.topics[step["topic"]].message_count if step["topic"] in bag.topics else 0
        step["dropped"] = step["published"] - step["recorded"]
    shutil.rmtree(workdir, ignore_errors=True)
    for kind in ("joint_state", "array_8k"):
        # sustained = the last step before the first one that lost anything (a clean step
        # above a lossy one is luck, not a rate to rely on)
        clean = []
        for step in (s for s in steps if s["kind"] == kind):
            if step["dropped"]:
                break
            clean.append(step)
        if clean:
            best = clean[-1]
            rate = best["achieved_publish_rate"]
            result[f"sustained_no_drop_{kind}"] = {
                "msgs_per_s": rate, "MB_per_s": round(rate * best["payload_bytes"] / 1e6, 2),
                "payload_bytes": best["payload_bytes"],
                "first_step_with_drops": next((s["target_rate"] for s in steps if s["kind"] == kind and s["dropped"]), None)}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="smaller runs (for a smoke test)")
    parser.add_argument("--no-live", action="store_true", help="only the writer comparison")
    args = parser.parse_args()
    count, repeats = (20_000, 1) if args.quick else (100_000, 3)
    rates = [500, 2000] if args.quick else [1000, 2000, 4000, 6000, 8000, 12000]
    big_rates = [200] if args.quick else [500, 1000, 2000, 4000, 6000]
    out = {
        "benchmark": "recorder",
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "writer": writer_benchmark(count, repeats),
    }
    if not args.no_live:
        out["live"] = live_benchmark(rates, big_rates, 1.0 if args.quick else 2.0)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
