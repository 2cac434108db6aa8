"""How the CLI loads a configuration: the strict schema (:func:`suspension_core.config.load_config`) and the
checks that need the layers above the base (the DBC's force range, the vehicle's signal envelope against the
DBC's scalings and the firmware's plausibility ranges, the worst-case bus load at the configuration's rate and
bitrates), so that every command refuses a bad configuration in one line before it does any work."""

from __future__ import annotations

from pathlib import Path

from suspension_core.config import DEFAULT_CONFIG, PackagedConfig, ProjectConfig, load_config

__all__ = ["load_project", "DEFAULT_CONFIG"]


def load_project(path: str | Path | PackagedConfig = DEFAULT_CONFIG) -> ProjectConfig:
    """:func:`~suspension_core.config.load_config` (a path, or a packaged configuration: the default is
    :data:`~suspension_core.config.DEFAULT_CONFIG`), then the DBC and bus-load checks.

    Raises
    ------
    suspension_core.errors.ConfigError
        one line naming the file or key and the offending value.
    """
    from can_bus.busload import check_bus_load
    from codegen.envelope import check_vehicle_envelope
    from codegen.fixedpoint import check_force_limit

    cfg = load_config(path)
    check_force_limit(cfg.design.umax)
    check_vehicle_envelope(cfg)
    check_bus_load(cfg.can)
    return cfg
