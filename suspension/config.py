"""Load ``configs/*.toml`` into a :class:`ProjectConfig` (strict: unknown/missing keys, types, ranges)."""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

from can_bus.config import CanConfig
from suspension.errors import ConfigError
from suspension.schema import build, check
from synthesis.spec import ControllerSpec, DesignSpec
from vehicle.params import VehicleParams

__all__ = ["ProjectConfig", "load_config", "parse_config", "DEFAULT_CONFIG"]

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "pang2019.toml"


@dataclass(frozen=True)
class ProjectConfig:
    """Everything a configuration file holds."""

    name: str
    vehicle: VehicleParams
    design: DesignSpec
    controller: ControllerSpec
    can: CanConfig

    def spec_hash(self) -> str:
        """SHA-256 of what determines a gain (vehicle + design), canonical JSON."""
        blob = json.dumps({"vehicle": asdict(self.vehicle), "design": asdict(self.design)},
                          sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()


def _cross_checks(cfg: ProjectConfig) -> None:
    d, v = cfg.design, cfg.vehicle
    check(d.tau_min_ms <= d.tau_max_ms, "design.tau_min_ms", d.tau_min_ms,
          f"<= design.tau_max_ms = {d.tau_max_ms}")
    check(d.ms_min <= v.ms, "design.ms_min", d.ms_min, f"<= vehicle.ms = {v.ms} (the range must contain the nominal mass)")
    check(d.ms_max >= v.ms, "design.ms_max", d.ms_max, f">= vehicle.ms = {v.ms} (the range must contain the nominal mass)")
    if isinstance(d.w_l2_bound, str):
        check(d.w_l2_bound == "none", "design.w_l2_bound", d.w_l2_bound, "a positive number or 'none'")
    else:
        check(d.w_l2_bound > 0, "design.w_l2_bound", d.w_l2_bound, "a positive number or 'none'")
    check(cfg.controller.Ts_ms <= max(d.tau_max_ms, 1.0) * 10, "controller.Ts_ms", cfg.controller.Ts_ms,
          "a sample period shorter than ten times the largest delay")
    from can_bus.codec import load_database

    force = load_database().get_message_by_name("ActuatorCmd").get_signal_by_name("ForceF")
    check(d.umax <= force.maximum, "design.umax", d.umax,
          f"<= {force.maximum:g} N, the largest force the DBC's ActuatorCmd.ForceF can carry")
    check(bool(cfg.name.strip()) and all(c.isalnum() or c in "-_." for c in cfg.name), "name", cfg.name,
          "a non-empty name of letters, digits, '-', '_' or '.'")


def parse_config(data: dict, source: str = "<config>") -> ProjectConfig:
    """Validate an already-parsed TOML document."""
    cfg = build(ProjectConfig, data, "")
    _cross_checks(cfg)
    extra = getattr(cfg.can, "validate", None)
    if callable(extra):
        extra()
    return cfg


def load_config(path: str | Path = DEFAULT_CONFIG) -> ProjectConfig:
    """Read and validate a configuration file.

    Raises
    ------
    ConfigError
        one line naming the file or key and the offending value.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"config {str(p)!r}: cannot read ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except ValueError as exc:  # TOMLDecodeError, UnicodeDecodeError, an integer of more than 4300 digits
        raise ConfigError(f"config {str(p)!r}: not valid TOML ({exc})") from None
    return parse_config(data, str(p))
