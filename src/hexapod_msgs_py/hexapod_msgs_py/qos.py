"""QoS profiles of the suite's topics (one place, so publishers and subscribers always match)."""
from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Commands (pose_cmd, leg_cmd): reliable, volatile, depth 10, so that a plain
#: `ros2 topic pub` (reliable/volatile by default) matches and no stale command replays.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

#: The surface manager's pose_cmd to its masters: COMMAND_QOS whose samples expire after 1 s
#: (lifespan, a writer-side policy: every COMMAND_QOS subscriber matches it). A reliable writer
#: keeps the samples a reader has not acknowledged and sends them when the reader's link returns:
#: a sector host cut off from the network would get, on its return, the commands queued for it
#: during the cut. With the lifespan none older than 1 s is ever delivered; the manager commands a
#: master that is back afresh (surface/manager.py), and re-sends what a sample lost in a working
#: network did not deliver (resend_period).
SURFACE_COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
    lifespan=Duration(seconds=1.0),
)

#: Measured state (joint_states, pose, step_states): reliable, volatile, depth 10, like
#: robot_state_publisher's joint_states. A recorder short of CPU misses some (the writer resends
#: from its history what a reader did not get, and depth 10 is a second at 10 Hz): 2,502 of the
#: default surface's joint_states in a 12-minute soak. Depth 100 missed fewer (353 in 30 minutes)
#: but the writers' repairs cost the loaded machine more than they saved: the recorder fell up to
#: 61 s behind and the surface's elevation cycles took p99 11 s instead of 4.6 s, one not reached
#: (benchmarks/soak_surface.py; docs/surface.md, "Left to do").
STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

#: Status topics: the last state is kept for late joiners (transient local, depth 1).
STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: /diagnostics, as diagnostic_updater publishes it.
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

#: Markers (visualization_msgs/MarkerArray): latched, and deep enough that a late joiner gets the
#: last full snapshot and every change since (the publisher re-sends a full snapshot before the
#: changes since the last one would overflow this depth; hexapod_ros.visual.markers).
#: Why 10 and not deeper: the writer's history keeps one payload buffer per sample it holds, and
#: rmw_fastrtps reuses them grown, never shrunk (PREALLOCATED_WITH_REALLOC). A key frame landing in
#: a buffer that held only deltas grows that buffer to the key frame's size (the default surface's:
#: 363 kB), so the history ends up at depth x key frame. At 100 that was the manager's steady growth
#: in the soak (+11 MB over 28 minutes, glibc's memory in use, ~one key frame a minute, on its way
#: to 36 MB); at 10 it is at most 3.8 MB, reached within the first 300 publications
#: (tests/test_markers.py). The price is a key frame every 9 changes (4.5 s at 2 Hz while the
#: surface moves), not every 99.
MARKERS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
