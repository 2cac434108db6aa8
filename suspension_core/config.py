"""Load ``configs/*.toml`` into a :class:`ProjectConfig` (strict: unknown/missing keys, types, ranges)."""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

from suspension_core.errors import ConfigError
from suspension_core.params import CanConfig, ControllerSpec, DesignSpec, VehicleParams
from suspension_core.schema import build, check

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
    check(d.ms_min <= v.ms, "design.ms_min", d.ms_min,
          f"<= vehicle.ms = {v.ms} (the range must contain the nominal mass)")
    check(d.ms_max >= v.ms, "design.ms_max", d.ms_max,
          f">= vehicle.ms = {v.ms} (the range must contain the nominal mass)")
    if isinstance(d.w_l2_bound, str):
        check(d.w_l2_bound == "none", "design.w_l2_bound", d.w_l2_bound, "a positive number or 'none'")
    else:
        check(d.w_l2_bound > 0, "design.w_l2_bound", d.w_l2_bound, "a positive number or 'none'")
    check(cfg.controller.Ts_ms <= max(d.tau_max_ms, 1.0) * 10, "controller.Ts_ms", cfg.controller.Ts_ms,
          "a sample period shorter than ten times the largest delay")
    c = cfg.can
    check(not c.fd or c.data_bitrate_bps >= c.bitrate_bps, "can.data_bitrate_bps", c.data_bitrate_bps,
          f">= can.bitrate_bps = {c.bitrate_bps}")
    check(bool(cfg.name.strip()) and all(c.isalnum() or c in "-_." for c in cfg.name), "name", cfg.name,
          "a non-empty name of letters, digits, '-', '_' or '.'")


def parse_config(data: dict, source: str = "<config>") -> ProjectConfig:
    """Validate an already-parsed TOML document."""
    cfg = build(ProjectConfig, data, "")
    _cross_checks(cfg)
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
