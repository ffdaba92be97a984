"""Kinematics of the 3-CPS/RPPS hexapod against mechanism.md, written independently here."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from hexapod_ros.errors import ForwardKinematicsError, InputError
from hexapod_ros.kinematics import Hexapod

HX = Hexapod()  # the defaults of mechanism.md
R_B, PHI1, DELTA, H0, L0 = 0.200, math.radians(90), math.radians(90), 0.250, 0.150

# mechanism.md's derived geometry, computed here from its formulas, not from the package
PHI = PHI1 + np.arange(3) * 2 * math.pi / 3
B = np.stack([R_B * np.cos(PHI), R_B * np.sin(PHI), np.zeros(3)], axis=1)
PSI0 = PHI + DELTA
P = B + L0 * np.stack([np.cos(PSI0), np.sin(PSI0), np.zeros(3)], axis=1)
HOME = np.array([0, 0, H0, 0, 0, 0.0])
Q0 = np.array([H0, H0, H0, L0, L0, L0])


def reference_inverse(pose: np.ndarray) -> np.ndarray:
    """mechanism.md eq.: S_i = t + R p_i with R = Rz(yaw) Ry(pitch) Rx(roll), via scipy."""
    rot = Rotation.from_euler("xyz", pose[3:]).as_matrix()  # extrinsic x, y, z = Rz Ry Rx
    s = pose[:3] + P @ rot.T
    return np.concatenate([s[:, 2], np.hypot(s[:, 0] - B[:, 0], s[:, 1] - B[:, 1])])


# the paper's ranges (section 3.4.1), combined: x, y +-20 mm, z -10..+11 mm, rotations +-2.86 deg
DEG = math.radians(2.86)
workspace_pose = st.tuples(
    st.floats(-0.020, 0.020), st.floats(-0.020, 0.020), st.floats(-0.010, 0.011),
    st.floats(-DEG, DEG), st.floats(-DEG, DEG), st.floats(-DEG, DEG),
).map(lambda d: HOME + np.array(d))


def test_geometry_matches_mechanism_md():
    np.testing.assert_allclose(HX.geometry.base_points, B, atol=1e-15)
    np.testing.assert_allclose(HX.geometry.platform_points, P - P.mean(axis=0), atol=1e-15)
    np.testing.assert_allclose(P.mean(axis=0), 0, atol=1e-15)  # the symmetry mechanism.md relies on
    np.testing.assert_array_equal(HX.home_lengths, Q0)
    np.testing.assert_array_equal(HX.home_pose, HOME)


def test_home_pose_gives_home_lengths():
    np.testing.assert_allclose(HX.inverse(HOME), Q0, atol=1e-15)


@given(workspace_pose)
def test_inverse_matches_independent_formula(pose):
    np.testing.assert_allclose(HX.inverse(pose), reference_inverse(pose), atol=1e-14)


def test_inverse_batch_equals_rowwise():
    rng = np.random.default_rng(1)
    poses = HOME + rng.uniform(-1, 1, (50, 6)) * [0.02, 0.02, 0.01, 0.05, 0.05, 0.05]
    batch = HX.inverse(poses)
    assert batch.shape == (50, 6)
    for pose, q in zip(poses, batch):
        np.testing.assert_allclose(q, reference_inverse(pose), atol=1e-14)



def test_margins_and_lengths_are_limit_margins_and_inverse_in_one_pass():
    rng = np.random.default_rng(2)
    poses = HOME + rng.uniform(-1, 1, (40, 6)) * [0.02, 0.02, 0.02, 0.1, 0.1, 0.1]  # some outside the limits
    margins, lengths = HX.margins_and_lengths(poses)
    np.testing.assert_array_equal(margins, HX.limit_margins(poses))
    np.testing.assert_array_equal(lengths, HX.inverse(poses))
    assert (margins < 0).any() and (margins >= 0).all(axis=1).any()

# ------------------------------------------------------------------ decoupling identities
@given(st.floats(-0.01, 0.011))
def test_pure_z_changes_only_vertical_actuators_by_exactly_dz(dz):
    q = HX.inverse(HOME + [0, 0, dz, 0, 0, 0])
    np.testing.assert_allclose(q[:3], H0 + dz, rtol=0, atol=1e-15)
    np.testing.assert_allclose(q[3:], L0, rtol=0, atol=1e-15)


@given(st.floats(-DEG, DEG))
def test_pure_yaw_leaves_vertical_actuators_unchanged(yaw):
    q = HX.inverse(HOME + [0, 0, 0, 0, 0, yaw])
    np.testing.assert_array_equal(q[:3], [H0, H0, H0])
    if abs(yaw) > 1e-6:
        assert np.abs(q[3:] - L0).min() > 0  # yaw is served by the arms


@given(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02), workspace_pose)
def test_xy_translation_changes_no_vertical_actuator(dx, dy, pose):
    q = HX.inverse(pose)
    q_shifted = HX.inverse(pose + [dx, dy, 0, 0, 0, 0])
    np.testing.assert_allclose(q_shifted[:3], q[:3], rtol=0, atol=1e-15)


@given(workspace_pose)
def test_platform_z_is_mean_of_vertical_actuators(pose):
    q = HX.inverse(pose)
    assert q[:3].mean() == pytest.approx(pose[2], abs=1e-15)


# ------------------------------------------------------------------ forward
@settings(max_examples=200, deadline=None)
@given(workspace_pose)
def test_forward_inverts_inverse(pose):
    x = HX.forward(HX.inverse(pose))
    np.testing.assert_allclose(x[:3], pose[:3], atol=1e-12)
    np.testing.assert_allclose(x[3:], pose[3:], atol=1e-12)


def test_forward_batch_round_trip_over_full_strokes():
    rng = np.random.default_rng(2)
    poses = HOME + rng.uniform(-1, 1, (20000, 6)) * [0.03, 0.03, 0.02, 0.08, 0.08, 0.1]
    poses = poses[HX.within_limits(poses)]
    assert poses.shape[0] > 1000
    back = HX.forward(HX.inverse(poses))
    assert np.abs(back - poses).max() < 1e-12


def test_forward_uses_the_guess_to_pick_the_assembly_mode():
    q = HX.inverse(HOME + [0.004, -0.003, 0.002, 0.01, 0.0, 0.02])
    modes = HX.assembly_modes(q)
    assert modes.shape[0] >= 2
    for mode in modes:
        picked = HX.forward(q, guess=mode + 1e-4)
        np.testing.assert_allclose(picked, mode, atol=1e-10)


def test_forward_reports_unreachable_lengths():
    unreachable = Q0 + [0, 0, 0, -0.14, -0.14, 0]  # two arms nearly folded: the triangle cannot close
    assert HX.assembly_modes(unreachable).shape[0] == 0
    with pytest.raises(ForwardKinematicsError, match="unreachable") as err:
        HX.forward(np.stack([Q0, unreachable]))
    assert err.value.indices == [1]
    sol = HX.forward_solve(np.stack([Q0, unreachable]))
    assert sol.ok.tolist() == [True, False]
    assert np.isnan(sol.poses[1]).all() and np.isfinite(sol.poses[0]).all()


def _boundary_lengths() -> np.ndarray:
    """Lengths on the edge of reachability (bisection on a longer h1), where two modes merge."""
    lo, hi = L0, 3 * L0  # h1 = lo reachable, h1 = hi unreachable
    assert HX.assembly_modes(Q0 + [0, 0, 0, hi - L0, 0, 0]).shape[0] == 0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if HX.assembly_modes(Q0 + [0, 0, 0, mid - L0, 0, 0]).shape[0]:
            lo = mid
        else:
            hi = mid
    return Q0 + [0, 0, 0, lo - L0, 0, 0]


def test_forward_flags_the_singular_edge_of_the_workspace():
    q = _boundary_lengths()
    sol = HX.forward_solve(q, guess=HOME)
    assert not sol.ok[0]
    assert "singular" in sol.reasons[0]
    with pytest.raises(ForwardKinematicsError, match="singular"):
        HX.forward(q)
    # and the pose there really is ill-conditioned, by the independent SVD measure
    mode = HX.assembly_modes(q)[0]
    assert HX.conditioning(mode) > 1e6


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(st.lists(st.floats(-0.03, 0.03), min_size=6, max_size=6))
def test_forward_never_returns_a_wrong_pose(deltas):
    """Over arbitrary length vectors (reachable or not), an ok answer is an exact solution."""
    q = Q0 + np.array(deltas)
    sol = HX.forward_solve(q)
    if sol.ok[0]:
        np.testing.assert_allclose(reference_inverse(sol.poses[0]), q, atol=1e-11)
    else:
        assert sol.reasons[0] and np.isnan(sol.poses[0]).all()


# ------------------------------------------------------------------ assembly modes
@settings(max_examples=120, deadline=None)
@given(workspace_pose)
def test_every_assembly_mode_solves_ik_and_the_true_pose_is_among_them(pose):
    q = HX.inverse(pose)
    modes = HX.assembly_modes(q)
    assert modes.shape[0] >= 1
    for mode in modes:
        np.testing.assert_allclose(reference_inverse(mode), q, atol=1e-11)
    assert np.abs(modes - pose).max(axis=1).min() < 1e-10


def test_assembly_modes_are_distinct_and_bounded_by_sixteen():
    rng = np.random.default_rng(3)
    counts = []
    for _ in range(60):
        q = Q0 + rng.uniform(-1, 1, 6) * [0.02, 0.02, 0.02, 0.03, 0.03, 0.03]
        modes = HX.assembly_modes(q)
        counts.append(modes.shape[0])
        for i in range(len(modes)):
            for j in range(i):
                assert np.abs(modes[i] - modes[j]).max() > 1e-8
    assert max(counts) <= 16 and max(counts) >= 2


def test_assembly_modes_do_not_miss_a_mode_near_tangency():
    """Close to the merge of two modes (the case a 1-D sweep misses), both are still found."""
    q = _boundary_lengths() - [0, 0, 0, 1e-9, 0, 0]
    modes = HX.assembly_modes(q)
    assert modes.shape[0] >= 2
    pair = np.sort(np.abs(modes[:, None, :] - modes[None, :, :]).max(axis=2) + np.eye(len(modes)), axis=None)[0]
    assert pair < 1e-3  # two of them are nearly merged: exactly the case a sweep steps over
    for mode in modes:
        np.testing.assert_allclose(reference_inverse(mode), q, atol=1e-11)


# ------------------------------------------------------------------ linear approximation
def test_linear_matrix_is_the_ik_response_to_unit_pose_steps():
    m = HX.linear_matrix
    d = 1e-7
    for k in range(6):
        step = np.zeros(6)
        step[k] = d
        np.testing.assert_allclose(m[:, k], (reference_inverse(HOME + step) - Q0) / d, atol=1e-5)
    # decoupling seen in M: z only through v, yaw only through h
    np.testing.assert_allclose(m[3:, 2], 0, atol=1e-9)
    np.testing.assert_allclose(m[:3, 5], 0, atol=1e-9)


def test_linear_approximation_error_grows_with_distance_and_iteration_removes_it():
    direction = np.array([1.0, -0.6, 0.4, 0.3, -0.2, 0.5])
    direction /= np.abs(direction).max()
    errors = []
    for scale in (0.001, 0.004, 0.016):
        pose = HOME + scale * direction
        q = HX.inverse(pose)
        errors.append(np.abs(HX.forward_linear(q) - pose).max())
        iterated = HX.forward_linear(q, iterations=30)
        assert np.abs(iterated - pose).max() < 1e-12
    # second-order error: 4x the distance gives about 16x the error
    assert 8 < errors[1] / errors[0] < 32 and 8 < errors[2] / errors[1] < 32


# ------------------------------------------------------------------ Jacobian, limits, steps
@given(workspace_pose)
def test_jacobian_matches_central_differences(pose):
    d = 1e-6
    numeric = np.stack([(reference_inverse(pose + d * e) - reference_inverse(pose - d * e)) / (2 * d)
                        for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(HX.jacobian(pose), numeric, atol=1e-8)


def test_conditioning_is_the_condition_number_of_the_scaled_jacobian():
    pose = HOME + [0.01, -0.004, 0.003, 0.02, 0.01, -0.03]
    d = 1e-6
    numeric = np.stack([(reference_inverse(pose + d * e) - reference_inverse(pose - d * e)) / (2 * d)
                        for e in np.eye(6)], axis=1)
    radius = np.linalg.norm(P[0])  # rotation columns in metres of platform-edge motion
    numeric[:, 3:] /= radius
    assert HX.conditioning(pose) == pytest.approx(np.linalg.cond(numeric), rel=1e-6)
    assert 1 <= HX.conditioning(HOME) < 100


def test_check_names_each_violated_limit_and_its_excess():
    assert HX.check(HOME) == []
    violations = HX.check(HOME + [0, 0, 0.030, 0, 0, 0])  # 5 mm beyond the +-25 mm vertical stroke
    assert [(v.item, v.limit) for v in violations] == [(n, "vertical_stroke") for n in ("v1", "v2", "v3")]
    for v in violations:
        assert v.excess == pytest.approx(0.005, abs=1e-12)
        assert "v" in v.describe() and "mm" in v.describe()
    tilt = HX.check(HOME + [0, 0, 0, math.radians(16), 0, 0])  # beyond the 15 deg joint cone
    assert ("spherical joints", "joint_cone") in [(v.item, v.limit) for v in tilt]
    cone = [v for v in tilt if v.limit == "joint_cone"][0]
    assert cone.excess == pytest.approx(math.radians(1), abs=1e-9)


def test_arm_swivel_limit():
    # a yaw swings every arm; the swivel angle is measured about each arm's home direction
    pose = HOME + [0, 0, 0, 0, 0, math.radians(40)]
    items = {(v.item, v.limit) for v in HX.check(pose)}
    assert {("arm1", "arm_swivel"), ("arm2", "arm_swivel"), ("arm3", "arm_swivel")} <= items


def test_steps_are_absolute_from_home_nearest_and_drift_free():
    step = 2e-6
    q = Q0 + np.array([3.1e-6, -2.9e-6, 0.9e-6, -1.1e-6, 1e-3, -0.0123457])
    expected = np.array([round(v / step) for v in (q - Q0)])
    np.testing.assert_array_equal(HX.to_steps(q), expected)
    assert HX.to_steps(q).dtype == np.int64
    # a million tiny moves: the counter follows the absolute length, not a sum of increments
    path = Q0[0] + np.cumsum(np.full(1_000_000, 1.3e-7))
    n = HX.to_steps(np.column_stack([path] + [np.full_like(path, v) for v in Q0[1:]]))[:, 0]
    assert n[-1] == round((path[-1] - Q0[0]) / step)
    counts = np.array([[5, -7, 0, 123456, -1, 2]])
    np.testing.assert_array_equal(HX.to_steps(HX.from_steps(counts)), counts)
    np.testing.assert_allclose(HX.from_steps(counts[0]), Q0 + counts[0] * step, atol=1e-15)


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("bad, message", [
    ([0, 0, 0.25, 0, 0, float("nan")], "non-finite"),
    ([0, 0, float("inf"), 0, 0, 0], "non-finite"),
    ([0, 0, 0.25], "shape"),
    ([[0, 0, 0.25, 0, 0, 0, 0]], "shape"),
    ("pose", "not numeric"),
])
def test_inverse_rejects_bad_poses_with_a_clear_message(bad, message):
    with pytest.raises(InputError, match=message):
        HX.inverse(bad)


@pytest.mark.parametrize("fn", ["forward", "forward_linear", "assembly_modes", "to_steps"])
def test_length_functions_reject_nan(fn):
    with pytest.raises(InputError, match="non-finite"):
        getattr(HX, fn)(Q0 + [0, 0, 0, 0, float("nan"), 0])


def test_forward_rejects_non_positive_arm_lengths():
    with pytest.raises(InputError, match="arm lengths"):
        HX.forward(Q0 * [1, 1, 1, 1, -1, 1])


def test_from_steps_rejects_fractional_counters():
    with pytest.raises(InputError, match="integers"):
        HX.from_steps([0.5, 0, 0, 0, 0, 0])


def test_the_candidate_filter_drops_no_assembly_mode(monkeypatch):
    """The pre-Newton filter of back-substituted candidates (a speed-up) finds exactly the modes
    that polishing every candidate finds, over wide random lengths (up to four modes)."""
    import hexapod_ros.kinematics.assembly_modes as modes_module

    rng = np.random.default_rng(11)
    configs = [Q0 + rng.uniform(-1, 1, 6) * [0.03, 0.03, 0.03, 0.06, 0.06, 0.06] for _ in range(120)]
    filtered = [HX.assembly_modes(q) for q in configs]
    monkeypatch.setattr(modes_module, "CANDIDATE_TOLERANCE", np.inf)
    unfiltered = [HX.assembly_modes(q) for q in configs]
    assert max(len(m) for m in unfiltered) >= 4
    for a, b in zip(filtered, unfiltered):
        assert len(a) == len(b)
        for mode in b:
            assert np.abs(a - mode).max(axis=1).min() < 1e-10
