"""Section 8: actuator counts and Ruze sensitivity against hand arithmetic and the formula."""
from __future__ import annotations

import math

import pytest

from hexapod_ros.analysis import ruze, surface_study
from hexapod_ros.analysis.settings import SurfaceSettings


def test_paper_counts_from_panels_and_masters():
    c = surface_study.actuator_counts(438, 162)
    assert (c["classic_actuators"], c["msc_actuators"], c["msc_precision_actuators"], c["slaves"]) == (1314, 972, 486, 276)
    assert round(c["precision_ratio"] * 100) == 37


def test_ruze_efficiency_formula():
    lam = 0.003
    assert ruze.efficiency(0.0, lam) == 1.0
    # sigma = lambda / (4 pi) gives exp(-1)
    assert ruze.efficiency(lam / (4 * math.pi), lam) == pytest.approx(math.exp(-1), rel=1e-12)
    assert ruze.efficiency(lam / 20, lam) == pytest.approx(math.exp(-(math.pi / 5) ** 2), rel=1e-12)


def test_tolerance_inverts_efficiency():
    for c in ruze.RUZE_COEFFICIENTS.values():
        tol = ruze.tolerance_for_efficiency(0.99, 0.003, c)
        assert ruze.efficiency(ruze.surface_rms(tol, c), 0.003) == pytest.approx(0.99, rel=1e-12)
    with pytest.raises(ValueError):
        ruze.tolerance_for_efficiency(1.0, 0.003, 1.0)


def test_table1_coefficients_and_combination():
    assert ruze.RUZE_COEFFICIENTS == {"piston": 0.9890, "tilt/tip": 0.4894, "radial": 0.0156,
                                      "azimuth": 0.0143, "twist": 0.0007}
    e = 1e-4
    expected = e * math.sqrt(0.9890**2 + 2 * 0.4894**2)
    assert ruze.combined_surface_rms({"piston": e, "tilt/tip": e}) == pytest.approx(expected, rel=1e-12)


def test_sensitivity_table_values():
    result = surface_study.run(SurfaceSettings(wavelength=0.003, panel_errors=(1e-4,)))
    piston = result["sensitivity"]["piston"]
    assert piston["surface_rms"][0] == pytest.approx(0.989e-4)
    assert piston["efficiency"][0] == pytest.approx(math.exp(-(4 * math.pi * 0.989e-4 / 0.003) ** 2), rel=1e-12)


def test_counts_come_from_the_layout_when_it_exists():
    result = surface_study.run(SurfaceSettings())
    from hexapod_ros.surface.layout import default_layout

    layout = default_layout()
    assert result["count_source"] == "hexapod_ros.surface.layout"
    assert result["counts"]["panels"] == len(layout.panels) and result["counts"]["masters"] == len(layout.masters)
    assert result["counts"]["msc_actuators"] == 6 * len(layout.masters)
