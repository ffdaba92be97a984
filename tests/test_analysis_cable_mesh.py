"""Section 9: the cable-mesh patch (54 panels on 37 nodes) and panels that follow random node
displacements as rigid bodies, i.e. with every side length kept (zero strain)."""
from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from hexapod_ros.analysis import cable_mesh
from hexapod_ros.analysis.settings import CableMeshSettings


def test_three_rings_make_54_panels_on_37_nodes():
    nodes, panels = cable_mesh.hexagonal_patch(3, 0.3)
    assert nodes.shape == (37, 3) and panels.shape == (54, 3)


@pytest.mark.parametrize("rings", [1, 2, 4])
def test_patch_counts_follow_the_hexagon_formulas(rings):
    nodes, panels = cable_mesh.hexagonal_patch(rings, 1.0)
    # a hexagon of side n cut into unit triangles: 6 n^2 triangles, 3 n^2 + 3 n + 1 vertices
    assert len(panels) == 6 * rings**2 and len(nodes) == 3 * rings**2 + 3 * rings + 1


def test_patch_panels_are_equilateral_and_edges_shared_by_at_most_two():
    nodes, panels = cable_mesh.hexagonal_patch(3, 0.3)
    assert np.allclose(cable_mesh.side_lengths(nodes[panels]), 0.3, atol=1e-15)
    edges = Counter(tuple(sorted((int(t[k]), int(t[(k + 1) % 3])))) for t in panels for k in range(3))
    counts = Counter(edges.values())
    # 3 n (3 n + 1) edges for n = 3 of which the 6 n = 18 rim edges have one panel
    assert counts == {2: 3 * 3 * 10 - 18, 1: 18}
    # every panel counter-clockwise: positive area about +z
    a, b, c = (nodes[panels][:, k] for k in range(3))
    assert np.all(np.cross(b - a, c - a)[:, 2] > 0)


def test_rigid_motion_of_the_nodes_is_followed_exactly():
    nodes, panels = cable_mesh.hexagonal_patch(3, 0.3)
    angle = 0.3
    rot = np.array([[1, 0, 0], [0, math.cos(angle), -math.sin(angle)], [0, math.sin(angle), math.cos(angle)]])
    moved = nodes @ rot.T + [0.01, -0.02, 0.5]
    placed, rotations = cable_mesh.place_panels(nodes[panels], moved[panels])
    assert np.allclose(placed, moved[panels], atol=1e-14)
    assert np.allclose(rotations, rot, atol=1e-12)


def test_random_node_displacements_leave_panels_unstrained():
    settings = CableMeshSettings(trials=50)
    result = cable_mesh.run(settings, np.random.default_rng(7))
    assert (result["panels"], result["nodes"]) == (54, 37)
    # the panels keep their side lengths to rounding: far below the paper's 1 Pa
    assert result["placed_panel_strain_max"] < 1e-12
    assert result["placed_panel_stress_max_pa"] < 1.0
    # the panel plane passes through its three nodes: normal displacement continuous
    assert result["node_normal_offset_max_m"] < 1e-12
    # without the swaying arms the panels would have to stretch: +-15 mm normal on 300 mm sides
    # gives strains of order (30 mm)^2 / (2 * 300 mm^2) = 0.5 %
    assert 1e-3 < result["pinned_panel_strain_max"] < 2e-2
    # the arms take up in-plane offsets of the same order as the length changes (~mm)
    assert 1e-4 < result["swaying_arm_offset_max_m"] < 5e-3


def test_placed_corners_side_lengths_directly():
    nodes, panels = cable_mesh.hexagonal_patch(3, 0.3)
    rng = np.random.default_rng(9)
    moved = nodes + rng.uniform(-1, 1, nodes.shape) * [3e-4, 3e-4, 1.5e-2]
    placed, rotations = cable_mesh.place_panels(nodes[panels], moved[panels])
    assert np.allclose(cable_mesh.side_lengths(placed), 0.3, rtol=0, atol=1e-15)
    assert np.allclose(np.linalg.det(rotations), 1.0)
    # each placed panel lies in the plane of its three nodes
    normal = np.cross(moved[panels][:, 1] - moved[panels][:, 0], moved[panels][:, 2] - moved[panels][:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offsets = np.einsum("pkc,pc->pk", placed - moved[panels][:, :1], normal)
    assert np.abs(offsets).max() < 1e-15
