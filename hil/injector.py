"""The fault injector of the lockstep HIL: a :class:`hil.faults.FaultPlan` applied, step by step, to the frames
the plant node sends, and (through the firmware node's transmit filter) to the firmware's commands.

What became of each step's sensor frame and command is recorded as a :mod:`hil.fates` code
(``FATE_*``); :func:`hil.fates.precompute_fates` takes the same decisions for a whole run at once.
"""

from __future__ import annotations

import math
from typing import Any

import can
import numpy as np

from can_bus.e2e import read_counter
from hil.fates import FATE_CRC, FATE_MISSING, FATE_OK, FATE_OUT_OF_RANGE, FATE_REPEATED, pack_fates
from hil.faults import BABBLE_ID, BABBLE_LENGTH, FAULT_KINDS, OOR_RAW, OOR_SIGNAL, FaultPlan, window_steps
from suspension_core.errors import ConfigError

__all__ = ["FaultInjector"]


def _in(k: int, ws: list[tuple[int, int]]) -> bool:
    return any(a <= k < b for a, b in ws)


class FaultInjector:
    """Applies a :class:`FaultPlan` to the plant node's transmitted frames, step by step.

    Parameters
    ----------
    plan : FaultPlan
    codec : Codec
        the **plant's** codec (its PlantSensors sender re-protects out-of-range frames).
    Ts : float
        step, s.
    n : int
        steps of the run (windows and restarts beyond it are refused).

    Attributes
    ----------
    counts : dict
        injected faults per kind (:data:`FAULT_KINDS`).
    loss_runs, longest_loss_run : int
        runs of consecutive steps without a sensor frame (any cause), and the longest.
    """

    def __init__(self, plan: FaultPlan, codec: Any, Ts: float, n: int, can_config: Any = None) -> None:
        self.plan, self.codec, self.Ts, self.n = plan, codec, float(Ts), int(n)
        db = codec.db
        self.id_sensors = db.get_message_by_name("PlantSensors").frame_id
        self.id_cmd = db.get_message_by_name("ActuatorCmd").frame_id
        steps = window_steps("babble", tuple((t, d) for t, d, _ in plan.babble), Ts, n)
        self._babble = [(a, b, w[2]) for (a, b), w in zip(steps, plan.babble)]   # (first step, end, bus share)
        self._frame_time = self._frame_timer(db, can_config)
        self._cmd_rng = np.random.default_rng([plan.seed, 1])
        #: bus time left for the firmware's frames of the current step (None: no babble this step)
        self._budget: float | None = None
        #: the babbling node's frames of the current step (the runner sends them before the plant's)
        self.babble_out: list[can.Message] = []
        #: False when the ActuatorCmd of the last filtered step did not reach the bus
        self.cmd_sent = True
        #: per step, what became of the sensor frame / the ActuatorCmd (``FATE_*``; allocated once)
        self.sensor_fate = bytearray(self.n)
        self.cmd_fate = bytearray(self.n)
        self._bursts = window_steps("burst", plan.bursts, Ts, n)
        self._silences = window_steps("silence", plan.silences, Ts, n)
        self._oor = window_steps("oor", plan.out_of_range, Ts, n)
        self._restarts = set()
        for r in plan.restarts:
            k = round(r / Ts)
            if k >= n:
                raise ConfigError(f"fault restart at {r:g} s: after the run's {n * Ts:g} s")
            self._restarts.add(k)
        self._rng = np.random.default_rng(plan.seed)
        self._prev: can.Message | None = None
        self._run = 0
        self.counts = dict.fromkeys(FAULT_KINDS, 0)
        self.loss_runs = 0
        self.longest_loss_run = 0
        self.restart_status: list[dict[str, Any]] = []

    def restart_at(self, k: int) -> bool:
        """True when the firmware is to be restarted before its tick of step ``k`` (counted)."""
        if k in self._restarts:
            self.counts["restarts"] += 1
            self._prev = None      # a repeat after a restart would be the new monitor's first frame
            return True
        return False

    @property
    def restart_steps(self) -> tuple[int, ...]:
        """The steps before whose tick the firmware is restarted."""
        return tuple(sorted(self._restarts))

    def apply(self, k: int, msgs: list[can.Message]) -> tuple[list[can.Message], bool]:
        """The frames of step ``k`` as they reach the bus, and whether the sensor frame is among them.

        ``msgs`` is what the plant encoded (PlantStatus first on its steps, PlantSensors last).
        """
        r_loss, r_crc, r_rep = self._rng.random(3)
        p = self.plan
        self._budget = None
        self.babble_out = []
        load = next((ld for a, b, ld in self._babble if a <= k < b), None)
        if load is not None:
            msgs = self._babble_step(k, msgs, load)
            if not msgs or msgs[-1].arbitration_id != self.id_sensors:
                return self._sent(k, msgs, False, FATE_MISSING)
        if _in(k, self._bursts):
            self.counts["burst_lost"] += 1
            self.counts["status_lost"] += sum(m.arbitration_id != self.id_sensors for m in msgs)
            return self._sent(k, [], False, FATE_MISSING)
        *others, sensor = msgs
        if _in(k, self._silences):
            self.counts["silenced"] += 1
            return self._sent(k, others, False, FATE_MISSING)
        if _in(k, self._oor):
            self.counts["out_of_range"] += 1
            return self._sent(k, others + [self._out_of_range(sensor)], True, FATE_OUT_OF_RANGE)
        if r_loss < p.loss:
            self.counts["lost"] += 1
            return self._sent(k, others, False, FATE_MISSING)
        if r_crc < p.crc:
            self.counts["crc_corrupted"] += 1
            return self._sent(k, others + [self._corrupt(sensor)], True, FATE_CRC)
        if r_rep < p.repeat and self._prev is not None:
            self.counts["repeated"] += 1
            return self._sent(k, others + [self._copy(self._prev, bytes(self._prev.data), sensor.timestamp)], True,
                              FATE_REPEATED)
        return self._sent(k, msgs, True, FATE_OK)

    def filter_commands(self, k: int, out: list[can.Message]) -> list[can.Message]:
        """The firmware's frames of step ``k`` (``ActuatorCmd`` first) that reach the bus.

        Called once per step by the firmware node (one ``cmdloss`` draw per step whatever happens);
        sets :attr:`cmd_sent`.
        """
        r = self._cmd_rng.random()
        kept = []
        for m in out:
            is_cmd = m.arbitration_id == self.id_cmd
            if is_cmd and r < self.plan.cmd_loss:
                self.counts["cmd_lost"] += 1
                continue
            if self._budget is not None:
                need = self._frame_time(m)
                if need > self._budget:
                    self.counts["starved_cmd" if is_cmd else "starved_ctrl_status"] += 1
                    continue
                self._budget -= need
            kept.append(m)
        self.cmd_sent = any(m.arbitration_id == self.id_cmd for m in kept)
        if 0 <= k < self.n:
            self.cmd_fate[k] = FATE_OK if self.cmd_sent else FATE_MISSING
        return kept

    def _babble_step(self, k: int, msgs: list[can.Message], load: float) -> list[can.Message]:
        """A babble step: make the babbling frames, and keep the plant's frames that fit the bus time left
        (sensor frame first: lower identifier)."""
        t = msgs[-1].timestamp
        tb = self._frame_time(can.Message(arbitration_id=BABBLE_ID, is_extended_id=False, data=bytes(BABBLE_LENGTH),
                                          is_fd=self._fd, bitrate_switch=self._fd))
        nb = max(1, math.ceil(load * self.Ts / tb - 1e-9))
        self.babble_out = [can.Message(timestamp=t, arbitration_id=BABBLE_ID, is_extended_id=False,
                                       data=bytes([0xBA, k & 0xFF, i & 0xFF]) + bytes(BABBLE_LENGTH - 3),
                                       is_fd=self._fd, bitrate_switch=self._fd) for i in range(nb)]
        self.counts["babble_steps"] += 1
        self.counts["babble_frames"] += nb
        budget = (1.0 - load) * self.Ts
        kept_sensor = kept_status = None
        *others, sensor = msgs
        for m in [sensor, *others]:
            need = self._frame_time(m)
            if need <= budget:
                budget -= need
                if m is sensor:
                    kept_sensor = m
                else:
                    kept_status = m
            else:
                self.counts["starved_sensors" if m is sensor else "starved_status"] += 1
        self._budget = budget
        return [m for m in (kept_status, kept_sensor) if m is not None]

    def _frame_timer(self, db: Any, can_config: Any) -> Any:
        from can_bus.busload import frame_time_s

        fd = bool(getattr(can_config, "fd", True))
        br = float(getattr(can_config, "bitrate_bps", 500_000))
        dbr = float(getattr(can_config, "data_bitrate_bps", 2_000_000))
        self._fd = fd
        cache: dict[int, float] = {}

        def frame_time(m: can.Message) -> float:
            n = len(m.data)
            if n not in cache:
                cache[n] = frame_time_s(n, fd=fd, bitrate_bps=br, data_bitrate_bps=dbr)
            return cache[n]
        return frame_time

    def _sent(self, k: int, out: list[can.Message], sensor_sent: bool, fate: int) -> tuple[list[can.Message], bool]:
        if 0 <= k < self.n:
            self.sensor_fate[k] = fate
        if sensor_sent:
            if fate != FATE_CRC:       # a repeat copies the last frame that passes E2E
                self._prev = out[-1]
            self._run = 0
        else:
            if self._run == 0:
                self.loss_runs += 1
            self._run += 1
            self.longest_loss_run = max(self.longest_loss_run, self._run)
        return out, sensor_sent

    @staticmethod
    def _copy(msg: can.Message, data: bytes, timestamp: float) -> can.Message:
        return can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, dlc=len(data), data=data)

    def _corrupt(self, msg: can.Message) -> can.Message:
        data = bytearray(msg.data)
        i = 2 + int(self._rng.integers(len(data) - 2))     # a data byte (not the CRC, not the counter byte)
        data[i] ^= 1 << int(self._rng.integers(8))          # one bit: CRC-8 detects every single-bit error
        return self._copy(msg, bytes(data), msg.timestamp)

    def _out_of_range(self, msg: can.Message) -> can.Message:
        raw = self.codec.decode_raw(msg).as_dict()
        counter = read_counter(bytes(msg.data))
        raw.pop("Crc"), raw.pop("Counter")
        raw[OOR_SIGNAL] = OOR_RAW
        out = self.codec.encode_raw("PlantSensors", raw, counter=counter)   # same counter, valid CRC
        out.timestamp = msg.timestamp
        return out

    def summary(self) -> dict[str, Any]:
        """What ``metrics.json`` records under ``faults_injected``."""
        c = self.counts
        return {"plan": self.plan.to_dict(), "counts": dict(c),
                "sensor_frames_missing": c["lost"] + c["burst_lost"] + c["silenced"] + c["starved_sensors"],
                "commands_missing": c["cmd_lost"] + c["starved_cmd"],
                "loss_runs": self.loss_runs, "longest_loss_run": self.longest_loss_run,
                "firmware_before_restart": list(self.restart_status),
                "sensor_fates": pack_fates(self.sensor_fate), "cmd_fates": pack_fates(self.cmd_fate)}
