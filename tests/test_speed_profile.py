"""A vehicle speed that varies during a HIL run (issue 17, the plant side of the speed-scheduled controller).

* :class:`vehicle.drive.SpeedProfile`: ramp, braking and piecewise-linear profiles, the position integral
  exact (against quadrature and the closed forms), its inverse;
* :class:`vehicle.drive.DrivenRoad`: the rear wheel's road is the front's at the earlier time when the front
  was where the rear is now (checked against an interpolation of the front's own samples), road
  velocities ``dz/ds * v``;
* the plant integrates a driven road exactly: at constant speed it agrees with the constant-delay road, at
  varying speed with an independent ODE solution;
* a constant speed runs byte for byte as before: ``signals.csv`` and ``can.asc`` (except the VehicleSpeed bytes
  and the CRC over them) have the hashes the code before the change wrote;
* ``VehicleSpeed`` round-trips through cantools, the codec and the compiled engine (its frames equal the Python
  nodes');
* varying-speed HIL runs (Controller I over class B and C roads, accelerating and braking) complete, with the
  requirements checked and reported.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import cantools
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from can_bus.codec import Codec
from can_bus.frames import PlantSensors
from can_bus.layout import DBC_PATH
from hil.plant import DelaySchedule, PlantEmulator
from hil.runner import run_scenario
from hil.scenario import Scenario, parse_speed
from suspension_core.config import load_config
from suspension_core.errors import ConfigError
from vehicle.drive import DrivenRoad, SpeedProfile
from vehicle.halfcar import half_car
from vehicle.road import Bump, RandomRoad, wheel_inputs

GAIN_I = Path(__file__).parent / "data" / "gain_pang2019_I.json"
KMH = 1 / 3.6


@pytest.fixture(scope="module")
def cfg():
    return load_config()


# ------------------------------------------------------------------------------------------ profiles
def test_ramp_speed_and_position_are_exact():
    p = SpeedProfile.ramp(20.0, 120.0, 30.0, start=2.0)
    v0, v1 = 20 * KMH, 120 * KMH
    a = (v1 - v0) / 30.0
    for t in (0.0, 1.0, 2.0, 7.5, 31.9, 32.0, 40.0):
        if t <= 2.0:
            v, s = v0, v0 * t
        elif t <= 32.0:
            v, s = v0 + a * (t - 2), 2 * v0 + v0 * (t - 2) + 0.5 * a * (t - 2) ** 2
        else:
            v, s = v1, 2 * v0 + 0.5 * (v0 + v1) * 30 + v1 * (t - 32)
        assert p.speed(t) == pytest.approx(v, rel=1e-15, abs=1e-15)
        assert p.position(t) == pytest.approx(s, rel=1e-14, abs=1e-14)


def test_brake_reaches_its_speed_at_the_stated_deceleration():
    p = SpeedProfile.brake(100.0, 30.0, 6.0, start=5.0)
    v0, v1 = 100 * KMH, 30 * KMH
    t_end = 5.0 + (v0 - v1) / 6.0
    assert p.times == (5.0, pytest.approx(t_end, rel=1e-15))
    assert p.speed(t_end + 3.0) == pytest.approx(v1, rel=1e-15)
    # s = v0 t0 + (v0^2 - v1^2) / (2 a) + v1 (t - t_end)
    assert p.position(t_end + 3.0) == pytest.approx(5 * v0 + (v0**2 - v1**2) / 12.0 + 3 * v1, rel=1e-14)
    dv = np.diff(p.speed(np.linspace(5.0, t_end, 101)))
    assert np.allclose(dv / ((t_end - 5.0) / 100), -6.0, rtol=1e-9)


@pytest.mark.parametrize("profile", [
    SpeedProfile.ramp(20.0, 120.0, 30.0),
    SpeedProfile.brake(100.0, 30.0, 6.0, start=1.5),
    SpeedProfile.piecewise([(0.0, 30.0), (3.0, 30.0), (7.5, 95.0), (9.0, 60.0), (15.0, 130.0)]),
], ids=["ramp", "brake", "pwl"])
def test_position_is_the_integral_of_the_speed_and_time_at_inverts_it(profile):
    ts = np.linspace(0.0, 20.0, 157)
    knots = [t for t in profile.times if 0 < t < 20]
    for t in ts:
        ref, _err = quad(lambda x: float(profile.speed(x)), 0.0, t, points=[k for k in knots if k < t] or None,
                         epsabs=1e-13, epsrel=1e-13, limit=200)
        assert profile.position(t) == pytest.approx(ref, rel=1e-12, abs=1e-12)
    back = profile.time_at(profile.position(ts))
    assert np.max(np.abs(back - ts)) < 1e-12


def test_parse_speed_forms():
    assert parse_speed("12.5").speed == 12.5 and parse_speed("12.5").profile is None
    assert parse_speed("const:45").profile == SpeedProfile.constant(45.0)
    assert parse_speed("ramp:20:120:30").profile == SpeedProfile.ramp(20.0, 120.0, 30.0)
    assert parse_speed("brake:100:30:6:2").profile == SpeedProfile.brake(100.0, 30.0, 6.0, 2.0)
    assert parse_speed("pwl:0:20,10:60").profile == SpeedProfile.piecewise([(0.0, 20.0), (10.0, 60.0)])
    for bad in ("ramp:1:2", "brake:20:30:5", "pwl:5:20,1:30", "const:0.5", "x", "ramp:20:nan:3"):
        with pytest.raises(ConfigError, match="speed"):
            parse_speed(bad)


# ------------------------------------------------------------------------------------------ the road
@pytest.mark.parametrize("surface", ["random", "bump"])
def test_rear_wheel_sees_the_front_road_where_the_front_was(surface):
    """Independent of the profile's own position/time_at: the front's samples, a trapezoid integral of the
    sampled speed, and linear interpolation for the time at which the front was at s - L."""
    L = 2.8
    prof = SpeedProfile.piecewise([(0.0, 20.0), (4.0, 120.0), (6.0, 120.0), (8.0, 40.0)])
    surf = RandomRoad.generate("C", speed=12.5, duration=30.0, seed=3) if surface == "random" else \
        Bump(start_time=2.5, speed=prof.initial_speed)
    front = DrivenRoad(surf, prof)
    rear = front.behind(L)
    tg = np.linspace(-1.0, 10.0, 1_100_001)         # 10 us grid; the profile's knots are on it
    vg = prof.speed(tg)
    sg = np.concatenate([[0.0], np.cumsum(0.5 * (vg[1:] + vg[:-1]) * np.diff(tg))])
    sg -= np.interp(0.0, tg, sg)
    t = np.linspace(0.5, 10.0, 400)
    s_now = np.interp(t, tg, sg)
    t_front = np.interp(s_now - L, sg, tg)          # when the front was where the rear is now
    z_rear = rear.displacement(t)
    z_front_then = front.displacement(t_front)
    assert np.max(np.abs(z_rear - z_front_then)) < 1e-9
    assert np.max(np.abs(z_rear)) > 1e-3             # the comparison saw a road
    # the road velocity: the same surface slope, times this speed (chain rule: dz/dt = dz/ds v)
    v_rear = rear.velocity(t)
    v_front_then = front.velocity(t_front)
    inside = np.abs(v_front_then) > 0                # off the bump, both are 0
    if surface == "random":   # not within 1 um of a knot, where the interpolated time may fall on its other side
        pos = (s_now - L - surf.x_start) / surf.dx
        inside &= np.abs(pos - np.round(pos)) * surf.dx > 1e-6
    ratio = prof.speed(t[inside]) / prof.speed(t_front[inside])
    np.testing.assert_allclose(v_rear[inside], v_front_then[inside] * ratio, rtol=1e-6)
    # wheel_inputs uses the rear's own road for a driven road
    w = wheel_inputs(front, t, wheelbase=L)
    assert np.array_equal(w.zrr, z_rear) and np.array_equal(w.dzrf, front.velocity(t))


def test_driven_random_road_is_the_constant_speed_road_in_space():
    """The spatial profile of a seed is the same whatever the speed (the ISO 8608 road is spatial): at a constant
    speed the driven road equals the constant-speed RandomRoad of that seed, height for height."""
    v = 25.0
    flat = RandomRoad.generate("B", speed=v, duration=8.0, seed=4)
    driven = DrivenRoad.for_run("random", SpeedProfile((0.0,), (v,)), 7.0, road_class="B", seed=4)
    t = np.linspace(0.0, 7.0, 3001)
    assert np.max(np.abs(driven.displacement(t) - flat.displacement(t))) < 1e-12
    assert np.max(np.abs(driven.velocity(t) - flat.velocity(t))) < 1e-9


# ------------------------------------------------------------------------------------------ the plant
def _run_plant(vehicle, road, n, Ts=1e-3, umax=1500.0, force=None, max_substep=2.5e-4):
    p = PlantEmulator(vehicle, road, DelaySchedule(kind="constant", mean=5e-3), Ts, umax, max_substep=max_substep)
    xs = []
    for k in range(n):
        p.sample()
        p.command(k, force(k) if force else (0.0, 0.0))
        p.advance()
        xs.append(p.x.copy())
    return np.array(xs)


@pytest.mark.parametrize("surface", ["random", "bump"])
def test_plant_on_a_driven_road_at_constant_speed_equals_the_constant_delay_road(cfg, surface):
    v = cfg.vehicle
    if surface == "random":
        flat = RandomRoad.generate("C", speed=v.speed, duration=3.0, seed=2)
        driven = DrivenRoad(flat, SpeedProfile((0.0,), (v.speed,)))
    else:
        flat = Bump(speed=v.speed)
        driven = DrivenRoad(flat, SpeedProfile((0.0,), (v.speed,)))

    def force(k):
        return (300.0 * math.sin(k / 37.0), -250.0 * math.cos(k / 23.0))

    a, b = _run_plant(v, flat, 2000, force=force), _run_plant(v, driven, 2000, force=force)
    scale = np.abs(a).max(axis=0)
    assert np.max(np.abs(a - b) / scale) < 1e-9


@pytest.mark.parametrize("profile", [SpeedProfile.ramp(20.0, 120.0, 1.5), SpeedProfile.brake(100.0, 30.0, 6.0)],
                         ids=["ramp", "brake"])
def test_plant_at_varying_speed_agrees_with_an_ode_solution(cfg, profile):
    """The bump at a changing speed: the plant's integrator against scipy's (zero force; the inputs are
    DrivenRoad's road velocities under each wheel)."""
    v = cfg.vehicle
    front = DrivenRoad(Bump(start_time=0.3, speed=profile.initial_speed), profile)
    rear = front.behind(v.wheelbase)
    n = 1500
    car = half_car(v)
    A, B1 = car.A, car.B1

    def rhs(t, x):
        return A @ x + B1 @ np.array([front.velocity1(t), rear.velocity1(t)])

    edges = sorted({0.0, n * 1e-3, *front.breakpoint_list(0.0, n * 1e-3), *rear.breakpoint_list(0.0, n * 1e-3)})
    x = np.zeros(8)
    ref_t, ref_x = [], []
    for ta, tb in zip(edges[:-1], edges[1:]):   # one solve per smooth piece (the inputs' kinks are the edges)
        if tb - ta < 1e-12:
            continue
        sol = solve_ivp(rhs, (ta, tb), x, method="DOP853", rtol=1e-12, atol=1e-14, dense_output=True, max_step=2e-4)
        for k in range(math.floor(ta * 1e3) + 1, math.floor(tb * 1e3) + 1):
            if ta < k * 1e-3 <= tb:
                ref_t.append(k * 1e-3)
                ref_x.append(sol.sol(k * 1e-3))
        x = sol.y[:, -1]
    ref = np.array(ref_x)
    idx = np.round(np.array(ref_t) * 1e3).astype(int) - 1
    scale = np.abs(ref).max(axis=0)
    assert np.abs(ref).max() > 1e-3
    # the smooth bump is integrated in first-order-hold sub-steps (local error third order in the sub-step): the
    # plant converges to the ODE solution, second order globally (measured 3.2e-6 at 0.25 ms, 1.3e-7 at 50 us)
    err = {h: np.max(np.abs(_run_plant(v, front, n, max_substep=h)[idx] - ref) / scale) for h in (2.5e-4, 5e-5)}
    print(f"max relative state error {err}")
    assert err[5e-5] < 5e-7 and err[2.5e-4] / err[5e-5] > 10


# ------------------------------------------------------------------------------------------ constant speed: as before
def _masked_asc(text: str) -> str:
    """The CAN log with its wall-clock dates and, in PlantSensors (0x110), the bytes that the new VehicleSpeed
    signal changes masked: the CRC (byte 0) and VehicleSpeed (bytes 42-43)."""
    out = []
    for ln in text.splitlines():
        if ln.startswith("date ") or ln.startswith("Begin Triggerblock"):
            out.append("<date>")
            continue
        f = ln.split()
        if len(f) > 5 and f[1] == "CANFD" and f[4] == "110":
            i = f.index("48", 5)
            for j in (0, 42, 43):
                f[i + 1 + j] = "XX"
            ln = " ".join(f)
        out.append(ln)
    return "\n".join(out)


#: sha256 of signals.csv and of the masked can.asc of a 1 s run of Controller I (tests/data gain) at the
#: configuration's speed, written by the code before VehicleSpeed and speed profiles (main at c226b75)
BEFORE = {
    "bump": ("4eb695db3fd0f0ff6c4df0a10b9da7281f6c01b3b53ab6c97c56b33aef25ec5c",
             "d9e2d4949971e899476f4b4e42b756ee6066ae786b105b6da01ffe7190c3eb0e"),
    "random": ("afd8ff48462de95772f0a8516ec53023a1fba2856b898a54c68782447e99f06c",
               "247d24147463d77571115148ee4175e6c8572da52ca600f77d400b76bfcefa3a"),
}


@pytest.mark.parametrize("road", ["bump", "random"])
def test_constant_speed_runs_are_byte_identical_to_before(tmp_path, road):
    runs = {}
    for label, extra in (("default", {}), ("const45", {"speed_profile": SpeedProfile.constant(45.0)})):
        res = run_scenario(Scenario(controller=str(GAIN_I), road=road, duration=1.0, label="I", **extra),
                           runs_dir=tmp_path, name=label)
        runs[label] = (res.files["signals"].read_bytes(), res.files["can_log"].read_text())
    sig, asc = runs["default"]
    assert hashlib.sha256(sig).hexdigest() == BEFORE[road][0]
    assert hashlib.sha256(_masked_asc(asc).encode()).hexdigest() == BEFORE[road][1]
    assert runs["const45"][0] == sig and _masked_asc(runs["const45"][1]) == _masked_asc(asc)
    # the bytes masked above: VehicleSpeed = 45.00 km/h in every PlantSensors frame
    speed_bytes = set()
    for ln in asc.splitlines():
        f = ln.split()
        if len(f) > 5 and f[1] == "CANFD" and f[4] == "110":
            i = f.index("48", 5)
            speed_bytes.add((f[i + 43], f[i + 44]))
    assert speed_bytes == {("94", "11")}          # 0x1194 = 4500 x 0.01 km/h


# ------------------------------------------------------------------------------------------ VehicleSpeed on CAN
def test_vehicle_speed_round_trips_through_cantools_and_the_codec():
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    msg = db.get_message_by_name("PlantSensors")
    sig = msg.get_signal_by_name("VehicleSpeed")
    assert (sig.start, sig.length, sig.byte_order, sig.is_signed, sig.scale, sig.offset, sig.minimum, sig.maximum,
            sig.unit) == (336, 16, "little_endian", False, 0.01, 0, 0, 655.35, "km/h")
    assert "ESC/ABS" in sig.comment and "gain schedule" in sig.comment
    tx, lean, rx = Codec(), Codec(), Codec()
    rng = np.random.default_rng(5)
    for k, kmh in enumerate([0.0, 0.01, 45.0, 72.0, 119.99, 655.35, *rng.uniform(0, 655.35, 50)]):
        x = rng.normal(0, 0.01, 8)
        frame = PlantSensors.from_states(x, 0.1, k, float(kmh))
        m = tx.encode(frame)
        # the lean path (values without the dataclass) gives the same bytes, counter and CRC included
        assert lean.encode_values("PlantSensors", PlantSensors.values_from_states(x, 0.1, k, float(kmh))).data == m.data
        raw = msg.decode(bytes(m.data), scaling=False)
        assert raw["VehicleSpeed"] == round(kmh / 0.01)
        assert msg.decode(bytes(m.data))["VehicleSpeed"] == pytest.approx(round(kmh / 0.01) * 0.01, abs=1e-9)
        # the codec's decode: the typed frame with the speed at 0.01 km/h, the other fields as without it
        d = rx.decode(m)
        assert d.valid and d.value.vehicle_speed_kmh == round(kmh / 0.01) / 100
        assert d.value.sample_step == k and d.value.road_vel_f == 0.1
        # cantools re-encodes the same payload from its own decode
        assert bytes(msg.encode(dict(raw), scaling=False)) == bytes(m.data)
    with pytest.raises(Exception, match="VehicleSpeed"):
        tx.encode(PlantSensors.from_states(np.zeros(8), 0.0, 0, 700.0))


@pytest.mark.parametrize("speed", [None, 20.0], ids=["45kmh", "72kmh"])
def test_compiled_engine_sends_the_speed_as_the_python_nodes(tmp_path, speed):
    from hil.fastlock import run_compiled

    sc = Scenario(controller=str(GAIN_I), road="random", duration=0.5, label="I", speed=speed)
    a = run_scenario(sc, runs_dir=tmp_path, name="nodes", plant_impl="c", firmware_impl="c")   # the engine's twins
    b = run_compiled(sc, runs_dir=tmp_path, name="compiled")
    assert a.files["signals"].read_bytes() == b.files["signals"].read_bytes()
    la, lb = (r.files["can_log"].read_text().splitlines() for r in (a, b))
    assert [ln for ln in la if not ln.startswith(("date", "Begin"))] == \
        [ln for ln in lb if not ln.startswith(("date", "Begin"))]
    import can

    kmh = 45.0 if speed is None else speed * 3.6
    msg = Codec().db.get_message_by_name("PlantSensors")
    seen = {msg.decode(bytes(m.data))["VehicleSpeed"] for m in can.ASCReader(str(b.files["can_log"]))
            if m.arbitration_id == msg.frame_id}
    assert len(seen) == 1 and seen.pop() == pytest.approx(kmh, abs=1e-9)


@pytest.mark.parametrize("name, make", [
    ("ramp-random", lambda: DrivenRoad.for_run("random", SpeedProfile.ramp(20, 120, 2), 3.0, road_class="C", seed=2)),
    ("brake-bump", lambda: DrivenRoad(Bump(start_time=0.3, speed=100 * KMH), SpeedProfile.brake(100, 30, 6))),
    ("pwl-random", lambda: DrivenRoad.for_run("random", SpeedProfile.piecewise([(0, 30), (1, 30), (2, 90), (2.5, 40)]),
                                              3.0, road_class="B", seed=5)),
], ids=lambda v: v if isinstance(v, str) else "")
def test_compiled_plant_integrates_a_driven_road_as_the_python_one(cfg, name, make):
    """The compiled core's driven road (PC_ROAD_DRIVEN): the modal state equals the Python emulator's bit for bit
    at every step, the front road velocity it reports too."""
    from hil.cplant import CPlantEmulator

    road = make()
    c, p = (cls(cfg.vehicle, road, DelaySchedule(), 1e-3, 1500.0) for cls in (CPlantEmulator, PlantEmulator))
    for k in range(2500):
        a, b = c.sample_row(), p.sample_row()
        assert a[1] == b[1]
        u = (400.0 * math.sin(k / 30), -300.0 * math.cos(k / 17))
        c.command(k, u)
        p.command(k, u)
        c.advance()
        p.advance()
        assert np.array_equal(c.modal_state()[0], p.modal_state()[0]), k
    assert np.max(np.abs(p.x)) > 1e-4
    assert np.array_equal(c.speed_kmh_steps(2500), p.speed_kmh_steps(2500))


def test_compiled_engine_runs_a_varying_speed_as_the_nodes(tmp_path):
    from hil.fastlock import run_compiled

    sc = Scenario(controller=str(GAIN_I), road="random", road_class="C", duration=3.0, label="I",
                  speed_profile=SpeedProfile.ramp(20.0, 120.0, 2.0, start=0.5))
    a = run_scenario(sc, runs_dir=tmp_path, name="nodes", plant_impl="c", firmware_impl="c")
    b = run_compiled(sc, runs_dir=tmp_path, name="compiled")
    assert a.files["signals"].read_bytes() == b.files["signals"].read_bytes()
    la, lb = (r.files["can_log"].read_text().splitlines() for r in (a, b))
    assert [ln for ln in la if not ln.startswith(("date", "Begin"))] == \
        [ln for ln in lb if not ln.startswith(("date", "Begin"))]
    assert a.metrics["ride"] == b.metrics["ride"]
    # the Python plant and the replica: the same speeds on CAN, the same ride to rounding
    import can

    c = run_scenario(sc, runs_dir=tmp_path, name="python")
    msg = Codec().db.get_message_by_name("PlantSensors")

    def speeds(r):
        return [(msg.decode(bytes(m.data))["SampleStep"], msg.decode(bytes(m.data))["VehicleSpeed"])
                for m in can.ASCReader(str(r.files["can_log"])) if m.arbitration_id == msg.frame_id]

    assert speeds(c) == speeds(b) and len(speeds(b)) == 3000
    assert c.metrics["ride"]["rms_d2zc"] == pytest.approx(b.metrics["ride"]["rms_d2zc"], rel=1e-9)


def test_varying_speed_frames_carry_the_profile(tmp_path):
    import can

    prof = SpeedProfile.ramp(20.0, 120.0, 1.0)
    res = run_scenario(Scenario(controller=str(GAIN_I), road="random", duration=1.0, label="I", speed_profile=prof),
                       runs_dir=tmp_path, name="r")
    msg = Codec().db.get_message_by_name("PlantSensors")
    got = [(msg.decode(bytes(m.data))["SampleStep"], msg.decode(bytes(m.data))["VehicleSpeed"])
           for m in can.ASCReader(str(res.files["can_log"])) if m.arbitration_id == msg.frame_id]
    assert len(got) == 1000
    for k, kmh in got:
        assert kmh == pytest.approx(round(float(prof.speed(k * 1e-3)) * 3.6, 2), abs=1e-9)
    assert res.metrics["scenario"]["speed_profile"]["label"] == "ramp20-120"
    # signals.csv of a varying speed: the speed column last, and the rear road velocity of the rear's own road
    from hil.outputs import SIGNAL_COLUMNS, SPEED_COLUMN

    header = res.files["signals"].read_text().splitlines()[0].split(",")
    assert header == [*SIGNAL_COLUMNS, SPEED_COLUMN]
    data = np.loadtxt(res.files["signals"], delimiter=",", skiprows=1)
    t = data[:, 0]
    np.testing.assert_array_equal(data[:, -1], np.asarray(prof.speed(t)) * 3.6)
    cfg = load_config()
    front = DrivenRoad.for_run("random", prof, 1.0, road_class="B", seed=1, reference_speed=cfg.vehicle.speed)
    rear = front.behind(cfg.vehicle.wheelbase)
    np.testing.assert_array_equal(data[:, header.index("road_vel_f")], front.velocity(t))
    np.testing.assert_array_equal(data[:, header.index("road_vel_r")], rear.velocity(t))
    assert not np.array_equal(rear.velocity(t), front.velocity(t - cfg.vehicle.preview_delay))


# ------------------------------------------------------------------------------------------ varying-speed HIL runs
#: (road class, profile, duration): the issue's drive scenarios -- accelerating 20 -> 120 km/h, and braking
#: 100 -> 30 km/h at 6 m/s^2 from t = 5 s
DRIVES = [("B", "ramp:20:120:20", 20.0), ("C", "ramp:20:120:20", 20.0), ("B", "brake:100:30:6:5", 12.0),
          ("C", "brake:100:30:6:5", 12.0)]


@pytest.mark.slow
@pytest.mark.parametrize("road_class, spec, duration", DRIVES, ids=[f"{c}-{s.split(':')[0]}" for c, s, _ in DRIVES])
def test_varying_speed_hil_run_completes_with_the_requirements_checked(tmp_path, road_class, spec, duration,
                                                                       record_property):
    """Controller I (the fixed 45 km/h design) over class B and C roads at a varying speed: the run completes
    and the requirements are checked (the ride metrics' violation counts of suspension deflection, tyre load
    and actuator force) and reported.  On class B all hold; on class C above about 90 km/h the fixed gain lets
    the rear tyre load exceed its static load for some samples (what the speed-scheduled controller is for):
    deflection and force hold there too, the tyre-load count is reported (docs/hil.md has the figures)."""
    prof = parse_speed(spec).profile
    res = run_scenario(Scenario(controller=str(GAIN_I), road="random", road_class=road_class, seed=1,
                                duration=duration, label="I", speed_profile=prof), runs_dir=tmp_path, name="run")
    ride = res.metrics["ride"]
    assert not res.partial and res.steps == round(duration * 1000)
    for key in ("deflection_violations", "tyre_load_violations", "force_violations", "peak_deflection_ratio",
                "peak_tyre_load_ratio", "rms_d2zc", "rms_d2phi"):
        record_property(key, ride[key])
    print(f"{road_class} {spec}: violations deflection {ride['deflection_violations']}, tyre "
          f"{ride['tyre_load_violations']}, force {ride['force_violations']}; peak ratios deflection "
          f"{ride['peak_deflection_ratio']}, tyre {ride['peak_tyre_load_ratio']}; RMS d2zc {ride['rms_d2zc']:.4f}")
    assert ride["deflection_violations"] == [0, 0]
    assert ride["force_violations"] == [0, 0]
    if road_class == "B":
        assert ride["tyre_load_violations"] == [0, 0]
        assert max(ride["peak_tyre_load_ratio"]) < 1.0
