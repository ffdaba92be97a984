"""YAML -> typed dataclasses: every mistake is named by file and key."""
from __future__ import annotations

import pytest

from hexapod_ros.config_loading import ConfigError
from hexapod_ros.geometry import HexapodConfig


def write(tmp_path, text):
    path = tmp_path / "hexapod.yaml"
    path.write_text(text)
    return path


def test_packaged_default_is_mechanism_md():
    cfg = HexapodConfig.from_yaml()
    assert cfg.geometry.base_radius == 0.2 and cfg.geometry.home_height == 0.25
    assert cfg.limits.vertical_stroke == 0.025 and cfg.limits.horizontal_stroke == 0.03
    assert cfg.limits.arm_swivel_deg == 15 and cfg.limits.joint_cone_deg == 15 and cfg.step == 2e-6


@pytest.mark.parametrize("text, needle", [
    ("geometry:\n  base_radus: 0.2\n", "geometry: unknown key(s) base_radus"),
    ("geometry:\n  base_radius: fast\n", "geometry.base_radius: expected a number"),
    ("limits:\n  joint_cone_deg: .nan\n", "limits.joint_cone_deg: must be finite"),
    ("step: 0\n", "step must be in"),
    ("limits:\n  vertical_stroke: 0.3\n", "vertical_stroke must be smaller than home_height"),
    ("- 1\n- 2\n", "top level must be a mapping"),
    ("geometry: [1, 2\n", "not valid YAML"),
])
def test_errors_name_the_file_and_key(tmp_path, text, needle):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        HexapodConfig.from_yaml(path)
    assert needle in str(err.value) and str(path) in str(err.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        HexapodConfig.from_yaml(tmp_path / "nope.yaml")
