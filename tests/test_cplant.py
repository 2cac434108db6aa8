"""The compiled plant core (hil.cplant.CPlantEmulator) against the Python emulator (hil.plant.PlantEmulator):
step by step, the same states and samples to floating-point rounding, on ISO 8608 class B and E roads
and the bump, with every delay kind (also out-of-order arrivals and a delay beyond the bounds), random
commands (saturated ones, missing ones), a mass other than the nominal one; the same out-of-range road
error; roads of another type, a queue overflow and a missing compiler refused; the build with -Werror."""

from __future__ import annotations

import dataclasses
import math
import os
import platform
import stat
import zlib
from pathlib import Path

import numpy as np
import pytest

from hil import cplant
from hil.cplant import QUEUE_CAPACITY, CPlantEmulator, build_library
from hil.plant import DelaySchedule, PlantEmulator
from suspension_core.errors import ConfigError, ToolchainError
from vehicle.road import Bump, RandomRoad

Ts = 1e-3
UMAX = 1500.0
RTOL = 1e-12

DELAYS = {
    "zero": DelaySchedule(kind="zero"),
    "constant": DelaySchedule(kind="constant", mean=7.5e-3),
    "sine": DelaySchedule(),
    "random": DelaySchedule(kind="random", lo=5e-3, hi=10e-3, seed=7),
    "constant-30ms": DelaySchedule(kind="constant", mean=30e-3),   # beyond the design bounds
}


@pytest.fixture(scope="module")
def roads(cfg):
    v = cfg.vehicle.speed
    return {"B": RandomRoad.generate("B", speed=v, duration=21.0, seed=1),
            "E": RandomRoad.generate("E", speed=v, duration=21.0, seed=2),
            "bump": Bump(speed=v)}


def _commands(n: int, seed: int) -> list:
    """Forces of ~1.2 kN RMS (about a fifth beyond +-1500 N), a tenth of the steps without a command,
    given as tuples, lists or arrays."""
    rng = np.random.default_rng(seed)
    u = rng.normal(0.0, 1200.0, (n, 2))
    missing = rng.random(n) < 0.1
    kinds = rng.integers(0, 3, n)
    out: list = []
    for k in range(n):
        if missing[k]:
            out.append(None)
        elif kinds[k] == 0:
            out.append((float(u[k, 0]), float(u[k, 1])))
        elif kinds[k] == 1:
            out.append([float(u[k, 0]), float(u[k, 1])])
        else:
            out.append(u[k].copy())
    return out


def _lockstep(py: PlantEmulator, c: CPlantEmulator, cmds: list) -> dict:
    """Run both emulators through the same calls; record every sample and the state after every step
    (compared step by step, vectorised, by the callers and :func:`_check`)."""
    rows: dict[str, list] = {key: [] for key in ("xs", "xc", "sx", "sxc", "vel", "velc", "f", "fc", "tau", "tauc")}
    sats = []
    for k, u in enumerate(cmds):
        a, b = py.sample(), c.sample()
        assert (b.k, b.t, b.saturated) == (a.k, a.t, a.saturated)
        rows["sx"].append(a.x), rows["sxc"].append(b.x)
        rows["vel"].append(a.road_vel_front), rows["velc"].append(b.road_vel_front)
        rows["f"].append(a.force_applied), rows["fc"].append(b.force_applied)
        rows["tau"].append(a.tau), rows["tauc"].append(b.tau)
        sats.append(a.saturated)
        if u is not None:
            assert c.command(k, u) == py.command(k, u)
        py.advance()
        c.advance()
        assert c.k == py.k == k + 1 and c.t == py.t
        rows["xs"].append(py.x.copy()), rows["xc"].append(c.x)
    out = {key: np.array(val) for key, val in rows.items()}
    out["sats"] = np.array(sats)
    return out


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Max over steps of |a - b| relative to each column's scale (its max |b| over the run)."""
    b2, a2 = b.reshape(len(b), -1), a.reshape(len(a), -1)
    scale = np.maximum(np.abs(b2).max(axis=0), 1e-300)
    return float(np.max(np.abs(a2 - b2) / scale))


def _check(res: dict) -> float:
    """Every state, sample state, road velocity, force and delay of the core within RTOL of the Python
    one's (relative to the signal's scale over the run); returns the largest state difference."""
    rel = max(_rel(res["xc"], res["xs"]), _rel(res["sxc"], res["sx"]))
    assert rel < RTOL, f"max relative state difference {rel:.3g}"
    for key in ("vel", "f", "tau"):
        assert _rel(res[key + "c"], res[key]) < RTOL, key
    return rel


@pytest.mark.parametrize("delay", list(DELAYS))
@pytest.mark.parametrize("road", ["B", "E", "bump"])
def test_core_equals_the_python_emulator(cfg, roads, road, delay):
    v = cfg.vehicle
    ms = None if road == "B" else 1.2 * v.ms      # E and the bump: a body 20 % heavier than nominal
    n = 3000 if road == "bump" else 20000
    py = PlantEmulator(v, roads[road], DELAYS[delay], Ts, UMAX, ms=ms)
    c = CPlantEmulator(v, roads[road], DELAYS[delay], Ts, UMAX, ms=ms)
    res = _lockstep(py, c, _commands(n, seed=zlib.crc32(f"{road}/{delay}".encode())))
    _check(res)
    # the run exercises what it claims: states that move, a road that moves, saturation, idle steps
    assert np.all(np.ptp(res["xs"], axis=0) > 1e-6)
    assert np.ptp(res["vel"]) > 1e-3
    assert res["sats"].any() and not res["sats"].all()
    f = np.abs(res["f"])
    assert np.any(f == UMAX) and np.any((f > 0) & (f < UMAX))


def test_modal_state_is_the_python_one(cfg, roads):
    """Beyond the states: the modal coordinates, the force acting and the queue, after every step."""
    v = cfg.vehicle
    delay = DelaySchedule(kind="random", lo=0.0, hi=5e-3, seed=3)   # jumps of up to 5 periods: out of order
    py = PlantEmulator(v, roads["bump"], delay, Ts, UMAX, x0=np.linspace(-0.01, 0.02, 8))
    c = CPlantEmulator(v, roads["bump"], delay, Ts, UMAX, x0=np.linspace(-0.01, 0.02, 8))
    arrivals, issued, applied = [], [], set()
    for k, u in enumerate(_commands(2500, seed=5)):
        py.sample(), c.sample()
        if u is not None:
            arrivals.append(c.command(k, u))
            py.command(k, u)
            issued.append(k)
        py.advance(), c.advance()
        (z, uc, ui), (zp, up, uip) = c.modal_state(), py.modal_state()
        assert np.allclose(z, zp, rtol=0.0, atol=RTOL * np.abs(zp).max())
        assert (uc, ui) == (up, uip)
        assert c.pending() == py.pending()
        applied.add(uip)
    assert np.any(np.diff(arrivals) < 0), "no out-of-order arrival: the newest-wins rule is not exercised"
    dropped = [j for j, a in zip(issued, arrivals) if a < py.t and j not in applied]
    assert dropped, "no command dropped by the newest-wins rule"


def test_out_of_range_road_raises_the_python_error(cfg):
    v = cfg.vehicle
    road = RandomRoad.generate("C", speed=v.speed, duration=0.5, seed=9)
    errors = []
    for cls in (PlantEmulator, CPlantEmulator):
        p = cls(v, road, DelaySchedule(), Ts, UMAX)
        with pytest.raises(ConfigError, match="outside the generated profile") as exc:
            for k in range(1000):
                p.sample()
                p.command(k, (100.0, -100.0))
                p.advance()
        errors.append((p.k, str(exc.value)))
    assert errors[0] == errors[1] and 400 < errors[0][0] < 1000
    c = CPlantEmulator(v, road, DelaySchedule(), Ts, UMAX)
    c.k = 10_000                                                # sample() checks the range, too
    with pytest.raises(ConfigError, match="outside the generated profile"):
        c.sample()


def test_other_road_types_are_refused(cfg):
    class Flat:
        speed = 12.5

        def velocity(self, t):
            return 0.0 * np.asarray(t)

        def breakpoints(self, t0, t1):
            return np.zeros(0)

    @dataclasses.dataclass(frozen=True)
    class MyBump(Bump):
        pass

    PlantEmulator(cfg.vehicle, Flat(), DelaySchedule(), Ts, UMAX)      # the Python emulator takes it
    for road in (Flat(), MyBump()):
        with pytest.raises(ConfigError, match=rf"road of type .*{type(road).__qualname__} is not supported"):
            CPlantEmulator(cfg.vehicle, road, DelaySchedule(), Ts, UMAX)


def test_queue_overflow_is_refused(cfg, roads):
    delay = DelaySchedule(kind="constant", mean=0.1)     # 100 commands in flight
    py = PlantEmulator(cfg.vehicle, roads["bump"], delay, Ts, UMAX)
    c = CPlantEmulator(cfg.vehicle, roads["bump"], delay, Ts, UMAX)
    for k in range(QUEUE_CAPACITY):
        c.command(k, (1.0, 2.0)), py.command(k, (1.0, 2.0))
        c.advance(), py.advance()
    assert len(c.pending()) == QUEUE_CAPACITY
    py.command(QUEUE_CAPACITY, (1.0, 2.0))
    with pytest.raises(ConfigError, match=f"more than {QUEUE_CAPACITY} commands pending"):
        c.command(QUEUE_CAPACITY, (1.0, 2.0))
    assert len(c.pending()) == QUEUE_CAPACITY


def test_interface_matches_the_python_emulator(cfg, roads):
    v = cfg.vehicle
    py = PlantEmulator(v, roads["B"], DelaySchedule(), Ts, UMAX)
    c = CPlantEmulator(v, roads["B"], DelaySchedule(), Ts, UMAX)
    for name in ("Ts", "d", "delay", "umax", "vehicle", "road", "k", "t"):
        assert getattr(c, name) == getattr(py, name), name
    assert np.array_equal(c.Cacc, py.Cacc) and np.array_equal(c.Dacc, py.Dacc)
    X, U = np.random.default_rng(1).normal(size=(5, 8)), np.random.default_rng(2).normal(size=(5, 2))
    assert np.array_equal(c.body_accelerations(X, U), py.body_accelerations(X, U))
    with pytest.raises(ValueError, match="expected 2 forces"):
        c.command(0, [1.0, 2.0, 3.0])
    x = c.x
    x[:] = 1.0                                           # a copy, as the Python emulator's
    assert not np.any(c.x == 1.0)
    # a non-integer issue index (the real-time runner's issue / Ts) and command_advance
    for k in range(300):
        c.sample(), py.sample()
        j = k + 0.25 if k % 3 else k
        if k % 2:
            assert c.command_advance(j, (600.0, -2000.0)) == py.command(j, (600.0, -2000.0))
            py.advance()
        else:
            c.command(j, (600.0, -2000.0)), py.command(j, (600.0, -2000.0))
            c.advance(), py.advance()
    assert c.k == py.k == 300
    assert np.allclose(c.x, py.x, rtol=0.0, atol=RTOL * np.abs(py.x).max())
    c.k = py.k = 123                                     # the time base can be set, as on the Python one
    assert c.t == py.t and c.sample().t == py.sample().t


def test_build_is_cached_by_source_and_flags_and_uses_werror(tmp_path):
    lib = build_library(directory=tmp_path)
    assert lib.parent == tmp_path and lib.name.startswith("plant_core-") and lib.is_file()
    mtime = lib.stat().st_mtime_ns
    assert build_library(directory=tmp_path) == lib and lib.stat().st_mtime_ns == mtime   # not rebuilt
    assert not [p for p in tmp_path.iterdir() if p != lib]                                # no temporaries left
    # the flags are strict: a warning (an unused variable) fails the build, with one line
    src = cplant.SOURCE.read_text() + "\nint plant_core_unused(void) { int x; return 0; }\n"
    with pytest.raises(ToolchainError, match=r"^gcc failed on plant_core.c: .*unused variable") as exc:
        build_library(src, directory=tmp_path)
    assert "\n" not in str(exc.value)


def test_cache_location_and_missing_gcc(tmp_path, monkeypatch):
    monkeypatch.setenv("SUSPENSION_CACHE", str(tmp_path / "own"))
    assert cplant.cache_dir() == tmp_path / "own"
    monkeypatch.delenv("SUSPENSION_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cplant.cache_dir() == tmp_path / "xdg" / "suspension"
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    with pytest.raises(ToolchainError, match=r"^gcc not found on PATH \(install: ") as exc:
        build_library(directory=tmp_path / "fresh")
    assert "\n" not in str(exc.value)


def test_parallel_builds_do_not_race(tmp_path):
    """Two processes building the same key into one cache: both load a complete library."""
    import subprocess
    import sys

    code = ("import ctypes, sys; from hil.cplant import build_library; "
            "p = build_library(directory=sys.argv[1]); ctypes.CDLL(str(p)).plant_core_queue_capacity; print(p)")
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root))
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], cwd=root, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-300:] for o in outs]
    assert outs[0][0] == outs[1][0]
    lib = Path(outs[0][0].strip())
    assert lib.stat().st_mode & stat.S_IRUSR and [p.name for p in tmp_path.iterdir()] == [lib.name]


def test_math_of_the_bump_sub_steps_is_exercised(cfg, roads):
    """The bump's smooth windows take the first-order-hold path (max_substep sub-steps) in both."""
    v = cfg.vehicle
    py = PlantEmulator(v, roads["bump"], DelaySchedule(kind="zero"), Ts, UMAX, max_substep=1e-4)
    c = CPlantEmulator(v, roads["bump"], DelaySchedule(kind="zero"), Ts, UMAX, max_substep=1e-4)
    smooth = py.modal_form().smooth
    assert smooth and math.isclose(smooth[1][0] - smooth[0][0], py.d)
    _check(_lockstep(py, c, [None] * 1700))


def test_knots_on_the_sample_instants(cfg):
    """A grid of half a sample's travel: a knot under each wheel at every sample instant and half-way
    (events that coincide with t0 and t1 to rounding, positions a rounding error below a knot: the
    ``+1e-7`` floor and the index clamp decide which velocity holds)."""
    v = cfg.vehicle
    road = RandomRoad.generate("D", speed=v.speed, duration=2.5, seed=8, dx=v.speed * Ts / 2)
    for delay in (DelaySchedule(kind="zero"), DelaySchedule(kind="constant", mean=5e-3)):
        py = PlantEmulator(v, road, delay, Ts, UMAX)
        c = CPlantEmulator(v, road, delay, Ts, UMAX)
        res = _lockstep(py, c, _commands(2400, seed=11))
        _check(res)
        assert np.array_equal(res["velc"], res["vel"])


@pytest.mark.skipif(platform.machine() != "x86_64", reason="bit-exactness needs the same rounding as CPython's "
                    "complex arithmetic: x86-64 (no FMA contraction in its baseline instruction set)")
def test_modal_state_is_bitwise_the_python_one_on_x86_64(cfg, roads):
    """The core does CPython's operations in CPython's order (its complex product, quotient and cmath.exp
    formulas, the same libm): the modal coordinates are the Python ones bit for bit, step after step
    (the states differ only by the rounding of the output sum, ~1e-16)."""
    v = cfg.vehicle
    for road, delay in (("bump", DelaySchedule(kind="random", lo=0.0, hi=8e-3, seed=1)), ("E", DelaySchedule())):
        py = PlantEmulator(v, roads[road], delay, Ts, UMAX, ms=0.8 * v.ms)
        c = CPlantEmulator(v, roads[road], delay, Ts, UMAX, ms=0.8 * v.ms)
        for k, u in enumerate(_commands(1600, seed=3)):
            py.sample(), c.sample()
            if u is not None:
                py.command(k, u), c.command(k, u)
            py.advance(), c.advance()
            assert np.array_equal(c.modal_state()[0], py.modal_state()[0]), f"{road}: step {k}"


@dataclasses.dataclass(frozen=True)
class _Scripted(DelaySchedule):
    """Arrival times from a table (ties in arrival with other issue indices, repeated commands)."""

    table: tuple[tuple[float, float], ...] = ()

    def arrival(self, t_issue: float, rng: np.random.Generator | None = None) -> float:
        return dict(self.table)[round(t_issue / Ts, 9)]


def test_equal_arrivals_keep_the_order_of_the_python_queue(cfg, roads):
    """Commands arriving at the same instant: sorted by issue index, a repeated (arrival, index) after
    the first one, the newest index winning -- the order of the Python emulator's stable sort."""
    table = ((0.0, 4e-3), (1.0, 4e-3), (2.0, 3e-3), (3.0, 4e-3), (4.0, 4.5e-3), (5.0, 5.5e-3), (6.0, 9e-3),
             (7.0, 9e-3), (7.5, 9e-3), (8.0, 9.5e-3))
    delay = _Scripted(kind="zero", table=table)
    py = PlantEmulator(cfg.vehicle, roads["B"], delay, Ts, UMAX)
    c = CPlantEmulator(cfg.vehicle, roads["B"], delay, Ts, UMAX)
    script = {0: [(3, (1.0, 1.0)), (1, (2.0, 2.0)), (3, (3.0, 3.0)), (2, (4.0, 4.0))],
              1: [(0, (5.0, 5.0)), (4, (6.0, 6.0)), (5, (7.0, 7.0))],
              2: [(7, (8.0, 8.0)), (6, (9.0, 9.0)), (7.5, (10.0, 10.0)), (7, (11.0, 11.0)), (8, (12.0, 12.0))]}
    seen = set()
    for k in range(12):
        for j, u in script.get(k, []):
            assert c.command(j, u) == py.command(j, u)
        assert c.pending() == py.pending()
        py.advance(), c.advance()
        acting = py.modal_state()[1]
        assert c.modal_state()[1:] == py.modal_state()[1:]
        assert np.allclose(c.x, py.x, rtol=0.0, atol=RTOL * np.abs(py.x).max())
        seen.add(acting)
    # j = 3 twice at 4 ms: the first one wins; j = 6, 7, 7 (repeated), 7.5 at 9 ms: 7.5 wins
    assert (1.0, 1.0) in seen and (3.0, 3.0) not in seen and (10.0, 10.0) in seen and (12.0, 12.0) in seen
