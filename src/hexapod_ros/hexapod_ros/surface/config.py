"""Typed configuration of the active surface (`config/surface.yaml`), loaded once at the edge."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hexapod_ros.config_loading import ConfigError, default_config_path, load_section, read_yaml, require
from hexapod_ros.surface.layout import LayoutConfig


@dataclass(frozen=True)
class RuzeConfig:
    """The paper's best-fitted Ruze coefficients (Table 1, dimensionless) and the wavelength
    [m] of the efficiency. Rotations count as the displacement they cause at the panel's
    equal-area radius, so every coefficient multiplies metres."""

    piston: float = 0.9890
    tip_tilt: float = 0.4894
    radial: float = 0.0156
    azimuth: float = 0.0143
    twist: float = 0.0007
    wavelength: float = 0.003

    def validate(self) -> None:
        for name in ("piston", "tip_tilt", "radial", "azimuth", "twist"):
            require(getattr(self, name) >= 0, f"ruze.{name} must be >= 0")
        require(self.wavelength > 0, "ruze.wavelength must be > 0 m")


@dataclass(frozen=True)
class ModelConfig:
    """Fit and node-model settings.

    node_normal_weight: how much stiffer a connection node is along the panel normal than in its
      plane (the swaying arm releases the in-plane over-constraint): >> 1.
    regularisation: relative Tikhonov term on the corrections, only for numerical safety.
    limit_iterations: re-fits after clamping masters that exceed their hexapod's limits.
    gravity_table: YAML of the gravity deformation against elevation ('' for none), relative to
      the configuration file's directory.
    zernike_radius: normalisation radius of the Zernike modes [m]; 0 means D/2.
    """

    node_normal_weight: float = 1.0e4
    regularisation: float = 1.0e-9
    limit_iterations: int = 4
    gravity_table: str = "surface_gravity_synthetic.yaml"
    zernike_radius: float = 0.0

    def validate(self) -> None:
        require(self.node_normal_weight >= 1, "model.node_normal_weight must be >= 1")
        require(0 <= self.regularisation < 1, "model.regularisation must be in [0, 1)")
        require(self.limit_iterations >= 0, "model.limit_iterations must be >= 0")
        require(self.zernike_radius >= 0, "model.zernike_radius must be >= 0 m")


@dataclass(frozen=True)
class ManagerConfig:
    """Surface-manager node settings (SI).

    position_tolerance [m] and angle_tolerance [rad]: a master whose reported pose is this close
    to its command has reached it. status_timeout [s]: a master that sent neither pose nor status
    for this long is lost (a sector refreshes both every 0.5 s at rest, nodes/sector.py, so 1.5 s
    spans three refreshes and a lost host is flagged within 2 s). publish_period [s]: surface
    state and /diagnostics cadence (a change of the lost set is published at once).
    resend_period [s]: a command neither reached nor reported as the master's target after this
    long is sent again (a lost sample, a subscriber not yet matched). rejoin_period [s]: masters
    coming back (or heard for the first time) join the surface together, once none has come
    back for this long (a cut host's masters return over one 0.5 s refresh; see
    surface/manager.py, RejoinGroup).
    frame_id: frame of every pose_cmd (the hexapod's base frame; poses are absolute in it).
    """

    position_tolerance: float = 5.0e-6
    angle_tolerance: float = 2.0e-5
    status_timeout: float = 1.5
    publish_period: float = 0.5
    frame_id: str = "hexapod_base"
    refit_on_fault: bool = True
    resend_period: float = 1.0
    rejoin_period: float = 1.0

    def validate(self) -> None:
        require(self.position_tolerance > 0 and self.angle_tolerance > 0, "manager tolerances must be > 0")
        require(self.status_timeout > 0 and self.publish_period > 0, "manager periods must be > 0 s")
        require(bool(self.frame_id), "manager.frame_id must not be empty")
        require(self.resend_period > 0, "manager.resend_period must be > 0 s")
        require(0 <= self.rejoin_period < self.status_timeout,
                "manager.rejoin_period must be >= 0 s and below manager.status_timeout")


@dataclass(frozen=True)
class SurfaceConfig:
    """Everything `config/surface.yaml` holds. `layout_file` (if set) is a saved layout (JSON,
    YAML or CSV, e.g. a real telescope's) used instead of generating one from `layout`."""

    layout: LayoutConfig = field(default_factory=LayoutConfig)
    layout_file: str = ""
    ruze: RuzeConfig = field(default_factory=RuzeConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    manager: ManagerConfig = field(default_factory=ManagerConfig)
    source: str = ""  # the file it was read from ('' for the built-in defaults)

    @classmethod
    def from_yaml(cls, path: str | Path | None = None) -> SurfaceConfig:
        """Load `path`, or the packaged config/surface.yaml."""
        path = Path(path) if path is not None else default_config_path("surface.yaml")
        data = read_yaml(path)
        data.pop("source", None)
        try:
            cfg = load_section(cls, data, "")
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from exc
        return cls(cfg.layout, cfg.layout_file, cfg.ruze, cfg.model, cfg.manager, str(path))

    def resolve(self, name: str) -> Path:
        """A file named in the configuration: absolute, else next to the configuration file,
        else among the packaged defaults."""
        p = Path(name)
        if p.is_absolute():
            return p
        if self.source:
            candidate = Path(self.source).parent / p
            if candidate.exists():
                return candidate
        return default_config_path(name)
