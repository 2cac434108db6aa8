"""Whether a configuration's vehicle fits the DBC's signal scalings and the firmware's plausibility ranges.

The packaged DBC's scalings cover a stated vehicle class (can_bus/CAN.md, "Sizing"): every sensor signal is an
int32 at 1 nm or 10 nm/s and the forces are int16 at 0.1 N.  A configuration belongs to the class when

* its own envelope (:func:`codegen.sizing.config_envelope`: zmax, the static tyre deflection at the heaviest
  mass of its range, the velocity envelope) fits, :data:`ENVELOPE_MARGIN` times over, both the DBC's range of
  each signal and the firmware's plausibility range (:data:`codegen.loop_rules.PLAUSIBLE_RAW`: a signal
  beyond it trips the fail-safe, so a normal signal must stay well inside);
* its force limit ``umax`` fits the force signal (:func:`codegen.fixedpoint.check_force_limit`; the firmware
  saturates at ``umax`` so the codec never sees more);
* its gain meets the resolution rule (:func:`codegen.sizing.lsb_force_sensitivity`, checked by the export).

:func:`check_vehicle_envelope` refuses a configuration outside the class in one line naming the quantity.
"""

from __future__ import annotations

import types
from collections.abc import Mapping
from typing import Any

from can_bus.layout import load_database, signal_limits
from codegen.loop_rules import PLAUSIBLE_RAW
from codegen.sizing import SENSOR_SIGNALS, config_envelope
from suspension_core.errors import ConfigError

__all__ = ["ENVELOPE_MARGIN", "check_vehicle_envelope"]

#: a configuration's envelope must fit each signal's DBC range and plausibility range this many times over
ENVELOPE_MARGIN = 2.0

def _what(cfg: Any, name: str, value: float, unit: str) -> str:
    """The configuration's quantity behind the envelope of signal ``name``, for the refusal."""
    if name.startswith("SuspDefl"):
        return f"design.zmax = {value:.6g} {unit}"
    if name.startswith("TyreDefl"):
        axle, key = ("front", "ktf") if name.endswith("F") else ("rear", "ktr")
        return (f"vehicle.{key} = {getattr(cfg.vehicle, key):g} N/m gives a static {axle} tyre deflection "
                f"{value:.6g} {unit} at design.ms_max = {cfg.design.ms_max:g} kg")
    return f"the velocity envelope of {name} = {value:.6g} {unit}"


def check_vehicle_envelope(cfg: Any, db: Any = None) -> Mapping[str, float]:
    """Refuse a configuration whose envelope does not fit the DBC's signals and the plausibility ranges.

    Parameters
    ----------
    cfg : suspension_core.config.ProjectConfig
    db : cantools Database, optional
        default: the packaged DBC.

    Returns
    -------
    Mapping
        signal -> the configuration's envelope (SI), as :func:`codegen.sizing.config_envelope`.

    Raises
    ------
    ConfigError
        one line: the quantity, its value and the largest value the signal serves.

    Examples
    --------
    >>> from suspension_core.config import load_config
    >>> env = check_vehicle_envelope(load_config())
    >>> round(env["TyreDeflF"], 4)
    0.0219
    """
    db = db if db is not None else load_database()
    env = config_envelope(cfg.vehicle, cfg.design)
    msg = db.get_message_by_name("PlantSensors")
    for name in SENSOR_SIGNALS:
        sig = msg.get_signal_by_name(name)
        value = env[name]
        dbc_max = min(abs(v) for v in signal_limits(sig))
        lo, hi = PLAUSIBLE_RAW[name]
        plausible = min(-lo, hi) * float(sig.scale)
        for limit, where in ((dbc_max, f"the DBC's range of PlantSensors.{name}"),
                             (plausible, f"the firmware's plausibility range of {name}")):
            if ENVELOPE_MARGIN * value > limit:
                raise ConfigError(f"{_what(cfg, name, value, sig.unit)}: expected <= "
                                  f"{limit / ENVELOPE_MARGIN:.6g} {sig.unit} ({where}, +-{limit:.6g} {sig.unit}, "
                                  f"with a {ENVELOPE_MARGIN:g}x margin; can_bus/CAN.md)")
    return types.MappingProxyType(dict(env))
