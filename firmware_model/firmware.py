"""The firmware of a design: the Python replica loop or the generated C loop, for a fixed-gain
:class:`~codegen.fixedpoint.FixedPointDesign` or a speed schedule's :class:`~codegen.schedule.ScheduledDesign`.

Both implementations take and send the same frames (:meth:`firmware_model.loop.FirmwareLoop.tick`):

* ``replica``: :class:`~firmware_model.loop.FirmwareLoop` around :class:`~firmware_model.replica.Replica`, or,
  for a schedule, around :class:`~firmware_model.sched_replica.ScheduledReplica` fed each sample's
  ``VehicleSpeed`` (:class:`~firmware_model.sched_replica.SpeedFedCore`);
* ``c``: :class:`~firmware_model.c_loop.CFirmwareLoop`, the generated ``suspension_fw.c`` around
  ``suspension_ctrl.c`` or ``suspension_sched.c`` (one loop template, :func:`codegen.render.render_firmware`),
  built into ``build_dir`` or, without one, once per rendered source into the per-user build cache.

Examples
--------
>>> import numpy as np
>>> from codegen.fixedpoint import design_fixed_point
>>> d = design_fixed_point(np.full((2, 8), 1000.0), ["x"] * 8, Ts=1e-3, preview_delay=0.224,
...                        umax=1500.0, preview=False)
>>> type(firmware_loop(d)).__name__
'FirmwareLoop'
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from codegen.fixedpoint import FixedPointDesign
from codegen.schedule import ScheduledDesign
from suspension_core.errors import ConfigError

__all__ = ["FIRMWARE_IMPLS", "firmware_loop", "firmware_library"]

#: the firmware implementations: the Python replica loop, the generated C loop
FIRMWARE_IMPLS = ("replica", "c")


def firmware_library(design: FixedPointDesign | ScheduledDesign, build_dir: str | Path | None = None) -> Path:
    """The host shared library of ``design``'s generated C (the controller step and the firmware loop around it):
    rendered and built into ``build_dir``, or, without one, taken from the per-user build cache."""
    from firmware_model.c_core import cached_library, render_and_build

    return cached_library(design) if build_dir is None else render_and_build(design, build_dir)


def firmware_loop(design: FixedPointDesign | ScheduledDesign, impl: str = "replica",
                  build_dir: str | Path | None = None, codec: Any = None) -> Any:
    """The firmware loop of ``design``.

    Parameters
    ----------
    design : FixedPointDesign or ScheduledDesign
    impl : {"replica", "c"}
        the Python replica loop, or the generated C loop through ctypes (:func:`firmware_library`).
    build_dir : path, optional
        where the C is rendered and built (``impl="c"``); default the per-user build cache.
    codec : Codec, optional
        the controller node's codec (default a new :class:`~can_bus.codec.Codec`).

    Returns
    -------
    FirmwareLoop or CFirmwareLoop

    Raises
    ------
    ConfigError
        ``impl`` is not one of :data:`FIRMWARE_IMPLS`.
    """
    if impl not in FIRMWARE_IMPLS:
        raise ConfigError(f"firmware implementation {impl!r}: expected one of {', '.join(FIRMWARE_IMPLS)}")
    if impl == "c":
        from firmware_model.c_loop import CFirmwareLoop

        return CFirmwareLoop(design, firmware_library(design, build_dir), codec=codec)
    from firmware_model.loop import FirmwareLoop

    if isinstance(design, ScheduledDesign):
        from firmware_model.sched_replica import ScheduledReplica, SpeedFedCore

        return FirmwareLoop(design, core=SpeedFedCore(ScheduledReplica(design)), codec=codec)
    return FirmwareLoop(design, codec=codec)
