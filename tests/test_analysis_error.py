"""Section 5: Monte Carlo sigma against first-order propagation, and both against closed forms.

At home the decoupling makes every sigma analytic (mechanism.md geometry, uniform errors of
half-width a, variance s^2 = a^2 / 3 per actuator):
  z = mean(v)                          -> sigma_z = s / sqrt(3) = a / 3
  yaw = mean(dh) / r_b (tangential arms) -> sigma_yaw = a / (3 r_b)
  x, y = (2/3) sum cos/sin(psi_i) dh_i -> sigma_x = sigma_y = sqrt(2/3) s = a sqrt(2) / 3
  roll, pitch = (2 / 3 rho^2) sum p_i dv_i -> sigma = sqrt(2/3) s / rho = a sqrt(2) / (3 rho)
with rho = |p_i| = sqrt(r_b^2 + l0^2) the platform radius. Step quantisation replaces a^2/3 by
step^2/12. The Monte Carlo must agree within a few standard errors (statistical tolerance).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from hexapod_ros.analysis import error_analysis
from hexapod_ros.analysis.common import POSE_AXES
from hexapod_ros.analysis.settings import ErrorSettings, InverseSettings
from hexapod_ros.kinematics import Hexapod

HX = Hexapod()
R_B, L0 = 0.200, 0.150
RHO = math.hypot(R_B, L0)
A = 5e-6
STEP = 2e-6


def analytic_sigma(actuator_sigma: float) -> dict[str, float]:
    s = actuator_sigma
    return {"x": math.sqrt(2 / 3) * s, "y": math.sqrt(2 / 3) * s, "z": s / math.sqrt(3),
            "roll": math.sqrt(2 / 3) * s / RHO, "pitch": math.sqrt(2 / 3) * s / RHO, "yaw": s / (math.sqrt(3) * R_B)}


@pytest.fixture(scope="module")
def result():
    settings = ErrorSettings(samples=100000, actuator_error=A, quantisation_samples=40000, spot_points=100)
    return error_analysis.run(HX, settings, InverseSettings(), np.random.default_rng(11))


def test_first_order_sigma_at_home_is_analytic(result):
    expected = analytic_sigma(A / math.sqrt(3))
    got = result["actuator_error"]["sigma_first_order"]
    for axis in POSE_AXES:
        assert got[axis] == pytest.approx(expected[axis], rel=1e-9), axis
    assert got["z"] == pytest.approx(A / 3, rel=1e-12)


def test_monte_carlo_sigma_matches_first_order_within_statistics(result):
    study = result["actuator_error"]
    assert study["samples"] == 100000 and study["solved_fraction"] == 1.0
    expected = analytic_sigma(A / math.sqrt(3))
    for axis in POSE_AXES:
        se = study["sigma_standard_error"][axis]
        # relative standard error of a sigma from 1e5 samples is about 0.2 %
        assert 0 < se < 0.005 * expected[axis]
        assert abs(study["sigma_monte_carlo"][axis] - expected[axis]) < 5 * se, axis


def test_monte_carlo_errors_are_centred_and_bounded(result):
    study = result["actuator_error"]
    for axis in POSE_AXES:
        sigma = study["sigma_monte_carlo"][axis]
        assert abs(study["mean"][axis]) < 5 * sigma / math.sqrt(study["samples"]) + 1e-3 * sigma
        # no sample can exceed the first-order worst case by more than second-order terms
        assert study["peak"][axis] <= study["worst_case_first_order"][axis] * (1 + 1e-3)
    # z's worst case: every vertical actuator at +a moves the platform up by a
    assert study["worst_case_first_order"]["z"] == pytest.approx(A, rel=1e-9)


def test_quantisation_sigma_matches_step_over_sqrt12(result):
    study = result["quantisation"]
    assert study["step_m"] == STEP and study["solved_fraction"] == 1.0
    # z = mean(v) at every pose: sigma_z = (step / sqrt 12) / sqrt 3 = step / 6 exactly
    assert study["sigma_first_order"]["z"] == pytest.approx(STEP / 6, rel=1e-9)
    for axis in POSE_AXES:
        se = study["sigma_standard_error"][axis]
        assert abs(study["sigma_monte_carlo"][axis] - study["sigma_first_order"][axis]) < 5 * se, axis
    assert abs(study["sigma_monte_carlo"]["z"] - STEP / 6) < 5 * study["sigma_standard_error"]["z"]


def test_sample_statistics_standard_error_formula():
    rng = np.random.default_rng(2)
    draws = rng.uniform(-1, 1, size=(40, 20000, 1))
    sigmas = np.array([error_analysis.sample_statistics(np.repeat(d, 6, axis=1))["sigma"][0] for d in draws])
    se = error_analysis.sample_statistics(np.repeat(draws[0], 6, axis=1))["sigma_standard_error"][0]
    # uniform: kurtosis 9/5, so SE = sigma sqrt(0.8 / 4N); the spread of 40 repeats agrees within 40 %
    assert se == pytest.approx(math.sqrt(1 / 3) * math.sqrt(0.8 / (4 * 20000)), rel=0.05)
    assert np.std(sigmas, ddof=1) == pytest.approx(se, rel=0.4)
