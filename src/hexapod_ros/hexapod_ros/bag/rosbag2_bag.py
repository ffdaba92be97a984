"""rosbag2 bags on disk: a directory holding `<name>_0.mcap`, `<name>_1.mcap`, ... and
`metadata.yaml` (pure, no rclpy).

The MCAP files are written by the `mcap` library's Writer (chunking, zstd/lz4, message and
chunk indexes, statistics, summary, the data section CRC) and read through
`hexapod_ros.bag.mcap_reader` (the library, plus reading around damage). What is our own here
is what no library does for a rosbag2 bag written live: the bag directory with its
`metadata.yaml` rewritten while recording (so a killed recording is still a bag), splitting by
size and duration, the `rosbag2` metadata record, and a reader that opens our bags, rosbag2's
bags and bare `.mcap` files and says which parts are damaged instead of stopping there.

Times are integer nanoseconds since the Unix epoch, durations integer nanoseconds.
"""
from __future__ import annotations

import dataclasses
import heapq
import os
import re
import stat
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Schema
from mcap.writer import CompressionType, Writer

from hexapod_ros.bag import msg_definitions
from hexapod_ros.bag.mcap_reader import LostChunk, McapFile, NotMcapError, require_regular_file
from hexapod_ros.bag.rosbag2_metadata import (
    METADATA_FILENAME,
    NO_START_TIME,
    BagMetadata,
    FileInfo,
    MetadataError,
    QosProfile,
    TopicInfo,
    dump_qos_profiles,
    parse_metadata_yaml,
    parse_qos_profiles,
)

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
#: Header `library` of the files we write (the recovery relies on our channel order, see there).
LIBRARY = "hexapod_ros rosbag2_bag (mcap-python)"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE,
                "none": CompressionType.NONE}
#: Exit codes of every bag tool (bag info/report/recover, play): see docs/recording.md.
EXIT_NOT_A_BAG = 2
EXIT_DAMAGED = 3


class BagError(RuntimeError):
    """A bag cannot be opened, written or recovered; the message names the path and the reason."""


class NotABagError(BagError):
    """The path is not a bag at all (missing, not a regular file or directory, not MCAP)."""


class DamagedBagError(BagError):
    """The path is a bag, but nothing of it can be read."""


def _write_text_atomically(path: Path, text: str) -> None:
    # metadata.yaml is rewritten while recording: a reader (or a kill) must never see half of it.
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


@dataclass
class _TopicState:
    info: TopicInfo
    definition: str
    schema_encoding: str


class PackedOffsets:
    """One chunk's message index offsets {channel id: offset}, kept compressed: each channel id
    and offset as the difference from the one before it (uint16, uint64 little-endian), then
    zlib (level 1). ~1 byte a channel, not a dict's ~90 (nor the 10 of the record's own layout).

    The mcap library keeps every chunk's index in memory until its file closes (the summary is
    written from them), each with a dict of the chunk's channels. A recorder flushing every 0.5 s
    on ~1,300 topics holds ~600 per 5-minute file: ~42 MB of dicts, and that was the recorder's
    memory growth in the surface soak; packed as the record lays them out, 6.6 MB, still most of
    its growth over a file (+10 MB in the thread arenas between minute 1 and 5 of a soak). The ids
    and the offsets of a chunk's index both increase (the library writes the chunk's message
    indexes one after the other), so the differences are small and zlib takes 11,000 bytes to
    ~1,200, in ~60 us, twice a second (`benchmarks/bench_bag_index_memory.py`: a 600-chunk file's
    indexes held 41.6 MB as dicts, 0.46 MB packed).
    The library's `ChunkIndex.write` reads only `len()` and `items()`, so each record is the same
    byte for byte (`tests/test_bag_format.py`)."""

    __slots__ = ("_count", "_packed")
    _PAIR = struct.Struct("<HQ")

    def __init__(self, offsets: dict[int, int]) -> None:
        pair = self._PAIR.pack
        last_channel = last_offset = 0
        deltas = []
        for channel, offset in offsets.items():  # modulo the field widths: any order round-trips
            deltas.append(pair((channel - last_channel) & 0xFFFF, (offset - last_offset) & 0xFFFFFFFFFFFFFFFF))
            last_channel, last_offset = channel, offset
        self._count = len(deltas)
        self._packed = zlib.compress(b"".join(deltas), 1)

    def __len__(self) -> int:
        return self._count

    def items(self) -> Iterator[tuple[int, int]]:
        channel = offset = 0
        for d_channel, d_offset in self._PAIR.iter_unpack(zlib.decompress(self._packed)):
            channel, offset = (channel + d_channel) & 0xFFFF, (offset + d_offset) & 0xFFFFFFFFFFFFFFFF
            yield channel, offset


def _chunk_indexes(writer: Writer) -> list | None:
    """The library writer's list of chunk indexes, or None where a version keeps them elsewhere
    (then nothing is packed: the file is the same, the memory larger; a test notices)."""
    indexes = getattr(writer, "_Writer__chunk_indices", None)
    return indexes if isinstance(indexes, list) else None


@dataclass
class _FileState:
    path: str
    stream: object
    writer: Writer
    schema_ids: dict[tuple[str, str], int] = field(default_factory=dict)
    channel_ids: dict[str, int] = field(default_factory=dict)
    start: int | None = None
    end: int = 0
    count: int = 0
    written: int = 0  # file size at the last check [bytes]
    pending: int = 0  # bytes of messages added since (not yet in a written chunk)
    packed: int = 0  # chunk indexes packed so far (PackedOffsets)


class BagWriter:
    """Writes a rosbag2 bag directory. Call from one thread (or under a lock)."""

    def __init__(self, bag_dir: str | Path, *, max_file_size: int = 0, max_file_duration: int = 0,
                 compression: str = "zstd", chunk_size: int = 1024 * 1024, custom_data: dict[str, str] | None = None,
                 ros_distro: str = "jazzy", pack_chunk_indexes: bool = True) -> None:
        """`max_file_size` [bytes] and `max_file_duration` [ns] split to a new file (0: never);
        `compression` zstd, lz4 or '' (none); `chunk_size` [bytes] of records per chunk;
        `pack_chunk_indexes` keeps the open file's chunk indexes packed (`PackedOffsets`)."""
        self.bag_dir = Path(bag_dir)
        if compression not in _COMPRESSION:
            raise BagError(f"unknown chunk compression {compression!r} (known: zstd, lz4, none)")
        if max_file_size < 0 or max_file_duration < 0:
            raise BagError(f"split limits must be >= 0, got size {max_file_size}, duration {max_file_duration}")
        if self.bag_dir.exists() and (not self.bag_dir.is_dir() or any(self.bag_dir.iterdir())):
            raise BagError(f"{self.bag_dir}: output bag directory already exists and is not empty")
        try:
            self.bag_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"{self.bag_dir}: cannot create bag directory ({exc.strerror or exc})") from None
        self.name = self.bag_dir.name
        self.max_file_size = int(max_file_size)
        self.max_file_duration = int(max_file_duration)
        self.compression = compression
        self.chunk_size = int(chunk_size)
        self.custom_data = dict(custom_data or {})
        self.ros_distro = ros_distro
        self.pack_chunk_indexes = pack_chunk_indexes
        self._topics: dict[str, _TopicState] = {}
        self._closed_files: list[FileInfo] = []
        self._file: _FileState | None = None
        self._split_listeners = []
        self._open_file()
        self.write_metadata()

    # -- files ----------------------------------------------------------------------------
    def _open_file(self) -> None:
        relative = f"{self.name}_{len(self._closed_files)}.mcap"
        stream = open(self.bag_dir / relative, "wb")
        # Data section CRC on: `bag info` checks a whole file with one CRC pass instead of
        # decompressing every chunk.
        writer = Writer(stream, chunk_size=self.chunk_size, compression=_COMPRESSION[self.compression],
                        enable_data_crcs=True)
        writer.start(profile="ros2", library=LIBRARY)
        self._file = _FileState(relative, stream, writer)
        # Every file registers the topics in the same order, so channel id k is the k-th topic
        # of metadata.yaml in every file (the recovery uses that when a channel record is lost).
        for state in self._topics.values():
            self._add_channel(state)
        stream.flush()

    def _add_channel(self, state: _TopicState) -> None:
        f = self._file
        assert f is not None
        key = (state.info.type, state.definition)
        schema_id = f.schema_ids.get(key)
        if schema_id is None:
            schema_id = f.schema_ids[key] = f.writer.register_schema(
                state.info.type, state.schema_encoding, state.definition.encode("utf-8"))
        f.channel_ids[state.info.name] = f.writer.register_channel(
            state.info.name, MESSAGE_ENCODING, schema_id,
            {"offered_qos_profiles": dump_qos_profiles(state.info.offered_qos_profiles),
             "topic_type_hash": state.info.type_description_hash})

    def _file_info(self, f: _FileState) -> FileInfo:
        if f.start is None:
            return FileInfo(f.path, NO_START_TIME, 0, 0)
        return FileInfo(f.path, f.start, f.end - f.start, f.count)

    def _close_file(self) -> None:
        f = self._file
        assert f is not None
        self._closed_files.append(self._file_info(f))
        # Each file carries the bag metadata up to and including itself, as rosbag2 does.
        f.writer.add_metadata("rosbag2", {"serialized_metadata": self.metadata(include_open=False).serialized()})
        f.writer.finish()
        f.stream.close()
        self._file = None

    def split(self) -> None:
        """Close the current file and continue in `<name>_<n+1>.mcap`."""
        if self._file is None:
            raise BagError(f"{self.bag_dir}: bag is closed")
        closed = self.bag_dir / self._file.path
        self._close_file()
        self._open_file()
        self.write_metadata()
        for listener in self._split_listeners:
            listener(str(closed), str(self.bag_dir / self._file.path))

    def on_split(self, callback) -> None:
        """`callback(closed_file, opened_file)` after each split (absolute paths)."""
        self._split_listeners.append(callback)

    @property
    def current_file(self) -> Path | None:
        return None if self._file is None else self.bag_dir / self._file.path

    # -- topics and messages ----------------------------------------------------------------
    def add_topic(self, name: str, type_name: str, offered_qos_profiles: list[QosProfile] | None = None,
                  type_description_hash: str | None = None, definition: str | None = None, *,
                  update_metadata: bool = True) -> str:
        """Declare a topic (its schema comes from the installed .msg files unless `definition` is
        given; an uninstalled type gets an empty definition, as rosbag2 does) -> the topic name.

        metadata.yaml is rewritten to list the topic unless `update_metadata` is False: a caller
        declaring hundreds of topics (the recorder) calls write_metadata() once afterwards, since
        each rewrite serializes every topic."""
        if self._file is None:
            raise BagError(f"{self.bag_dir}: bag is closed")
        if name in self._topics:
            return name
        if definition is None:
            try:
                definition = msg_definitions.full_definition(type_name)
            except msg_definitions.DefinitionNotFound:
                definition = ""
        if type_description_hash is None:
            type_description_hash = msg_definitions.type_hash(type_name)
        state = _TopicState(TopicInfo(name, type_name, MESSAGE_ENCODING, list(offered_qos_profiles or []),
                                      type_description_hash, 0), definition, SCHEMA_ENCODING)
        self._topics[name] = state
        self._add_channel(state)
        if update_metadata:
            self.write_metadata()
        return name

    def _size_reached(self, f: _FileState, size: int) -> bool:
        # The library writes a chunk only when it is full or flushed; counting the messages added
        # since the file last grew lets a split happen near the limit, not a chunk later.
        written = f.stream.tell()
        if written != f.written:
            f.written, f.pending = written, 0
        f.pending += 31 + size  # record prefix + message header + payload
        return f.written + f.pending >= self.max_file_size

    def write(self, topic: str, log_time: int, data: bytes, publish_time: int | None = None, sequence: int = 0) -> None:
        """One serialized (CDR) message of a declared topic; `log_time` = receive time [ns]."""
        f = self._file
        if f is None:
            raise BagError(f"{self.bag_dir}: bag is closed")
        if f.count and ((self.max_file_size and self._size_reached(f, len(data)))
                        or (self.max_file_duration and log_time - f.start >= self.max_file_duration)):
            self.split()
            f = self._file
        f.writer.add_message(f.channel_ids[topic], log_time, data,
                             log_time if publish_time is None else publish_time, sequence & 0xFFFFFFFF)
        if f.start is None or log_time < f.start:
            f.start = log_time
        if log_time > f.end:
            f.end = log_time
        f.count += 1
        self._topics[topic].info.message_count += 1

    def flush(self) -> None:
        """Write the open chunk to disk (so a kill loses nothing written so far)."""
        f = self._file
        if f is not None:
            f.writer.flush()
            if self.pack_chunk_indexes:
                self._pack(f)

    @staticmethod
    def _pack(f: _FileState) -> None:
        """Pack the chunk indexes written since the last call (see PackedOffsets)."""
        indexes = _chunk_indexes(f.writer)
        if indexes is None:
            return
        for index in indexes[f.packed:]:
            if isinstance(index.message_index_offsets, dict):
                index.message_index_offsets = PackedOffsets(index.message_index_offsets)
        f.packed = len(indexes)

    def metadata(self, include_open: bool = True) -> BagMetadata:
        """The bag's metadata now (a copy: it may be serialized while writing goes on)."""
        files = list(self._closed_files)
        if include_open and self._file is not None:
            files.append(self._file_info(self._file))
        with_messages = [f for f in files if f.message_count]
        meta = BagMetadata(topics=[dataclasses.replace(s.info) for s in self._topics.values()], files=files,
                           custom_data=dict(self.custom_data), ros_distro=self.ros_distro,
                           message_count=sum(f.message_count for f in files))
        if with_messages:
            meta.starting_time = min(f.starting_time for f in with_messages)
            meta.duration = max(f.starting_time + f.duration for f in with_messages) - meta.starting_time
        return meta

    def write_metadata(self, metadata: BagMetadata | None = None) -> None:
        """Rewrite metadata.yaml (from `metadata`, a snapshot taken earlier, or from now)."""
        _write_text_atomically(self.bag_dir / METADATA_FILENAME, (metadata or self.metadata()).to_yaml())

    def close(self) -> BagMetadata:
        """Finish the last file and write the final metadata.yaml; returns that metadata."""
        if self._file is not None:
            self._close_file()
            self.write_metadata()
        return self.metadata()

    @property
    def closed(self) -> bool:
        return self._file is None


# -- reading ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BagMessage:
    """A message as read back: topic, type name, times [ns], serialized CDR payload."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0


_FILE_INDEX = re.compile(r"_(\d+)\.mcap$")


def mcap_files_in(directory: Path) -> list[Path]:
    """The `.mcap` entries of `directory` in split order (`_0`, `_1`, ..., then by name);
    NotABagError if one of them is not a regular file (it could block a reader forever)."""
    def key(p: Path):
        m = _FILE_INDEX.search(p.name)
        return (int(m.group(1)) if m else -1, p.name)

    files = sorted((p for p in directory.iterdir() if p.suffix == ".mcap"), key=key)
    for f in files:
        try:
            require_regular_file(f)
        except NotMcapError as exc:
            raise NotABagError(str(exc)) from None
    return files


def _topics_from_file(mcap: McapFile) -> tuple[list[TopicInfo], FileInfo, list[str], list[LostChunk]]:
    """Topics, file entry, problems and lost chunks of one file (summary if complete, scan
    otherwise)."""
    problems: list[str] = []
    lost: list[LostChunk] = []
    summary = mcap.summary()
    if summary is not None:
        schemas, channels = summary.schemas, summary.channels
        stats = summary.statistics
        counts = dict(stats.channel_message_counts)
        total, start, end = stats.message_count, stats.message_start_time, stats.message_end_time
    else:
        scan = mcap.scan(keep_messages=False)
        if mcap.summary_problem:
            problems.append(mcap.summary_problem)
        if scan.end_problem:
            problems.append(scan.end_problem)
        lost = list(scan.lost)
        schemas, channels = scan.schemas, scan.channels
        counts = dict(scan.channel_counts)
        total, start, end = scan.message_count, scan.start_time, scan.end_time
        orphans = {c: n for c, n in counts.items() if c not in channels}
        if orphans:
            problems.append(f"{mcap.path}: {sum(orphans.values())} message(s) on channel id(s) "
                            f"{sorted(orphans)} whose channel record was lost")
    topics = []
    for channel in channels.values():
        schema = schemas.get(channel.schema_id)
        try:
            qos = parse_qos_profiles(channel.metadata.get("offered_qos_profiles", ""))
        except MetadataError as exc:
            problems.append(f"{mcap.path}: topic {channel.topic}: {exc}")
            qos = []
        topics.append(TopicInfo(channel.topic, schema.name if schema else "", channel.message_encoding, qos,
                                channel.metadata.get("topic_type_hash", ""), counts.get(channel.id, 0)))
    info = FileInfo(mcap.path.name, start if total else NO_START_TIME, (end - start) if total else 0, total)
    return topics, info, problems, lost


def metadata_from_files(files: list[Path]) -> tuple[BagMetadata, list[str], list[LostChunk]]:
    """BagMetadata rebuilt from the MCAP files themselves (what `ros2 bag reindex` does), with
    the problems and lost chunks found on the way."""
    topics: dict[str, TopicInfo] = {}
    infos, problems, lost = [], [], []
    for path in files:
        with McapFile(path) as mcap:
            file_topics, info, file_problems, file_lost = _topics_from_file(mcap)
        infos.append(info)
        problems.extend(file_problems)
        lost.extend(file_lost)
        for t in file_topics:
            if t.name in topics:
                topics[t.name].message_count += t.message_count
            else:
                topics[t.name] = t
    meta = BagMetadata(topics=list(topics.values()), files=infos, message_count=sum(i.message_count for i in infos))
    with_messages = [i for i in infos if i.message_count]
    if with_messages:
        meta.starting_time = min(i.starting_time for i in with_messages)
        meta.duration = max(i.starting_time + i.duration for i in with_messages) - meta.starting_time
    return meta, problems, lost


class Bag:
    """A bag opened for reading: a rosbag2 bag directory, a directory of .mcap files, or one .mcap.

    NotABagError if the path is not a bag at all, DamagedBagError if nothing of it can be read.
    Damage that leaves the rest readable is listed, not raised: `problems` (found on opening:
    a file cut short, missing files, an unreadable metadata.yaml), `lost` (chunks that cannot be
    read, found on opening a file without a summary, by `verify()` or while reading
    `messages()`); `damaged` says whether there is any."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.problems: list[str] = []
        self.lost: list[LostChunk] = []
        self.metadata_from_yaml: BagMetadata | None = None
        try:
            mode = self.path.stat().st_mode
        except FileNotFoundError:
            raise NotABagError(f"{self.path}: no such bag (neither a directory nor an .mcap file)") from None
        except OSError as exc:
            raise NotABagError(f"{self.path}: cannot read ({exc.strerror or exc})") from None
        if stat.S_ISDIR(mode):
            self.files = self._files_of_directory()
        else:
            try:
                require_regular_file(self.path, "bag")
            except NotMcapError as exc:
                raise NotABagError(str(exc)) from None
            self.files = [self.path]
        try:
            self.metadata, file_problems, self.lost = metadata_from_files(self.files)
        except NotMcapError as exc:
            if self.path.is_dir() and self.metadata_from_yaml is not None:
                raise DamagedBagError(f"{exc} (listed in {self.path / METADATA_FILENAME})") from None
            raise NotABagError(str(exc)) from None
        self.problems.extend(file_problems)
        if self.metadata_from_yaml is not None:
            # Keep what only metadata.yaml knows (QoS given there, custom data, distro).
            by_name = {t.name: t for t in self.metadata_from_yaml.topics}
            for t in self.metadata.topics:
                known = by_name.get(t.name)
                if known is not None and not t.offered_qos_profiles:
                    t.offered_qos_profiles = known.offered_qos_profiles
            self.metadata.custom_data = self.metadata_from_yaml.custom_data
            self.metadata.ros_distro = self.metadata_from_yaml.ros_distro
            self.metadata.compression_format = self.metadata_from_yaml.compression_format
            self.metadata.compression_mode = self.metadata_from_yaml.compression_mode
        self.topics: dict[str, TopicInfo] = {t.name: t for t in self.metadata.topics}
        self._verified = False

    def _files_of_directory(self) -> list[Path]:
        metadata_path = self.path / METADATA_FILENAME
        present = mcap_files_in(self.path)
        if metadata_path.exists() or metadata_path.is_symlink():
            try:
                require_regular_file(metadata_path)
                text = metadata_path.read_text(encoding="utf-8")
            except NotMcapError as exc:
                raise NotABagError(str(exc)) from None
            except (OSError, UnicodeDecodeError) as exc:
                self.problems.append(f"{metadata_path}: unreadable ({exc}); reading the .mcap files instead")
                text = None
            if text is not None:
                try:
                    self.metadata_from_yaml = parse_metadata_yaml(text, str(metadata_path))
                except MetadataError as exc:
                    self.problems.append(f"{exc}; reading the .mcap files instead")
        if self.metadata_from_yaml is None or not self.metadata_from_yaml.files:
            if not present:
                if self.metadata_from_yaml is not None or self.problems:
                    raise DamagedBagError(f"{self.path}: metadata.yaml lists no file and the directory holds "
                                          f"no .mcap file: nothing to read")
                raise NotABagError(f"{self.path}: not a bag (no metadata.yaml and no .mcap files in it)")
            return present
        listed = [self.path / f.path for f in self.metadata_from_yaml.files]
        missing = [f.name for f in listed if not f.exists()]
        for f in listed:
            if f.exists():
                try:
                    require_regular_file(f)
                except NotMcapError as exc:
                    raise NotABagError(str(exc)) from None
        files = [f for f in listed if f.exists()]
        unlisted = [f.name for f in present if f not in listed]
        if missing:
            self.problems.append(f"{metadata_path}: lists {', '.join(missing)}, "
                                 f"{'which is' if len(missing) == 1 else 'which are'} missing")
        if unlisted:
            self.problems.append(f"{metadata_path}: does not list {', '.join(unlisted)} "
                                 f"(`hexapod-ros bag recover` rebuilds metadata.yaml)")
        if not files:
            others = f"; the directory holds {', '.join(unlisted)}" if unlisted else \
                "; no other .mcap file is in the directory"
            raise DamagedBagError(f"{self.path}: metadata.yaml lists {', '.join(missing)}, none of which "
                                  f"exists{others}")
        return files

    @property
    def damaged(self) -> bool:
        return bool(self.problems or self.lost)

    def damage(self) -> list[str]:
        """Every problem found so far, one line each."""
        seen, out = set(), []
        for line in self.problems + [c.describe() for c in self.lost]:
            if line not in seen:
                seen.add(line)
                out.append(line)
        return out

    def _note_lost(self, lost: LostChunk) -> None:
        if all((c.file, c.offset) != (lost.file, lost.offset) for c in self.lost):
            self.lost.append(lost)

    def verify(self) -> bool:
        """Check every chunk of every complete file (files without a summary were read whole on
        opening); True if the bag has no damage at all."""
        if not self._verified:
            for path in self.files:
                with McapFile(path) as mcap:
                    if mcap.summary() is not None:
                        for lost in mcap.verify():
                            self._note_lost(lost)
            self._verified = True
        return not self.damaged

    def messages(self, topics: set[str] | None = None, start_time: int | None = None) -> Iterator[BagMessage]:
        """Messages of `topics` (all if None) from `start_time` [ns] on, in log-time order.
        Chunks that cannot be read are skipped and added to `lost`."""
        readers = []
        try:
            for path in self.files:
                readers.append(McapFile(path))
            iterators = [self._file_messages(m, topics, start_time) for m in readers]
            # Split files normally follow each other in time; merging keeps order even if not.
            yield from heapq.merge(*iterators, key=lambda bm: bm.log_time)
        except NotMcapError as exc:
            raise DamagedBagError(str(exc)) from None
        finally:
            for mcap in readers:
                mcap.close()

    def _file_messages(self, mcap: McapFile, topics: set[str] | None, start_time: int | None) -> Iterator[BagMessage]:
        schemas, channels = mcap.schemas_and_channels()
        wanted = None if topics is None else {c.id for c in channels.values() if c.topic in topics}
        for m in mcap.messages(wanted, start_time, on_lost=self._note_lost):
            channel = channels.get(m.channel_id)
            if channel is None:
                continue  # its channel record was lost: counted on opening (see _topics_from_file)
            schema = schemas.get(channel.schema_id)
            yield BagMessage(channel.topic, schema.name if schema else "", m.log_time, m.publish_time, m.data, m.sequence)

    def schema(self, topic: str) -> Schema:
        """The MCAP schema record of `topic` as stored in the first file that has it."""
        for path in self.files:
            with McapFile(path) as mcap:
                schemas, channels = mcap.schemas_and_channels()
                for c in channels.values():
                    if c.topic == topic and c.schema_id in schemas:
                        return schemas[c.schema_id]
        raise BagError(f"{self.path}: no schema for topic {topic}")

    def schema_text(self, topic: str) -> tuple[str, str]:
        """(encoding, text) of the schema of `topic` as stored in the first file that has it."""
        s = self.schema(topic)
        return s.encoding, s.data.decode("utf-8", errors="replace")
