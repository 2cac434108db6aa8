"""The compiled lockstep engine (:mod:`hil.fastlock`): the same run as :func:`hil.runner.run_scenario`,
byte for byte (signals, CAN frames, metrics, faults), its fault fates equal to the injector's, a 30 s
soak with every check holding and flat memory, and its refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from can_bus.codec import Codec
from can_bus.frames import PlantSensors, PlantStatus
from hil.engine import format_g17, write_signals_csv_c
from hil.fastlock import delay_arrays, run_compiled
from hil.fates import precompute_fates
from hil.faults import parse_faults
from hil.injector import FaultInjector
from hil.outputs import INT_COLUMNS, SIGNAL_COLUMNS, write_signals_csv
from hil.plant import DelaySchedule
from hil.runner import run_scenario
from hil.scenario import Scenario, parse_delay
from studies.campaign import run_soak
from suspension_core.errors import ConfigError

GAIN = Path(__file__).parent / "data" / "gain_pang2019_I.json"
#: every fault kind, dense: lost, corrupted, repeated, burst, silenced, out-of-range frames, restarts
#: (two close together), lost commands, babbling nodes at three bus shares (sensor and command starvation)
FAULTS = ("loss:0.05,crc:0.05,repeat:0.05,burst:0.3:0.02,silence:0.5:0.01,oor:0.7:0.003,restart:0.2,restart:0.25,"
          "restart:0.9,cmdloss:0.05,babble:0.1:0.02,babble:0.4:0.03:0.8,babble:0.8:0.01:0.5,babble:1.1:0.02:0.3,babble:1.2:0.003")
#: metrics keys that differ by construction (the engine's timing, the run folder's name)
_OWN = ("timing", "run_id")


def _scenario(road: str, duration: float = 1.3, delay: str = "sine") -> Scenario:
    return Scenario(controller=GAIN, road=road, duration=duration, delay=parse_delay(delay, seed=4), label="I", seed=3)


def _pair(cfg, tmp_path: Path, road: str, faults: str | None, delay: str = "sine", **ref):
    sc = _scenario(road, delay=delay)
    plan = parse_faults(faults, seed=5) if faults else None
    kw = dict(firmware_impl="c", plant_impl="c") | ref
    a = run_scenario(sc, config=cfg, runs_dir=tmp_path, name="ref", faults=plan, **kw)
    b = run_compiled(sc, config=cfg, runs_dir=tmp_path, name="fast", faults=plan)
    return a, b


def _metrics(res) -> dict:
    return json.loads(res.files["metrics"].read_text())


def _asc_body(res) -> list[str]:
    """The ASC log's lines but the two header dates (the run's wall-clock start)."""
    return [ln for ln in res.files["can_log"].read_text().splitlines()
            if not ln.startswith(("date ", "Begin Triggerblock"))]


@pytest.mark.parametrize("road, faults, delay", [("random", None, "sine"), ("bump", None, "sine"),
                                                 ("random", FAULTS, "sine"), ("random", FAULTS, "random:5:10")])
def test_compiled_run_equals_run_scenario(cfg, tmp_path, road, faults, delay):
    ref, fast = _pair(cfg, tmp_path, road, faults, delay)
    assert ref.steps == fast.steps == 1300 and not fast.partial
    # every signal of every step, byte for byte
    assert ref.files["signals"].read_bytes() == fast.files["signals"].read_bytes()
    # every frame on the bus (but the header's wall-clock dates)
    logs = [_asc_body(r) for r in (ref, fast)]
    assert len(logs[0]) > 2500
    assert logs[0] == logs[1]
    mr, mf = _metrics(ref), _metrics(fast)
    assert set(mr) == set(mf)
    for key in set(mr) - set(_OWN):
        assert mr[key] == mf[key], key
    assert mf["e2e"]["ctrl_status_frame"] == mr["e2e"]["ctrl_status_frame"] is not None
    assert set(mr["timing"]) <= set(mf["timing"])
    assert mf["timing"]["engine"] == "compiled" and mf["timing"]["steps"] == 1300
    if faults:
        fi = mf["faults_injected"]
        c = fi["counts"]
        # every kind was injected, and the firmware saw it
        for kind in ("lost", "burst_lost", "silenced", "crc_corrupted", "repeated", "out_of_range", "cmd_lost",
                     "babble_steps", "starved_sensors", "starved_cmd"):
            assert c[kind] > 0, kind
        assert c["restarts"] == 3 and len(fi["firmware_before_restart"]) == 3
        assert fi == mr["faults_injected"]
        assert mf["e2e"]["plant"]["actuator_counter_jumps"] > 0 and mf["e2e"]["plant"]["foreign_frames"] > 0


def test_compiled_run_matches_the_python_plant_and_replica(cfg, tmp_path):
    """run_scenario's defaults (the Python plant, the replica): the frames, commands, modes and counters
    are equal; the floats of the states agree to a few ulps of each column's scale."""
    ref, fast = _pair(cfg, tmp_path, "random", FAULTS, firmware_impl="replica", plant_impl="python")
    a, b = (np.loadtxt(r.files["signals"], delimiter=",", skiprows=1) for r in (ref, fast))
    cols = [SIGNAL_COLUMNS.index(c) for c in ("u_cmd_f", "u_cmd_r", "mode", "sat_f", "sat_r", "t", "tau")]
    assert np.array_equal(a[:, cols], b[:, cols])
    scale = np.abs(a).max(axis=0)
    assert np.all(np.abs(a - b) <= 2e-15 * np.maximum(scale, 1e-300))
    logs = [_asc_body(r) for r in (ref, fast)]
    assert logs[0] == logs[1]
    mr, mf = _metrics(ref), _metrics(fast)
    assert mr["e2e"] == mf["e2e"] and mr["faults_injected"] == mf["faults_injected"]


def test_fates_equal_the_injectors(cfg):
    """precompute_fates against a FaultInjector stepped over the same run (restarts after each step, as
    the runner does): every sensor fate, every count, the corrupted bytes, the loss runs; and the
    counts of a prefix (an interrupted run)."""
    plan = parse_faults(FAULTS, seed=9)
    n, Ts = 1300, 1e-3
    codec = Codec()
    inj = FaultInjector(plan, codec, Ts, n, cfg.can)
    table = precompute_fates(plan, Ts, n, cfg.can)
    flips = {}
    prefix = None
    for k in range(n):
        msgs = []
        if k % 10 == 0:
            msgs.append(codec.encode(PlantStatus(step=k, delay_us=7500, sat_front=False, sat_rear=False)))
        sensor = codec.encode(PlantSensors.from_states([1e-3 * (k % 7)] * 8, 0.1, k))
        msgs.append(sensor)
        out, _sent = inj.apply(k, msgs)
        if inj.sensor_fate[k] == 2:
            flips[k] = bytes(a ^ b for a, b in zip(out[-1].data, sensor.data))
        assert (any(m.arbitration_id == 0x210 for m in out)) == bool(k % 10 == 0 and table.status_sent[k])
        assert len(inj.babble_out) == table.babble_frames[k]
        inj.restart_at(k)
        if k == 700:
            prefix = (dict(inj.counts), inj.loss_runs, inj.longest_loss_run)
    assert bytes(inj.sensor_fate) == table.sensor_fate.tobytes()
    side = [k for k in inj.counts if k not in ("cmd_lost", "starved_cmd", "starved_ctrl_status")]
    assert {k: inj.counts[k] for k in side} == {k: table.counts[k] for k in side}
    assert (inj.loss_runs, inj.longest_loss_run) == (table.loss_runs, table.longest_loss_run)
    assert len(flips) == table.counts["crc_corrupted"] > 10
    for k, x in flips.items():
        want = bytearray(48)
        want[table.crc_byte[k]] = table.crc_mask[k]
        assert x == bytes(want), k
    assert table.restart_steps == tuple(sorted(inj.restart_steps))
    assert table.counts_upto(n) == (table.counts, table.loss_runs, table.longest_loss_run)
    counts, runs, longest = table.counts_upto(701)
    assert ({k: counts[k] for k in side}, runs, longest) == ({k: prefix[0][k] for k in side}, prefix[1], prefix[2])
    # the command path's draws are the injector's
    r = np.random.default_rng([plan.seed, 1])
    assert np.array_equal(table.cmd_lost, np.array([r.random() < plan.cmd_loss for _ in range(n)]))


def test_fates_refuse_what_the_injector_refuses(cfg):
    for spec in ("burst:5:0.01", "restart:2", "babble:0.1:0.0001"):
        plan = parse_faults(spec)
        with pytest.raises(ConfigError) as a:
            FaultInjector(plan, Codec(), 1e-3, 1000, cfg.can)
        with pytest.raises(ConfigError) as b:
            precompute_fates(plan, 1e-3, 1000, cfg.can)
        assert str(a.value) == str(b.value)


@pytest.mark.parametrize("delay", ["sine", "zero", "constant:12", "random:5:10"])
def test_delay_arrays_equal_the_scalar_schedule(delay):
    d = parse_delay(delay, seed=7)
    tau, arr, random = delay_arrays(d, 1e-3, 3000, check_every=1)
    assert random == (d.kind == "random")
    assert np.array_equal(tau, [d.tau(k * 1e-3) for k in range(3000)])
    rng = np.random.default_rng(d.seed)
    want = [d.arrival(k * 1e-3, rng) - (k * 1e-3 if random else 0.0) for k in range(3000)]
    assert np.allclose(arr, want, rtol=0, atol=1e-15) if random else np.array_equal(arr, want)
    if random:   # the m-th command's delay: exactly the plant's m-th draw
        rng = np.random.default_rng(d.seed)
        assert np.array_equal(arr, [float(rng.uniform(d.lo, d.hi)) for _ in range(3000)])


def test_engine_cantools_ranges_are_the_codecs():
    """The engine packs and range-checks with cantools' C (node Plant): its *_is_in_phys_range is the codec's
    [minimum, maximum] test (NaN and infinities refused) and its *_is_in_range the codec's raw range, for every
    data signal of every frame; its field order is the frame dataclass's."""
    import ctypes
    import math

    from cantools.database.can.c_source import camel_to_snake_case

    from can_bus.layout import frame_layout
    from hil.engine import engine_fields, load_library

    lib, codec = load_library(), Codec()
    kinds = {"PlantStatus": 0, "PlantSensors": 1, "CtrlStatus": 3, "ActuatorCmd": 4}
    for name, kind in kinds.items():
        msg = codec.db.get_message_by_name(name)
        lay = frame_layout(msg)
        assert engine_fields(kind) == tuple(camel_to_snake_case(s.signal) for s in lay.signals)
        for s in lay.signals:
            base = f"suspension_{camel_to_snake_case(name)}_{camel_to_snake_case(s.signal)}"
            phys = getattr(lib, f"{base}_is_in_phys_range")
            phys.restype, phys.argtypes = ctypes.c_bool, [ctypes.c_double]
            for v, ok in ((s.minimum, True), (s.maximum, True), (math.nextafter(s.minimum, -math.inf), False),
                          (math.nextafter(s.maximum, math.inf), False), (math.nan, False), (math.inf, False),
                          (-math.inf, False), (0.5 * (s.minimum + s.maximum), True)):
                assert phys(v) == ok, (name, s.signal, v)
            bits = next(b for b in (8, 16, 32, 64) if s.length <= b)
            ctype = getattr(ctypes, f"c_{'' if s.signed else 'u'}int{bits}")
            tmin, tmax = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if s.signed else (0, (1 << bits) - 1)
            raw = getattr(lib, f"{base}_is_in_range")
            raw.restype, raw.argtypes = ctypes.c_bool, [ctype]
            for r in (r for r in {tmin, s.lo - 1, s.lo, s.hi, s.hi + 1, tmax} if tmin <= r <= tmax):
                assert raw(r) == (s.lo <= r <= s.hi), (name, s.signal, r)


def test_csv_writer_equals_write_signals_csv(tmp_path):
    rng = np.random.default_rng(1)
    data = rng.standard_normal((500, len(SIGNAL_COLUMNS))) * 10.0 ** rng.integers(-20, 20, (500, len(SIGNAL_COLUMNS)))
    data[:5, :4] = [[0.0, -0.0, np.inf, -np.inf], [np.nan, 1e300, 5e-324, 1.0], [0.1, 1 / 3, 2.0 ** 60, -1e-7],
                    [123456789.0, 1e16, 1e17, 9.999999999999999e22], [-2.5, 0.5, 1e-5, 100.0]]
    ints = [SIGNAL_COLUMNS.index(c) for c in ("sat_f", "sat_r", "mode")]
    data[:, ints] = rng.integers(-1, 3, (500, 3))
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    write_signals_csv(a, SIGNAL_COLUMNS, data, ("sat_f", "sat_r", "mode"))
    write_signals_csv_c(b, data, SIGNAL_COLUMNS, INT_COLUMNS)
    assert a.read_bytes() == b.read_bytes()
    write_signals_csv_c(b, np.zeros((0, len(SIGNAL_COLUMNS))), SIGNAL_COLUMNS, INT_COLUMNS)
    write_signals_csv(a, SIGNAL_COLUMNS, np.zeros((0, len(SIGNAL_COLUMNS))))
    assert a.read_bytes() == b.read_bytes()


def test_g17_formatter_equals_python():
    """The CSV's fast "%.17g" (long double with exact powers of ten, snprintf near ties) on random bit
    patterns, wide magnitudes, decimal near-ties, powers of ten and their neighbours, subnormals."""
    rng = np.random.default_rng(2)
    bits = rng.integers(0, 2 ** 64 - 1, 100_000, dtype=np.uint64, endpoint=True).view(np.float64)
    p10 = 10.0 ** np.arange(-30, 31)
    v = np.concatenate([bits[np.isfinite(bits)], rng.standard_normal(100_000) * 10.0 ** rng.integers(-25, 25, 100_000),
                        np.round(rng.standard_normal(50_000) * 1e6) / 10.0 ** rng.integers(0, 20, 50_000),
                        p10, np.nextafter(p10, 0), np.nextafter(p10, np.inf), 2.0 ** np.arange(-80, 80),
                        np.arange(-200, 200) * 0.5, [5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1]])
    got = format_g17(v)
    want = ["%.17g" % x for x in v.tolist()]   # noqa: UP031 - printf's own format is the oracle
    assert [(x, g) for x, g, w in zip(v.tolist(), got, want) if g != w] == []


def test_interrupted_run_is_the_runners_partial_run(cfg, tmp_path):
    """KeyboardInterrupt from on_sample after 600 steps = run_scenario interrupted after step 600."""
    sc = _scenario("random")
    plan = parse_faults(FAULTS, seed=5)

    def stop_fast(k, n):
        if k == 600:
            raise KeyboardInterrupt

    def stop_ref(k, n):
        if k + 1 == 600:
            raise KeyboardInterrupt

    fast = run_compiled(sc, config=cfg, runs_dir=tmp_path, name="fast", faults=plan, on_sample=stop_fast,
                        sample_every=200)
    ref = run_scenario(sc, config=cfg, runs_dir=tmp_path, name="ref", faults=plan, on_step=stop_ref,
                       firmware_impl="c", plant_impl="c")
    assert fast.partial and ref.partial and fast.steps == ref.steps == 600
    assert ref.files["signals"].read_bytes() == fast.files["signals"].read_bytes()
    mr, mf = _metrics(ref), _metrics(fast)
    assert mr["faults_injected"] == mf["faults_injected"] and mr["e2e"] == mf["e2e"]


def test_compiled_soak_30s(cfg, tmp_path):
    samples = []
    s = run_soak(cfg, GAIN, duration=30.0, runs_dir=tmp_path, sample_s=5.0, engine="compiled",
                 on_sample=lambda t, r, us: samples.append((t, r, us)))
    assert s.engine == "compiled" and s.simulated_s == 30.0
    assert [t for t, _r, _u in samples] == [5.0 * i for i in range(1, 7)]
    bad = [(c.name, c.detail) for c in s.case.checks if c.ok is False]
    assert not bad
    names = {c.name: c.ok for c in s.case.checks}
    assert names["counted"] and names["fail_safe"] and names["completed"]
    fi = s.case.figures["injected"]
    assert fi["burst_lost"] > 0 and fi["silenced"] > 0 and fi["babble_steps"] > 0
    assert fi["crc_corrupted"] > 0 and fi["cmd_lost"] > 0
    assert abs(s.rss_growth_mb) < 3.0
    assert s.loop_wall_s is not None and s.simulated_s / s.loop_wall_s > 100.0


@pytest.mark.parametrize("kw, match", [
    (dict(mode="realtime"), "mode 'realtime'"),
    (dict(bus="socketcan:vcan0", firmware="inprocess"), "firmware placement 'inprocess' over 'socketcan:vcan0'"),
    (dict(bus="socketcan:vcan0", faults=parse_faults("loss:0.1")), "faults over 'socketcan:vcan0'"),
    (dict(firmware="process"), "firmware placement 'process'"),
    (dict(firmware_impl="replica"), "firmware implementation 'replica'"),
    (dict(plant_impl="python"), "plant implementation 'python'"),
    (dict(sample_every=0), "sample_every = 0"),
    (dict(faults="loss:0.1"), "expected a FaultPlan"),
])
def test_refusals(cfg, tmp_path, kw, match):
    with pytest.raises(ConfigError, match=match) as e:
        run_compiled(_scenario("random", 0.1), config=cfg, runs_dir=tmp_path, **kw)
    assert "\n" not in str(e.value)
    assert not any(tmp_path.iterdir())


def test_refusals_of_plans_and_scenarios(cfg, tmp_path):
    with pytest.raises(ConfigError, match="fault injection needs a firmware node"):
        run_compiled(Scenario(duration=0.1), config=cfg, runs_dir=tmp_path, faults=parse_faults("loss:0.1"))
    with pytest.raises(ConfigError, match="starts after the run"):
        run_compiled(_scenario("random", 0.1), config=cfg, runs_dir=tmp_path, faults=parse_faults("burst:1:0.01"))
    with pytest.raises(ConfigError, match="not found"):
        run_compiled(Scenario(controller=tmp_path / "none.json", duration=0.1), config=cfg, runs_dir=tmp_path)
    with pytest.raises(ConfigError, match="soak engine 'fast'"):
        run_soak(cfg, GAIN, duration=10.0, runs_dir=tmp_path, engine="fast")
    assert not any(tmp_path.iterdir())


def test_uncontrolled_run(cfg, tmp_path):
    sc = Scenario(road="bump", duration=1.2)
    ref = run_scenario(sc, config=cfg, runs_dir=tmp_path, name="ref", plant_impl="c")
    fast = run_compiled(sc, config=cfg, runs_dir=tmp_path, name="fast")
    assert ref.files["signals"].read_bytes() == fast.files["signals"].read_bytes()
    assert _asc_body(ref) == _asc_body(fast)
    mr, mf = _metrics(ref), _metrics(fast)
    assert mr["e2e"] == mf["e2e"] and mr["ride"] == mf["ride"] and "firmware" not in mf["e2e"]
    assert DelaySchedule().kind == "sine"


def test_python_engine_soak_still_runs(cfg, tmp_path):
    s = run_soak(cfg, GAIN, duration=10.0, runs_dir=tmp_path, sample_s=5.0, engine="nodes")
    assert s.engine == "nodes" and s.loop_wall_s is None and len(s.us_per_step) == 2
    assert all(c.ok is not False for c in s.case.checks), s.case.checks


def test_soak_cli_engine(tmp_path, capsys):
    from suspension.cli import main

    out = tmp_path / "soak.json"
    assert main(["soak", "--minutes", "0.17", "--gain", str(GAIN), "--runs-dir", str(tmp_path / "runs"),
                 "--out", str(out), "--engine", "compiled"]) == 0
    rec = json.loads(out.read_text())
    assert rec["engine"] == "compiled" and rec["case"]["ok"] and rec["loop_wall_s"] > 0
    assert "soak (compiled engine)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["soak", "--engine", "turbo", "--gain", str(GAIN)])
    assert "invalid choice: 'turbo'" in capsys.readouterr().err


def test_campaign_on_each_engine_gives_the_same_verdicts(cfg, tmp_path):
    """The fault campaign (every case, every check with its details) is the same on the compiled engine, on
    the nodes with the C firmware and on the nodes with the replica: the engines differ in speed only."""
    from studies.campaign import CASES, campaign_markdown, run_campaign

    cases = [c for c in CASES if c.key in ("loss-10", "burst-50ms", "crc", "repeat", "babble", "oor", "restart",
                                           "cmd-loss", "mixed")]
    got = {}
    for engine, impl in (("nodes", "replica"), ("nodes", "c"), ("compiled", None)):
        r = run_campaign(cfg, GAIN, duration=1.6, runs_dir=tmp_path / f"{engine}-{impl}", cases=cases, engine=engine,
                         firmware_impl=impl)
        assert r.ok and r.engine == f"{engine}, {impl or 'c'}"
        got[r.engine] = [(c.case.key, c.behaviour, [(x.name, x.ok, x.detail) for x in c.checks]) for c in r.cases]
        assert ("compiled lockstep engine" if engine == "compiled" else "over the virtual bus") in campaign_markdown(r)
    a, b, c = got.values()
    assert a == b == c
    # the faults tripped it
    assert sum(ok is True for _, _, checks in a for name, ok, _ in checks if name == "fail_safe") >= 5
    with pytest.raises(ConfigError, match="campaign firmware 'replica' with the compiled engine"):
        run_campaign(cfg, GAIN, duration=1.6, runs_dir=tmp_path, cases=cases[:1], engine="compiled",
                     firmware_impl="replica")
    with pytest.raises(ConfigError, match="campaign engine 'turbo': expected one of nodes, compiled"):
        run_campaign(cfg, GAIN, duration=1.6, runs_dir=tmp_path, cases=cases[:1], engine="turbo")
