"""Plant emulator: exact integration against independent references, the delay's sub-sample timing,
saturation, newest-wins ordering, and the exact wheelbase delay on the rear wheel."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import solve_ivp

from hil.plant import DelaySchedule, PlantEmulator
from suspension_core.errors import ConfigError
from vehicle.halfcar import half_car
from vehicle.road import Bump, RandomRoad

Ts = 1e-3


def _force(k: int) -> np.ndarray:
    return np.array([900.0 * math.sin(0.05 * k), -700.0 * math.cos(0.031 * k)])


def _run(plant: PlantEmulator, n: int, force=_force):
    xs, arrivals = [], []
    for k in range(n):
        xs.append(plant.sample().x)
        arrivals.append(plant.command(k, force(k)))
        plant.advance()
    xs.append(plant.sample().x)
    return np.array(xs), np.array(arrivals)


def test_random_road_constant_delay_matches_uniform_grid_zoh(cfg):
    """With tau = 7.5 ms and a road knot every 0.8 ms, every event lies on a 0.1 ms grid: a plain
    ZOH recursion on that grid (scipy expm, no modal algebra) is exact and must agree."""
    v = cfg.vehicle
    road = RandomRoad.generate("B", speed=v.speed, duration=1.0, seed=4, dx=0.01)
    plant = PlantEmulator(v, road, DelaySchedule(kind="constant", mean=7.5e-3), Ts, 1500.0)
    xs, arr = _run(plant, 400)
    car = half_car(v)
    h = 1e-4
    M = np.zeros((12, 12))
    M[:8, :8] = car.A
    M[:8, 8:10] = car.B1
    M[:8, 10:] = car.B2
    E = sla.expm(M * h)
    Phi, Gam = E[:8, :8], E[:8, 8:]
    x = np.zeros(8)
    ref = [x.copy()]
    d = v.preview_delay
    for i in range(4000):
        tm = (i + 0.5) * h
        j = math.floor((tm - 7.5e-3) / Ts)
        u = np.clip(_force(j), -1500, 1500) if j >= 0 else np.zeros(2)
        W = np.array([road.velocity(tm), road.velocity(tm - d)])
        x = Phi @ x + Gam @ np.concatenate([W, u])
        if (i + 1) % 10 == 0:
            ref.append(x.copy())
    ref = np.array(ref)
    scale = np.abs(ref).max(axis=0)
    assert np.max(np.abs(xs - ref) / scale) < 1e-9


def test_sine_delay_arrivals_solve_the_delay_equation():
    ds = DelaySchedule()  # 7.5 + 2.5 sin(t/25) ms
    for tj in (0.0, 1.234, 19.999, 40.0):
        a = ds.arrival(tj)
        assert a - ds.tau(a) == pytest.approx(tj, abs=1e-15)
        assert 5e-3 <= a - tj <= 10e-3


def test_bump_with_sine_delay_matches_solve_ivp(cfg):
    """Smooth road + sub-sample force switches, against an adaptive ODE solve split at every event."""
    v = cfg.vehicle
    road = Bump()
    ds = DelaySchedule()
    plant = PlantEmulator(v, road, ds, Ts, 1500.0)
    n = 450
    plant.k = 0
    xs, arr = [], []
    for k in range(n):
        xs.append(plant.sample().x)
        arr.append(plant.command(k, _force(k)))
        plant.advance()
    xs = np.array(xs)
    car = half_car(v)
    d = v.preview_delay

    def u_at(t):
        j = int(np.searchsorted(arr, t, side="right")) - 1  # arrivals are increasing here
        return np.clip(_force(j), -1500, 1500) if j >= 0 else np.zeros(2)

    def f(t, x):
        W = np.array([road.velocity(t), road.velocity(t - d)])
        return car.A @ x + car.B1 @ W + car.B2 @ u_at(t)

    events = sorted(set(list(np.asarray(arr)[np.asarray(arr) < n * Ts]) + [1.0, 1.4, 1.0 + d, 1.4 + d]
                        + list(np.arange(n + 1) * Ts)))
    events = [e for e in events if e <= (n - 1) * Ts + 1e-12]
    x = np.zeros(8)
    ref = {0: x.copy()}
    for ta, tb in zip(events[:-1], events[1:]):
        if tb - ta < 1e-13:
            continue
        x = solve_ivp(f, (ta, tb), x, method="DOP853", rtol=1e-10, atol=1e-13, t_eval=[tb]).y[:, -1]
        k = round(tb / Ts)
        if abs(tb - k * Ts) < 1e-12:
            ref[k] = x.copy()
    R = np.array([ref[k] for k in range(n)])
    scale = np.abs(R).max(axis=0)
    assert np.max(np.abs(xs - R) / scale) < 1e-5


def test_saturation_and_flags(cfg):
    plant = PlantEmulator(cfg.vehicle, Bump(), DelaySchedule(kind="zero"), Ts, 1500.0)
    plant.command(0, [5000.0, -4000.0])
    s = plant.sample()
    assert np.array_equal(s.force_applied, [1500.0, -1500.0]) and s.saturated == (True, True)


def test_random_delay_newest_wins(cfg):
    """A newer command that arrives first is applied; the older one arriving after it is dropped."""
    plant = PlantEmulator(cfg.vehicle, Bump(), DelaySchedule(kind="random", lo=1e-3, hi=9e-3, seed=0), Ts, 1500.0)
    forces = []
    for k in range(12):
        forces.append(tuple(plant.sample().force_applied))
        if k == 1:
            a1 = plant.command(1, (1.0, 1.0))
        elif k == 2:
            a2 = plant.command(2, (2.0, 2.0))
            assert a2 < 6 * Ts < a1 < 8 * Ts   # seed 0: the newer command arrives 2 ms before the older one
            assert [(j, u) for _a, j, u in plant.pending()] == [(2.0, (2.0, 2.0)), (1.0, (1.0, 1.0))]
        plant.advance()
    assert forces[:6] == [(0.0, 0.0)] * 6 and forces[6:] == [(2.0, 2.0)] * 6   # (1, 1) never acts
    assert plant.pending() == [] and plant.modal_state()[1:] == ((2.0, 2.0), 2.0)


def test_rear_wheel_sees_the_front_road_exactly_d_later(cfg):
    """Uncontrolled, bump at 1 s: the front tyre deflection moves from 1 s, the rear one only from 1 + d."""
    v = cfg.vehicle
    plant = PlantEmulator(v, Bump(), DelaySchedule(kind="zero"), Ts, 1500.0)
    xs, _ = _run(plant, 1400, force=lambda k: np.zeros(2))
    d = v.preview_delay
    k_front, k_rear = 1000, int(round((1.0 + d) / Ts))
    # rear tyre (state 5) is influenced only through the body before 1 + d: compare with front onset
    assert abs(xs[k_front - 1, 4]) < 1e-15 and abs(xs[k_front + 5, 4]) > 1e-6
    # rear road has not moved before 1 + d: the rear tyre deflection rate equals the wheel's own velocity
    pre = slice(k_front + 1, k_rear - 1)
    dz_rear_tyre = np.gradient(xs[:, 5], Ts)[pre]
    assert np.allclose(dz_rear_tyre, xs[pre, 7], atol=5e-4 * np.abs(xs[pre, 7]).max() + 1e-9)
    post = slice(k_rear + 2, k_rear + 100)
    road_rear = np.asarray(Bump().velocity(np.arange(1400 + 1)[post] * Ts - d))
    assert np.allclose(np.gradient(xs[:, 5], Ts)[post], xs[post, 7] - road_rear, atol=2e-3)


def test_bad_delay_schedule_is_refused():
    with pytest.raises(ConfigError, match="delay kind 'wobble'"):
        DelaySchedule(kind="wobble")
    with pytest.raises(ConfigError, match="lo = 0.02"):
        DelaySchedule(kind="random", lo=0.02, hi=0.01)
