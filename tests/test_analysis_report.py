"""`hexapod-ros analyze` end to end on a reduced configuration: the nine sections, the files, the
paper's numbers beside the project's, reproducibility from the seed, and configuration errors."""
from __future__ import annotations

import dataclasses
import json

import pytest
import yaml

from hexapod_ros.analysis import report
from hexapod_ros.analysis.settings import AnalysisSettings
from hexapod_ros.cli.main import main
from hexapod_ros.config_loading import ConfigError, default_config_path

SECTION_KEYS = ["mobility", "inverse", "forward", "linearity", "error", "workspace", "modal", "surface", "cable_mesh"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def reduced_yaml(tmp_path, **changes) -> str:
    data = yaml.safe_load(default_config_path("analysis.yaml").read_text())
    data["inverse"]["random_poses"] = 200
    data["forward"].update(random_poses=500, assembly_mode_poses=5, assembly_mode_stroke_samples=5)
    data["error"].update(samples=5000, quantisation_samples=2000, spot_points=500)
    data["workspace"].update(grid=31, random_poses=500)
    data["cable_mesh"]["trials"] = 5
    for key, value in changes.items():
        data[key] = value
    path = tmp_path / "analysis.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def reduced_settings(tmp_path) -> AnalysisSettings:
    return AnalysisSettings.from_yaml(reduced_yaml(tmp_path))


def test_default_configuration_meets_the_issue():
    s = AnalysisSettings.from_yaml()
    assert s.error.samples >= 100000 and s.error.actuator_error == 5e-6
    assert s.inverse.translation_xy == (-0.020, 0.020) and s.inverse.translation_z == (-0.010, 0.011)
    assert s.inverse.rotation_deg == (-2.86, 2.86) and s.linearity.stroke == (0.0, 0.011)
    assert s.cable_mesh.rings == 3 and s.cable_mesh.side_length == 0.3


def test_cli_writes_report_with_nine_sections(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["analyze", "--config", reduced_yaml(tmp_path), "--out", str(out)]) == 0
    doc = json.loads((out / "analysis.json").read_text())
    assert list(doc["sections"]) == SECTION_KEYS
    sec = doc["sections"]
    assert sec["mobility"]["numbers"]["grubler"]["3-CPS/RPPS hexapod (paper section 2)"]["mobility"] == 6
    assert (sec["cable_mesh"]["numbers"]["panels"], sec["cable_mesh"]["numbers"]["nodes"]) == (54, 37)
    assert sec["surface"]["numbers"]["counts"]["classic_actuators"] == 1314
    assert sec["modal"]["numbers"]["paper_first_frequency_hz"] == 30.8
    # every section puts a paper value beside the project's
    assert all(s["comparisons"] and all(c["paper"] and c["project"] for c in s["comparisons"]) for s in sec.values())
    html = (out / "index.html").read_text()
    for needle in ("30.8 Hz", "1314", "54 / 37", "F = 6", "~2.5 %"):
        assert needle in html
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) >= 10
    for png in pngs:
        assert png.read_bytes()[:8] == PNG_SIGNATURE and f"src='{png.name}'" in html
    timing = json.loads((out / "timing.json").read_text())
    assert set(timing["compute_seconds"]) == set(SECTION_KEYS)
    assert "first eigenfrequency" in capsys.readouterr().out


def test_numbers_are_reproducible_from_the_seed(tmp_path):
    settings = reduced_settings(tmp_path)
    first = report.numbers_document(report.compute(settings))
    second = report.numbers_document(report.compute(settings))
    assert first == second
    other = report.numbers_document(report.compute(dataclasses.replace(settings, seed=settings.seed + 1)))
    mc = lambda d: d["sections"]["error"]["numbers"]["actuator_error"]["sigma_monte_carlo"]  # noqa: E731
    assert mc(other) != mc(first)


def test_one_study_sample_count_does_not_change_another_studys_draws(tmp_path):
    settings = reduced_settings(tmp_path)
    more_forward = dataclasses.replace(settings, forward=dataclasses.replace(settings.forward, random_poses=700))
    a = report.numbers_document(report.compute(settings))["sections"]["error"]
    b = report.numbers_document(report.compute(more_forward))["sections"]["error"]
    assert a == b


def test_json_has_no_private_arrays_and_only_finite_numbers(tmp_path):
    doc = report.numbers_document(report.compute(reduced_settings(tmp_path)))
    text = json.dumps(doc, allow_nan=False)  # raises on NaN or infinity
    assert '"_' not in text


def test_unknown_key_is_a_config_error(tmp_path):
    path = reduced_yaml(tmp_path, modal={"modez": 4})
    with pytest.raises(ConfigError, match="modal: unknown key"):
        AnalysisSettings.from_yaml(path)


def test_cli_reports_config_errors(tmp_path, capsys):
    path = reduced_yaml(tmp_path, modal={"vertical_actuator": {"material": "unobtainium", "outer_diameter": 0.03}})
    assert main(["analyze", "--config", path, "--out", str(tmp_path / "x")]) == 2
    assert "unobtainium" in capsys.readouterr().err


def test_hexapod_config_reaches_every_study(tmp_path):
    # arms at 60 deg from the radial direction: dh_i/dyaw at home = r_b sin(60 deg) (u_i . (z x B_i))
    text = default_config_path("hexapod.yaml").read_text().replace("arm_angle_deg: 90.0", "arm_angle_deg: 60.0")
    hexapod_yaml = tmp_path / "hexapod60.yaml"
    hexapod_yaml.write_text(text)
    settings = dataclasses.replace(reduced_settings(tmp_path), hexapod_config=str(hexapod_yaml))
    doc = report.numbers_document(report.compute(settings))
    m = doc["sections"]["inverse"]["numbers"]["linear_matrix_at_home"]
    assert [row[5] for row in m[3:]] == pytest.approx([0.2 * 3**0.5 / 2] * 3, rel=1e-9)
    assert doc["hexapod"]["geometry"]["arm_angle_deg"] == 60.0
