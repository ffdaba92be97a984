"""Section 9: the cable-mesh prototype check (paper section 6, Fig. 16-19).

A hexagonal patch of coplanar equilateral triangular panels (side 300 mm; 3 rings give 54 panels
on 37 nodes) joined at the nodes by swaying-arm mechanisms. Random node displacements (uniform
+-15 mm normal, +-0.3 mm in plane) are applied. Each panel is a rigid body placed on its three
displaced nodes: its plane is the plane of the nodes (so the normal displacement is followed
exactly, piston/tip/tilt are set by the nodes), and its in-plane position is the least-squares
rigid fit (Kabsch) of its corners onto the nodes; the remaining in-plane offsets between corner
and node are what the swaying arms take up. The strain of the panels is then measured from the
placed corners; it is rounding noise, which is the paper's "stress below 1 Pa".
For contrast, panels pinned directly to the nodes would have to stretch to the node distances.
"""
from __future__ import annotations

import math

import numpy as np

from hexapod_ros.analysis.sections import Comparison, FigureSpec, Section, Table
from hexapod_ros.analysis.settings import CableMeshSettings

PAPER = {"panels": 54, "nodes": 37, "side_length_m": 0.300, "max_stress_pa": "< 1 (numerical error)"}


def hexagonal_patch(rings: int, side: float) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (n,3) [m] of a triangular lattice within `rings` hexagonal rings of the centre, in
    the plane z = 0, and panels (m,3) node indices (counter-clockwise) of its equilateral triangles."""
    e1 = np.array([side, 0.0, 0.0])
    e2 = np.array([side / 2, side * math.sqrt(3) / 2, 0.0])
    index = {}
    nodes = []
    for i in range(-rings, rings + 1):
        for j in range(-rings, rings + 1):
            if max(abs(i), abs(j), abs(i + j)) <= rings:  # hexagonal distance from the centre
                index[(i, j)] = len(nodes)
                nodes.append(i * e1 + j * e2)
    panels = []
    # anchors range one beyond the patch: a downward triangle's anchor (i, j) may lie outside it
    for i in range(-rings - 1, rings + 1):
        for j in range(-rings - 1, rings + 1):
            for tri in (((i, j), (i + 1, j), (i, j + 1)), ((i + 1, j), (i + 1, j + 1), (i, j + 1))):
                if all(t in index for t in tri):
                    panels.append([index[t] for t in tri])
    return np.array(nodes), np.array(panels)


def place_panels(reference: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid placement of panels: reference corners (..., 3, 3) [m] onto displaced node points
    (..., 3, 3) [m] by the least-squares proper rotation and translation (Kabsch).
    Returns the placed corners (..., 3, 3) and the rotations (..., 3, 3)."""
    ref_c = reference.mean(axis=-2, keepdims=True)
    tgt_c = targets.mean(axis=-2, keepdims=True)
    a = reference - ref_c
    b = targets - tgt_c
    h = np.swapaxes(a, -1, -2) @ b  # (..., 3, 3) cross-covariance
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.zeros(h.shape)
    fix[..., 0, 0] = 1.0
    fix[..., 1, 1] = 1.0
    fix[..., 2, 2] = d
    rot = np.swapaxes(vt, -1, -2) @ fix @ np.swapaxes(u, -1, -2)
    placed = a @ np.swapaxes(rot, -1, -2) + tgt_c
    return placed, rot


def side_lengths(corners: np.ndarray) -> np.ndarray:
    """(..., 3, 3) corners -> (..., 3) lengths of the sides (0,1), (1,2), (2,0) [m]."""
    return np.linalg.norm(corners - np.roll(corners, -1, axis=-2), axis=-1)


def run(settings: CableMeshSettings, rng: np.random.Generator) -> dict:
    nodes, panels = hexagonal_patch(settings.rings, settings.side_length)
    t = settings.trials
    disp = np.empty((t,) + nodes.shape)
    disp[..., :2] = rng.uniform(-settings.in_plane_amplitude, settings.in_plane_amplitude, size=(t, nodes.shape[0], 2))
    disp[..., 2] = rng.uniform(-settings.normal_amplitude, settings.normal_amplitude, size=(t, nodes.shape[0]))
    moved = nodes + disp
    reference = nodes[panels]  # (P, 3, 3)
    targets = moved[:, panels]  # (T, P, 3, 3)
    placed, rot = place_panels(np.broadcast_to(reference, targets.shape), targets)
    strain = side_lengths(placed) / settings.side_length - 1.0
    offsets = targets - placed  # what the swaying arms absorb
    normal = rot[..., :, 2]  # panel normal = rotated reference z
    normal_offset = np.abs(np.einsum("tpkc,tpc->tpk", offsets, normal))
    in_plane = np.linalg.norm(offsets, axis=-1)
    pinned_strain = side_lengths(targets) / settings.side_length - 1.0
    e = settings.panel_youngs_modulus
    return {
        "nodes": int(nodes.shape[0]),
        "panels": int(panels.shape[0]),
        "side_length_m": settings.side_length,
        "trials": t,
        "normal_amplitude_m": settings.normal_amplitude,
        "in_plane_amplitude_m": settings.in_plane_amplitude,
        "placed_panel_strain_max": float(np.abs(strain).max()),
        "placed_panel_stress_max_pa": float(e * np.abs(strain).max()),
        "node_normal_offset_max_m": float(normal_offset.max()),
        "swaying_arm_offset_max_m": float(in_plane.max()),
        "swaying_arm_angle_max_deg": float(np.degrees(np.arcsin(min(in_plane.max() / settings.swaying_arm_length, 1.0)))),
        "panel_tilt_max_deg": float(np.degrees(np.arccos(np.clip(normal[..., 2], -1, 1))).max()),
        "pinned_panel_strain_max": float(np.abs(pinned_strain).max()),
        "pinned_panel_stress_max_pa": float(e * np.abs(pinned_strain).max()),
        "paper": PAPER,
        "_nodes": nodes,
        "_panels": panels,
        "_moved": moved[0],
        "_placed": placed[0],
    }


def _draw(fig, result: dict) -> None:
    nodes, panels, moved = result["_nodes"], result["_panels"], result["_moved"]
    ax1 = fig.add_subplot(1, 2, 1)
    tpc = ax1.tripcolor(nodes[:, 0], nodes[:, 1], panels, (moved[:, 2] - nodes[:, 2]) * 1e3, shading="gouraud", cmap="coolwarm")
    ax1.triplot(nodes[:, 0], nodes[:, 1], panels, color="k", lw=0.5)
    ax1.set_aspect("equal")
    ax1.set_title(f"{result['panels']} panels on {result['nodes']} nodes: normal displacement [mm]", fontsize=9)
    fig.colorbar(tpc, ax=ax1, fraction=0.046)
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    for corners in result["_placed"]:
        loop = np.vstack([corners, corners[:1]])
        ax2.plot(loop[:, 0], loop[:, 1], loop[:, 2], color="tab:blue", lw=0.8)
    ax2.scatter(moved[:, 0], moved[:, 1], moved[:, 2], s=4, color="tab:red")
    ax2.set_title("placed rigid panels and nodes (z exaggerated)", fontsize=9)
    ax2.set_box_aspect((1, 1, 0.25))
    for ax in (ax1, ax2):
        ax.tick_params(labelsize=6)
    fig.tight_layout()


def section(result: dict) -> Section:
    comparisons = [
        Comparison("panels / nodes", f"{PAPER['panels']} / {PAPER['nodes']}", f"{result['panels']} / {result['nodes']}"),
        Comparison("node displacements", "±15 mm normal, ±0.3 mm in plane",
                   f"±{result['normal_amplitude_m'] * 1e3:g} mm normal, ±{result['in_plane_amplitude_m'] * 1e3:g} mm in plane, "
                   f"{result['trials']} random sets"),
        Comparison("largest panel stress", PAPER["max_stress_pa"],
                   f"{result['placed_panel_stress_max_pa']:.2g} Pa (strain {result['placed_panel_strain_max']:.1e}, rounding noise)"),
        Comparison("displacement continuous at the nodes (Fig. 18)", "yes",
                   f"largest normal gap between panel and node {result['node_normal_offset_max_m']:.1e} m"),
    ]
    rows = [
        ["panel strain, swaying-arm nodes", f"{result['placed_panel_strain_max']:.2e}", f"{result['placed_panel_stress_max_pa']:.2g} Pa"],
        ["panel strain, panels pinned to the nodes (no mechanism)", f"{result['pinned_panel_strain_max']:.2e}",
         f"{result['pinned_panel_stress_max_pa'] / 1e6:.3g} MPa"],
        ["in-plane offset taken by the swaying arms", f"{result['swaying_arm_offset_max_m'] * 1e3:.3g} mm",
         f"sway {result['swaying_arm_angle_max_deg']:.3g}°"],
        ["largest panel tilt", f"{result['panel_tilt_max_deg']:.3g}°", ""],
    ]
    return Section(
        key="cable_mesh",
        title="9. The cable-mesh prototype: panels follow the nodes without strain",
        paper_reference="paper section 6, Fig. 16-19",
        text=("Each panel is placed as a rigid body on its three displaced nodes (plane of the nodes, least-squares "
              "in-plane fit); its strain is measured from the placed corners. The swaying arms absorb the in-plane "
              "offsets. The panels-pinned-to-nodes row shows what the mechanism avoids."),
        numbers=result,
        comparisons=comparisons,
        tables=[Table("Worst case over all random sets", ["quantity", "value", "stress / angle"], rows)],
        figures=[FigureSpec("cable_mesh", "Normal displacement of the mesh and the placed panels (paper Fig. 18).",
                            lambda fig: _draw(fig, result), (12, 5))],
    )
