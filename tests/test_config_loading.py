"""YAML -> typed dataclasses: every mistake is named by file and key."""
from __future__ import annotations

from dataclasses import dataclass, field

import pytest
from helpers import REPO_ROOT

from hexapod_ros.config_loading import ConfigError, load_section
from hexapod_ros.kinematics.geometry import HexapodConfig


def write(tmp_path, text, name="hexapod.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def refusal(load, path) -> str:
    """The ConfigError's text of `load(path)`, which must refuse the file."""
    with pytest.raises(ConfigError) as err:
        load(path)
    return str(err.value)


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
    error = refusal(HexapodConfig.from_yaml, path)
    assert needle in error and str(path) in error


@pytest.mark.parametrize("text, needle", [
    ("manager:\n  rejoin_period: 2.0\n", "rejoin_period must be >= 0 s and below manager.status_timeout"),
    ("manager:\n  rejoin_perod: 0.5\n", "manager: unknown key(s) rejoin_perod"),
])
def test_surface_manager_settings_are_checked(tmp_path, text, needle):
    from hexapod_ros.surface.config import SurfaceConfig
    path = write(tmp_path, text, "surface.yaml")
    error = refusal(SurfaceConfig.from_yaml, path)
    assert needle in error and str(path) in error
    assert SurfaceConfig.from_yaml().manager.rejoin_period == 1.0  # the packaged file's


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        HexapodConfig.from_yaml(tmp_path / "nope.yaml")


@dataclass(frozen=True)
class Inner:
    name: str = "a"


@dataclass(frozen=True)
class Outer:
    span: tuple[float, int] = (0.0, 0)
    many: tuple[float, ...] = ()
    inner: Inner = field(default_factory=Inner)


def test_fixed_length_tuples_and_nested_sections_convert_by_position():
    out = load_section(Outer, {"span": [0.5, 3], "many": [1, 2.5], "inner": {"name": "b"}})
    assert out.span == (0.5, 3) and isinstance(out.span[1], int)
    assert out.many == (1.0, 2.5) and out.inner.name == "b"
    with pytest.raises(ConfigError, match=r"span\[1\]: expected an integer"):
        load_section(Outer, {"span": [0.5, 2.5]})
    with pytest.raises(ConfigError, match="span: expected 2 values, got 3"):
        load_section(Outer, {"span": [1, 2, 3]})


# A misspelled section, or a file of the wrong kind, must never fall back to the defaults
# (axis signs, offsets and speed limits on real hardware).
@pytest.mark.parametrize("text, needle", [
    ("drivers:\n  speed_limit: fast\n", "unknown top-level section(s) drivers"),
    ("driver:\n  speed_limit: 0.01\nextra: 1\n", "unknown top-level section(s) extra"),
    ("# nothing\n", "section 'driver' missing"),
])
def test_driver_config_refuses_a_misspelled_or_missing_section(tmp_path, text, needle):
    from hexapod_ros.driver.config import DriverConfig

    path = write(tmp_path, text, "driver.yaml")
    error = refusal(DriverConfig.from_yaml, path)
    assert needle in error and str(path) in error


def test_a_hexapod_yaml_given_as_driver_or_recorder_config_is_refused(tmp_path):
    from hexapod_ros.bag.recorder_config import load_recorder_config
    from hexapod_ros.driver.config import DriverConfig

    hexapod_yaml = REPO_ROOT / "config" / "hexapod.yaml"
    with pytest.raises(ConfigError, match="unknown top-level section.*geometry"):
        DriverConfig.from_yaml(hexapod_yaml)
    with pytest.raises(ConfigError, match="unknown top-level section.*geometry"):
        load_recorder_config(hexapod_yaml)
    misspelled = tmp_path / "recorder.yaml"
    misspelled.write_text("recordr:\n  root: x\n")
    with pytest.raises(ConfigError, match="recordr"):
        load_recorder_config(misspelled)
