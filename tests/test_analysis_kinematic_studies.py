"""Sections 1-4 and 6 of the report against exact answers: Grübler counts, the decoupling zeros
of mechanism.md, z = mean(v1..v3), the analytic entries of the decoupling matrix, and the exact
couplings of single-actuator motion. Expected values come from mechanism.md's formulas here."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hexapod_ros.analysis import forward_study, inverse_study, linearity, mobility, workspace
from hexapod_ros.analysis.settings import ForwardSettings, InverseSettings, LinearitySettings, WorkspaceSettings
from hexapod_ros.kinematics import Hexapod

HX = Hexapod()
R_B, H0, L0 = 0.200, 0.250, 0.150
PHI = math.radians(90) + np.arange(3) * 2 * math.pi / 3
PSI0 = PHI + math.radians(90)  # tangential arms (delta = 90 deg)
V, H = slice(0, 3), slice(3, 6)
X, Y, Z, ROLL, PITCH, YAW = range(6)


# ------------------------------------------------------------------ mobility
def test_grubler_of_the_paper_hexapod_is_six():
    assert mobility.grubler(mobility.HEXAPOD) == 6
    assert mobility.HEXAPOD.bodies == 8 and len(mobility.HEXAPOD.joints) == 9


@pytest.mark.parametrize("topology, expected", [
    # Gough-Stewart 6-UPS: base, platform, 2 bodies per leg = 14; 6 U + 6 P + 6 S
    (mobility.Topology("6-UPS", 14, ("U", "P", "S") * 6), 6),
    # the 3-swaying-arm mirror support of the paper's Fig. 1 is isostatic
    (mobility.SWAYING_ARM_SUPPORT, 0),
    # a single rigid body on a spherical joint
    (mobility.Topology("ball", 2, ("S",)), 3),
])
def test_grubler_known_mechanisms(topology, expected):
    assert mobility.grubler(topology) == expected


def test_jacobian_full_rank_over_the_box():
    result = mobility.run(HX, InverseSettings(), 2000, np.random.default_rng(3))
    assert result["rank_min"] == 6 and result["rank_full_fraction"] == 1.0
    assert result["smallest_singular_value_min"] > 0.1


# ------------------------------------------------------------------ inverse, decoupling
@pytest.fixture(scope="module")
def inverse_result():
    return inverse_study.run(HX, InverseSettings(random_poses=3000), np.random.default_rng(4))


def test_decoupling_zeros_hold_exactly_at_every_pose(inverse_result):
    everywhere = np.array(inverse_result["zero_at_every_pose"])
    expected = np.zeros((6, 6), dtype=bool)
    expected[V, [X, Y, YAW]] = True  # heights see neither x, y translation nor yaw (mechanism.md)
    expected[H, Z] = True  # arm lengths do not see z
    assert np.array_equal(everywhere, expected)


def test_decoupling_matrix_entries_at_home(inverse_result):
    m = np.array(inverse_result["linear_matrix_at_home"])
    # dv_i/dz = 1; dh_i/dx, dh_i/dy = the arm's direction cosines; dh_i/dyaw = r_b for tangential arms
    assert np.allclose(m[V, Z], 1.0, atol=1e-9)
    assert np.allclose(m[H, X], np.cos(PSI0), atol=1e-9)
    assert np.allclose(m[H, Y], np.sin(PSI0), atol=1e-9)
    assert np.allclose(m[H, YAW], R_B, atol=1e-9)
    # dv_i/droll = p_i.y, dv_i/dpitch = -p_i.x with the platform points of mechanism.md
    p = np.stack([R_B * np.cos(PHI) + L0 * np.cos(PSI0), R_B * np.sin(PHI) + L0 * np.sin(PSI0)], axis=1)
    assert np.allclose(m[V, ROLL], p[:, 1], atol=1e-9)
    assert np.allclose(m[V, PITCH], -p[:, 0], atol=1e-9)
    # the arms' roll/pitch entries vanish at home (second order), but not everywhere
    assert np.all(m[H, ROLL:YAW] == 0.0)
    assert not any(np.array(inverse_result["zero_at_every_pose"])[H, ROLL:YAW].ravel())


def test_z_is_the_mean_of_the_vertical_actuators(inverse_result):
    assert inverse_result["z_minus_mean_v_max_over_box"] < 1e-15
    assert inverse_result["pure_z_scan_moves_only_v_by_dz"] < 1e-15
    assert inverse_result["pure_yaw_scan_v_change_max"] == 0.0


def test_scans_cover_the_paper_ranges(inverse_result):
    r = inverse_result["ranges"]
    assert r["x"] == pytest.approx([-0.020, 0.020]) and r["z"] == pytest.approx([-0.010, 0.011])
    assert r["yaw"] == pytest.approx([math.radians(-2.86), math.radians(2.86)])


def test_inverse_scan_of_x_is_the_arm_geometry():
    values, dq = inverse_study.scans(HX, InverseSettings(samples_per_scan=9))
    x = values[X]
    # a pure x translation moves S_i by (x, 0): h_i = |l0 u_i + (x, 0)|
    expected = np.hypot(L0 * np.cos(PSI0)[None, :] + x[:, None], L0 * np.sin(PSI0)[None, :]) - L0
    assert np.allclose(dq[X][:, H], expected, atol=1e-15)


# ------------------------------------------------------------------ forward
def test_forward_study_exact_solver_and_linear_iteration():
    result = forward_study.run(HX, ForwardSettings(random_poses=2000, max_iterations=12, assembly_mode_poses=10),
                               InverseSettings(), np.random.default_rng(5))
    assert result["exact_ok_fraction"] == 1.0
    assert max(result["exact_max_error"].values()) < 1e-12
    errors = [p["max_translation_error"] for p in result["linear"]]
    assert all(b < a for a, b in zip(errors, errors[1:]))  # the chord iteration contracts
    assert result["iterations_to_1nm"] is not None
    # z is exact after one step: z = mean(v) is linear in q
    assert result["linear"][0]["max_error"]["z"] < 1e-11
    assert result["assembly_true_pose_found_fraction"] == 1.0 and result["assembly_modes_max"] >= 2


# ------------------------------------------------------------------ linearity
def test_endpoint_deviation_of_a_parabola_is_a_quarter():
    s = np.linspace(0.0, 1.0, 201)
    out = np.stack([s**2, 3 * s - 1], axis=1)
    assert linearity.endpoint_deviation(s, out) == pytest.approx([0.25, 0.0], abs=1e-12)


def test_single_actuator_couplings_are_exact():
    result = linearity.run(HX, LinearitySettings(stroke=(0.0, 0.011), samples=23))
    stroke = 0.011
    for name in ("v1", "v2", "v3"):
        pa = result["per_actuator"][name]
        # z = mean(v): one vertical actuator lifts the platform by a third of its stroke, exactly linearly
        assert pa["end_displacement"]["z"] == pytest.approx(stroke / 3, abs=1e-15)
        assert pa["deviation"]["z"] < 1e-15
    for name in ("h1", "h2", "h3"):
        pa = result["per_actuator"][name]
        # the heights are unchanged, so the platform plane is: no z, roll or pitch at all
        for axis in ("z", "roll", "pitch"):
            assert abs(pa["end_displacement"][axis]) < 1e-15 and pa["span"][axis] < 1e-15
    # the paper's ~1e-4 rotation non-linearity and its 1-arcmin Rz order of magnitude
    assert 1e-6 < result["rotation_xy_nonlinearity_vertical_actuators_max"] < 1e-3
    assert 0.1 < result["rz_induced_by_vertical_actuator_arcmin"] < 10


# ------------------------------------------------------------------ workspace
def test_workspace_slices_contain_home_and_respect_strokes():
    result = workspace.run(HX, WorkspaceSettings(grid=41, random_poses=500), InverseSettings(), np.random.default_rng(6))
    assert all(result["paper_ranges_one_at_a_time_within_limits"].values())
    # the x-z slice is the stroke rectangle: |z| <= vertical stroke 25 mm exactly, with x bounded
    # by the horizontal stroke: the reachable set's z extent is the stroke
    grid = workspace.slice_grid(HX, (X, Z), WorkspaceSettings(grid=101))
    z_inside = grid["v"][grid["reachable"].any(axis=0)]
    assert z_inside.max() <= 0.025 + 1e-12 and z_inside.max() > 0.025 - 0.08 / 100
    # at home J splits into (z, roll, pitch) rows (1, sin t_i, -cos t_i) of the vertical actuators
    # (rotations over the platform radius) with J^T J = diag(3, 3/2, 3/2), and (x, y, yaw) rows
    # (cos psi_i, sin psi_i, r_b / rho) with diag(3/2, 3/2, 3 (0.8)^2): cond = sqrt(3 / 1.5)
    assert result["home_conditioning"] == pytest.approx(math.sqrt(2), rel=1e-9)
