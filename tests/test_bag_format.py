"""The bag format without ROS traffic: our bag writer (the `mcap` library's Writer underneath)
read back by two independent readers (`mcap` + `mcap_ros2`, and `rosbags`), metadata.yaml
against rosbag2's decoder rules, message definitions from the installed share/ files,
splitting, and recovery of truncated and damaged files.

Payloads are made by rclpy's type support (`serialize_message`), i.e. real CDR, and values are
compared after decoding, never bytes against bytes of another serializer.
"""
from __future__ import annotations

import dataclasses
import io
import random
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import rclpy.serialization as rclpy_serialization  # noqa: E402
import yaml
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from sensor_msgs.msg import JointState  # noqa: E402

from hexapod_msgs_py.names import ACTUATOR_NAMES  # noqa: E402
from hexapod_ros.bag import msg_definitions
from hexapod_ros.bag.recovery import recover_bag
from hexapod_ros.bag.rosbag2_bag import Bag, BagWriter, PackedOffsets, _chunk_indexes
from hexapod_ros.bag.rosbag2_metadata import (
    METADATA_FILENAME,
    MetadataError,
    QosProfile,
    parse_metadata_yaml,
    parse_qos_profiles,
)

T0 = 1_797_000_000_000_000_000  # ns, a plausible epoch time
POSE = "geometry_msgs/msg/PoseStamped"
JOINTS = "sensor_msgs/msg/JointState"
STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
DIAGNOSTICS = "diagnostic_msgs/msg/DiagnosticArray"
FIXTURES = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "rosbag2"


def pose_msg(i: int) -> PoseStamped:
    m = PoseStamped()
    m.header.frame_id = "hexapod_home"
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + i, 7 * i
    m.pose.position.x, m.pose.position.y, m.pose.position.z = 1e-4 * i, -2e-4 * i, 0.25 + 1e-6 * i
    m.pose.orientation.w = 1.0
    return m


def joint_msg(i: int) -> JointState:
    m = JointState()
    m.name = list(ACTUATOR_NAMES)
    m.position = [0.25 + 1e-5 * i + k * 1e-3 for k in range(6)]
    return m


def status_msg(i: int) -> DiagnosticStatus:
    return DiagnosticStatus(level=bytes([i % 3]), name="pose_command", message=["idle", "moving", "fault"][i % 3],
                            values=[KeyValue(key="state", value=str(i))])


def pose_values(m) -> tuple:
    p = m.pose.position
    return (m.header.frame_id, m.header.stamp.sec, m.header.stamp.nanosec, p.x, p.y, p.z, m.pose.orientation.w)


def write_suite_bag(bag_dir: Path, count: int = 300, flush_every: int = 0, before_close=None,
                    **kwargs) -> dict[str, list]:
    """A bag with the suite's message types; returns what was written per topic, in order.
    `flush_every` > 0 flushes (ends the chunk) after that many steps, as a recorder does on a
    timer; `before_close(writer)` looks at the writer before it closes."""
    writer = BagWriter(bag_dir, **kwargs)
    writer.add_topic("/hexapod/pose_cmd", POSE, [QosProfile(history="keep_last", depth=10)])
    writer.add_topic("/hexapod/leg_cmd", JOINTS, [QosProfile()])
    writer.add_topic("/hexapod/status", STATUS, [QosProfile(depth=1, durability="transient_local")])
    written: dict[str, list] = {"/hexapod/pose_cmd": [], "/hexapod/leg_cmd": [], "/hexapod/status": []}
    for i in range(count):
        t = T0 + i * 10_000_000  # 100 Hz
        for topic, msg in (("/hexapod/pose_cmd", pose_msg(i)), ("/hexapod/leg_cmd", joint_msg(i))):
            writer.write(topic, t, rclpy_serialization.serialize_message(msg), t - 1000, i)
            written[topic].append((t, msg))
        if i % 10 == 0:
            msg = status_msg(i)
            writer.write("/hexapod/status", t + 1, rclpy_serialization.serialize_message(msg), t, i)
            written["/hexapod/status"].append((t + 1, msg))
        if flush_every and i % flush_every == flush_every - 1:
            writer.flush()
    if before_close is not None:
        before_close(writer)
    writer.close()
    return written


# -- message definitions ----------------------------------------------------------------------
def test_schema_text_is_the_installed_msg_with_dependencies_in_rosbag2_layout():
    text = msg_definitions.full_definition(POSE)
    share = Path(sys.prefix) / "share"
    own = (share / "geometry_msgs" / "msg" / "PoseStamped.msg").read_text()
    assert text.startswith(own)
    sections = text.split("\n" + "=" * 80 + "\n")
    headers = [s.splitlines()[0] for s in sections[1:]]
    # every dependency once, depth first, each file's dependencies sorted
    assert headers == ["MSG: geometry_msgs/Pose", "MSG: geometry_msgs/Point", "MSG: geometry_msgs/Quaternion",
                       "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    assert sections[4].split("\n", 1)[1] == (share / "std_msgs" / "msg" / "Header.msg").read_text()


def test_schema_text_matches_what_rosbag2_wrote_for_the_same_msg_file():
    # talker.mcap was written by rosbag2; std_msgs/String has not changed since.
    with open(FIXTURES / "talker.mcap", "rb") as f:
        schemas = make_reader(f).get_summary().schemas.values()
    recorded = next(s for s in schemas if s.name == "std_msgs/msg/String")
    assert recorded.data.decode() == msg_definitions.full_definition("std_msgs/msg/String")


def test_type_hash_is_the_installed_rihs01():
    assert msg_definitions.type_hash(POSE) == "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    assert msg_definitions.type_hash("no_such_pkg/msg/Nothing") == ""
    with pytest.raises(msg_definitions.DefinitionNotFound, match="no_such_pkg"):
        msg_definitions.full_definition("no_such_pkg/msg/Nothing")


# -- the writer against two readers -----------------------------------------------------------
def test_bag_read_by_mcap_ros2_gives_the_published_values(tmp_path):
    written = write_suite_bag(tmp_path / "bag", chunk_size=4096)
    files = sorted((tmp_path / "bag").glob("*.mcap"))
    assert [f.name for f in files] == ["bag_0.mcap"]
    with open(files[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert summary.statistics.message_count == sum(len(v) for v in written.values())
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 5
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        assert all(ci.message_index_length > 0 for ci in summary.chunk_indexes)
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert summary.schemas[channel.schema_id].encoding == "ros2msg"
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
            profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert isinstance(profiles, list) and isinstance(profiles[0]["reliability"], str)
        got: dict[str, list] = {t: [] for t in written}
        # log_time_order uses the chunk indexes and message indexes of the summary
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            got[channel.topic].append((message.log_time, message.publish_time, decoded))
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    # the metadata record carries the same mapping metadata.yaml has, under the same rules
    serialized = yaml.safe_load(metadata["rosbag2"]["serialized_metadata"])
    check_like_rosbag2_decoder(yaml.safe_dump({"rosbag2_bagfile_information": serialized}))
    assert serialized["message_count"] == sum(len(v) for v in written.values())
    for (t, sent), (log_time, publish_time, decoded) in zip(written["/hexapod/pose_cmd"], got["/hexapod/pose_cmd"]):
        assert (log_time, publish_time) == (t, t - 1000)
        assert pose_values(decoded) == pose_values(sent)
    for (_, sent), (_, _, decoded) in zip(written["/hexapod/leg_cmd"], got["/hexapod/leg_cmd"]):
        assert list(decoded.name) == list(sent.name) and list(decoded.position) == list(sent.position)
    assert [d.message for _, _, d in got["/hexapod/status"]] == [m.message for _, m in written["/hexapod/status"]]
    assert {t: len(v) for t, v in got.items()} == {t: len(v) for t, v in written.items()}


def test_bag_read_by_rosbags_gives_the_published_values(tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    written = write_suite_bag(tmp_path / "bag", chunk_size=4096)
    store = get_typestore(Stores.ROS2_JAZZY)
    got: dict[str, list] = {t: [] for t in written}
    with Reader(tmp_path / "bag") as reader:
        assert reader.message_count == sum(len(v) for v in written.values())
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        for connection, timestamp, raw in reader.messages():
            got[connection.topic].append((timestamp, bytes(raw)))
    assert qos["/hexapod/status"][0].durability.name == "TRANSIENT_LOCAL"
    for topic, items in written.items():
        assert [t for t, _ in got[topic]] == [t for t, _ in items]
        for (_, raw), (_, sent) in zip(got[topic], items):
            # The container must hand back the payload unchanged; decode it to compare values.
            decoded = rclpy_serialization.deserialize_message(raw, type(sent))
            assert decoded == sent
    for (_, raw), (_, sent) in zip(got["/hexapod/pose_cmd"], written["/hexapod/pose_cmd"]):
        decoded = store.deserialize_cdr(raw, POSE)
        assert (decoded.header.frame_id, decoded.header.stamp.sec, decoded.header.stamp.nanosec,
                decoded.pose.position.x, decoded.pose.position.y, decoded.pose.position.z,
                decoded.pose.orientation.w) == pose_values(sent)


@settings(max_examples=25, deadline=None)
@given(sizes=st.lists(st.integers(min_value=0, max_value=3000), min_size=0, max_size=60),
       chunk_size=st.sampled_from([64, 1024, 1 << 20]), compression=st.sampled_from(["zstd", "lz4", ""]),
       shuffle=st.booleans())
def test_any_sequence_of_messages_reads_back_in_log_time_order(sizes, chunk_size, compression, shuffle):
    rng = random.Random(len(sizes))
    times = [T0 + 1000 * i for i in range(len(sizes))]
    if shuffle:
        rng.shuffle(times)  # out-of-order receive times happen with several publishers
    with tempfile.TemporaryDirectory() as tmp:
        writer = BagWriter(Path(tmp) / "bag", compression=compression, chunk_size=chunk_size)
        topics = [writer.add_topic(f"/t{k}", "std_msgs/msg/String") for k in range(3)]
        sent = []
        for i, (size, t) in enumerate(zip(sizes, times)):
            payload = bytes(rng.getrandbits(8) for _ in range(size))
            writer.write(topics[i % 3], t, payload, t - 1, i)
            sent.append((t, topics[i % 3], payload))
        writer.close()
        with open(Path(tmp) / "bag" / "bag_0.mcap", "rb") as f:
            reader = make_reader(f)
            got = [(m.log_time, c.topic, m.data) for _, c, m in reader.iter_messages(log_time_order=True)]
            stats = reader.get_summary().statistics
        ours = [(m.log_time, m.topic, m.data) for m in Bag(Path(tmp) / "bag").messages()]
    assert got == sorted(sent, key=lambda s: s[0]) == ours
    assert stats.message_count == len(sizes)
    if sizes:
        assert (stats.message_start_time, stats.message_end_time) == (min(times), max(times))


def test_summary_and_data_crcs_are_valid(tmp_path):
    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import StreamReader

    write_suite_bag(tmp_path / "bag", count=50, chunk_size=1024)
    path = tmp_path / "bag" / "bag_0.mcap"
    data = path.read_bytes()
    records = list(StreamReader(io.BytesIO(data), skip_magic=False, validate_crcs=True).records)
    import zlib
    data_end = next(r for r in records if isinstance(r, DataEnd))
    footer = next(r for r in records if isinstance(r, Footer))
    data_end_offset = data.rindex(b"\x0f\x04\x00\x00\x00\x00\x00\x00\x00", 0, footer.summary_start)
    assert data_end.data_section_crc == zlib.crc32(data[:data_end_offset])
    footer_offset = len(data) - 8 - 29
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start:footer_offset + 1 + 8 + 16])
    # every summary offset names the first record of its group and the group's byte length
    import struct

    offsets = []
    pos = footer.summary_offset_start
    while pos < footer_offset:
        opcode, length, group_opcode, group_start, group_length = struct.unpack_from("<BQBQQ", data, pos)
        assert (opcode, length) == (0x0E, 17)
        offsets.append((group_opcode, group_start, group_length))
        pos += 9 + length
    offsets = [o for o in offsets if o[2]]  # the library also lists an empty attachment-index group
    assert {o[0] for o in offsets} == {0x03, 0x04, 0x0B, 0x0D, 0x08}
    for group_opcode, group_start, group_length in offsets:
        assert data[group_start] == group_opcode
        end = group_start + group_length
        assert end == footer.summary_offset_start or data[end] != group_opcode


# -- metadata.yaml --------------------------------------------------------------------------------
RMW_QOS_STRINGS = {
    "history": {"system_default", "keep_last", "keep_all", "unknown"},
    "reliability": {"system_default", "reliable", "best_effort", "best_available", "unknown"},
    "durability": {"system_default", "transient_local", "volatile", "best_available", "unknown"},
    "liveliness": {"system_default", "automatic", "manual_by_topic", "best_available", "unknown"},
}


def check_like_rosbag2_decoder(text: str) -> dict:
    """rosbag2_storage's YAML decoder for version 9, written out as assertions: every key it
    reads with `.as<T>()` must be there with a value of type T."""
    doc = yaml.safe_load(text)
    meta = doc["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert isinstance(meta["storage_identifier"], str) and meta["storage_identifier"] == "mcap"
    assert isinstance(meta["duration"]["nanoseconds"], int)
    assert isinstance(meta["starting_time"]["nanoseconds_since_epoch"], int)
    assert isinstance(meta["message_count"], int)
    assert isinstance(meta["topics_with_message_count"], list)
    for entry in meta["topics_with_message_count"]:
        topic = entry["topic_metadata"]
        assert isinstance(entry["message_count"], int)
        for key in ("name", "type", "serialization_format", "type_description_hash"):
            assert isinstance(topic[key], str), key
        assert isinstance(topic["offered_qos_profiles"], list)  # v9: a sequence, not a string
        for profile in topic["offered_qos_profiles"]:
            for key, allowed in RMW_QOS_STRINGS.items():
                assert profile[key] in allowed, (key, profile[key])
            assert isinstance(profile["depth"], int)
            for key in ("deadline", "lifespan", "liveliness_lease_duration"):
                assert set(profile[key]) == {"sec", "nsec"}
            assert isinstance(profile["avoid_ros_namespace_conventions"], bool)
    assert all(isinstance(p, str) for p in meta["relative_file_paths"])
    assert isinstance(meta["compression_format"], str) and isinstance(meta["compression_mode"], str)
    for f in meta["files"]:
        assert isinstance(f["path"], str)
        assert isinstance(f["starting_time"]["nanoseconds_since_epoch"], int)
        assert isinstance(f["duration"]["nanoseconds"], int)
        assert isinstance(f["message_count"], int)
    assert isinstance(meta["custom_data"], dict)
    assert isinstance(meta["ros_distro"], str)
    return meta


def test_metadata_yaml_satisfies_rosbag2s_decoder_and_counts_match(tmp_path):
    written = write_suite_bag(tmp_path / "bag", count=120)
    meta = check_like_rosbag2_decoder((tmp_path / "bag" / METADATA_FILENAME).read_text())
    counts = {e["topic_metadata"]["name"]: e["message_count"] for e in meta["topics_with_message_count"]}
    assert counts == {t: len(v) for t, v in written.items()}
    assert meta["message_count"] == sum(counts.values())
    first = min(t for v in written.values() for t, _ in v)
    last = max(t for v in written.values() for t, _ in v)
    assert meta["starting_time"]["nanoseconds_since_epoch"] == first
    assert meta["duration"]["nanoseconds"] == last - first
    assert meta["relative_file_paths"] == ["bag_0.mcap"] == [f["path"] for f in meta["files"]]
    hashes = {e["topic_metadata"]["name"]: e["topic_metadata"]["type_description_hash"]
              for e in meta["topics_with_message_count"]}
    assert hashes["/hexapod/pose_cmd"] == msg_definitions.type_hash(POSE)


def test_metadata_parser_applies_rosbag2_rules():
    from hexapod_ros.bag.rosbag2_metadata import BagMetadata, TopicInfo

    meta = BagMetadata(topics=[TopicInfo("/a", "std_msgs/msg/String", offered_qos_profiles=[QosProfile()])])
    text = meta.to_yaml()
    assert parse_metadata_yaml(text).topics[0].offered_qos_profiles == [QosProfile()]
    broken = text.replace("  ros_distro: jazzy\n", "")
    with pytest.raises(MetadataError, match="ros_distro"):
        parse_metadata_yaml(broken)
    with pytest.raises(MetadataError, match="needs a list"):
        parse_metadata_yaml(text.replace("offered_qos_profiles:\n", "offered_qos_profiles: ''\n      old:\n"))
    # version 8 bags (rosbag2 before Jazzy) carry integer enums inside a string
    v8 = parse_qos_profiles("- history: 3\n  depth: 0\n  reliability: 2\n  durability: 1\n  deadline: {sec: 0, nsec: 0}\n"
                            "  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n"
                            "  avoid_ros_namespace_conventions: false")
    assert (v8[0].reliability, v8[0].durability, v8[0].history) == ("best_effort", "transient_local", "unknown")


def test_rosbags_parses_our_metadata_yaml(tmp_path):
    from rosbags.rosbag2 import Reader

    write_suite_bag(tmp_path / "bag", count=20)
    with Reader(tmp_path / "bag") as reader:
        assert reader.message_count == 20 * 2 + 2
        assert reader.start_time == T0
        assert {c.topic: c.msgcount for c in reader.connections}["/hexapod/status"] == 2


# -- splitting ----------------------------------------------------------------------------------
def test_split_by_size_spreads_every_message_over_files_once(tmp_path):
    written = write_suite_bag(tmp_path / "bag", count=400, max_file_size=30_000, chunk_size=4096)
    files = sorted((tmp_path / "bag").glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    assert len(files) >= 3
    meta = check_like_rosbag2_decoder((tmp_path / "bag" / METADATA_FILENAME).read_text())
    assert meta["relative_file_paths"] == [f.name for f in files]
    total = 0
    for entry, path in zip(meta["files"], files):
        with open(path, "rb") as f:
            stats = make_reader(f).get_summary().statistics
        assert entry["message_count"] == stats.message_count
        assert entry["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
        total += stats.message_count
    assert total == sum(len(v) for v in written.values())
    got = [m.log_time for m in Bag(tmp_path / "bag").messages({"/hexapod/pose_cmd"})]
    assert got == [t for t, _ in written["/hexapod/pose_cmd"]]


def test_split_by_duration_starts_a_file_per_interval(tmp_path):
    # 300 samples at 100 Hz = 3 s; split every second -> files of at most 1 s of receive time
    write_suite_bag(tmp_path / "bag", count=300, max_file_duration=1_000_000_000)
    meta = check_like_rosbag2_decoder((tmp_path / "bag" / METADATA_FILENAME).read_text())
    assert len(meta["files"]) == 3
    assert all(f["duration"]["nanoseconds"] < 1_000_000_000 for f in meta["files"])


# -- recovery -----------------------------------------------------------------------------------
def _chunk_layout(path: Path):
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


@pytest.mark.parametrize("cut_fraction", [0.15, 0.5, 0.83, 0.999])
def test_truncated_file_keeps_every_complete_chunk(tmp_path, cut_fraction):
    written = write_suite_bag(tmp_path / "bag", count=200, chunk_size=2048)
    path = tmp_path / "bag" / "bag_0.mcap"
    data = path.read_bytes()
    chunks = _chunk_layout(path)
    cut = int(len(data) * cut_fraction)
    complete = [ci for ci in chunks if ci.chunk_start_offset + ci.chunk_length <= cut]
    expected = sum(_count_in_chunk_bytes(data, ci) for ci in complete)
    assert (expected == sum(len(v) for v in written.values())) == (len(complete) == len(chunks))
    path.write_bytes(data[:cut])
    (tmp_path / "bag" / METADATA_FILENAME).unlink()  # as after a kill before the final write

    report = recover_bag(tmp_path / "bag")
    assert report.files[0].messages == expected
    assert (tmp_path / "bag" / "bag_0.mcap.damaged").read_bytes() == data[:cut]
    sent = {(topic, t): msg for topic, items in written.items() for t, msg in items}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        recovered = [(c.topic, m.log_time, d) for _, c, m, d in reader.iter_decoded_messages()]
    assert len(recovered) == expected
    for topic, t, decoded in recovered:
        original = sent[(topic, t)]
        if topic == "/hexapod/pose_cmd":
            assert pose_values(decoded) == pose_values(original)
        elif topic == "/hexapod/leg_cmd":
            assert list(decoded.position) == list(original.position)
        else:
            assert decoded.message == original.message
    meta = check_like_rosbag2_decoder((tmp_path / "bag" / METADATA_FILENAME).read_text())
    assert meta["message_count"] == expected


def test_damaged_chunk_of_a_killed_recording_is_named_and_every_other_chunk_kept(tmp_path):
    write_suite_bag(tmp_path / "bag", count=200, chunk_size=2048)
    path = tmp_path / "bag" / "bag_0.mcap"
    chunks = _chunk_layout(path)
    original = path.read_bytes()
    victim = chunks[3]
    data = bytearray(original)
    data[victim.chunk_start_offset + 80] ^= 0xFF  # inside the compressed payload
    # drop the summary so that the file looks like an interrupted recording
    data = data[:chunks[-1].chunk_start_offset + chunks[-1].chunk_length]
    path.write_bytes(bytes(data))
    expected = sum(_count_in_chunk_bytes(original, ci) for ci in chunks if ci is not victim)
    report = recover_bag(tmp_path / "bag")
    f = report.files[0]
    assert f.messages == expected and f.chunks_kept == len(chunks) - 1
    assert [lost.offset for lost in f.lost] == [victim.chunk_start_offset]
    assert ("decompress" in f.lost[0].reason) or ("CRC" in f.lost[0].reason)
    # the message indexes after the lost chunk still say how many messages it held
    assert f.lost[0].messages == _count_in_chunk_bytes(original, victim)
    with open(path, "rb") as fh:
        assert sum(1 for _ in make_reader(fh).iter_messages()) == expected


def _count_in_chunk_bytes(data: bytes, ci) -> int:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    chunk = Chunk.read(ReadDataStream(io.BytesIO(data[ci.chunk_start_offset + 9:ci.chunk_start_offset + ci.chunk_length])))
    return sum(isinstance(r, Message) for r in breakup_chunk(chunk))


def test_complete_bag_is_left_alone_by_recover(tmp_path):
    write_suite_bag(tmp_path / "bag", count=20)
    before = (tmp_path / "bag" / "bag_0.mcap").read_bytes()
    report = recover_bag(tmp_path / "bag")
    assert report.files[0].intact and not report.metadata_written
    assert (tmp_path / "bag" / "bag_0.mcap").read_bytes() == before
    assert not (tmp_path / "bag" / "bag_0.mcap.damaged").exists()


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hexapod_ros.cli.main", *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_on_bad_input_names_the_problem_without_traceback(tmp_path):
    (tmp_path / "junk.mcap").write_bytes(b"this is not mcap at all")
    (tmp_path / "empty").mkdir()
    for args, needle in ((["bag", "info", str(tmp_path / "junk.mcap")], "not an MCAP file"),
                         (["bag", "info", str(tmp_path / "missing")], "no such bag"),
                         (["bag", "info", str(tmp_path / "empty")], "no .mcap files"),
                         (["bag", "recover", str(tmp_path / "junk.mcap")], "not an MCAP file"),
                         (["bag", "report", str(tmp_path / "junk.mcap"), "-o", str(tmp_path / "r")], "not an MCAP file")):
        result = run_cli(*args)
        assert result.returncode == 2, result
        assert needle in result.stderr
        assert "Traceback" not in result.stderr + result.stdout
    assert (tmp_path / "junk.mcap").read_bytes() == b"this is not mcap at all"  # nothing touched


def test_cli_info_and_recover_on_a_truncated_bag(tmp_path):
    written = write_suite_bag(tmp_path / "bag", count=200, chunk_size=2048)
    path = tmp_path / "bag" / "bag_0.mcap"
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    info = run_cli("bag", "info", str(tmp_path / "bag"))
    assert info.returncode == 3, info
    assert "Damaged:           yes" in info.stdout and "damaged bag" in info.stderr
    assert "file ends inside a record" in info.stdout and "Traceback" not in info.stderr
    recovered = run_cli("bag", "recover", str(tmp_path / "bag"))
    assert recovered.returncode == 0, recovered.stderr
    assert "recovered" in recovered.stdout and "bag_0.mcap.damaged" in recovered.stdout
    after = run_cli("bag", "info", "--json", str(tmp_path / "bag"))
    assert after.returncode == 0, after.stderr
    doc = yaml.safe_load(after.stdout)
    assert doc["problems"] == [] and not doc["damaged"]
    assert 0 < doc["message_count"] < sum(len(v) for v in written.values())


def test_chunk_and_message_indexes_point_at_what_they_name(tmp_path):
    """Indexed readers (Foxglove, rosbag2's seek) jump by these offsets: each chunk index must
    point at its chunk, each message-index offset at that channel's MessageIndex record, and
    each entry in it at a Message record of that log time inside the decompressed chunk."""
    import struct

    import zstandard
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader

    # flushed every 11 steps too, as a recorder does: those chunk indexes are packed (PackedOffsets)
    write_suite_bag(tmp_path / "bag", count=150, chunk_size=3000, flush_every=11)
    path = tmp_path / "bag" / "bag_0.mcap"
    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()

    def record_at(offset: int):
        return next(iter(StreamReader(io.BytesIO(data[offset:]), skip_magic=True, emit_chunks=True).records))

    checked = 0
    for ci in summary.chunk_indexes:
        chunk = record_at(ci.chunk_start_offset)
        assert isinstance(chunk, Chunk) and chunk.message_start_time == ci.message_start_time
        assert ci.chunk_length == 1 + 8 + struct.unpack_from("<Q", data, ci.chunk_start_offset + 1)[0]
        records = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        index_bytes = 0
        for channel_id, offset in ci.message_index_offsets.items():
            index = record_at(offset)
            assert isinstance(index, MessageIndex) and index.channel_id == channel_id
            index_bytes += 1 + 8 + struct.unpack_from("<Q", data, offset + 1)[0]
            for log_time, message_offset in index.records:
                assert records[message_offset] == 0x05  # a Message record starts there
                channel, _, message_log_time = struct.unpack_from("<HIQ", records, message_offset + 9)
                assert (channel, message_log_time) == (channel_id, log_time)
                checked += 1
        assert index_bytes == ci.message_index_length
    assert checked == summary.statistics.message_count


def test_packed_chunk_indexes_are_written_as_the_library_had_them(tmp_path):
    """A recorder's flushes make a chunk every 0.5 s, and the library keeps every chunk's index
    of the open file in memory; BagWriter packs them (PackedOffsets). The summary must hold, in
    order, the pairs the library made, and each record the bytes the dict gives."""
    from mcap.data_stream import RecordBuilder

    held = []

    def look(writer):
        indexes = _chunk_indexes(writer._file.writer)
        assert indexes is not None, "the mcap library keeps its chunk indexes elsewhere now: nothing is packed"
        for index in indexes:
            assert isinstance(index.message_index_offsets, PackedOffsets)
            pairs = list(index.message_index_offsets.items())
            as_packed, as_dict = RecordBuilder(), RecordBuilder()
            index.write(as_packed)
            dataclasses.replace(index, message_index_offsets=dict(pairs)).write(as_dict)
            assert as_packed.end() == as_dict.end()
            held.append(pairs)

    # chunks ended by flushes and by the size limit, with three channels or fewer
    write_suite_bag(tmp_path / "bag", count=400, flush_every=7, chunk_size=2000, before_close=look)
    with open(tmp_path / "bag" / "bag_0.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(held) > 60 and {len(p) for p in held} >= {2, 3}
    in_file = [list(ci.message_index_offsets.items()) for ci in summary.chunk_indexes]
    assert in_file[:len(held)] == held and len(in_file) <= len(held) + 1  # + the chunk close() ends


def test_packed_offsets_give_back_every_pair_in_order_and_take_a_tenth_of_the_record_s_bytes():
    import random

    rng = random.Random(3)
    for _ in range(100):  # any ids and offsets, in any order: the differences wrap, nothing is lost
        pairs = {rng.randrange(1 << 16): rng.randrange(1 << 64) for _ in range(rng.randrange(0, 40))}
        packed = PackedOffsets(pairs)
        assert len(packed) == len(pairs) and list(packed.items()) == list(pairs.items())
    # a recorder's chunk: ~1,100 of 1,317 channels, each channel's message index after the one before
    offset, pairs = 10_000_000, {}
    for channel in sorted(rng.sample(range(1, 1318), 1100)):
        pairs[channel] = offset
        offset += 31 + 16 * rng.randint(1, 3)
    packed = PackedOffsets(pairs)
    assert list(packed.items()) == list(pairs.items())
    assert len(packed._packed) < 0.15 * 10 * len(pairs)  # the record's own layout: 10 bytes a channel


def test_recovering_twice_keeps_both_damaged_originals(tmp_path):
    write_suite_bag(tmp_path / "bag", count=100, chunk_size=2048)
    path = tmp_path / "bag" / "bag_0.mcap"
    first_cut = path.read_bytes()[:3000]
    path.write_bytes(first_cut)
    recover_bag(tmp_path / "bag")
    second_cut = path.read_bytes()[:-40]  # the recovered file, cut again
    path.write_bytes(second_cut)
    recover_bag(tmp_path / "bag")
    assert (tmp_path / "bag" / "bag_0.mcap.damaged").read_bytes() == first_cut
    assert (tmp_path / "bag" / "bag_0.mcap.damaged.1").read_bytes() == second_cut


def test_recover_split_bag_touches_only_the_incomplete_file(tmp_path):
    written = write_suite_bag(tmp_path / "bag", count=300, max_file_size=20_000, chunk_size=2048)
    files = sorted((tmp_path / "bag").glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1]))
    assert len(files) >= 3
    before = {f.name: f.read_bytes() for f in files[:-1]}
    last = files[-1]
    chunks = _chunk_layout(last)
    data = last.read_bytes()
    cut = chunks[-1].chunk_start_offset + 10  # inside the last chunk of the last file
    last.write_bytes(data[:cut])
    lost = _count_in_chunk_bytes(data, chunks[-1])
    report = recover_bag(tmp_path / "bag")
    assert [f.intact for f in report.files] == [True] * (len(files) - 1) + [False]
    assert report.files[-1].recovered
    assert {f.name: f.read_bytes() for f in files[:-1]} == before
    meta = check_like_rosbag2_decoder((tmp_path / "bag" / METADATA_FILENAME).read_text())
    assert meta["relative_file_paths"] == [f.name for f in files]
    assert meta["message_count"] == sum(len(v) for v in written.values()) - lost


@pytest.mark.parametrize("fixture", ["talker.mcap", "only_topics.mcap", "topics_and_services.mcap",
                                     "bag_with_topics_and_service_events.mcap"])
def test_rosbag2_fixtures_read_by_our_reader_as_by_mcap(fixture):
    with open(FIXTURES / fixture, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        expected = [(c.topic, m.log_time, m.publish_time, m.data) for _, c, m in reader.iter_messages(log_time_order=True)]
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    bag = Bag(FIXTURES / fixture)
    assert bag.verify() and bag.damage() == []
    assert {t: info.type for t, info in bag.topics.items()} == types
    assert {t: info.message_count for t, info in bag.topics.items() if info.message_count} == counts
    got = [(m.topic, m.log_time, m.publish_time, m.data) for m in bag.messages()]
    assert sorted(got, key=lambda g: (g[1], g[0])) == sorted(expected, key=lambda g: (g[1], g[0]))
    assert [g[1] for g in got] == sorted(g[1] for g in got)  # log-time order
    for info in bag.topics.values():
        assert info.offered_qos_profiles  # v8 integer enums in these files, parsed
