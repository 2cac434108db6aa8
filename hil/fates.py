"""What became of each frame of a fault-injected run, and every decision of a plan over a whole run.

:class:`hil.injector.FaultInjector` records, per step, one ``FATE_*`` code for the sensor frame and one
for the ActuatorCmd; ``metrics.json`` holds them in run-length form (:func:`pack_fates`,
:func:`unpack_fates`).  :func:`expected_e2e` is the oracle: what a receiver's E2E monitor must count,
from the fates alone.  :func:`precompute_fates` takes the injector's decisions for all steps at once
(:class:`FateTable`, for the compiled engine :mod:`hil.fastlock`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.faults import BABBLE_LENGTH, FAULT_KINDS, FaultPlan, window_steps
from suspension_core.errors import ConfigError

__all__ = [
    "CAUSES",
    "FATE_CRC",
    "FATE_MISSING",
    "FATE_OK",
    "FATE_OUT_OF_RANGE",
    "FATE_REPEATED",
    "FateTable",
    "expected_e2e",
    "pack_fates",
    "precompute_fates",
    "unpack_fates",
]

#: what became of a step's sensor frame or command (:attr:`~hil.injector.FaultInjector.sensor_fate`, ``cmd_fate``)
FATE_OK, FATE_MISSING, FATE_CRC, FATE_REPEATED, FATE_OUT_OF_RANGE = range(5)


def pack_fates(fates: bytes | bytearray) -> list[list[int]]:
    """Run-length form of the non-OK fates: ``[[start step, length, fate], ...]`` (JSON-ready, compact)."""
    out: list[list[int]] = []
    k, n = 0, len(fates)
    while k < n:
        f = fates[k]
        j = k + 1
        while j < n and fates[j] == f:
            j += 1
        if f != FATE_OK:
            out.append([k, j - k, f])
        k = j
    return out


def unpack_fates(runs: Sequence[Sequence[int]], n: int) -> bytes:
    """Inverse of :func:`pack_fates` for a run of ``n`` steps."""
    b = bytearray(n)
    for k, m, f in runs:
        b[k:k + m] = bytes([f]) * m
    return bytes(b[:n])


def expected_e2e(fates: bytes | bytearray, restarts: Sequence[int] = (), *, steps: int | None = None,
                 timeout_ticks: int = 3, max_delta_counter: int = 3, modulo: int = 16,
                 fresh_out: bytearray | None = None, oor_out: bytearray | None = None,
                 bad_out: bytearray | None = None) -> list[dict[str, int]]:
    """What a receiver's E2E profile-2 monitor and sensor timeout must count, from the injected fates.

    An oracle independent of the firmware: it works on what was injected (one ``FATE_*`` per step;
    the frame of step ``k`` carries the alive counter ``k mod 16``), not on the bytes.  One dict per
    segment between firmware restarts (a restart resets the receiver's counters), with the keys of
    :class:`firmware_model.loop.LoopStatus` it predicts: ``crc_errors``, ``repeated_counters``,
    ``counter_jumps``, ``lost_frames``, ``wrong_sequence``, ``out_of_range``, ``timeouts``.

    Parameters
    ----------
    fates : bytes
        per step, :data:`FATE_OK`, :data:`FATE_MISSING`, :data:`FATE_CRC`, :data:`FATE_REPEATED`
        (a copy of the last valid frame) or :data:`FATE_OUT_OF_RANGE` (valid E2E, implausible data).
    restarts : sequence of int
        steps before which the receiver was reset.
    steps : int, optional
        only the first ``steps`` (an interrupted run).
    fresh_out, oor_out, bad_out : bytearray, optional
        filled per step with 1 where a good sample arrives / an out-of-range frame is accepted by E2E /
        a frame is refused by E2E (CRC, repeated counter, wrong sequence).
    """
    n = len(fates) if steps is None else min(len(fates), steps)
    cuts = sorted({r for r in restarts if 0 < r < n}) + [n]
    out = []
    start = 0
    for end in cuts:
        c = {"crc_errors": 0, "repeated_counters": 0, "counter_jumps": 0, "lost_frames": 0, "wrong_sequence": 0,
                 "out_of_range": 0, "timeouts": 0}
        last = None
        seen_good = in_timeout = False
        missing = 0
        for k in range(start, end):
            f = fates[k]
            fresh = False
            if f == FATE_CRC:
                c["crc_errors"] += 1
                if bad_out is not None:
                    bad_out[k] = 1
            elif f == FATE_REPEATED and last is not None:
                c["repeated_counters"] += 1
                if bad_out is not None:
                    bad_out[k] = 1
            elif f in (FATE_OK, FATE_OUT_OF_RANGE, FATE_REPEATED):
                counter = k % modulo
                delta = None if last is None else (counter - last) % modulo
                if delta == 0:
                    c["repeated_counters"] += 1
                    if bad_out is not None:
                        bad_out[k] = 1
                else:
                    if delta is not None and delta > 1:
                        c["counter_jumps"] += 1
                        c["lost_frames"] += delta - 1
                    last = counter
                    if delta is not None and delta > max_delta_counter:
                        c["wrong_sequence"] += 1
                        if bad_out is not None:
                            bad_out[k] = 1
                    elif f == FATE_OUT_OF_RANGE:
                        c["out_of_range"] += 1
                        if oor_out is not None:
                            oor_out[k] = 1
                    else:
                        fresh = True
                        if fresh_out is not None:
                            fresh_out[k] = 1
            if fresh:
                seen_good, in_timeout, missing = True, False, 0
            else:
                missing += 1
                if seen_good and missing >= timeout_ticks and not in_timeout:
                    in_timeout = True
                    c["timeouts"] += 1
        out.append(c)
        start = end
    return out


@dataclass(frozen=True)
class FateTable:
    """Every fault decision of a :class:`FaultPlan` over a run, precomputed (:func:`precompute_fates`).

    What :class:`~hil.injector.FaultInjector` decides step by step, for all ``n`` steps at once (the decisions
    depend only on the plan, its random generators, the windows and the frame lengths, never on
    frame contents).  The command side is left to the engine that runs the firmware: which frames a
    tick sends is the firmware's business, so only the per-step ``cmdloss`` draw and the bus time a
    babble step leaves are given here, and the engine applies :meth:`~hil.injector.FaultInjector.filter_commands`'
    rule with them.

    Attributes
    ----------
    n : int
    sensor_fate : numpy.ndarray of uint8
        per step, ``FATE_*`` of the PlantSensors frame (equal to :attr:`~hil.injector.FaultInjector.sensor_fate`).
    crc_byte, crc_mask : numpy.ndarray of uint8
        on ``FATE_CRC`` steps, the data byte flipped and the bit mask (0 elsewhere).
    status_sent : numpy.ndarray of bool
        on PlantStatus steps (``k % status_period == 0``), whether that frame reaches the bus.
    babble_frames : numpy.ndarray of uint16
        frames the babbling node sends at each step (0 outside babble windows).
    cmd_budget : numpy.ndarray of float64
        bus time left for the firmware's frames on babble steps, s (NaN elsewhere).
    cmd_lost : numpy.ndarray of bool
        the step's ``cmdloss`` draw hit (the ActuatorCmd is dropped).
    restart : numpy.ndarray of bool
        the firmware is reset before its tick of this step.
    cause : numpy.ndarray of uint8
        per step, which kind hit the sensor frame (:data:`CAUSES` index; 0 none).
    status_lost, starved_status : numpy.ndarray of bool
        the step's PlantStatus was lost in a burst / starved by a babble.
    counts : dict
        the sensor-side counts of :data:`FAULT_KINDS` (``cmd_lost``, ``starved_cmd`` and
        ``starved_ctrl_status`` are 0 here: the engine counts them).
    loss_runs, longest_loss_run : int
        as :class:`~hil.injector.FaultInjector`'s.
    """

    n: int
    sensor_fate: np.ndarray
    crc_byte: np.ndarray
    crc_mask: np.ndarray
    status_sent: np.ndarray
    babble_frames: np.ndarray
    cmd_budget: np.ndarray
    cmd_lost: np.ndarray
    restart: np.ndarray
    cause: np.ndarray
    status_lost: np.ndarray
    starved_status: np.ndarray
    counts: dict[str, int]
    loss_runs: int
    longest_loss_run: int

    def counts_upto(self, steps: int) -> tuple[dict[str, int], int, int]:
        """The sensor-side counts, loss runs and longest loss run of the first ``steps`` steps (what an
        injector stopped after ``steps`` steps holds)."""
        steps = max(0, min(int(steps), self.n))
        if steps == self.n:
            return dict(self.counts), self.loss_runs, self.longest_loss_run
        counts = dict.fromkeys(FAULT_KINDS, 0)
        cause = np.bincount(self.cause[:steps], minlength=len(CAUSES))
        for i, kind in enumerate(CAUSES):
            if kind:
                counts[kind] = int(cause[i])
        nb = self.babble_frames[:steps]
        counts["babble_steps"] = int(np.count_nonzero(nb))
        counts["babble_frames"] = int(nb.sum(dtype=np.int64))
        counts["status_lost"] = int(self.status_lost[:steps].sum())
        counts["starved_status"] = int(self.starved_status[:steps].sum())
        counts["restarts"] = int(self.restart[:steps].sum())
        runs, longest = _loss_runs(self.sensor_fate[:steps] == FATE_MISSING)
        return counts, runs, longest

    @property
    def restart_steps(self) -> tuple[int, ...]:
        """The steps before whose tick the firmware is reset."""
        return tuple(np.flatnonzero(self.restart).tolist())


#: :attr:`FateTable.cause` codes: the :data:`FAULT_KINDS` count each sensor-frame fault goes to
CAUSES = ("", "lost", "burst_lost", "silenced", "starved_sensors", "crc_corrupted", "repeated", "out_of_range")


def _loss_runs(missing: np.ndarray) -> tuple[int, int]:
    edges = np.diff(np.concatenate([[0], missing.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return int(starts.size), int((ends - starts).max()) if starts.size else 0


def _mask(windows: list[tuple[int, int]], n: int) -> np.ndarray:
    m = np.zeros(n, dtype=bool)
    for a, b in windows:
        m[a:b] = True
    return m


def precompute_fates(plan: FaultPlan, Ts: float, n: int, can_config: Any = None, *, sensor_length: int = 48,
                     status_length: int = 8, status_period: int = 10, chunk: int = 2048) -> FateTable:
    """The decisions :class:`~hil.injector.FaultInjector` takes over a run of ``n`` steps, computed with numpy.

    The same random streams as the injector (``default_rng(plan.seed)``: ``random(3)`` per step, and
    for a corrupted frame ``integers(sensor_length - 2)`` then ``integers(8)``; ``default_rng([seed, 1])``:
    ``random()`` per step), drawn in blocks of ``chunk`` steps and re-drawn up to each corrupted
    frame, so the streams stay aligned; the same windows, validation errors, babble budget arithmetic
    and repeat rule (a repeat needs a frame sent since the last restart, else the frame goes out OK).

    Parameters
    ----------
    plan : FaultPlan
    Ts : float
        step, s.
    n : int
        steps of the run.
    can_config : CanConfig, optional
        bus timing of the babble budget (as :class:`~hil.injector.FaultInjector`'s).
    sensor_length, status_length : int
        PlantSensors / PlantStatus payload bytes (the DBC's).
    status_period : int
        PlantStatus is sent on the steps ``k % status_period == 0``.

    Raises
    ------
    ConfigError
        a window or restart that does not fit the run (the injector's messages).
    """
    from can_bus.busload import frame_time_s

    Ts, n = float(Ts), int(n)
    babble_steps = window_steps("babble", tuple((t, d) for t, d, _ in plan.babble), Ts, n)
    bursts = _mask(window_steps("burst", plan.bursts, Ts, n), n)
    silences = _mask(window_steps("silence", plan.silences, Ts, n), n)
    oor = _mask(window_steps("oor", plan.out_of_range, Ts, n), n)
    restart = np.zeros(n, dtype=bool)
    for t_restart in plan.restarts:
        k = round(t_restart / Ts)
        if k >= n:
            raise ConfigError(f"fault restart at {t_restart:g} s: after the run's {n * Ts:g} s")
        restart[k] = True
    fd = bool(getattr(can_config, "fd", True))
    br = float(getattr(can_config, "bitrate_bps", 500_000))
    dbr = float(getattr(can_config, "data_bitrate_bps", 2_000_000))

    def ft(length: int) -> float:
        return frame_time_s(length, fd=fd, bitrate_bps=br, data_bitrate_bps=dbr)

    counts = dict.fromkeys(FAULT_KINDS, 0)
    has_status = (np.arange(n) % status_period) == 0
    status_sent = has_status.copy()
    babble_frames = np.zeros(n, dtype=np.uint16)
    cmd_budget = np.full(n, np.nan)
    starved = np.zeros(n, dtype=bool)            # the sensor frame did not fit a babble step
    starved_status = np.zeros(n, dtype=bool)
    t_sensor, t_status, tb = ft(sensor_length), ft(status_length), ft(BABBLE_LENGTH)
    for (a, b), w in zip(babble_steps, plan.babble):   # FaultInjector.apply / _babble_step, step by step
        load = w[2]
        for k in range(a, b):
            if babble_frames[k] or not math.isnan(cmd_budget[k]):
                continue                 # overlapping windows: the first (sorted) one applies
            nb = max(1, math.ceil(load * Ts / tb - 1e-9))
            babble_frames[k] = nb
            counts["babble_steps"] += 1
            counts["babble_frames"] += nb
            budget = (1.0 - load) * Ts
            frames = [("sensor", t_sensor)] + ([("status", t_status)] if has_status[k] else [])
            for what, need in frames:
                if need <= budget:
                    budget -= need
                elif what == "sensor":
                    counts["starved_sensors"] += 1
                    starved[k] = True
                else:
                    counts["starved_status"] += 1
                    starved_status[k] = True
                    status_sent[k] = False
            cmd_budget[k] = budget
    # the windows, in the injector's order of precedence
    in_burst = bursts & ~starved
    counts["burst_lost"] = int(in_burst.sum())
    counts["status_lost"] = int((in_burst & status_sent).sum())
    status_sent &= ~in_burst
    in_silence = silences & ~starved & ~bursts
    counts["silenced"] = int(in_silence.sum())
    in_oor = oor & ~starved & ~bursts & ~silences
    counts["out_of_range"] = int(in_oor.sum())
    free = ~(starved | bursts | silences | oor)        # the random kinds decide these steps
    fate = np.zeros(n, dtype=np.uint8)
    fate[starved | in_burst | in_silence] = FATE_MISSING
    fate[in_oor] = FATE_OUT_OF_RANGE
    crc_byte = np.zeros(n, dtype=np.uint8)
    crc_mask = np.zeros(n, dtype=np.uint8)
    r_all = np.empty((n, 3))
    rng = np.random.default_rng(plan.seed)
    k = 0
    while k < n:
        m = min(chunk, n - k)
        state = rng.bit_generator.state
        r = rng.random(3 * m).reshape(m, 3)
        hit = free[k:k + m] & ~(r[:, 0] < plan.loss) & (r[:, 1] < plan.crc)
        first = np.flatnonzero(hit)
        if first.size == 0:
            r_all[k:k + m] = r
            k += m
            continue
        j = int(first[0])
        rng.bit_generator.state = state                 # the same draws up to the corrupted frame
        r_all[k:k + j + 1] = rng.random(3 * (j + 1)).reshape(j + 1, 3)
        crc_byte[k + j] = 2 + int(rng.integers(sensor_length - 2))
        crc_mask[k + j] = 1 << int(rng.integers(8))
        k += j + 1
    lost = free & (r_all[:, 0] < plan.loss)
    crc = free & ~lost & (r_all[:, 1] < plan.crc)
    rep = free & ~lost & ~crc & (r_all[:, 2] < plan.repeat)
    fate[lost] = FATE_MISSING
    fate[crc] = FATE_CRC
    counts["lost"] = int(lost.sum())
    counts["crc_corrupted"] = int(crc.sum())
    # a repeat needs a previous frame: one sent (not corrupted) since the last restart (which clears
    # it after its own step); a repeat candidate is sent either way, so it counts as such a frame
    sent_clean = (fate != FATE_MISSING) & (fate != FATE_CRC)
    idx = np.arange(n)
    last_sent = np.maximum.accumulate(np.where(sent_clean, idx, -1))
    before = np.concatenate([[-1], last_sent[:-1]])[:n]          # last clean frame before step k
    rsteps = np.flatnonzero(restart)
    last_restart = np.full(n, -1, dtype=np.int64)                 # the last restart r < k
    if rsteps.size:
        pos = np.searchsorted(rsteps, idx, side="left")
        last_restart = np.where(pos > 0, rsteps[np.maximum(pos - 1, 0)], -1)
    have_prev = (before >= 0) & (before > last_restart)
    repeated = rep & have_prev
    fate[repeated] = FATE_REPEATED
    counts["repeated"] = int(repeated.sum())
    counts["restarts"] = int(rsteps.size)
    cause = np.zeros(n, dtype=np.uint8)
    for i, mask in enumerate((lost, in_burst, in_silence, starved, crc, repeated, in_oor), start=1):
        cause[mask] = i
    runs, longest = _loss_runs(fate == FATE_MISSING)
    cmd_lost = np.random.default_rng([plan.seed, 1]).random(n) < plan.cmd_loss
    return FateTable(n=n, sensor_fate=fate, crc_byte=crc_byte, crc_mask=crc_mask, status_sent=status_sent,
                     babble_frames=babble_frames, cmd_budget=cmd_budget, cmd_lost=cmd_lost, restart=restart,
                     cause=cause, status_lost=in_burst & has_status & ~starved_status,
                     starved_status=starved_status, counts=counts, loss_runs=runs, longest_loss_run=longest)
