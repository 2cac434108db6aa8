"""The road's and the vehicle speed's inputs to the plant emulators, shared by the Python one
(:class:`hil.plant.PlantEmulator`) and its compiled twin (:class:`hil.cplant.CPlantEmulator`), so that both
evaluate the road from the same numbers and send the same ``VehicleSpeed``."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from suspension_core.params import VehicleParams

__all__ = ["random_road_constants", "bump_constants", "vehicle_speed_kmh", "vehicle_speed_steps"]


def random_road_constants(road) -> tuple[float, float, float, np.ndarray, float, float, float]:
    """The scalars behind the emulator's evaluation of an ISO 8608 road (``vehicle.road.RandomRoad``).

    Shared by :class:`hil.plant.PlantEmulator` and the compiled core (:mod:`hil.cplant`), so
    both evaluate ``vel(t) = vk[clip(floor((t v - x0)/dx + 1e-7), 0, len(vk) - 1)]`` from the same
    numbers.

    Returns
    -------
    tuple
        ``(v, x0, dx, vk, lo, hi, tol)``: speed (m/s), first knot and grid step (m), the velocity on
        each grid interval ``v * slope[k]`` (m/s, as ``RandomRoad.velocity`` computes it), the
        profile's first and last knot (m) and the tolerance of its range check (m).
    """
    v, x0, dx = road.speed, road.x_start, road.dx
    vk = v * road.interval_slopes  # v * slope[k], as vehicle.road's velocity() computes it
    lo, hi = road.x_start, road.x_end
    tol = 1e-9 * max(1.0, abs(lo), abs(hi))
    return v, x0, dx, vk, lo, hi, tol


def bump_constants(road) -> tuple[float, float, float, float]:
    """``(start, end, amplitude, duration)`` of a ``vehicle.road.Bump``: its velocity is
    ``amplitude * sin(2 pi (t - start)/duration)`` on ``start <= t <= end`` (shared as
    :func:`random_road_constants`)."""
    return road.start_time, road.end_time, 0.5 * road.height * (2.0 * math.pi / road.duration), road.duration


def vehicle_speed_kmh(vehicle: VehicleParams, road: Any, t: float) -> float:
    """The vehicle speed at ``t`` in km/h: ``3.6 v(t)`` of a ``vehicle.drive.DrivenRoad``'s speed profile, else
    ``vehicle.speed_kmh`` (a constant-speed run: exactly the configuration's or the scenario's value)."""
    from vehicle.drive import DrivenRoad

    if type(road) is DrivenRoad:
        return float(road.profile.speed(t)) * 3.6
    return float(vehicle.speed_kmh)


def vehicle_speed_steps(vehicle: VehicleParams, road: Any, Ts: float, n: int) -> np.ndarray:
    """:func:`vehicle_speed_kmh` at ``k Ts`` for ``k = 0 .. n - 1`` (for the compiled engine)."""
    from vehicle.drive import DrivenRoad

    if type(road) is DrivenRoad:
        return np.array([vehicle_speed_kmh(vehicle, road, k * Ts) for k in range(n)], dtype=float)
    return np.full(n, float(vehicle.speed_kmh))
