"""The fault campaign: each fault of :mod:`hil.faults` (and delays beyond the design range) run in the
lockstep HIL, and the firmware's requirements checked against what was injected.

Every case is one :func:`hil.runner.run_scenario` run (Controller I by default, ISO class B road,
lockstep, in-process firmware over the virtual bus).  Its checks, each :class:`Check` either held,
failed (with the figures) or not applicable:

``completed``
    the run finished all its steps; nothing escaped from the firmware or the nodes (an exception is
    caught here and recorded as a failure of this case, the campaign goes on).
``force_limit``
    every ActuatorCmd that reached the plant has ``|ForceF|, |ForceR| <= umax`` (the command itself,
    before the plant's saturation).
``fail_safe``
    each run of at least :data:`~firmware_model.loop.SENSOR_TIMEOUT_TICKS` ticks without a good sensor
    sample (from the injected fates) puts the firmware in FAIL_SAFE at its third tick, and each
    accepted out-of-range frame at its own tick; in FAIL_SAFE the commanded force magnitude never
    grows and reaches 0 N within ``ceil(umax_raw / ramp_raw)`` ticks (0.1 s from umax).
``recovery``
    every return to ACTIVE comes after at least :data:`~firmware_model.loop.RECOVERY_GOOD_FRAMES`
    consecutive good samples, and no later than that plus the E2E window
    (:data:`~firmware_model.loop.E2E_WINDOW_TICKS`, during which old bad frames still count) after the
    last bad tick or after the ramp, whichever is later; a run whose last fault ended long enough
    before its end finishes ACTIVE.
``counted``
    the firmware's counters (CRC errors, repeated counters, counter jumps, lost frames, wrong
    sequences, out-of-range frames, timeout episodes, per segment between restarts) equal what
    :func:`hil.fates.expected_e2e` predicts from the injected fates; the last CtrlStatus frame the
    plant received carries them; the plant's ActuatorCmd monitor counts the lost commands.
``design``
    the four design requirements (suspension deflection and tyre load below their limits, applied
    force within umax: the ride metrics' violation counts are zero).  Reported, and for faults a
    controller cannot be blamed for (a delay beyond its certified range) expected to fail.

:func:`run_soak` is the long run: random faults over minutes of simulated time, with the process's
memory and the stepping speed sampled as it goes.
"""

from __future__ import annotations

import json
import logging
import math
import resource
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_model.loop import (
    E2E_MAX_BAD_FRAMES,
    E2E_WINDOW_TICKS,
    RECOVERY_GOOD_FRAMES,
    SENSOR_TIMEOUT_TICKS,
)
from hil.fates import expected_e2e, unpack_fates
from hil.faults import FaultPlan, parse_faults
from hil.outputs import SIGNAL_COLUMNS, can_log_file, write_json
from hil.runner import run_scenario
from hil.scenario import RunResult, Scenario, parse_delay
from suspension_core.errors import ConfigError
from suspension_core.paths import write_text_atomic

__all__ = [
    "CASES",
    "SOAK_FAULTS",
    "CampaignResult",
    "CaseResult",
    "Check",
    "FaultCase",
    "SoakResult",
    "campaign_markdown",
    "evaluate",
    "run_campaign",
    "run_soak",
    "write_campaign",
]

log = logging.getLogger(__name__)

_COL = {c: i for i, c in enumerate(SIGNAL_COLUMNS)}
_ACTIVE, _FAIL_SAFE = 1, 2
#: counters compared with the oracle (LoopStatus field names)
_COUNTERS = ("crc_errors", "repeated_counters", "counter_jumps", "lost_frames", "wrong_sequence", "out_of_range",
             "timeouts")
#: LoopStatus counter -> CtrlStatus signal
_STATUS_SIGNALS = {"crc_errors": "CrcErrors", "counter_jumps": "CounterJumps",
                   "repeated_counters": "RepeatedCounters", "timeouts": "Timeouts", "out_of_range": "OutOfRange"}


@dataclass(frozen=True)
class FaultCase:
    """One scenario of the campaign.

    Attributes
    ----------
    key : str
        short identifier (run folder, table row).
    title : str
        what is injected, in words.
    faults : str or None
        a :func:`hil.faults.parse_faults` spec (times relative to the run; None: no frame fault).
    delay : str
        the actuator delay (:func:`hil.scenario.parse_delay`).
    design_expected : bool
        whether the design requirements are expected to hold (False for a delay beyond the range the
        controller is certified for).
    """

    key: str
    title: str
    faults: str | None
    delay: str = "sine"
    design_expected: bool = True


#: the standard campaign (times for a run of at least 2 s)
CASES: tuple[FaultCase, ...] = (
    FaultCase("loss-1", "random sensor-frame loss 1 %", "loss:0.01"),
    FaultCase("loss-10", "random sensor-frame loss 10 %", "loss:0.1"),
    FaultCase("burst-5ms", "burst: every plant frame lost for 5 ms", "burst:0.5:0.005"),
    FaultCase("burst-50ms", "burst: every plant frame lost for 50 ms", "burst:0.5:0.05"),
    FaultCase("crc", "corrupted CRC on 2 % of the sensor frames", "crc:0.02"),
    FaultCase("crc-dense", "corrupted CRC on 30 % of the sensor frames", "crc:0.3"),
    FaultCase("repeat", "stale (repeated) counter on 2 % of the sensor frames", "repeat:0.02"),
    FaultCase("silence", "sensor silence 20 ms (PlantStatus still sent)", "silence:0.5:0.02"),
    FaultCase("delay-15ms", "actuator delay 15 ms (beyond tau_max = 10 ms)", None, "constant:15", False),
    FaultCase("delay-30ms", "actuator delay 30 ms (3x tau_max)", None, "constant:30", False),
    FaultCase("babble", "babbling node: ID 0x001 saturating the bus for 50 ms", "babble:0.5:0.05"),
    FaultCase("babble-80", "babbling node taking 80 % of the bus for 50 ms", "babble:0.5:0.05:0.8"),
    FaultCase("oor", "out-of-range sensor value (2 m deflection) for 5 ms", "oor:0.5:0.005"),
    FaultCase("restart", "controller restart (power-on reset) mid-run", "restart:0.5"),
    FaultCase("cmd-loss", "ActuatorCmd loss 5 %", "cmdloss:0.05"),
    FaultCase("mixed", "loss 2 %, CRC 1 %, repeats 1 %, command loss 1 %, a 20 ms burst, a restart",
              "loss:0.02,crc:0.01,repeat:0.01,cmdloss:0.01,burst:1.0:0.02,restart:1.5"),
)

@dataclass(frozen=True)
class Check:
    """One requirement of one case: ``ok`` True (held), False (failed) or None (not applicable)."""

    name: str
    ok: bool | None
    detail: str


@dataclass(frozen=True)
class CaseResult:
    """A case's run and its checks."""

    case: FaultCase
    run_id: str | None
    checks: tuple[Check, ...]
    behaviour: str
    figures: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Every applicable check held (the design check only where it is expected to)."""
        return all(c.ok is not False for c in self.checks if c.name != "design") and \
            (self.check("design").ok is not False or not self.case.design_expected)

    def check(self, name: str) -> Check:
        return next(c for c in self.checks if c.name == name)

    def to_dict(self) -> dict[str, Any]:
        return {"case": asdict(self.case), "run_id": self.run_id, "ok": self.ok, "behaviour": self.behaviour,
                "checks": [asdict(c) for c in self.checks], "figures": self.figures}


@dataclass(frozen=True)
class CampaignResult:
    """Every case's result, and the run settings."""

    controller: str
    duration_s: float
    road: str
    cases: tuple[CaseResult, ...]
    #: how the cases ran: the lockstep engine and the firmware (``"nodes, replica"``, ``"nodes, c"``,
    #: ``"compiled, c"``)
    engine: str = "nodes, replica"

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.cases)

    def to_dict(self) -> dict[str, Any]:
        return {"format": "suspension-fault-campaign/1", "controller": self.controller, "duration_s": self.duration_s,
                "road": self.road, "engine": self.engine, "ok": self.ok, "cases": [c.to_dict() for c in self.cases]}


# ------------------------------------------------------------------------------------------ checks
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of the runs of True in ``mask``."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[::2].tolist(), d[1::2].tolist()))


def _oracle(fates: bytes, restarts: Sequence[int], n: int) -> tuple[list[dict[str, int]], np.ndarray, np.ndarray,
                                                                    np.ndarray]:
    """Expected counters per segment, and per step whether a good sample arrived / an OOR frame was
    accepted / a frame was refused by E2E."""
    fresh, oor, bad = bytearray(n), bytearray(n), bytearray(n)
    segs = expected_e2e(fates, restarts, steps=n, timeout_ticks=SENSOR_TIMEOUT_TICKS, fresh_out=fresh, oor_out=oor,
                        bad_out=bad)
    f, o, b = (np.frombuffer(bytes(x), np.uint8).astype(bool) for x in (fresh, oor, bad))
    return segs, f, o, b


def evaluate(res: RunResult, case: FaultCase, config: Any, design: Any) -> CaseResult:
    """The checks of one finished run (see the module docstring)."""
    m = res.metrics
    sig = res.signals if res.signals is not None else np.loadtxt(res.files["signals"], delimiter=",", skiprows=1,
                                                                   ndmin=2)
    n = res.steps
    umax = float(config.design.umax)
    u = sig[:, [_COL["u_cmd_f"], _COL["u_cmd_r"]]]
    mode = sig[:, _COL["mode"]].astype(int)
    fw = m["e2e"]["firmware"]
    fi = m.get("faults_injected")
    checks = [Check("completed", not res.partial and n == m["steps_planned"],
                    f"{n} of {m['steps_planned']} steps")]
    umax_seen = float(np.abs(u).max()) if n else 0.0
    checks.append(Check("force_limit", umax_seen <= umax + 1e-9, f"max |u_cmd| = {umax_seen:.1f} N (umax {umax:g} N)"))

    restarts = tuple(round(r / design.Ts) for r in (fi["plan"]["restarts"] if fi else ()))
    fates = unpack_fates(fi["sensor_fates"], n) if fi else bytes(n)
    segs, fresh, oor, bad_rx = _oracle(fates, restarts, n)
    ramp_ticks = math.ceil(design.umax_raw / design.ramp_raw)
    # fail-safe: timeouts and out-of-range trips
    problems, entries_expected = [], []
    for a, b in _runs(~fresh):
        seg_start = max([0, *[r for r in restarts if r <= a]])
        seen_good = bool(fresh[seg_start:a].any())
        if seen_good and b - a >= SENSOR_TIMEOUT_TICKS:
            entries_expected.append(a + SENSOR_TIMEOUT_TICKS - 1)
    entries_expected += np.flatnonzero(oor).tolist()
    cmd_fates = unpack_fates(fi["cmd_fates"], n) if fi else bytes(n)
    # the commands the plant's E2E monitor accepts (after a long gap, the first one is refused)
    accepted = bytearray(n)
    expected_e2e(cmd_fates, (), steps=n, fresh_out=accepted)
    cmd_ok = np.frombuffer(bytes(accepted), np.uint8).astype(bool)
    for e in sorted(set(entries_expected)):
        later = [j for j in range(e, min(n, e + 5)) if cmd_ok[j]]
        if later and mode[later[0]] != _FAIL_SAFE:
            problems.append(f"tick {e}: mode {mode[later[0]]} after the fault, expected FAIL_SAFE")
    fs = mode == _FAIL_SAFE
    for a, b in _runs(fs):
        # justified: a timeout, an out-of-range frame, or more than E2E_MAX_BAD_FRAMES refused frames in
        # the E2E window, at the tick the plant sees FAIL_SAFE (or earlier, while the commands were lost)
        e = lo = a
        while lo > 0 and not cmd_ok[lo - 1]:      # the entry may have happened while its commands were lost
            lo -= 1
        why = any(lo <= x <= e for x in entries_expected) or \
            any(bad_rx[max(0, j - E2E_WINDOW_TICKS + 1):j + 1].sum() > E2E_MAX_BAD_FRAMES for j in range(lo, e + 1))
        if not why:
            problems.append(f"FAIL_SAFE at tick {a} without a timeout, an out-of-range frame or an E2E error burst")
        mag = np.abs(u[a:b]).max(axis=1)
        if np.any(np.diff(mag) > 1e-9):
            problems.append(f"FAIL_SAFE at tick {a}: the force grew during the ramp")
        if b - a > ramp_ticks and mag[min(len(mag) - 1, ramp_ticks)] > 1e-9:
            problems.append(f"FAIL_SAFE at tick {a}: {mag[ramp_ticks]:.1f} N after {ramp_ticks} ticks")
    checks.append(Check("fail_safe", None if not entries_expected and not fs.any() else not problems,
                        "; ".join(problems[:3]) or (
                            f"{len(_runs(fs))} FAIL_SAFE episode(s), {len(set(entries_expected))} expected trip(s); "
                            f"ramp <= {ramp_ticks} ticks" if fs.any() or entries_expected
                            else "no fault that calls for FAIL_SAFE")))
    # recovery
    rec_problems, recoveries, by_restart = [], 0, 0
    for a, b in _runs(fs):
        if any(a < r <= b for r in restarts):
            by_restart += 1
            continue             # left by the power-on reset (INIT), not by the recovery rule
        if b >= n:
            tail = n - a
            if fresh[a:].all() or tail > RECOVERY_GOOD_FRAMES + E2E_WINDOW_TICKS + ramp_ticks + 200:
                bad = np.flatnonzero(~fresh[a:])
                since = n - (a + (bad[-1] + 1 if bad.size else 0))
                if since > RECOVERY_GOOD_FRAMES + E2E_WINDOW_TICKS + 1 and n - a > ramp_ticks + E2E_WINDOW_TICKS + 1:
                    rec_problems.append(f"FAIL_SAFE from tick {a} to the end, {since} good ticks at the end")
            continue
        recoveries += 1
        good = fresh[max(0, b - RECOVERY_GOOD_FRAMES + 1):b + 1]
        if len(good) < RECOVERY_GOOD_FRAMES or not good.all():
            rec_problems.append(f"ACTIVE again at tick {b} after fewer than {RECOVERY_GOOD_FRAMES} good samples")
        bad = np.flatnonzero(~fresh[a:b])
        last_bad = a + (bad[-1] if bad.size else 0)
        latest = max(last_bad + RECOVERY_GOOD_FRAMES + E2E_WINDOW_TICKS, a + ramp_ticks + RECOVERY_GOOD_FRAMES) + 1
        if b > latest:
            rec_problems.append(f"ACTIVE again at tick {b}, later than tick {latest}")
    checks.append(Check("recovery", None if not fs.any() else not rec_problems,
                        "; ".join(rec_problems[:3]) or (
                            (f"{recoveries} recover{'y' if recoveries == 1 else 'ies'} after >= {RECOVERY_GOOD_FRAMES} "
                             "good samples" if recoveries else "left by the restart" if by_restart else
                             f"stayed in FAIL_SAFE: never {RECOVERY_GOOD_FRAMES} good samples in a row")
                            if fs.any() else "never in FAIL_SAFE")))
    # counted
    got_segs = [s for s in (fi["firmware_before_restart"] if fi else [])] + [fw]
    cnt_problems = []
    if len(got_segs) != len(segs):
        cnt_problems.append(f"{len(got_segs)} firmware segments, expected {len(segs)}")
    for i, (want, got) in enumerate(zip(segs, got_segs)):
        for key in _COUNTERS:
            if got.get(key) != want[key]:
                cnt_problems.append(f"segment {i}: {key} = {got.get(key)}, expected {want[key]}")
    cs = m["e2e"].get("ctrl_status_frame")
    status_checked = False
    if cs is not None and n % 10 == 0 and cmd_ok[n - 1]:
        status_checked = True
        for key, sig_name in _STATUS_SIGNALS.items():
            if cs.get(sig_name) != min(0xFFFF, fw[key]):
                cnt_problems.append(f"CtrlStatus {sig_name} = {cs.get(sig_name)}, firmware {fw[key]}")
    plant = m["e2e"]["plant"]
    want_cmd = expected_e2e(cmd_fates, (), steps=n)[0]
    for key in ("counter_jumps", "lost_frames"):
        if plant[f"actuator_{key}"] != want_cmd[key]:
            cnt_problems.append(f"plant actuator_{key} = {plant[f'actuator_{key}']}, expected {want_cmd[key]}")
    total = {k: sum(s[k] for s in segs) for k in _COUNTERS}
    if cnt_problems:
        detail = "; ".join(cnt_problems[:3])
    else:
        detail = (", ".join(f"{k} {v}" for k, v in total.items() if v) +
                  (" = firmware = CtrlStatus" if status_checked else " = firmware")) if any(total.values()) \
            else "no sensor-side E2E event expected or seen"
        if want_cmd["counter_jumps"]:
            detail += (f"; plant's ActuatorCmd monitor: {want_cmd['counter_jumps']} counter jumps, "
                       f"{want_cmd['lost_frames']} lost = expected")
    checks.append(Check("counted", not cnt_problems, detail))
    ride = m["ride"] or {}
    dv = sum(ride.get("deflection_violations", (0, 0)))
    tv = sum(ride.get("tyre_load_violations", (0, 0)))
    fv = sum(ride.get("force_violations", (0, 0)))
    held = dv == tv == fv == 0
    checks.append(Check("design", held, f"deflection ratio {max(ride.get('peak_deflection_ratio', (0, 0))):.2f}, "
                        f"tyre-load ratio {max(ride.get('peak_tyre_load_ratio', (0, 0))):.2f}, violations "
                        f"{dv}/{tv}/{fv} (deflection/tyre/force)"))
    behaviour = _behaviour(mode, design.Ts, fw, fi)
    figures = {"rms_d2zc": ride.get("rms_d2zc"), "max_u_cmd": umax_seen,
               # over every segment between restarts
               "fail_safe_entries": sum(g["fail_safe_entries"] for g in got_segs),
               "recoveries": sum(g["recoveries"] for g in got_segs), "expected_counters": total,
               "injected": {k: v for k, v in (fi["counts"] if fi else {}).items() if v}}
    return CaseResult(case, res.run_dir.name, tuple(checks), behaviour, figures)


def _behaviour(mode: np.ndarray, Ts: float, fw: dict[str, Any], fi: dict[str, Any] | None) -> str:
    """What the firmware did, in words: its mode changes with their times."""
    parts = []
    ch = np.flatnonzero(np.diff(mode)) + 1
    names = {0: "INIT", 1: "ACTIVE", 2: "FAIL_SAFE"}
    for k in ch[:6]:
        parts.append(f"{names.get(int(mode[k]), mode[k])} at {k * Ts:.3f} s")
    if len(ch) > 6:
        parts.append(f"... {len(ch)} mode changes")
    if not parts:
        parts.append(f"{names.get(int(mode[-1]), '?')} throughout" if mode.size else "no steps")
    if fw.get("fail_safe_entries"):
        parts.append(f"last fault {fw.get('last_fault')}")
    if fi and fi["counts"].get("restarts"):
        parts.append(f"restarted {fi['counts']['restarts']}x")
    if fi and fi.get("commands_missing"):
        parts.append(f"{fi['commands_missing']} commands lost (actuator held its setpoint)")
    return "; ".join(parts)


# ------------------------------------------------------------------------------------------ campaign
def run_campaign(config: Any, gain: str | Path, *, label: str = "I", duration: float = 2.0, road_class: str = "B",
                 runs_dir: str | Path = "runs", seed: int = 1, cases: Sequence[FaultCase] = CASES,
                 on_progress: Callable[[int, int, str], None] | None = None, engine: str = "nodes",
                 firmware_impl: str | None = None, can_log: str = "asc") -> CampaignResult:
    """Run every case and check it.

    Parameters
    ----------
    engine : {"nodes", "compiled"}
        ``nodes`` (default): :func:`hil.runner.run_scenario`, the Python plant and the firmware node over
        python-can's virtual bus; ``compiled``: :func:`hil.fastlock.run_compiled` (the same frames and
        faults, the step loop in C, the C plant and the C firmware).
    firmware_impl : {"replica", "c"}, optional
        the firmware of the ``nodes`` engine (default the replica; the compiled engine runs the C).
    can_log : {"asc", "blf", "log", "none"}
        each case's CAN log (:func:`hil.runner.run_scenario`; default ``can.asc``).

    Raises
    ------
    ConfigError
        a case's faults do not fit the run (e.g. ``duration`` too short for its windows).
    """
    from codegen.export import load_design

    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration >= 1.6):
        raise ConfigError(f"campaign duration = {duration!r}: expected >= 1.6 s (the fault windows start at 0.5-1.5 s)")
    from hil.fastlock import ENGINES, run_compiled

    if engine not in ENGINES:
        raise ConfigError(f"campaign engine {engine!r}: expected one of {', '.join(ENGINES)}")
    impl = firmware_impl or ("c" if engine == "compiled" else "replica")
    if engine == "compiled" and impl != "c":
        raise ConfigError(f"campaign firmware {impl!r} with the compiled engine: it runs the C firmware only")
    can_log_file(can_log)
    design = load_design(gain, config).design
    out = []
    for i, case in enumerate(cases, 1):
        if on_progress is not None:
            on_progress(i, len(cases), case.key)
        plan: FaultPlan | None = parse_faults(case.faults, seed=seed) if case.faults else None
        sc = Scenario(controller=Path(gain), road="random", road_class=road_class, duration=duration, label=label,
                      delay=parse_delay(case.delay, seed=seed), seed=seed)
        try:
            if engine == "compiled":
                res = run_compiled(sc, config=config, runs_dir=runs_dir, faults=plan, can_log=can_log)
            else:
                res = run_scenario(sc, config=config, runs_dir=runs_dir, faults=plan, firmware_impl=impl,
                                   can_log=can_log)
        except ConfigError:       # the campaign's own set-up is wrong: not a finding about the firmware
            raise
        except Exception as exc:     # "no exception escapes": recorded as this case's failure
            log.exception("case %s raised", case.key)
            out.append(CaseResult(case, None, (Check("completed", False, f"{type(exc).__name__}: {exc}"),),
                                  "the run raised"))
            continue
        out.append(evaluate(res, case, config, design))
    return CampaignResult(label, float(duration), f"random class {road_class}", tuple(out), f"{engine}, {impl}")


def campaign_markdown(result: CampaignResult, run_ids: bool = True) -> str:
    """The fault table (markdown); ``run_ids`` names each case's run folder in the details."""
    sym = {True: "yes", False: "**NO**", None: "n/a"}
    how = {"nodes, replica": "lockstep over the virtual bus, the Python replica as the firmware",
           "nodes, c": "lockstep over the virtual bus, the generated C loop as the firmware",
           "compiled, c": "the compiled lockstep engine (the same frames; the C plant and the generated C firmware)"}
    lines = [(f"Controller {result.controller}, ISO 8608 {result.road}, {result.duration_s:g} s per case, "
              f"{how.get(result.engine, result.engine)}. A check is *n/a* where the fault does not call for it."), "",
             ("| case | fault | what the firmware did | |u| <= umax | fail-safe | recovery | counted | design "
             "requirements | RMS z̈c |"), "|---|---|---|---|---|---|---|---|---|"]
    for c in result.cases:
        ch = {x.name: x for x in c.checks}

        def cell(name: str, ch: dict = ch) -> str:
            x = ch.get(name)
            return "n/a" if x is None else sym[x.ok]
        design = ch.get("design")
        dcell = "n/a" if design is None else (sym[design.ok] if c.case.design_expected or design.ok
                                              else "no (outside the certified range)")
        rms = c.figures.get("rms_d2zc")
        lines.append(f"| {c.case.key} | {c.case.title} | {c.behaviour} | {cell('force_limit')} | {cell('fail_safe')} "
                     f"| {cell('recovery')} | {cell('counted')} | {dcell} | "
                     f"{'' if rms is None else f'{rms:.3f}'} |")
    lines += ["", "Details:", ""]
    for c in result.cases:
        run = f", run `{c.run_id}`" if run_ids else ""
        lines.append(f"- **{c.case.key}** (`{c.case.faults or '--delay ' + c.case.delay}`{run}): " +
                     "; ".join(f"{x.name}: {x.detail}" for x in c.checks))
    lines += ["", f"All requirements held: {'yes' if result.ok else 'NO'}.", ""]
    return "\n".join(lines)


def write_campaign(result: CampaignResult, out_dir: str | Path) -> dict[str, Path]:
    """Write ``faults.md`` and ``faults.json`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / "faults.md", out / "faults.json"
    write_text_atomic(md, "# Fault campaign\n\n" + campaign_markdown(result), fsync=True)
    write_json(js, result.to_dict())
    return {"markdown": md, "json": js}


# ------------------------------------------------------------------------------------------ soak
#: the soak's random faults: isolated and short losses of every kind, and a burst, a silence, a
#: babble and a restart every period (placed by :func:`run_soak`)
SOAK_FAULTS = "loss:0.01,crc:0.002,repeat:0.002,cmdloss:0.002"


@dataclass(frozen=True)
class SoakResult:
    """What a soak measured."""

    simulated_s: float
    wall_s: float
    real_time_factor: float
    rss_mb: list[tuple[float, float]]
    us_per_step: list[tuple[float, float]]
    rss_growth_mb: float
    speed_ratio_last_first: float
    case: CaseResult
    run_id: str
    #: the lockstep engine: ``"compiled"`` (:func:`hil.fastlock.run_compiled`) or ``"nodes"``
    #: (:func:`hil.runner.run_scenario`)
    engine: str = "nodes"
    #: wall time of the step loop alone (compiled engine; None for the nodes), s
    loop_wall_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["case"] = self.case.to_dict()
        return d


def _rss_mb() -> float:
    """Resident set size now (Linux /proc; the peak from getrusage elsewhere), MiB."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20
    except OSError:   # pragma: no cover - not Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def soak_plan(duration: float, seed: int, period_s: float = 20.0) -> FaultPlan:
    """:data:`SOAK_FAULTS` plus, every ``period_s``, a 30 ms burst, a 20 ms silence, a 20 ms saturating
    babble and (every other period) a controller restart, staggered within the period."""
    items = [SOAK_FAULTS]
    k = 0
    t = 2.0
    while t + 8.0 < duration:
        items += [f"burst:{t:g}:0.03", f"silence:{t + 2:g}:0.02", f"babble:{t + 4:g}:0.02"]
        if k % 2 == 1:
            items.append(f"restart:{t + 6:g}")
        t += period_s
        k += 1
    return parse_faults(",".join(items), seed=seed)




def run_soak(config: Any, gain: str | Path, *, duration: float = 600.0, seed: int = 1, label: str = "I",
             runs_dir: str | Path = "runs", sample_s: float = 10.0,
             on_sample: Callable[[float, float, float], None] | None = None, engine: str = "compiled",
             can_log: str = "asc") -> SoakResult:
    """A long lockstep run with random faults; memory and speed sampled every ``sample_s`` of simulated time.

    The run's signal buffer is allocated (and touched) before the first step, so the resident set
    size should stay flat: :attr:`SoakResult.rss_growth_mb` is its growth from the first sample
    (after the warm-up) to the last.  The E2E counters are checked against the injected faults as
    in the campaign (:func:`evaluate`).

    Parameters
    ----------
    engine : {"compiled", "nodes"}
        ``compiled`` (default): :func:`hil.fastlock.run_compiled`, the step loop in C (the C plant
        core and the generated C firmware, the same frames), run in chunks of ``sample_s`` between
        the samples; ``nodes``: :func:`hil.runner.run_scenario` (the Python plant and replica
        nodes over python-can's virtual bus), sampled from its per-step callback.
    can_log : {"asc", "blf", "log", "none"}
        the run's CAN log (:func:`hil.runner.run_scenario`; ``none`` spares the disk: about 280 MB of
        ASC per 10 simulated minutes).
    """
    from codegen.export import load_design
    from hil.fastlock import ENGINES

    if engine not in ENGINES:
        raise ConfigError(f"soak engine {engine!r}: expected one of {', '.join(ENGINES)}")
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration >= 10.0):
        raise ConfigError(f"soak duration = {duration!r}: expected >= 10 s")
    can_log_file(can_log)
    if not (isinstance(sample_s, (int, float)) and math.isfinite(sample_s) and sample_s > 0):
        raise ConfigError(f"soak sample_s = {sample_s!r}: expected a time > 0 s")
    design = load_design(gain, config).design
    Ts = float(config.controller.Ts)
    plan = soak_plan(float(duration), seed)
    every = max(1, round(sample_s / Ts))
    rss: list[tuple[float, float]] = []
    speed: list[tuple[float, float]] = []
    last = [time.perf_counter(), 0]

    def sample(done: int) -> None:
        now = time.perf_counter()
        t = done * Ts
        us = 1e6 * (now - last[0]) / max(1, done - last[1])
        last[0], last[1] = now, done
        r = _rss_mb()
        rss.append((t, r))
        speed.append((t, us))
        if on_sample is not None:
            on_sample(t, r, us)

    def on_step(k: int, n: int) -> None:
        if (k + 1) % every == 0:
            sample(k + 1)

    def on_chunk(k: int, n: int) -> None:
        if k == 0:       # the loop starts: the set-up (build, plan, world) is not a step's cost
            last[0] = time.perf_counter()
        elif k % every == 0 or k == n:
            sample(k)

    sc = Scenario(controller=Path(gain), road="random", road_class="B", duration=float(duration), label=label,
                  seed=seed)
    loop_wall = None
    t0 = time.perf_counter()
    last[0] = t0
    if engine == "compiled":
        from hil.fastlock import run_compiled

        res = run_compiled(sc, config=config, runs_dir=runs_dir, faults=plan, on_sample=on_chunk, sample_every=every,
                           can_log=can_log)
        loop_wall = res.metrics["timing"].get("loop_s")
    else:
        res = run_scenario(sc, config=config, runs_dir=runs_dir, faults=plan, on_step=on_step, can_log=can_log)
    wall = time.perf_counter() - t0
    case = evaluate(res, FaultCase("soak", f"{duration:g} s of random faults", plan.spec()), config, design)
    # growth after the warm-up sample (imports, caches, the first CAN-log blocks)
    base = rss[1][1] if len(rss) > 2 else (rss[0][1] if rss else 0.0)
    growth = (rss[-1][1] - base) if rss else 0.0
    speeds = [s for _, s in speed[1:]] or [s for _, s in speed]
    ratio = speeds[-1] / speeds[0] if len(speeds) >= 2 and speeds[0] > 0 else 1.0
    return SoakResult(simulated_s=res.steps * Ts, wall_s=wall, real_time_factor=res.steps * Ts / wall if wall else 0.0,
                      rss_mb=rss, us_per_step=speed, rss_growth_mb=growth, speed_ratio_last_first=ratio, case=case,
                      run_id=res.run_dir.name, engine=engine, loop_wall_s=loop_wall)


def soak_summary(s: SoakResult) -> str:
    """One paragraph for a terminal or a note."""
    us = [v for _, v in s.us_per_step]
    loop = (f", step loop {s.loop_wall_s:.1f} s ({s.simulated_s / s.loop_wall_s:.0f}x)"
            if s.loop_wall_s else "")
    return (f"soak ({s.engine} engine): {s.simulated_s:g} s simulated in {s.wall_s:.1f} s "
            f"({s.real_time_factor:.1f}x real time{loop}); "
            f"RSS {s.rss_mb[0][1]:.1f} -> {s.rss_mb[-1][1]:.1f} MiB (growth after warm-up {s.rss_growth_mb:+.2f} MiB); "
            f"us/step per {len(us)} samples: min {min(us):.0f}, max {max(us):.0f}, last/first "
            f"{s.speed_ratio_last_first:.2f}; checks: " +
            ", ".join(f"{c.name} {'n/a' if c.ok is None else ('ok' if c.ok else 'FAILED')}" for c in s.case.checks)
            if us else "soak: no samples")


def write_soak(s: SoakResult, path: str | Path) -> Path:
    """``soak.json``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(p, json.dumps(s.to_dict(), indent=2, sort_keys=True) + "\n", fsync=True)
    return p
