"""The offline float simulation of a HIL scenario: the same plant, the float law, no CAN.

This is the reference a HIL run is checked against (the agreement test): the same
:class:`~hil.plant.PlantEmulator` (exact integration, the scenario's delay schedule and saturation,
the exact wheelbase delay), the same road, but the controller is
:class:`~firmware_model.float_ref.FloatController` fed with the *exact* plant states at each sample
(no sensor quantisation, no fixed point, no frames, no E2E, no fail-safe logic), and its command is
registered with the plant at the sample it was computed from, exactly as the lockstep runner does
with a received ``ActuatorCmd``.  Force arrivals are computed from the same
:meth:`~hil.plant.DelaySchedule.arrival`, so the two runs' delays agree to floating-point resolution
(the delay's timing resolution here is that of the event times, ~1e-15 s, not a time grid).

Examples
--------
>>> res = simulate_float(Scenario(controller="build/pang2019_II/gain.json", duration=0.1))  # doctest: +SKIP
>>> res.u_cmd.shape                                                                           # doctest: +SKIP
(100, 2)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.outputs import ride_metrics
from hil.plant import PlantEmulator
from hil.runner import build_world
from hil.scenario import Scenario
from suspension_core.errors import ConfigError

__all__ = ["OfflineResult", "simulate_float"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OfflineResult:
    """Sampled signals of an offline run (row ``k`` at ``t = k Ts``, like ``signals.csv``)."""

    t: np.ndarray            # (n,)
    x: np.ndarray            # (n, 8) plant states
    road_vel_front: np.ndarray  # (n,)
    u_cmd: np.ndarray        # (n, 2) commanded force computed from sample k, N
    u_applied: np.ndarray    # (n, 2) saturated force acting at t, N
    acc: np.ndarray          # (n, 2) [d2zc, d2phi]
    ride: dict[str, Any]     # RideMetrics.to_dict()


def simulate_float(scenario: Scenario, config: Any = None) -> OfflineResult:
    """Simulate ``scenario`` with the float law of its gain (or without control).

    Parameters
    ----------
    scenario : Scenario
        as for :func:`hil.runner.run_scenario` (same road, seed, speed, mass, delay, duration).
    config : ProjectConfig, optional
        default: the embedded configuration.

    Returns
    -------
    OfflineResult
    """
    if config is None:
        from suspension_core.config import load_config

        config = load_config()
    if scenario.gain_path is not None and not scenario.gain_path.is_file():
        raise ConfigError(f"gain file {str(scenario.gain_path)!r} not found")
    Ts = float(config.controller.Ts)
    n = int(round(scenario.duration / Ts))
    vehicle, road, firmware, limits = build_world(scenario, config)
    plant = PlantEmulator(vehicle, road, scenario.delay, Ts, float(config.design.umax), ms=scenario.mass)
    ctrl = None
    if firmware is not None:
        from firmware_model.float_ref import FloatController

        ctrl = FloatController.from_design(firmware.design)
    X = np.empty((n, 8))
    vf = np.empty(n)
    ucmd = np.zeros((n, 2))
    uapp = np.empty((n, 2))
    for k in range(n):
        s = plant.sample()
        X[k] = s.x
        vf[k] = s.road_vel_front
        uapp[k] = s.force_applied
        if ctrl is not None:
            u = ctrl.step(s.x, s.road_vel_front)
            ucmd[k] = u
            plant.command(k, (float(u[0]), float(u[1])))
        plant.advance()
    t = np.arange(n) * Ts
    acc = plant.body_accelerations(X, uapp)
    ride = ride_metrics(t, X, uapp, acc, limits)
    return OfflineResult(t=t, x=X, road_vel_front=vf, u_cmd=ucmd, u_applied=uapp, acc=acc, ride=ride)
