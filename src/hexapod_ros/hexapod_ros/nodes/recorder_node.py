"""The recorder: every selected topic into a rosbag2-compatible MCAP bag, without re-encoding.

Subscriptions are serialized (`raw=True`): the CDR bytes the middleware delivered go into the
bag as they are, with the receive time as log time, the publisher's source time as publish
time and the publication sequence number as MCAP sequence (all from the middleware's message
info). Topics are found by a periodic scan of the ROS graph, so topics that appear after the
recorder started are recorded too. The QoS requested from each topic is adapted to what its
publishers offer (reliable only if all are reliable, transient local only if all are), as
rosbag2 does, and the offered profiles are stored.

Where the time goes, and why the recording subscriptions have a thread of their own (py-spy on
`hexapod-ros record`): with the subscriptions in rclpy's Python executor, ~80 % of the
recorder's time went into the executor rebuilding its wait set on every wake (Python code per
subscription and per QoS event handler, two per subscription), the writer ~5 %; the
EventsExecutor (C++) would not do, as it cannot hand a callback the message info (receive and
source times, sequence number). So the node hides its recording subscriptions and their event
handlers from whatever executor hosts it (`subscriptions`/`waitables` below) and serves them in
one thread of its own: one rcl wait set of just these subscriptions, every ready one emptied
into the bag per wake (`take_message` with its info), wakes spaced so that waiting costs at
most ~10 % of the time however many topics there are, the open chunk flushed to the file at
least every `flush_period`. The bag has one writer (this thread), under a lock shared with the
graph scans (host executor) that add topics.

`RecorderNode` can be hosted in any executor (bringup, surface manager); `main()` runs it on
its own (`hexapod-ros record`, `ros2 run hexapod_ros recorder_node`).
"""
from __future__ import annotations

import argparse
import importlib
import re
import signal
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException
from rclpy.executors import SingleThreadedExecutor
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_policy_name_from_kind,
)
from rclpy.validate_full_topic_name import validate_full_topic_name

from hexapod_ros.bag.arguments import add_record_arguments, check_record_arguments
from hexapod_ros.bag.recorder_config import (
    RecorderConfig,
    default_bag_directory,
    load_recorder_config,
)
from hexapod_ros.bag.rosbag2_bag import BagError, BagWriter
from hexapod_ros.bag.rosbag2_metadata import (
    DURABILITY_NAMES,
    HISTORY_NAMES,
    INFINITE_DURATION,
    LIVELINESS_NAMES,
    RELIABILITY_NAMES,
    QosProfile,
)
from hexapod_ros.memory import freeze_startup_objects, keep_large_blocks_mapped, release_free_memory_every
from hexapod_ros.scheduling import ask_for_fifo

_INFINITE_NS = 0x7FFFFFFFFFFFFFFF
#: Depth the recorder asks for (keep last): what the middleware holds for the recording thread
#: while it compresses a chunk, waits out its wake spacing or gets no CPU on a loaded machine
#: (0.4 s of one topic at 25 000 messages/s). Memory is taken only by messages waiting.
RECORDER_DEPTH = 10000
#: [s] `hexapod-ros record` keeps its objects out of later garbage collections once the number of
#: topics it records has not changed for this long (a freeze costs one full collection)
FREEZE_AFTER_QUIET = 5.0
#: Messages taken from one subscription per wake, so that one busy topic does not hold the
#: others; a topic that had more is served again at once, without the wake spacing.
TAKE_LIMIT = 1000
#: Wakes of the recording thread are spaced by this many times what the last wake cost (the
#: wait set of N subscriptions costs O(N) to build), so waiting takes at most ~1/20 of the time,
WAKE_COST_FACTOR = 20.0
#: ... and by at least this [s], so that each wake takes a batch, not one message at a time,
MIN_WAKE_SPACING = 0.002
#: ... but never by more than this [s]: the depth above must hold what arrives meanwhile.
MAX_WAKE_SPACING = 0.2
#: The QoS events (incompatible QoS or type of a publisher) are polled this often [s].
EVENT_POLL_PERIOD = 2.0
#: Longest time [s] one graph scan spends subscribing to new topics (see scan_graph).
SCAN_BUDGET = 0.4
#: Graph scans that found nothing new are spaced out up to this many scan periods.
MAX_SCAN_BACKOFF = 4
#: metadata.yaml is rewritten by flush() at most every this many times its last write time.
METADATA_COST_FACTOR = 20.0


# -- QoS between rclpy and the bag's representation -------------------------------------------
def _duration_to_pair(duration: Duration) -> tuple[int, int]:
    ns = int(duration.nanoseconds)
    if ns >= _INFINITE_NS or ns <= 0:
        # rclpy reports "infinite" (and the unspecified 0) for no deadline/lifespan/lease.
        return INFINITE_DURATION
    return ns // 1_000_000_000, ns % 1_000_000_000


def qos_from_rclpy(profile: QoSProfile) -> QosProfile:
    """An offered rclpy QoSProfile (from the graph) -> the bag's QosProfile."""
    def name(names, value):
        value = int(value)
        return names[value] if 0 <= value < len(names) else "unknown"

    return QosProfile(
        history=name(HISTORY_NAMES, profile.history), depth=int(profile.depth),
        reliability=name(RELIABILITY_NAMES, profile.reliability),
        durability=name(DURABILITY_NAMES, profile.durability),
        deadline=_duration_to_pair(profile.deadline), lifespan=_duration_to_pair(profile.lifespan),
        liveliness=name(LIVELINESS_NAMES, profile.liveliness),
        liveliness_lease_duration=_duration_to_pair(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def _pair_to_duration(pair: tuple[int, int]) -> Duration | None:
    if tuple(pair) == INFINITE_DURATION:
        return None
    return Duration(seconds=int(pair[0]), nanoseconds=int(pair[1]))


def qos_to_rclpy(profile: QosProfile, default_depth: int = 10) -> QoSProfile:
    """A recorded QosProfile -> the rclpy profile a replaying publisher offers. History and
    depth do not affect matching; unknown ones become keep-last `default_depth` (as rosbag2)."""
    reliability = {"best_effort": ReliabilityPolicy.BEST_EFFORT, "reliable": ReliabilityPolicy.RELIABLE}.get(
        profile.reliability, ReliabilityPolicy.RELIABLE)
    durability = {"transient_local": DurabilityPolicy.TRANSIENT_LOCAL, "volatile": DurabilityPolicy.VOLATILE}.get(
        profile.durability, DurabilityPolicy.VOLATILE)
    if profile.history == "keep_all":
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=default_depth)
    else:
        depth = profile.depth if profile.history == "keep_last" and profile.depth > 0 else default_depth
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(depth, default_depth))
    qos.reliability = reliability
    qos.durability = durability
    for attr in ("deadline", "lifespan", "liveliness_lease_duration"):
        d = _pair_to_duration(getattr(profile, attr))
        if d is not None:
            setattr(qos, attr, d)
    if profile.liveliness == "manual_by_topic":
        qos.liveliness = LivelinessPolicy.MANUAL_BY_TOPIC
    qos.avoid_ros_namespace_conventions = profile.avoid_ros_namespace_conventions
    return qos


def adapt_request_to_offers(offers: list[QosProfile], depth: int = RECORDER_DEPTH) -> QoSProfile:
    """The QoS a recording subscription asks for so that it matches every offering publisher."""
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth)
    all_reliable = bool(offers) and all(o.reliability == "reliable" for o in offers)
    all_transient = bool(offers) and all(o.durability == "transient_local" for o in offers)
    qos.reliability = ReliabilityPolicy.RELIABLE if all_reliable else ReliabilityPolicy.BEST_EFFORT
    qos.durability = DurabilityPolicy.TRANSIENT_LOCAL if all_transient else DurabilityPolicy.VOLATILE
    return qos


def import_message_type(type_name: str):
    """'geometry_msgs/msg/PoseStamped' -> the Python message class (ImportError/AttributeError
    if that package is not installed)."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ImportError(f"type name {type_name!r} is not pkg/msg/Type")
    module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    return getattr(module, parts[2])


def validate_topic_names(names: Iterable[str]) -> list[str]:
    """Topic names as given (relative ones made absolute) -> fully qualified names; ValueError
    naming the first invalid one and why (rclpy's rules)."""
    out = []
    for name in names:
        full = name if name.startswith("/") else f"/{name}"
        try:
            validate_full_topic_name(full)
        except InvalidTopicNameException as exc:
            reason = str(exc).splitlines()[0].removeprefix("Invalid topic name: ").rstrip(":")
            raise ValueError(f"invalid topic name {name!r}: {reason}") from None
        out.append(full)
    return out


class TopicSelection:
    """Which topics to record: named ones, those matching `regex` (re.search), or every topic
    when neither is given; `exclude_regex` removes topics that were not named explicitly."""

    def __init__(self, topics: Iterable[str] = (), regex: str | None = None, exclude_regex: str | None = None,
                 include_hidden: bool = False) -> None:
        self.topics = {t if t.startswith("/") else f"/{t}" for t in topics}
        try:
            self.regex = re.compile(regex) if regex else None
            self.exclude = re.compile(exclude_regex) if exclude_regex else None
        except re.error as exc:
            raise ValueError(f"invalid topic regex: {exc}") from None
        self.include_hidden = include_hidden

    @property
    def everything(self) -> bool:
        return not self.topics and self.regex is None

    def wants(self, topic: str) -> bool:
        if topic in self.topics:
            return True
        if not self.include_hidden and any(part.startswith("_") for part in topic.split("/")):
            return False
        if self.exclude is not None and self.exclude.search(topic):
            return False
        if self.everything:
            return True
        return self.regex is not None and bool(self.regex.search(topic))


class _TakenByRecorderThread:
    """The callback of a recording subscription. The recorder's own thread takes these messages
    (with their info); executors never see the subscription (RecorderNode.subscriptions). Should
    one deliver a message anyway, it is recorded all the same, stamped on arrival."""

    def __init__(self, node: RecorderNode, topic: str) -> None:
        self.node, self.topic = node, topic

    def __call__(self, data: bytes) -> None:
        self.node._record_now(self.topic, data)


class _RecorderEvent:
    """A QoS event callback of a recording subscription, polled by the recorder's thread."""

    def __init__(self, node: RecorderNode, topic: str, what: str) -> None:
        self.node, self.topic, self.what = node, topic, what

    def __call__(self, event) -> None:
        policy = getattr(event, "last_policy_kind", None)
        detail = f" (policy {qos_policy_name_from_kind(policy)})" if policy is not None else ""
        self.node.get_logger().warning(f"{self.topic}: a publisher offers {self.what}{detail}: "
                                       f"its messages cannot be recorded")


@dataclass(frozen=True)
class _Recorded:
    topic: str
    subscription: object
    handle: object
    msg_type: type


class RecorderNode(Node):
    """Records topics into the bag directory `output_dir` (created; must not exist or be empty).

    topics / regex / exclude_regex: see TopicSelection. max_file_size [bytes] and
    max_file_duration [s] split the bag into further files. Messages are counted per topic in
    `message_counts`; `close()` (or destroy_node()) finishes the bag, and is safe to call twice.
    The recording subscriptions are served by a thread of the node's own (see the module doc);
    the host executor runs only the graph scan and the metadata.yaml timer.
    """

    def __init__(self, output_dir: str | Path, topics: Iterable[str] = (), regex: str | None = None,
                 exclude_regex: str | None = None, *, max_file_size: int | None = None,
                 max_file_duration: float | None = None, config: RecorderConfig | None = None,
                 node_name: str = "recorder", include_hidden: bool = False, **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = config or RecorderConfig()
        exclude = exclude_regex if exclude_regex is not None else (self.config.exclude_regex or None)
        self.selection = TopicSelection(topics, regex, exclude, include_hidden)
        self.bag_dir = Path(output_dir)
        size = self.config.max_file_size if max_file_size is None else max_file_size
        duration = self.config.max_file_duration if max_file_duration is None else max_file_duration
        self._lock = threading.Lock()  # the writer, the counts and the recorded set
        self._writer = BagWriter(self.bag_dir, max_file_size=int(size), max_file_duration=int(duration * 1e9),
                                 compression=self.config.mcap_compression, chunk_size=self.config.chunk_size,
                                 custom_data={"recorded_by": "hexapod_ros recorder"})
        self._recorded: dict[str, _Recorded] = {}
        self._serving: tuple[_Recorded, ...] = ()  # what the thread waits on (replaced, never mutated)
        self._skipped: set[str] = set()
        self.message_counts: dict[str, int] = {}
        self.topic_types: dict[str, str] = {}
        self.failure = ""  # why the recording thread stopped early ('' while all is well)
        self.thread_cpu_time = 0.0  # [s] CPU time the recording thread used, once it has ended
        self._closed = False
        self._stopping = False
        self._unflushed = 0
        self._metadata_written_at = 0.0
        self._metadata_cost = 0.0
        self._wake = GuardCondition(None, None, context=self.context)
        self._entities_seen = -1
        self._next_scan = 0.0
        self._scan_spacing = self.config.scan_period
        self.context.on_shutdown(self._stop_thread)
        self._thread = threading.Thread(target=self._serve, name=f"{node_name}-recording", daemon=True)
        self._thread.start()
        self._scan_timer = self.create_timer(self.config.scan_period, self.scan_graph)
        self._metadata_timer = self.create_timer(self.config.flush_period, self._on_metadata_timer)
        self.scan_graph()
        self.get_logger().info(f"recording to {self.bag_dir}")

    # -- what executors see ---------------------------------------------------------------
    # The recording subscriptions (and their QoS event handlers) are served by this node's
    # thread, not by an executor: the executor sees the rest only. rclpy's executors iterate
    # these at every wake, so the filtered tuples are kept and rebuilt only when a subscription
    # was added (a surface records 1 300 topics: filtering them at each wake cost ~15 % of a core).
    def _executor_entities(self) -> tuple[tuple, tuple]:
        count = len(self._subscriptions)
        if getattr(self, "_entities_seen", -1) != count:
            self._executor_subscriptions = tuple(
                s for s in super().subscriptions if not isinstance(s.callback, _TakenByRecorderThread))
            self._executor_waitables = tuple(
                w for w in super().waitables if not isinstance(getattr(w, "callback", None), _RecorderEvent))
            self._entities_seen = count
        return self._executor_subscriptions, self._executor_waitables

    @property
    def subscriptions(self):
        """Subscriptions an executor serves: not the recording ones (this node's thread does)."""
        return iter(self._executor_entities()[0])

    @property
    def waitables(self):
        """Waitables an executor serves: not the recording subscriptions' QoS event handlers."""
        return iter(self._executor_entities()[1])

    # -- discovery ------------------------------------------------------------------------
    def scan_graph(self) -> None:
        """Subscribe to every wanted topic that has a publisher and is not recorded yet.

        One scan spends at most SCAN_BUDGET seconds subscribing; topics left over are taken by
        the next scan, so that a graph of hundreds of new topics does not hold the executor
        (a stop request, the other nodes of a bringup) for the whole catch-up."""
        if self._closed:
            return
        now = time.monotonic()
        if now < self._next_scan:
            return
        deadline = now + SCAN_BUDGET
        added = 0
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or topic in self._skipped or not types:
                continue
            if not self.selection.wants(topic):
                continue
            if added and time.monotonic() > deadline:
                break
            infos = [i for i in self.get_publishers_info_by_topic(topic) if i.node_name != self.get_name()
                     or i.node_namespace != self.get_namespace()]
            if not infos:
                continue  # only subscribers so far: wait for a publisher to learn its QoS
            if self._start_recording(topic, types[0], infos):
                added += 1
        # A scan of a large graph is costly (1 300 topics: ~60 ms): while nothing new appears the
        # scans are spaced out up to MAX_SCAN_BACKOFF x scan_period, and back to every period as
        # soon as one finds something (command topics are subscribed ahead with expect()).
        period = self.config.scan_period
        self._scan_spacing = period if added else min(self._scan_spacing * 2, MAX_SCAN_BACKOFF * period)
        self._next_scan = time.monotonic() + self._scan_spacing - period / 2
        if added:
            # One metadata.yaml rewrite per scan, not per topic (each rewrite lists every topic).
            self._write_metadata(force=True)
            self.get_logger().info(f"recording {added} more topic(s), {len(self._recorded)} in all")

    def _start_recording(self, topic: str, type_name: str, infos) -> bool:
        offers = [qos_from_rclpy(i.qos_profile) for i in infos]
        type_hash = str(infos[0].topic_type_hash) if infos else ""
        if not type_hash.startswith("RIHS01_"):
            type_hash = None  # fall back to the installed type description
        return self._subscribe(topic, type_name, offers, type_hash)

    def expect(self, topic: str, type_name: str, qos: QoSProfile) -> bool:
        """Record `topic` from now on, before any publisher of it exists, with the QoS its
        publishers are known to offer. For command topics whose publishers live for one message
        (`ros2 topic pub --once`, `hexapod-ros pub-pose`): waiting for the graph scan to see the
        publisher would lose exactly that message."""
        if topic in self._recorded:
            return True
        return self._subscribe(topic, type_name, [qos_from_rclpy(qos)], None)

    def _subscribe(self, topic: str, type_name: str, offers: list[QosProfile], type_hash) -> bool:
        try:
            msg_type = import_message_type(type_name)
        except (ImportError, AttributeError) as exc:
            self._skipped.add(topic)
            self.get_logger().warning(f"not recording {topic}: type {type_name} is not installed ({exc})")
            return False
        with self._lock:
            if self._closed:
                return False
            self._writer.add_topic(topic, type_name, offers, type_hash, update_metadata=False)
            self.message_counts.setdefault(topic, 0)
            self.topic_types[topic] = type_name
        events = SubscriptionEventCallbacks(
            incompatible_qos=_RecorderEvent(self, topic, "a QoS incompatible with the recorder's request"),
            incompatible_type=_RecorderEvent(self, topic, "another type"), use_default_callbacks=False)
        sub = self.create_subscription(msg_type, topic, _TakenByRecorderThread(self, topic),
                                       adapt_request_to_offers(offers), raw=True, event_callbacks=events)
        with self._lock:
            self._recorded[topic] = _Recorded(topic, sub, sub.handle, sub.msg_type)
            self._serving = tuple(self._recorded.values())
        self._wake.trigger()
        # per topic at debug: a surface has hundreds of topics; each scan logs one summary line
        self.get_logger().debug(f"recording {topic} [{type_name}]")
        return True

    # -- the recording thread ---------------------------------------------------------------
    def _serve(self) -> None:
        """Wait on the recording subscriptions, write what arrives, flush on time (see module doc)."""
        wait_set, serving, by_pointer = None, None, {}
        last_flush = last_events = time.monotonic()
        try:
            while not self._stopping:
                if serving is not self._serving:
                    serving = self._serving
                    wait_set = _rclpy.WaitSet(len(serving), 1, 0, 0, 0, 0, self.context.handle)
                    by_pointer = {r.handle.pointer: r for r in serving}
                woke = time.monotonic()
                cpu_start = time.thread_time()
                wait_set.clear_entities()
                for r in serving:
                    wait_set.add_subscription(r.handle)
                wait_set.add_guard_condition(self._wake.handle)
                flush_due = last_flush + self.config.flush_period
                timeout = max(0.0, min(flush_due - woke, 0.5)) if self._unflushed else 0.5
                wait_set.wait(int(timeout * 1e9))
                ready = wait_set.get_ready_entities("subscription")
                # the CPU a wake costs besides the messages: building the set, the middleware's
                # wait over every subscription, reading what is ready
                cost = time.thread_time() - cpu_start
                full = False
                if ready:
                    with self._lock:
                        if self._closed:
                            return
                        for pointer in ready:
                            recorded = by_pointer.get(pointer)
                            if recorded is not None and self._take(recorded, TAKE_LIMIT) == TAKE_LIMIT:
                                full = True  # more is waiting there: wake again at once
                now = time.monotonic()
                if self._unflushed and now >= last_flush + self.config.flush_period:
                    with self._lock:
                        if not self._closed:
                            self._writer.flush()
                            self._unflushed = 0
                    last_flush = now
                if now - last_events >= EVENT_POLL_PERIOD:
                    self._poll_events(serving)
                    last_events = now
                # Space the wakes: a wake costs O(topics), the messages meanwhile wait in the
                # middleware's history (RECORDER_DEPTH per topic).
                spacing = min(MAX_WAKE_SPACING, max(MIN_WAKE_SPACING, WAKE_COST_FACTOR * cost))
                rest = woke + spacing - time.monotonic()
                if ready and not full and rest > 0:
                    time.sleep(rest)
        except Exception as exc:  # noqa: BLE001 - the recording must never stop silently
            if self._stopping or not self.context.ok():
                return
            self.failure = f"recording stopped: {type(exc).__name__}: {exc}"
            self.get_logger().error(self.failure)
        finally:
            self.thread_cpu_time = time.thread_time()

    def _take(self, recorded: _Recorded, limit: int) -> int:
        """Write up to `limit` messages waiting on one subscription (caller holds the lock)."""
        handle, msg_type, topic = recorded.handle, recorded.msg_type, recorded.topic
        write = self._writer.write
        count = 0
        while count < limit:
            taken = handle.take_message(msg_type, True)
            if taken is None:
                break
            data, info = taken
            log_time = info.get("received_timestamp") or time.time_ns()
            write(topic, log_time, data, info.get("source_timestamp") or log_time,
                  info.get("publication_sequence_number") or 0)
            count += 1
        if count:
            self.message_counts[topic] += count
            self._unflushed += count
        return count

    def _poll_events(self, serving: tuple[_Recorded, ...]) -> None:
        handlers = [h for r in serving for h in r.subscription.event_handlers]
        if not handlers:
            return
        wait_set = _rclpy.WaitSet(0, 0, 0, 0, 0, len(handlers), self.context.handle)
        for h in handlers:
            h.add_to_wait_set(wait_set)
        wait_set.wait(0)
        for h in handlers:
            if h.is_ready(wait_set):
                event = h.take_data()
                if event is not None:
                    h.callback(event)

    def _record_now(self, topic: str, data: bytes) -> None:
        with self._lock:
            if self._closed:
                return
            now = time.time_ns()
            self._writer.write(topic, now, data, now, 0)
            self.message_counts[topic] += 1
            self._unflushed += 1

    def _stop_thread(self) -> None:
        self._stopping = True
        try:
            self._wake.trigger()
        except Exception:  # noqa: BLE001 - after a context shutdown the guard may be gone
            pass
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=10)

    def drain_all(self) -> int:
        """Take every message already waiting on any recorded topic -> how many were taken.
        Messages the middleware delivered are not lost on a stop; close() calls it too."""
        with self._lock:
            if self._closed:
                return 0
            taken = 0
            for recorded in self._recorded.values():
                taken += self._take(recorded, 2 * RECORDER_DEPTH)
            return taken

    # -- writing --------------------------------------------------------------------------
    def flush(self) -> None:
        """Write the open chunk and metadata.yaml to disk now (the recording thread flushes the
        chunk at least every flush_period by itself)."""
        with self._lock:
            if not self._closed:
                self._writer.flush()
                self._unflushed = 0
        self._write_metadata(force=True)

    def _on_metadata_timer(self) -> None:
        self._write_metadata()

    def _write_metadata(self, force: bool = False) -> None:
        """Rewrite metadata.yaml, at most every METADATA_COST_FACTOR times as long as the last
        rewrite took (unless `force`): with hundreds of topics a rewrite takes tens of ms. The
        counts in metadata.yaml lag by that much at most; the MCAP files are complete up to the
        last flush, and close() writes the final metadata.yaml. The YAML is made outside the
        writer's lock, from a snapshot, so the recording thread does not wait for it."""
        now = time.monotonic()
        if not force and now - self._metadata_written_at < METADATA_COST_FACTOR * self._metadata_cost:
            return
        start = time.monotonic()
        with self._lock:
            if self._closed:
                return
            snapshot = self._writer.metadata()
        self._writer.write_metadata(snapshot)
        self._metadata_cost = time.monotonic() - start
        self._metadata_written_at = time.monotonic()

    @property
    def files(self) -> list[Path]:
        return sorted(self.bag_dir.glob("*.mcap"))

    def close(self) -> None:
        """Stop recording: take what the middleware already delivered, finish the bag (summary,
        metadata record, metadata.yaml)."""
        if self._closed:
            return
        self._stop_thread()
        if self.context.ok():
            self.drain_all()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.close()
            recorded = list(self._recorded.values())
            self._recorded.clear()
            self._serving = ()
        for r in recorded:
            self.destroy_subscription(r.subscription)
        self._wake.destroy()
        self.get_logger().info(f"bag closed: {sum(self.message_counts.values())} messages in {self.bag_dir}")

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


# -- standalone ---------------------------------------------------------------------------------
def run_recorder(args: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    """Record until SIGINT or SIGTERM, then close the bag cleanly. Exit code 0 on a clean close,
    2 on a wrong argument or configuration (nothing recorded), 1 if recording failed."""
    from hexapod_ros.config_loading import ConfigError

    try:
        check_record_arguments(args)
        config = load_recorder_config(args.config)
        topics = validate_topic_names(args.topics)
        TopicSelection(topics, args.regex, args.exclude_regex)  # a bad regex is refused before ROS starts
    except (ConfigError, ValueError) as exc:
        print(f"hexapod-ros record: {exc}", file=sys.stderr)
        return 2
    if args.compression:
        config = RecorderConfig(**{**config.__dict__, "compression": args.compression})
    output = Path(args.output) if args.output else default_bag_directory("record", config.root)
    # before rclpy starts: its threads and the recording thread inherit it (hexapod_ros.scheduling)
    ask_for_fifo(args.realtime_priority, "hexapod-ros record")
    stop = threading.Event()

    def request_stop(signum, frame):  # noqa: ARG001 - signal handler signature
        stop.set()

    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    # Only explicit ROS arguments reach rcl: the CLI's own argv (e.g. 'OLD:=NEW' remaps of a
    # played topic) must not be taken for global remapping rules.
    rclpy.init(args=["hexapod-ros", *(ros_args or [])], context=context,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = None
    # large blocks (chunk buffers, key frames of markers) mapped and unmapped, not left as holes in
    # the heap, and the backlog's free memory back (hexapod_ros.memory)
    keep_large_blocks_mapped()
    releasing = release_free_memory_every()
    try:
        try:
            node = RecorderNode(output, topics, args.regex, args.exclude_regex,
                                max_file_size=args.max_bag_size, max_file_duration=args.max_bag_duration,
                                config=config, include_hidden=args.include_hidden_topics, context=context)
        except (BagError, ValueError) as exc:
            print(f"hexapod-ros record: {exc}", file=sys.stderr)
            return 2
        print(f"recording to {output}", flush=True)
        # Only the graph scan and the metadata timer run here: the recording subscriptions have
        # the node's own thread.
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        topics_seen, changed_at = 0, time.monotonic()
        while not stop.is_set() and not node.failure:
            executor.spin_once(timeout_sec=0.1)
            # the subscriptions are built as the graph scans find topics: once their number has
            # held for a while, what exists is kept out of later collections (hexapod_ros.memory)
            if len(node.topic_types) != topics_seen:
                topics_seen, changed_at = len(node.topic_types), time.monotonic()
            elif changed_at is not None and time.monotonic() - changed_at > FREEZE_AFTER_QUIET:
                freeze_startup_objects()
                changed_at = None
        if node.failure:
            print(f"hexapod-ros record: {node.failure}", file=sys.stderr)
            return 1
        return 0
    finally:
        releasing.set()
        if node is not None:
            node.close()
            total = sum(node.message_counts.values())
            cpu = node.thread_cpu_time
            per_message = f", {cpu / total * 1e6:.1f} us per message" if total else ""
            print(f"closed {output}: {total} messages on {len(node.message_counts)} topics "
                  f"(recording thread: {cpu:.2f} s of CPU{per_message})", flush=True)
            node.destroy_node()
        if context.ok():
            rclpy.shutdown(context=context)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    from hexapod_ros.nodes.spinning import ros_arguments

    parser = argparse.ArgumentParser(prog="recorder_node", description="Record topics to a rosbag2 MCAP bag.")
    add_record_arguments(parser)
    args = parser.parse_args(rclpy.utilities.remove_ros_args(sys.argv)[1:] if argv is None else argv)
    return run_recorder(args, ros_arguments(sys.argv) if argv is None else None)


if __name__ == "__main__":
    sys.exit(main())
