"""Fuzzing of the firmware's frame input path: a seeded corpus, the replica and the C loop side by side.

:func:`generate_corpus` makes a deterministic sequence of ticks (each: the frames received since the
previous tick, and whether the firmware is restarted first) from a seed, mixing

* **clean stretches** of valid, plausible ``PlantSensors`` frames (so that the loop reaches ACTIVE and
  recovers from FAIL_SAFE), **silences** (sensor timeouts), **restarts** and **floods** (hundreds of
  frames in one tick);
* **random frames**: an identifier among the DBC's and others (11- and 29-bit), a length 0 .. 64,
  random flags (extended, remote, error, FD) and random data;
* **mutated valid frames**: bit flips, byte replacements, truncation and extension, flag changes,
  counter manipulations (repeated, stepped by 2 .. 15, with and without a recomputed CRC);
* **re-protected random signal values**: arbitrary int32 values (range edges, just outside the
  plausibility limits, ``INT32_MIN``/``INT32_MAX``) packed with a *valid* CRC and the plausible next
  counter, so that they pass E2E and reach the range/plausibility checks -- and, at the edges of the
  accepted ranges, the controller step with extreme inputs.

:func:`run_fuzz` drives :class:`~firmware_model.loop.FirmwareLoop` (the replica) and, optionally,
:class:`~firmware_model.c_loop.CFirmwareLoop` (the generated C through ctypes, preferably built with
UBSan: :data:`SANITIZE_FLAGS`) with the corpus and records a :class:`Finding` for any exception of the
replica, any ActuatorCmd with ``|ForceF|`` or ``|ForceR|`` above ``UMAX_RAW``, a mode outside
{INIT, ACTIVE, FAIL_SAFE} or a frame whose E2E CRC is wrong, and any difference between the C and
the replica (frame bytes every tick, :class:`~firmware_model.loop.LoopStatus` and the controller
state at checkpoints and at the end).  A crash of the C ends the process (a failure by itself).

Run from the command line (one-line summary, exit status 1 on any finding)::

    python -m firmware_model.fuzz --frames 100000 --seed 1 [--gain gain.json] [--no-c]

Examples
--------
>>> corpus = generate_corpus(500, seed=3)
>>> sum(len(t.frames) for t in corpus) >= 500
True
>>> [bytes(m.data) for t in corpus for m in t.frames] == [bytes(m.data) for t in generate_corpus(500, seed=3)
...                                                      for m in t.frames]
True
"""

from __future__ import annotations

import argparse
import logging
import random
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from can_bus.codec import Codec
from can_bus.e2e import COUNTER_BYTE, CRC_BYTE, crc8
from can_bus.frames import CtrlMode
from codegen.fixedpoint import INT32_MAX, INT32_MIN, FixedPointDesign
from codegen.loop_rules import sensor_raw_limits
from codegen.schedule import ScheduledDesign
from codegen.sizing import SENSOR_SIGNALS
from firmware_model.firmware import firmware_loop
from firmware_model.loop import FirmwareLoop, LoopStatus

__all__ = ["SANITIZE_FLAGS", "Finding", "FuzzReport", "FuzzTick", "generate_corpus", "main", "run_fuzz"]

log = logging.getLogger(__name__)

#: compiler flags of the fuzzed C library: undefined behaviour (overflow, out-of-bounds index) aborts
SANITIZE_FLAGS = ("-fsanitize=undefined", "-fno-sanitize-recover=all")
_MODES = frozenset(int(m) for m in CtrlMode)
#: the counters of the one-line summary
_SUMMARY_COUNTERS = ("bad_frames", "crc_errors", "repeated_counters", "wrong_sequence", "out_of_range",
                     "foreign_frames", "timeouts", "fail_safe_entries", "recoveries", "saturated_ticks")
_TOTALS = ("crc_errors", "counter_jumps", "repeated_counters", "wrong_sequence", "lost_frames", "timeouts",
           "out_of_range", "bad_frames", "foreign_frames", "fail_safe_entries", "recoveries")
_UINT32_MAX = (1 << 32) - 1


@dataclass(frozen=True)
class FuzzTick:
    """One tick of a corpus: the frames received since the previous tick; ``reset`` restarts the
    firmware (``reset()``) before the tick."""

    frames: tuple[can.Message, ...]
    reset: bool = False


@dataclass(frozen=True)
class Finding:
    """Something the fuzzer caught: at tick ``tick``, of ``kind`` (``exception``, ``force``, ``mode``,
    ``crc``, ``mismatch``, ``status``, ``state``), with a description."""

    tick: int
    kind: str
    detail: str


@dataclass(frozen=True)
class FuzzReport:
    """Outcome of :func:`run_fuzz`.

    Attributes
    ----------
    frames, ticks, resets : int
        frames fed to each loop, ticks run, restarts.
    findings : tuple of Finding
    replica, c : LoopStatus
        the counters at the end, since the last restart (``c`` None without a C loop).
    totals : dict
        the replica's counters summed over the whole run (restarts included), and
        ``saturated_ticks``: ticks whose command reached ``UMAX_RAW``.
    modes : dict
        ticks per mode (after the tick, replica).
    seconds : float
        wall time of the run (both loops, checks included; corpus generation excluded).
    """

    frames: int
    ticks: int
    resets: int
    findings: tuple[Finding, ...]
    replica: LoopStatus
    c: LoopStatus | None
    modes: dict[str, int] = field(default_factory=dict)
    totals: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.findings

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("inf")

    def summary(self) -> str:
        """One line: verdict, volume, throughput, the main counters."""
        s = self.totals
        verdict = "OK" if self.ok else f"{len(self.findings)} FINDING(S), first: tick {self.findings[0].tick} " \
                                       f"{self.findings[0].kind}: {self.findings[0].detail}"
        side = "replica + C" if self.c is not None else "replica only"
        return (f"fuzz {verdict}: {self.frames} frames in {self.ticks} ticks ({side}, {self.resets} restarts), "
                f"{self.frames_per_s:.0f} frames/s; ticks per mode {self.modes}; "
                + ", ".join(f"{name} {s.get(name, 0)}" for name in _SUMMARY_COUNTERS))


# ---------------------------------------------------------------------------------------------- corpus
class _Gen:
    """The corpus generator's state: a seeded generator and the plant side's codec (E2E sender)."""

    def __init__(self, seed: int, speed: bool = False) -> None:
        self.rng = random.Random(seed)
        self.codec = Codec()
        db = self.codec.db
        self.sensors = db.get_message_by_name("PlantSensors")
        self.sid = self.sensors.frame_id
        self.profile = self.codec.profiles["PlantSensors"]
        self.ids = sorted(m.frame_id for m in db.messages)
        self.limits = sensor_raw_limits(self.codec)
        self.step = 0
        self.last: can.Message | None = None
        # plausible-signal scale of each input (a tenth of the accepted range)
        self.scale = {n: hi // 10 for n, (lo, hi) in self.limits.items()}
        #: a varying VehicleSpeed (for a speed schedule's firmware) from a stream of its own, so that the rest of
        #: the corpus is the one without it; the walk starts at 45 km/h
        self.speed_rng = random.Random(seed + 0x5BEED) if speed else None
        self.speed_raw = 4500
        self.speed_max = sensor_raw_limits(self.codec, extra=("VehicleSpeed",))["VehicleSpeed"][1]

    def _msg(self, data: bytes, aid: int | None = None, ext: bool = False, remote: bool = False,
             error: bool = False, fd: bool = True) -> can.Message:
        return can.Message(arbitration_id=self.sid if aid is None else aid, data=data, is_extended_id=ext,
                           is_remote_frame=remote, is_error_frame=error, is_fd=fd, bitrate_switch=fd)

    def _speed(self) -> int:
        """The next raw VehicleSpeed: a random walk of up to 3 km/h a frame, now and then a jump anywhere or to an
        end of the range (0 without a speed stream: the fixed-gain firmware ignores it)."""
        r = self.speed_rng
        if r is None:
            return 0
        x = r.random()
        if x < 0.02:
            self.speed_raw = r.randint(0, self.speed_max)
        elif x < 0.03:
            self.speed_raw = r.choice((0, 1, self.speed_max - 1, self.speed_max))
        else:
            self.speed_raw = min(self.speed_max, max(0, self.speed_raw + r.randint(-300, 300)))
        return self.speed_raw

    def _encode(self, raw: dict[str, int], counter: int | None = None) -> can.Message:
        raw["SampleStep"] = self.step & _UINT32_MAX
        raw.setdefault("VehicleSpeed", self._speed())
        self.step += 1
        m = self.codec.encode_raw("PlantSensors", raw, counter)
        self.last = m
        return m

    def valid(self) -> can.Message:
        r = self.rng
        return self._encode({n: r.randint(-self.scale[n], self.scale[n]) for n in SENSOR_SIGNALS})

    def extreme(self) -> can.Message:
        """Random signal values, valid CRC, the next counter: they pass E2E and meet the range checks."""
        r = self.rng
        inside = r.random() < 0.5
        raw = {}
        for n in SENSOR_SIGNALS:
            lo, hi = self.limits[n]
            if inside:
                raw[n] = r.choice((lo, hi, lo + 1, hi - 1, 0, r.randint(lo, hi)))
            else:
                raw[n] = r.choice((INT32_MIN, INT32_MAX, lo - 1, hi + 1, lo, hi, 0, -1, 1,
                                   r.randint(INT32_MIN, INT32_MAX)))
        m = self._encode(raw)
        if r.random() < 0.1:   # SampleStep anywhere in uint32
            d = bytearray(m.data)
            d[38:42] = r.getrandbits(32).to_bytes(4, "little")
            m = self._msg(self._protect(d))
        return m

    def _protect(self, data: bytearray) -> bytes:
        data[CRC_BYTE] = crc8(bytes(data), self.profile)
        return bytes(data)

    def random_frame(self) -> can.Message:
        r = self.rng
        x = r.random()
        if x < 0.5:
            aid = r.choice(self.ids)
        elif x < 0.6:
            aid = r.choice((self.sid - 1, self.sid + 1, 0x7FF, 0, 0x1FFFFFFF, self.sid | 0x1000))
        elif x < 0.8:
            aid = r.getrandbits(11)
        else:
            aid = r.getrandbits(29)
        length = r.choice((48, 48, 0, 8, 12, 47, 49, 64, r.randint(0, 64)))
        return self._msg(r.randbytes(length), aid, ext=r.random() < 0.15, remote=r.random() < 0.05,
                         error=r.random() < 0.05, fd=r.random() < 0.8)

    def mutated(self) -> can.Message:
        r = self.rng
        base = self.valid() if self.last is None or r.random() < 0.7 else self.last
        d = bytearray(base.data)
        kind = r.randrange(9)
        if kind == 0:      # bit flips
            for _ in range(r.randint(1, 3)):
                i = r.randrange(len(d))
                d[i] ^= 1 << r.randrange(8)
        elif kind == 1:    # byte replacement
            d[r.randrange(len(d))] = r.randrange(256)
        elif kind == 2:    # truncation
            d = d[:r.randrange(len(d))]
        elif kind == 3:    # extension
            d = d + bytearray(r.randbytes(r.randint(1, 64 - len(d))))
        elif kind == 4:    # the same frame again (repeated counter)
            pass
        elif kind == 5:    # counter stepped by 0 .. 15, CRC recomputed (passes the CRC)
            d[COUNTER_BYTE] = (d[COUNTER_BYTE] & 0xF0) | ((d[COUNTER_BYTE] + r.randrange(16)) & 0x0F)
            return self._msg(self._protect(d))
        elif kind == 6:    # counter changed, stale CRC
            d[COUNTER_BYTE] ^= 1 + r.randrange(15)
        elif kind == 7:    # data changed, CRC recomputed: passes E2E with a repeated/old counter
            d[2 + r.randrange(len(d) - 2)] = r.randrange(256)
            return self._msg(self._protect(d))
        else:              # right bytes, wrong flags
            flag = r.randrange(3)
            return self._msg(bytes(d), ext=flag == 0, remote=flag == 1, error=flag == 2)
        return self._msg(bytes(d))

    def foreign(self) -> can.Message:
        """A valid frame of another DBC message (the controller's own, or the plant's status)."""
        r = self.rng
        name = r.choice(("ActuatorCmd", "CtrlStatus", "PlantStatus"))
        raw = {"ActuatorCmd": {"Mode": 1, "ForceF": 10, "ForceR": -10},
               "CtrlStatus": {"Mode": 2, "CrcErrors": 1, "CounterJumps": 2, "RepeatedCounters": 3, "Timeouts": 4,
                              "OutOfRange": 5},
               "PlantStatus": {"SatFront": 0, "SatRear": 1, "Step": self.step, "DelayUs": 7500}}[name]
        return self.codec.encode_raw(name, raw)

    def chaos(self) -> can.Message:
        x = self.rng.random()
        if x < 0.2:
            return self.valid()
        if x < 0.4:
            return self.random_frame()
        if x < 0.65:
            return self.mutated()
        if x < 0.95:
            return self.extreme()
        return self.foreign()


def generate_corpus(n_frames: int, seed: int = 0, speed: bool = False) -> list[FuzzTick]:
    """A deterministic corpus of at least ``n_frames`` frames (see the module docstring).

    Parameters
    ----------
    n_frames : int
        stop once this many frames are in the corpus (silent ticks carry none).
    seed : int
        seed of the generator; the same seed gives the same corpus.
    speed : bool
        vary ``VehicleSpeed`` (random walk and jumps over the DBC range, a stream of its own: the frames are
        otherwise those without it), for a speed schedule's firmware; else it is 0.
    """
    if n_frames < 0:
        raise ValueError(f"n_frames = {n_frames}: expected >= 0")
    g = _Gen(seed, speed)
    r = g.rng
    ticks: list[FuzzTick] = []
    n = 0
    while n < n_frames:
        regime = r.random()
        if regime < 0.35:      # clean stretch, long enough to recover (100 good ticks) now and then
            for _ in range(r.randint(20, 260)):
                fr: tuple[can.Message, ...] = () if r.random() < 0.01 else (g.valid(),)
                ticks.append(FuzzTick(fr))
                n += len(fr)
        elif regime < 0.80:    # chaos
            for _ in range(r.randint(5, 80)):
                k = r.choice((0, 1, 1, 1, 2, 2, 3, 4, 6))
                fr = tuple(g.chaos() for _ in range(k))
                ticks.append(FuzzTick(fr))
                n += k
        elif regime < 0.92:    # silence: a timeout when longer than SENSOR_TIMEOUT_TICKS - 1
            ticks.extend(FuzzTick(()) for _ in range(r.randint(1, 8)))
        elif regime < 0.97:    # flood: many frames in one tick, then a clean tick
            fr = tuple(g.chaos() if r.random() < 0.7 else g.random_frame() for _ in range(r.randint(20, 300)))
            ticks.append(FuzzTick(fr))
            n += len(fr)
        else:                  # restart of the firmware, then INIT ticks without a frame or a clean tick
            fr = (g.valid(),) if r.random() < 0.5 else ()
            ticks.append(FuzzTick(fr, reset=True))
            n += len(fr)
    return ticks


# ---------------------------------------------------------------------------------------------- runner
def _key(msgs: Sequence[can.Message]) -> list[tuple[Any, ...]]:
    return [(m.arbitration_id, bytes(m.data), bool(m.is_extended_id), bool(m.is_fd), bool(m.bitrate_switch),
             m.timestamp) for m in msgs]


def run_fuzz(design: FixedPointDesign | ScheduledDesign, corpus: Sequence[FuzzTick], c_loop: Any = None, *,
             checkpoint_every: int = 1000, max_findings: int = 20, Ts: float | None = None) -> FuzzReport:
    """Feed ``corpus`` to a new replica loop of ``design`` and to ``c_loop`` (reset first), check every tick.

    Parameters
    ----------
    design : FixedPointDesign or ScheduledDesign
        a fixed-gain design, or a speed schedule's (its replica loop steps at each sample's ``VehicleSpeed``:
        fuzz it with a corpus of varying speed, :func:`generate_corpus` ``speed=True``).
    corpus : sequence of FuzzTick
    c_loop : CFirmwareLoop, optional
        the C loop of the same design; None fuzzes the replica alone.
    checkpoint_every : int
        compare the LoopStatus and the controller state every this many ticks (and at the end).
    max_findings : int
        stop after this many findings.

    Returns
    -------
    FuzzReport
    """
    ts = float(design.Ts if Ts is None else Ts)
    fw = firmware_loop(design)
    profiles = fw.codec.profiles
    cmd_id = fw.codec.db.get_message_by_name("ActuatorCmd").frame_id
    by_id = {fw.codec.db.get_message_by_name(n).frame_id: profiles[n] for n in ("ActuatorCmd", "CtrlStatus")}
    umax = int(design.umax_raw)
    if c_loop is not None:
        c_loop.power_on()
    findings: list[Finding] = []
    totals = dict.fromkeys(_TOTALS, 0)

    def add_totals() -> None:
        st = fw.status
        for name in _TOTALS:
            totals[name] += getattr(st, name)
    modes = dict.fromkeys((m.name for m in CtrlMode), 0)
    frames = resets = saturated = 0
    k = -1
    t0 = time.perf_counter()

    def found(kind: str, detail: str) -> None:
        findings.append(Finding(k, kind, detail))
        log.warning("fuzz tick %d: %s: %s", k, kind, detail)

    for k, tick in enumerate(corpus):
        now = k * ts
        if tick.reset:
            resets += 1
            add_totals()
            fw.reset()
            if c_loop is not None:
                c_loop.reset()
        frames += len(tick.frames)
        try:
            out = fw.tick(now, tick.frames)
        except Exception as exc:   # any exception of the replica is a finding
            found("exception", f"{type(exc).__name__}: {exc}")
            break
        if not out or out[0].arbitration_id != cmd_id:
            found("frames", f"tick sent {[hex(m.arbitration_id) for m in out]}, expected ActuatorCmd first")
        for m in out:
            data = bytes(m.data)
            p = by_id.get(m.arbitration_id)
            if p is None or len(data) != p.length or data[CRC_BYTE] != crc8(data, p):
                found("crc", f"frame 0x{m.arbitration_id:X} {data.hex()}: not E2E-valid")
        cmd = bytes(out[0].data)
        mode = (cmd[1] >> 4) & 0x3
        ff = int.from_bytes(cmd[2:4], "little", signed=True)
        fr = int.from_bytes(cmd[4:6], "little", signed=True)
        if mode not in _MODES:
            found("mode", f"ActuatorCmd.Mode = {mode}")
        else:
            modes[CtrlMode(mode).name] += 1
        if abs(ff) > umax or abs(fr) > umax:
            found("force", f"ActuatorCmd forces ({ff}, {fr}) exceed UMAX_RAW = {umax}")
        elif abs(ff) == umax or abs(fr) == umax:
            saturated += 1
        if c_loop is not None:
            out_c = c_loop.tick(now, tick.frames)
            if _key(out_c) != _key(out):
                found("mismatch", f"C sent {[bytes(m.data).hex() for m in out_c]}, replica "
                                  f"{[bytes(m.data).hex() for m in out]}")
            if (k + 1) % checkpoint_every == 0:
                _compare(fw, c_loop, found)
        if len(findings) >= max_findings:
            break
    if c_loop is not None and len(findings) < max_findings:
        _compare(fw, c_loop, found)
    seconds = time.perf_counter() - t0
    add_totals()
    totals["saturated_ticks"] = saturated
    return FuzzReport(frames, k + 1, resets, tuple(findings), fw.status,
                      c_loop.status if c_loop is not None else None, modes, totals, seconds)


def _compare(fw: FirmwareLoop, c_loop: Any, found: Any) -> None:
    a, b = fw.status, c_loop.status
    if a != b:
        diff = {f: (getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__ if getattr(a, f) != getattr(b, f)}
        found("status", f"LoopStatus replica/C differ: {diff}")
    if fw.core.state != c_loop.state:
        found("state", f"controller state replica {fw.core.state} != C {c_loop.state}")


# ---------------------------------------------------------------------------------------------- CLI
def _default_design() -> FixedPointDesign:
    """A no-preview design with large gains (it saturates inside the plausibility envelope)."""
    import numpy as np

    from codegen.fixedpoint import design_fixed_point

    K = np.array([[1.5e5, -1.2e5, 2.0e4, -8.0e3, 1.0e5, -5.0e4, 3.0e3, -2.0e3],
                  [-9.0e4, 1.8e5, -6.0e3, 1.5e4, -4.0e4, 1.2e5, -1.0e3, 4.0e3]])
    return design_fixed_point(K, [f"x{i + 1}" for i in range(8)], Ts=1e-3, preview_delay=0.224, umax=1500.0,
                              preview=False, gain_name="fuzz-default")


def _design_from_gain(path: Path, config: Path | None) -> FixedPointDesign:
    from codegen.export import load_design
    from suspension_core.config import DEFAULT_CONFIG, load_config

    cfg = load_config(config or DEFAULT_CONFIG)
    return load_design(path, cfg, config_label=config or DEFAULT_CONFIG).design


def _design_from_schedule(path: Path, config: Path | None) -> ScheduledDesign:
    from codegen.export_schedule import load_scheduled_design
    from suspension_core.config import DEFAULT_CONFIG, load_config

    return load_scheduled_design(path, load_config(config or DEFAULT_CONFIG)).design


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m firmware_model.fuzz``: fuzz, print a one-line summary; 0 when clean, 1 on a finding."""
    ap = argparse.ArgumentParser(prog="python -m firmware_model.fuzz", description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=100_000, help="frames to feed (default 100000)")
    ap.add_argument("--seed", type=int, default=0, help="corpus seed (default 0)")
    ap.add_argument("--gain", type=Path, default=None,
                    help="gain.json of the design (default: a built-in no-preview design)")
    ap.add_argument("--schedule", type=Path, default=None,
                    help="a schedule.json instead of --gain: its firmware, with a varying VehicleSpeed")
    ap.add_argument("--config", type=Path, default=None,
                    help="configuration for --gain / --schedule (default: the packaged one)")
    ap.add_argument("--no-c", action="store_true", help="fuzz the replica only (no compiler needed)")
    ap.add_argument("--no-sanitize", action="store_true", help="build the C without UBSan")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error(f"--frames {args.frames}: expected >= 1")
    if args.gain is not None and args.schedule is not None:
        ap.error("--gain and --schedule: expected one of them")
    design: FixedPointDesign | ScheduledDesign
    if args.schedule is not None:
        design = _design_from_schedule(args.schedule, args.config)
    else:
        design = _design_from_gain(args.gain, args.config) if args.gain is not None else _default_design()
    scheduled = isinstance(design, ScheduledDesign)
    corpus = generate_corpus(args.frames, args.seed, speed=scheduled)
    with tempfile.TemporaryDirectory(prefix="suspension-fuzz-") as tmp:
        c_loop = None
        if not args.no_c:
            from firmware_model.c_core import render_and_build
            from firmware_model.c_loop import CFirmwareLoop

            flags = () if args.no_sanitize else SANITIZE_FLAGS
            c_loop = CFirmwareLoop(design, render_and_build(design, tmp, extra_flags=flags))
        report = run_fuzz(design, corpus, c_loop)
    name = design.name if isinstance(design, ScheduledDesign) else design.gain_name
    print(f"{report.summary()} [seed {args.seed}, {'schedule' if scheduled else 'design'} {name}]")
    return 0 if report.ok else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
