"""Markers for RViz and Foxglove: the colour scale, the panels' and the hexapod's geometry, the
change-only stream with latched key frames, and the two nodes over DDS."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import rclpy  # noqa: F401  (a missing rclpy fails the suite, never skips it)
from helpers import wait_for

from hexapod_ros.kinematics import Hexapod
from hexapod_ros.rotations import quaternion_to_matrix
from hexapod_ros.surface.config import SurfaceConfig
from hexapod_ros.surface.layout import MASTER, generate_layout
from hexapod_ros.visual.colours import (
    FAULTED,
    LOST,
    NO_DATA_COLOUR,
    STATE_COLOURS,
    UNAVAILABLE_STATES,
    ErrorScale,
    hex_to_rgba,
    usage_colour,
)
from hexapod_ros.visual.hexapod_view import HexapodMarkerBuilder
from hexapod_ros.visual.markers import DELETE, DELETEALL, MarkerDelete, MarkerSpec, MarkerStream
from hexapod_ros.visual.surface_view import (
    StateError,
    SurfaceMarkerBuilder,
    SurfaceTable,
    SurfaceView,
    decode_surface_state,
    master_states,
)

COLUMNS = "piston,tip,tilt,radial,azimuth,twist,panel_rms,flagged"


@pytest.fixture(scope="module")
def layout():
    cfg = SurfaceConfig.from_yaml()
    return generate_layout(replace(cfg.layout, diameter=6.0, central_hole_diameter=0.0))


def _table(n, rms=1e-6):
    return SurfaceTable(np.zeros((n, 6)), np.full(n, rms), np.zeros(n, bool))


# ---------------------------------------------------------------------- colours
def test_error_scale_is_fixed_labelled_and_never_the_fault_colour():
    scale = ErrorScale()
    assert scale.bins([0.1e-6, 0.5e-6, 0.7e-6, 3e-6, 99e-6, 1e-3, math.nan]).tolist() == [0, 1, 1, 3, 7, 8, -1]
    assert len(scale.labels) == len(scale.colours) == 9
    assert scale.labels[0] == "< 0.5 µm" and scale.labels[2] == "1–2 µm" and scale.labels[-1] == "≥ 100 µm"
    assert scale.colour(-1) == NO_DATA_COLOUR
    assert STATE_COLOURS[FAULTED] not in scale.colours and LOST in UNAVAILABLE_STATES and "silent" not in STATE_COLOURS
    with pytest.raises(ValueError):
        ErrorScale(edges=(2e-6, 1e-6), colours=("#000000",) * 3)


def test_usage_colour_runs_green_yellow_red():
    green, yellow, red = usage_colour(0.0), usage_colour(0.5), usage_colour(1.0)
    assert green[1] > green[0] and red[0] > 0.8 and red[1] == 0.0 and yellow[0] > 0.9 and yellow[1] > 0.7
    assert usage_colour(3.0) == red and usage_colour(math.nan)[:3] == (0.6, 0.6, 0.6)


# ---------------------------------------------------------------------- decoding the manager's topics
def test_surface_state_is_read_by_its_column_labels(layout):
    p = layout.n_panels
    table = np.arange(p * 8, dtype=float).reshape(p, 8)
    table[:, 7] = np.arange(p) % 2
    got = decode_surface_state(table.ravel(), COLUMNS, p)
    assert np.array_equal(got.errors, table[:, :6]) and np.array_equal(got.panel_rms, table[:, 6])
    assert got.flagged.tolist() == [bool(i % 2) for i in range(p)]
    # another column order reads the same
    order = "panel_rms,flagged,piston,tip,tilt,radial,azimuth,twist"
    again = decode_surface_state(table[:, [6, 7, 0, 1, 2, 3, 4, 5]].ravel(), order, p)
    assert np.array_equal(again.errors, got.errors)
    with pytest.raises(StateError, match="expected"):
        decode_surface_state(table.ravel()[:-8], COLUMNS, p)
    with pytest.raises(StateError, match="lacks"):
        decode_surface_state(table.ravel(), COLUMNS.replace("twist", "spin"), p)


def test_master_states_from_the_summary_lists_any_state():
    summary = {"faulted_masters": [1], "rejected_masters": [2], "lost_masters": [3], "moving_masters": [4],
               "rebooting_masters": [5], "affected_slaves": [0, 1], "counts": {"reached": 1}}
    assert master_states(summary, 7) == ["reached", "faulted", "rejected", "lost", "moving", "rebooting", "reached"]
    assert master_states({"master_states": ["moving", "lost"], "faulted_masters": [0]}, 2) == ["moving", "lost"]


def test_a_faulted_master_colours_itself_and_its_slaves(layout):
    view = SurfaceView(layout)
    n = layout.n_masters
    states = ["reached"] * n
    states[2], states[4] = FAULTED, LOST
    fills = view.panel_fills(_table(layout.n_panels, 0.7e-6), states)
    faulted = {layout.masters[2].panel} | {s.panel for s in layout.slaves if 2 in s.masters}
    lost = ({layout.masters[4].panel} | {s.panel for s in layout.slaves if 4 in s.masters}) - faulted
    for p in range(layout.n_panels):
        want = (STATE_COLOURS[FAULTED] if p in faulted else STATE_COLOURS[LOST] if p in lost
                else ErrorScale().colour(1))
        assert fills[p] == want, p
    # the markers keep the error in the fill and put the state on the outline
    assert view.panel_fills(_table(layout.n_panels, 0.7e-6), states, by_state=False) == [ErrorScale().colour(1)] * layout.n_panels


# ---------------------------------------------------------------------- surface geometry
def test_panel_markers_are_the_panels_at_their_pose(layout):
    view = SurfaceView(layout)
    builder = SurfaceMarkerBuilder(view, "dish")
    specs = builder.specs(_table(layout.n_panels), ["reached"] * layout.n_masters)
    for panel in layout.panels:
        m = specs[("panels", panel.id)]
        assert m.kind == "triangle_list" and m.frame_id == "dish" and len(m.points) == 3 * len(panel.corners)
        rot = quaternion_to_matrix(np.array(m.orientation))
        world = np.array(m.position) + np.array(m.points) @ rot.T
        # every corner of the panel is a vertex, and the fan covers the panel's area
        for c in panel.corners:
            assert np.min(np.linalg.norm(world - c, axis=1)) < 2e-3
        tris = world.reshape(-1, 3, 3)
        area = 0.5 * np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1).sum()
        assert area == pytest.approx(panel.area, rel=2e-3)
        outline = specs.get(("outline", panel.id))
        assert (outline is not None) == (panel.role == MASTER)  # slaves are outlined only when flagged
    assert {k for k in specs if k[0] == "legend"} and specs[("legend", 0)].text == "panel RMS (Ruze-weighted)"


def test_a_panel_moves_with_its_rigid_error_when_exaggerated(layout):
    view = SurfaceView(layout)
    builder = SurfaceMarkerBuilder(view, "dish", exaggeration=1000.0)
    table = _table(layout.n_panels)
    table.errors[3, 0] = 20e-6  # 20 um piston, shown as 20 mm along the panel's normal
    specs = builder.specs(table, None)
    moved = np.array(specs[("panels", 3)].position) - layout.panels[3].centre
    assert np.allclose(moved, 0.02 * layout.panels[3].rotation[:, 2], atol=1.1e-3)
    assert np.allclose(specs[("panels", 4)].position, layout.panels[4].centre, atol=1e-3)


# ---------------------------------------------------------------------- the change-only stream
def test_stream_sends_key_frames_then_only_what_changed(layout):
    view = SurfaceView(layout)
    builder = SurfaceMarkerBuilder(view, "dish")
    stream = MarkerStream("dish", history_depth=5, keyframe_period=60.0)
    states = ["reached"] * layout.n_masters
    table = _table(layout.n_panels)
    first = stream.update(builder.specs(table, states), 0.0)
    assert isinstance(first[0], MarkerDelete) and first[0].action == DELETEALL
    n_all = len(first) - 1
    assert stream.update(builder.specs(table, states), 1.0) == []  # nothing changed, nothing sent
    table.panel_rms[5] = 30e-6
    delta = stream.update(builder.specs(table, states), 2.0)
    assert [(m.ns, m.id) for m in delta] == [("panels", 5)]
    states[1] = FAULTED
    delta = stream.update(builder.specs(table, states), 3.0)
    slaves = {s.panel for s in layout.slaves if 1 in s.masters}
    assert {(m.ns, m.id) for m in delta} == {("outline", layout.masters[1].panel), ("master_label", 1)} | \
        {("outline", p) for p in slaves}
    states[1] = "reached"
    delta = stream.update(builder.specs(table, states), 4.0)
    deleted = {(m.ns, m.id) for m in delta if isinstance(m, MarkerDelete)}
    assert all(m.action == DELETE for m in delta if isinstance(m, MarkerDelete))
    assert deleted == {("master_label", 1)} | {("outline", p) for p in slaves}
    # a key frame and four deltas fill a history of 5: the change after them comes as a key frame
    table.panel_rms[6] = 30e-6
    assert len(stream.update(builder.specs(table, states), 5.0)) == 1
    assert stream.update(builder.specs(table, states), 5.5) == []
    table.panel_rms[6] = 1e-6
    again = stream.update(builder.specs(table, states), 6.0)
    assert again[0].action == DELETEALL and len(again) == n_all + 1
    # and so does the first update after the period, or after a new subscriber asked for one
    assert stream.update(builder.specs(table, states), 70.0)[0].action == DELETEALL
    stream.request_keyframe()
    assert stream.update(builder.specs(table, states), 71.0)[0].action == DELETEALL


# ---------------------------------------------------------------------- one hexapod
def test_hexapod_markers_follow_the_kinematics():
    hx = Hexapod.from_config()
    builder = HexapodMarkerBuilder(hx)
    home = hx.home_pose
    specs = builder.specs(pose=home)
    assert set(k[0] for k in specs) == {"base", "actuator", "carriage", "joint", "arm_swing", "platform", "label"}
    assert ("target", 0) not in specs  # no target, no ghost
    q0 = hx.home_lengths
    for i in range(3):
        assert specs[("actuator", i)].scale[2] == pytest.approx(q0[i], abs=1e-5)
        assert specs[("actuator", 3 + i)].scale[2] == pytest.approx(q0[3 + i], abs=1e-5)
        assert specs[("actuator", i)].color == usage_colour(0.0)
    joints = hx.joint_centres(home)
    assert np.allclose(np.array(specs[("platform", 0)].points[:3]), joints, atol=1e-5)
    # near the end of the vertical stroke: red actuators; a ghost at the target
    pose = home + [0, 0, 0.95 * hx.config.limits.vertical_stroke, 0, 0, 0]
    specs = builder.specs(lengths=hx.inverse(pose), target=home)
    assert all(specs[("actuator", i)].color[0] > 0.85 and specs[("actuator", i)].color[1] < 0.2 for i in range(3))
    assert np.allclose(np.array(specs[("target", 0)].points[:3]), joints, atol=1e-5)
    assert np.allclose(np.array(specs[("platform", 0)].points[:3]), hx.joint_centres(pose), atol=1e-5)


# ---------------------------------------------------------------------- the nodes over DDS
class _Picture:
    """Applies MarkerArrays as RViz does: DELETEALL clears, DELETE removes, ADD replaces ns/id."""

    def __init__(self):
        self.markers, self.messages, self.sizes, self.keyframes = {}, 0, [], []

    def apply(self, msg):
        from visualization_msgs.msg import Marker

        self.messages += 1
        self.sizes.append(len(msg.markers))
        self.keyframes.append(bool(msg.markers) and msg.markers[0].action == Marker.DELETEALL)
        for m in msg.markers:
            if m.action == Marker.DELETEALL:
                self.markers.clear()
            elif m.action == Marker.DELETE:
                self.markers.pop((m.ns, m.id), None)
            else:
                self.markers[(m.ns, m.id)] = m


@pytest.mark.ros
def test_surface_markers_node_latched_and_change_only(rclpy_context, layout):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
    from visualization_msgs.msg import MarkerArray

    from hexapod_msgs_py.qos import MARKERS_QOS, STATE_QOS, STATUS_QOS
    from hexapod_ros.nodes.surface_markers_node import SurfaceMarkersNode

    node = SurfaceMarkersNode(context=rclpy_context, layout=layout, parameter_overrides=[Parameter("rate", value=10.0)])
    fake = Node("fake_manager", namespace="/surface", context=rclpy_context)
    state_pub = fake.create_publisher(Float64MultiArray, "surface_state", STATE_QOS)
    summary_pub = fake.create_publisher(String, "surface_summary", STATUS_QOS)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(fake)
    p = layout.n_panels
    rms = np.full(p, 0.7e-6)

    def publish(summary):
        table = np.zeros((p, 8))
        table[:, 6] = rms
        msg = Float64MultiArray(data=table.ravel().tolist())
        msg.layout.dim = [MultiArrayDimension(label="panel", size=p, stride=8 * p),
                          MultiArrayDimension(label=COLUMNS, size=8, stride=8)]
        state_pub.publish(msg)
        summary_pub.publish(String(data=json.dumps(summary)))

    def spin():
        executor.spin_once(timeout_sec=0.05)

    listener = None
    try:
        healthy = {"mode": "active", "rms": 0.7e-6, "efficiency": 0.99999, "counts": {"reached": layout.n_masters},
                   "faulted_masters": [], "lost_masters": []}
        assert wait_for(lambda: publish(healthy) or (node.table is not None and node.summary is not None), 30.0,
                        spin=spin)
        sent = node.published
        assert wait_for(lambda: node.published > sent, 30.0, spin=spin)  # the picture with the data
        # a late joiner with the latched history has the whole, current picture
        keyframes = node.stream.keyframes
        listener = Node("late_viewer", context=rclpy_context)
        picture = _Picture()
        listener.create_subscription(MarkerArray, "/surface/markers", picture.apply, MARKERS_QOS)
        executor.add_node(listener)
        blue = hex_to_rgba(ErrorScale().colour(1))

        def current():
            panels = [m for k, m in picture.markers.items() if k[0] == "panels"]
            return len(panels) == p and all((m.color.r, m.color.g, m.color.b) == pytest.approx(blue[:3]) for m in panels)
        assert wait_for(current, 30.0, spin=spin), picture.sizes
        assert picture.markers[("panels", 0)].header.frame_id == "dish"
        # and its arrival asked for a key frame (for viewers that keep a shorter history)
        assert wait_for(lambda: node.stream.keyframes > keyframes and picture.sizes[-1] == len(node.stream.sent) + 1,
                        30.0, spin=spin)
        assert len(picture.markers[("outline", layout.masters[0].panel)].points) == 7
        # one panel's error changes: the next message carries that marker only (a key frame the
        # node sends meanwhile, on a new match or its period, carries everything: then again)
        red = hex_to_rgba(ErrorScale().colour(7))[0]  # 50-100 um
        for panel in (2, 3, 4):
            before = picture.messages
            rms[panel] = 60e-6
            publish(healthy)
            assert wait_for(lambda panel=panel: ("panels", panel) in picture.markers
                            and picture.markers[("panels", panel)].color.r == pytest.approx(red), 30.0, spin=spin)
            changes = [n for n, key in zip(picture.sizes[before:], picture.keyframes[before:]) if not key]
            if changes:
                break
        assert changes and changes[0] == 1, (picture.sizes[before:], picture.keyframes[before:])
        # a faulted master: outlines and its label change, no panel is re-sent
        before = picture.messages
        publish(dict(healthy, faulted_masters=[1], reasons={"1": "stall on v1"}))
        assert wait_for(lambda: ("master_label", 1) in picture.markers, 30.0, spin=spin)
        assert picture.markers[("master_label", 1)].text == "m001 faulted: stall on v1"
        assert all(s < p for s in picture.sizes[before:])
        outline = picture.markers[("outline", layout.masters[1].panel)]
        assert (outline.color.r, outline.color.g) == pytest.approx(hex_to_rgba(STATE_COLOURS[FAULTED])[:2])
    finally:
        for n in (node, fake, listener):
            if n is not None:
                executor.remove_node(n)
                n.destroy_node()
        executor.shutdown()


@pytest.mark.ros
def test_hexapod_markers_node_ghost_only_with_a_target(rclpy_context):
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from hexapod_msgs_py.conversions import lengths_to_joint_state, pose_to_stamped
    from hexapod_msgs_py.qos import MARKERS_QOS, STATE_QOS, STATUS_QOS
    from hexapod_ros.nodes.hexapod_markers_node import HexapodMarkersNode
    from hexapod_ros.rotations import rpy_to_quaternion

    hx = Hexapod.from_config()
    node = HexapodMarkersNode(context=rclpy_context)
    fake = Node("fake_hexapod", namespace="/hexapod", context=rclpy_context)
    joints = fake.create_publisher(JointState, "joint_states", STATE_QOS)
    target = fake.create_publisher(PoseStamped, "target", STATUS_QOS)
    picture = _Picture()
    fake.create_subscription(MarkerArray, "markers", picture.apply, MARKERS_QOS)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor.add_node(fake)

    def spin():
        executor.spin_once(timeout_sec=0.05)

    try:
        pose = hx.home_pose + [0.004, 0.0, 0.01, 0.0, 0.0, 0.01]
        stamp = fake.get_clock().now().to_msg()
        assert wait_for(lambda: (joints.publish(lengths_to_joint_state(hx.inverse(pose), stamp))
                                 or ("platform", 0) in picture.markers), 30.0, spin=spin)
        assert ("target", 0) not in picture.markers
        v1 = picture.markers[("actuator", 0)]
        assert v1.header.frame_id == hx.config.frames.base and v1.scale.z == pytest.approx(hx.inverse(pose)[0], abs=1e-5)
        target.publish(pose_to_stamped(hx.home_pose[:3], rpy_to_quaternion(np.zeros(3)), hx.config.frames.base, stamp))
        assert wait_for(lambda: ("target", 0) in picture.markers, 30.0, spin=spin)
        ghost = np.array([[p.x, p.y, p.z] for p in picture.markers[("target", 0)].points[:3]])
        assert np.allclose(ghost, hx.joint_centres(hx.home_pose), atol=1e-5)
    finally:
        for n in (node, fake):
            executor.remove_node(n)
            n.destroy_node()
        executor.shutdown()


# ---------------------------------------------------------------------- the Foxglove layout
def test_foxglove_layout_shows_the_surface_topics():
    from helpers import CONFIG_DIR

    from hexapod_msgs_py.names import SURFACE_NAMESPACE, Topics, join_topic

    layout = json.loads((CONFIG_DIR / "foxglove" / "surface_layout.json").read_text())
    panels = layout["configById"]

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed once, none missing
    markers = join_topic(SURFACE_NAMESPACE, Topics.MARKERS)
    assert panels["3D!surface"]["topics"][markers]["visible"] and panels["3D!surface"]["followTf"] == "dish"
    assert panels["DiagnosticSummary!diagnostics"]["topicToRender"] == Topics.DIAGNOSTICS
    # the plots read the user script's numbers, the script reads the manager's summary
    (script,) = layout["userNodes"].values()
    summary = join_topic(SURFACE_NAMESPACE, Topics.SURFACE_SUMMARY)
    assert f'"{summary}"' in script["sourceCode"] and 'output = "/studio_script/surface_metrics"' in script["sourceCode"]
    plotted = {p["value"].split(".")[0] for pid, cfg in panels.items() if pid.startswith("Plot!") for p in cfg["paths"]}
    assert plotted == {"/studio_script/surface_metrics"}
    fields = {p["value"].split(".")[1] for pid, cfg in panels.items() if pid.startswith("Plot!") for p in cfg["paths"]}
    assert all(f"{f}:" in script["sourceCode"] for f in fields)


@pytest.mark.ros
def test_the_latched_markers_history_holds_at_most_its_depth_of_key_frames(rclpy_context):
    """The writer's history reuses its payload buffers grown: with key frames landing in new
    buffers, its memory (glibc's in use) rises to depth x key frame and no further; the depth
    keeps that under 4.5 MB, 2 % of the manager's process (hexapod_msgs_py.qos.MARKERS_QOS)."""
    import random

    from std_msgs.msg import UInt8MultiArray

    from hexapod_msgs_py.qos import MARKERS_QOS
    from hexapod_ros.memory import allocator_usage

    if allocator_usage() is None:
        pytest.skip("needs glibc's mallinfo2")
    key_frame_bytes = 363_000  # the default surface's key frame, serialized
    key, delta = UInt8MultiArray(data=bytes(key_frame_bytes)), UInt8MultiArray(data=bytes(2000))
    node = rclpy.create_node("markers_history_memory", context=rclpy_context)
    try:
        pub = node.create_publisher(UInt8MultiArray, "markers_history_memory", MARKERS_QOS)
        stream = MarkerStream("dish", history_depth=MARKERS_QOS.depth)
        rng = random.Random(7)
        pub.publish(key)
        before = allocator_usage()["malloc_in_use"]
        for k in range(400):
            if rng.random() < 0.2:  # a new subscriber, or the key frame period: a key frame off the cycle
                stream.request_keyframe()
            items = stream.update([MarkerSpec("count", 0, "text", "dish", text=str(k))], float(k))
            pub.publish(key if stream.deltas_since_keyframe == 0 else delta)
            assert items
        grown = allocator_usage()["malloc_in_use"] - before
        assert stream.keyframes > 50
        assert grown < 12 * key_frame_bytes, f"{grown / 1e6:.1f} MB"
    finally:
        node.destroy_node()
