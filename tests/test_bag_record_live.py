"""Recording live topics: real rclpy publishers over DDS (loopback, this run's domain), the
recorder in-process and as `hexapod-ros record`, stopped by SIGINT, SIGTERM and SIGKILL.

Every bag is read back by `rosbags` and by `mcap` + `mcap_ros2`, and the decoded values are
compared with what was published.
"""
from __future__ import annotations

import signal
from pathlib import Path

import pytest
import yaml
from helpers import Spinner, wait_for
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from hexapod_ros.bag.mcap_reader import McapFile
from hexapod_ros.bag.recorder_config import RecorderConfig

pytestmark = pytest.mark.ros

import rclpy  # noqa: E402  (a missing rclpy fails the suite, never skips it)
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from hexapod_msgs_py.names import ACTUATOR_NAMES, DEFAULT_HEXAPOD_NAMESPACE, Topics, join_topic, master_namespace  # noqa: E402
from hexapod_msgs_py.qos import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS, STATUS_QOS  # noqa: E402

HEX = DEFAULT_HEXAPOD_NAMESPACE
POSE_CMD = join_topic(HEX, Topics.POSE_CMD)
POSE = join_topic(HEX, Topics.POSE)
LEG_CMD = join_topic(HEX, Topics.LEG_CMD)
JOINT_STATES = join_topic(HEX, Topics.JOINT_STATES)
STATUS = join_topic(HEX, Topics.STATUS)
DIAGNOSTICS = Topics.DIAGNOSTICS
SURFACE_POSE_CMD = join_topic(master_namespace(0), Topics.POSE_CMD)
LATE_TOPIC = join_topic(master_namespace(1), Topics.POSE)
FAST = RecorderConfig(scan_period=0.1, flush_period=0.2)


def deep(qos):
    """The suite's QoS (reliability, durability as shipped) with a writer history of 1000: a
    reliable keep-last writer drops samples not yet acknowledged once its history is full, and
    these tests publish bursts on a loaded machine; the recorder is what is under test."""
    from rclpy.qos import QoSProfile

    return QoSProfile(history=qos.history, depth=1000, reliability=qos.reliability, durability=qos.durability)


def make_pose(i: int, frame: str = "hexapod_home") -> PoseStamped:
    m = PoseStamped()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = 1000 + i, 1000 * i
    m.pose.position.x, m.pose.position.y, m.pose.position.z = 1e-5 * i, -3e-5 * i, 0.25
    m.pose.orientation.w = 1.0
    return m


def make_joints(i: int) -> JointState:
    return JointState(name=list(ACTUATOR_NAMES), position=[0.2 + 1e-6 * i + 1e-3 * k for k in range(6)])


def make_status(state: str, i: int) -> DiagnosticStatus:
    return DiagnosticStatus(level=b"\x00", name="pose_command", message=state,
                            values=[KeyValue(key="state", value=state), KeyValue(key="n", value=str(i))])


def make_diagnostics(i: int) -> DiagnosticArray:
    return DiagnosticArray(status=[DiagnosticStatus(level=bytes([i % 3]), name="driver", message=f"tick {i}")])


def pose_key(m) -> tuple:
    p = m.pose.position
    return (m.header.frame_id, m.header.stamp.sec, m.header.stamp.nanosec, p.x, p.y, p.z)


def value_key(topic: str, m) -> tuple:
    """What identifies a published message's content, for any of the suite's types."""
    if hasattr(m, "pose"):
        return pose_key(m)
    if hasattr(m, "position"):
        return (tuple(m.name), tuple(float(v) for v in m.position))
    if hasattr(m, "status"):
        return tuple((int.from_bytes(s.level, "little") if isinstance(s.level, bytes) else int(s.level), s.name, s.message)
                     for s in m.status)
    return (m.message, tuple((kv.key, kv.value) for kv in m.values))


def read_with_mcap_ros2(bag_dir: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for path in sorted(bag_dir.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1])):
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                out.setdefault(channel.topic, []).append((message.log_time, message.publish_time, decoded))
    return out


def read_with_rosbags(bag_dir: Path) -> tuple[dict[str, list], dict]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list] = {}
    with Reader(bag_dir) as reader:
        connections = {c.topic: c for c in reader.connections}
        for connection, timestamp, raw in reader.messages():
            out.setdefault(connection.topic, []).append((timestamp, store.deserialize_cdr(raw, connection.msgtype)))
    return out, connections


def rosbags_value_key(m) -> tuple:
    if hasattr(m, "pose"):
        return pose_key(m)
    if hasattr(m, "position"):
        return (tuple(m.name), tuple(float(v) for v in m.position))
    if hasattr(m, "status"):
        return tuple((int(s.level), s.name, s.message) for s in m.status)
    return (m.message, tuple((kv.key, kv.value) for kv in m.values))


def test_in_process_recorder_records_suite_topics_with_values_times_and_qos(rclpy_context, tmp_path):
    from hexapod_ros.nodes.recorder_node import RecorderNode

    ctx = rclpy_context
    pub_node = Node("bag_test_publishers", context=ctx)
    pubs = {
        POSE_CMD: pub_node.create_publisher(PoseStamped, POSE_CMD, deep(COMMAND_QOS)),
        POSE: pub_node.create_publisher(PoseStamped, POSE, deep(STATE_QOS)),
        LEG_CMD: pub_node.create_publisher(JointState, LEG_CMD, deep(COMMAND_QOS)),
        JOINT_STATES: pub_node.create_publisher(JointState, JOINT_STATES, deep(STATE_QOS)),
        STATUS: pub_node.create_publisher(DiagnosticStatus, STATUS, STATUS_QOS),
        DIAGNOSTICS: pub_node.create_publisher(DiagnosticArray, DIAGNOSTICS, deep(DIAGNOSTICS_QOS)),
        SURFACE_POSE_CMD: pub_node.create_publisher(PoseStamped, SURFACE_POSE_CMD, deep(COMMAND_QOS)),
    }
    sent: dict[str, list] = {t: [] for t in pubs}
    # Published before any recorder exists: only transient-local durability can bring it in.
    latched = make_status("idle", 0)
    pubs[STATUS].publish(latched)
    sent[STATUS].append(latched)

    everything = RecorderNode(tmp_path / "all", config=FAST, node_name="rec_all", context=ctx)
    selected = RecorderNode(tmp_path / "selected", regex=r"^/hexapod/", exclude_regex=r"status|joint",
                            config=FAST, node_name="rec_selected", context=ctx)
    spinner = Spinner(ctx, pub_node, everything, selected)
    try:
        assert wait_for(lambda: set(pubs) <= set(everything.topic_types)
                        and all(p.get_subscription_count() >= 1 for p in pubs.values())
                        and pubs[POSE_CMD].get_subscription_count() >= 2, timeout=30)
        assert wait_for(lambda: everything.message_counts.get(STATUS) == 1, timeout=15)
        makers = {POSE_CMD: make_pose, POSE: lambda i: make_pose(i, "hexapod_base"), LEG_CMD: make_joints,
                  JOINT_STATES: lambda i: make_joints(-i), DIAGNOSTICS: make_diagnostics,
                  SURFACE_POSE_CMD: lambda i: make_pose(i, "m000")}
        for i in range(40):
            for topic, make in makers.items():
                msg = make(i)
                pubs[topic].publish(msg)
                sent[topic].append(msg)
            if i % 10 == 9:
                msg = make_status("moving" if i < 30 else "fault", i)
                pubs[STATUS].publish(msg)
                sent[STATUS].append(msg)
        # A topic that appears while recording is found by the graph scan.
        late_pub = pub_node.create_publisher(PoseStamped, LATE_TOPIC, deep(STATE_QOS))
        sent[LATE_TOPIC] = []
        assert wait_for(lambda: LATE_TOPIC in everything.topic_types and late_pub.get_subscription_count() >= 1,
                        timeout=30)
        for i in range(5):
            msg = make_pose(500 + i, "m001")
            late_pub.publish(msg)
            sent[LATE_TOPIC].append(msg)
        expected = {t: len(v) for t, v in sent.items()}
        assert wait_for(lambda: all(everything.message_counts.get(t) == n for t, n in expected.items()), timeout=30), \
            (everything.message_counts, expected)
        assert wait_for(lambda: selected.message_counts.get(POSE_CMD) == 40 and selected.message_counts.get(LEG_CMD) == 40,
                        timeout=30)
        type_hashes = {t: str(pub_node.get_publishers_info_by_topic(t)[0].topic_type_hash) for t in sent}
    finally:
        spinner.stop()
        everything.destroy_node()
        selected.destroy_node()
        pub_node.destroy_node()

    # regex + exclude: only /hexapod/... topics without status/joint in the name
    assert set(selected.topic_types) == {POSE_CMD, POSE, LEG_CMD}

    by_mcap = read_with_mcap_ros2(tmp_path / "all")
    by_rosbags, connections = read_with_rosbags(tmp_path / "all")
    for topic, messages in sent.items():
        want = [value_key(topic, m) for m in messages]
        got_mcap = by_mcap.get(topic, [])
        assert [value_key(topic, d) for _, _, d in got_mcap] == want, topic
        assert [rosbags_value_key(d) for _, d in by_rosbags.get(topic, [])] == want, topic
        for log_time, publish_time, _ in got_mcap:
            # log time = receive time, publish time = the publisher's source time (same host clock)
            assert 0 < publish_time <= log_time
            assert log_time - publish_time < 60 * 10**9
    status_qos = connections[STATUS].ext.offered_qos_profiles[0]
    assert status_qos.durability.name == "TRANSIENT_LOCAL"
    assert connections[POSE_CMD].ext.offered_qos_profiles[0].durability.name == "VOLATILE"

    meta = yaml.safe_load((tmp_path / "all" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    topics = {e["topic_metadata"]["name"]: e for e in meta["topics_with_message_count"]}
    for topic, messages in sent.items():
        assert topics[topic]["message_count"] == len(messages)
        assert topics[topic]["topic_metadata"]["type_description_hash"] == type_hashes[topic]
    with open(tmp_path / "all" / "all_0.mcap", "rb") as f:
        channels = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    assert channels[STATUS].metadata["topic_type_hash"] == type_hashes[STATUS]


def _publish_until_recorded(pub_node, publisher, count: int, bag_file: Path, make) -> list:
    """Publish `count` messages, then wait until the bag file on disk holds all of them. They fill
    a fraction of one 1 MiB chunk: they reach the file only because the recorder flushes its open
    chunk every flush_period (0.5 s) by itself, which is what a SIGKILL is guarded by."""
    sent = []
    for i in range(count):
        msg = make(i)
        publisher.publish(msg)
        sent.append(msg)

    def on_disk() -> int:
        if not bag_file.exists():
            return 0
        with McapFile(bag_file) as mcap:
            return len(mcap.scan().messages)

    assert wait_for(lambda: on_disk() >= count, timeout=30), on_disk()
    return sent


def _start_recording(processes, pub_node, publisher, out: Path, *extra: str):
    proc = processes.hexapod_ros("record", "-o", str(out), POSE_CMD, *extra)
    assert wait_for(lambda: publisher.get_subscription_count() >= 1 or proc.poll() is not None, timeout=30)
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    return proc


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_record_cli_closes_the_bag_cleanly_on_signal(processes, rclpy_context, tmp_path, stop_signal):
    pub_node = Node("bag_cli_publisher", context=rclpy_context)
    publisher = pub_node.create_publisher(PoseStamped, POSE_CMD, deep(COMMAND_QOS))
    out = tmp_path / "bag"
    try:
        proc = _start_recording(processes, pub_node, publisher, out)
        sent = _publish_until_recorded(pub_node, publisher, 30, out / "bag_0.mcap", make_pose)
        proc.send_signal(stop_signal)
        assert proc.wait(timeout=30) == 0
        stdout = proc.stdout.read()
    finally:
        pub_node.destroy_node()
    assert "closed" in stdout
    with McapFile(out / "bag_0.mcap") as mcap:
        assert mcap.summary() is not None  # footer and summary written: a clean close
        assert mcap.summary().statistics.message_count == 30
    by_rosbags, _ = read_with_rosbags(out)
    assert [pose_key(m) for _, m in by_rosbags[POSE_CMD]] == [pose_key(m) for m in sent]
    by_mcap = read_with_mcap_ros2(out)
    assert [pose_key(d) for _, _, d in by_mcap[POSE_CMD]] == [pose_key(m) for m in sent]


def test_sigkilled_recording_is_recovered_with_everything_received(processes, rclpy_context, tmp_path):
    pub_node = Node("bag_kill_publisher", context=rclpy_context)
    publisher = pub_node.create_publisher(PoseStamped, POSE_CMD, deep(COMMAND_QOS))
    out = tmp_path / "bag"
    try:
        proc = _start_recording(processes, pub_node, publisher, out)
        sent = _publish_until_recorded(pub_node, publisher, 60, out / "bag_0.mcap", make_pose)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        pub_node.destroy_node()
    with McapFile(out / "bag_0.mcap") as mcap:
        assert mcap.summary() is None  # killed: no summary, no footer
    result = processes.hexapod_ros("bag", "recover", str(out))
    assert result.wait(timeout=60) == 0, result.stderr.read()
    assert "recovered: kept 60 message(s)" in result.stdout.read()
    by_rosbags, _ = read_with_rosbags(out)
    assert [pose_key(m) for _, m in by_rosbags[POSE_CMD]] == [pose_key(m) for m in sent]
    by_mcap = read_with_mcap_ros2(out)
    assert [pose_key(d) for _, _, d in by_mcap[POSE_CMD]] == [pose_key(m) for m in sent]
    assert (out / "bag_0.mcap.damaged").exists()


def test_record_cli_splits_by_size_without_losing_messages(processes, rclpy_context, tmp_path):
    pub_node = Node("bag_split_publisher", context=rclpy_context)
    publisher = pub_node.create_publisher(PoseStamped, POSE_CMD, deep(COMMAND_QOS))
    out = tmp_path / "bag"
    try:
        proc = _start_recording(processes, pub_node, publisher, out, "--max-bag-size", "6000")
        sent = []
        for i in range(300):
            msg = make_pose(i)
            publisher.publish(msg)
            sent.append(msg)

        def recorded() -> int:
            doc = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            return doc["message_count"]

        assert wait_for(lambda: recorded() >= 300, timeout=30)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        pub_node.destroy_node()
    assert len(list(out.glob("*.mcap"))) >= 3
    by_rosbags, _ = read_with_rosbags(out)
    assert [pose_key(m) for _, m in by_rosbags[POSE_CMD]] == [pose_key(m) for m in sent]
    by_mcap = read_with_mcap_ros2(out)
    assert [pose_key(d) for _, _, d in by_mcap[POSE_CMD]] == [pose_key(m) for m in sent]


def test_topic_selection_rules():
    from hexapod_ros.nodes.recorder_node import TopicSelection

    everything = TopicSelection()
    assert everything.wants(POSE_CMD) and everything.wants(DIAGNOSTICS)
    assert not everything.wants("/hexapod/_internal/x")  # hidden unless asked for
    assert TopicSelection(include_hidden=True).wants("/hexapod/_internal/x")
    named = TopicSelection(topics=["hexapod/pose_cmd"], exclude_regex="pose")
    assert named.wants(POSE_CMD)  # named explicitly: the exclusion does not apply
    assert not named.wants(POSE)
    regex = TopicSelection(regex=r"^/surface/m\d+/", exclude_regex="joint")
    assert regex.wants(SURFACE_POSE_CMD) and not regex.wants("/surface/m000/joint_states") and not regex.wants(POSE_CMD)
    with pytest.raises(ValueError, match="invalid topic regex"):
        TopicSelection(regex="([")


def test_qos_round_trip_and_request_adaptation():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from hexapod_ros.bag.rosbag2_metadata import INFINITE_DURATION
    from hexapod_ros.nodes.recorder_node import adapt_request_to_offers, qos_from_rclpy, qos_to_rclpy

    status = qos_from_rclpy(STATUS_QOS)
    assert (status.history, status.depth, status.reliability, status.durability) == \
        ("keep_last", 1, "reliable", "transient_local")
    assert status.deadline == INFINITE_DURATION  # rclpy's unspecified deadline is "infinite" in a bag
    replay = qos_to_rclpy(status)
    assert replay.durability == DurabilityPolicy.TRANSIENT_LOCAL and replay.reliability == ReliabilityPolicy.RELIABLE
    best_effort = qos_from_rclpy(rclpy.qos.qos_profile_sensor_data)
    mixed = adapt_request_to_offers([status, best_effort])
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT and mixed.durability == DurabilityPolicy.VOLATILE
    latched = adapt_request_to_offers([status, status])
    assert latched.reliability == ReliabilityPolicy.RELIABLE and latched.durability == DurabilityPolicy.TRANSIENT_LOCAL


def test_record_refuses_a_non_empty_output_directory(processes, tmp_path):
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "keep.txt").write_text("earlier data")
    proc = processes.hexapod_ros("record", "-o", str(tmp_path / "bag"))
    assert proc.wait(timeout=60) == 2
    err = proc.stderr.read()
    assert "already exists and is not empty" in err and "Traceback" not in err
    assert (tmp_path / "bag" / "keep.txt").read_text() == "earlier data"
