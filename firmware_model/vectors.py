"""The controller step's test vectors and the models they are checked against, for every build of the C.

A vector is one harness operation (:data:`OP_STEP` on the running state, :data:`OP_INIT_STEP` on a fresh
one, :data:`OP_FAIL_SAFE`) and the nine raw int32 sensor inputs; a result is one :data:`RESULT_DTYPE`
record (the returned forces and mode and the whole state after the call).  The same records come from:

* :func:`model_results`: the Python integer model (:func:`codegen.fxstep.reference_step`, the modes
  and the fail-safe ramp as ``suspension_ctrl.c`` does them) -- the reference;
* :func:`replica_results`: the firmware replica (:class:`firmware_model.replica.Replica`; for a speed schedule
  :class:`firmware_model.sched_replica.ScheduledReplica`, each vector with its raw speed);
* :func:`host_results`: the host gcc build of the generated C, through ctypes;
* the Cortex-M4 build under qemu (:func:`firmware_model.qemu.run_image`).

:func:`make_vectors` draws random blocks over the whole int32 range, the physical envelope, edges and
mode changes; :func:`sensitivity_vectors` searches vectors that expose a one-LSB change of any
coefficient (:func:`perturb`), so that a comparison that passes would have caught it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from codegen.fixedpoint import INT32_MAX, INT32_MIN, FixedPointDesign
from codegen.fxstep import BatchStep, ramp_to_zero, reference_step
from codegen.schedule import ScheduledDesign

__all__ = ["OP_STEP", "OP_INIT_STEP", "OP_FAIL_SAFE", "RESULT_DTYPE", "Mismatch", "vector_block", "make_vectors",
           "sensitivity_vectors", "perturb", "model_results", "core_results", "replica_results", "host_results",
           "first_mismatch"]

log = logging.getLogger(__name__)

#: harness operations (the ``op`` word of a vector record)
OP_STEP = 0
OP_INIT_STEP = 1
OP_FAIL_SAFE = 2

#: one output record of the harness (little-endian, 20 bytes)
RESULT_DTYPE = np.dtype([("force", "<i2", (2,)), ("state_force", "<i2", (2,)), ("eta", "<i4", (2,)),
                         ("mode", "u1"), ("state_mode", "u1"), ("pad", "<u2")])
assert RESULT_DTYPE.itemsize == 20


def _envelope(design: FixedPointDesign) -> np.ndarray:
    """Physical envelope of each input in LSB: 0.1 m deflections, 3 m/s velocities, 2 cm tyres, 3 m/s road."""
    phys = np.array([0.1, 0.1, 3.0, 3.0, 0.02, 0.02, 3.0, 3.0, 3.0])[: design.n_in]
    return np.minimum(phys / np.asarray(design.input_lsb), INT32_MAX)


def vector_block(kind: str, n: int, design: FixedPointDesign, rng: np.random.Generator) -> np.ndarray:
    """``n`` input vectors of one kind, ``(n, n_in)`` int64: ``"envelope"`` (uniform over the physical
    envelope), ``"int32"`` (the whole range), ``"edges"`` (the int32 edges and small values), ``"small"``,
    ``"smooth"`` (sinusoids through zero), ``"alternate"`` (full scale of alternating sign) or ``"clamp"``
    (forces within a few LSB of the saturation); :func:`make_vectors` mixes them."""
    m = design.n_in
    env = _envelope(design)
    if kind == "envelope":
        v = rng.uniform(-1, 1, (n, m)) * env
    elif kind == "int32":
        v = rng.integers(INT32_MIN, INT32_MAX, (n, m), endpoint=True)
    elif kind == "edges":
        v = rng.choice(np.array([INT32_MIN, INT32_MIN + 1, -2, -1, 0, 1, 2, INT32_MAX - 1, INT32_MAX]), (n, m))
    elif kind == "small":
        v = rng.integers(-20000, 20001, (n, m))
    elif kind == "smooth":  # sinusoids through zero: sign changes of every input, a moving filter state
        t = np.arange(n)[:, None]
        f = rng.uniform(1e-3, 5e-2, m)
        ph = rng.uniform(0, 2 * np.pi, m)
        v = np.sin(2 * np.pi * f * t + ph) * env * rng.uniform(0.05, 1.0, m)
    elif kind == "alternate":  # +-full scale alternating: drives the forces and the filter to their extremes
        s = np.where(rng.random(m) < 0.5, 1, -1)
        sign = np.where(np.arange(n)[:, None] % rng.integers(1, 50) == 0, -1, 1) * s
        v = np.where(np.cumprod(sign, axis=0) > 0, INT32_MAX, INT32_MIN)
    elif kind == "clamp":  # forces within a few LSB of +-UMAX_RAW (the saturation edge)
        d = rng.uniform(-1, 1, (n, m)) * env
        u = np.abs(d[:, :8] @ np.array([r.values[:8] for r in design.gain_rows]).T).max(axis=1)
        target = design.umax_raw + rng.integers(-3, 4, n)
        v = d * (target / np.maximum(u, 1e-9))[:, None]
        if design.n_eta:
            v[:, design.road_index] = 0  # eta stays 0 from the block's init: |u| lands at the target
    else:  # pragma: no cover
        raise ValueError(kind)
    return np.clip(np.rint(np.asarray(v, float)) if kind in ("envelope", "smooth", "clamp") else v,
                   INT32_MIN, INT32_MAX).astype(np.int64)


_KINDS = ("envelope", "int32", "edges", "small", "smooth", "alternate", "clamp")


def make_vectors(design: FixedPointDesign, n: int, seed: int = 0, max_block: int = 1000,
                 fail_safe_fraction: float = 0.08, sensitivity: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Test vectors: sequences (blocks) through one state, each starting with a re-init.

    Each block (length 1..``max_block``) is one kind: ``envelope`` (uniform in the physical range),
    ``int32`` (anywhere: saturating), ``edges`` (``INT32_MIN``, ``-1``, ``0``, ``INT32_MAX``...),
    ``small`` (around zero, sign changes), ``smooth`` (sinusoids), ``alternate`` (full scale with sign
    flips), ``clamp`` (forces at the saturation limit +-3 LSB); about ``fail_safe_fraction`` of the blocks
    enter the fail-safe part way and keep stepping in it (ramp to 0, inputs ignored).  With
    ``sensitivity`` the last vectors are :func:`sensitivity_vectors` (a few hundred), so that a one-LSB
    change in any generated constant changes the results.

    Returns
    -------
    (ops, inputs) : ndarray (n,) uint32, ndarray (n, n_in) int64
    """
    rng = np.random.default_rng(seed)
    sens = sensitivity_vectors(design, seed=seed) if sensitivity else None
    n_sens = len(sens[0]) if sens else 0
    n_rand = n - n_sens
    if n_rand < 0:
        raise ValueError(f"n = {n} is fewer than the {n_sens} sensitivity vectors")
    ops = np.full(n_rand, OP_STEP, np.uint32)
    inputs = np.zeros((n_rand, design.n_in), np.int64)
    k = 0
    while k < n_rand:
        length = min(n_rand - k, int(rng.integers(1, max_block + 1) if rng.random() < 0.9 else rng.integers(1, 8)))
        kind = _KINDS[int(rng.integers(len(_KINDS)))]
        inputs[k:k + length] = vector_block(kind, length, design, rng)
        ops[k] = OP_INIT_STEP
        if length > 2 and rng.random() < fail_safe_fraction:
            at = k + int(rng.integers(1, length))
            ops[at:at + int(rng.integers(1, 4))] = OP_FAIL_SAFE
        k += length
    if sens:
        ops, inputs = np.concatenate([ops, sens[0]]), np.concatenate([inputs, sens[1]])
    return ops, inputs


def perturb(design: FixedPointDesign, table: str, row: int, col: int, delta: int) -> FixedPointDesign:
    """``design`` with one generated constant changed by ``delta`` LSB.

    ``table`` ``"K"``: coefficient ``col`` of gain row ``row`` (``SUSPENSION_CTRL_K_<row>_<col>``);
    ``"F"``: coefficient ``col`` of filter row ``row`` (``AD_<row>_<col>``, or ``BD_<row>`` for
    ``col == n_eta``).
    """
    import dataclasses

    attr = {"K": "gain_rows", "F": "filter_rows"}[table]
    rows = list(getattr(design, attr))
    c = list(rows[row].coeffs)
    c[col] += delta
    rows[row] = dataclasses.replace(rows[row], coeffs=tuple(c))
    changed: dict[str, Any] = {attr: tuple(rows)}
    return dataclasses.replace(design, **changed)


def _simulate(K: np.ndarray, ks: Sequence[int], F: np.ndarray, fs: Sequence[int], umax: int,
              X: np.ndarray, eta0: np.ndarray | None = None) -> np.ndarray:
    """Batch of blocks ``step(X[:, 0]); ...; step(X[:, L-1])`` from eta ``eta0`` (default 0, after init):
    the saturated forces and the new eta after every step, shape ``(N, L, 2 + n_eta)``
    (:class:`codegen.fxstep.BatchStep` with these coefficients: the exact int64 model of the C)."""
    N, L, m = X.shape
    n = F.shape[0]
    step = BatchStep(K, ks, F, fs, umax, road_index=m - 1)
    eta = np.zeros((N, n), np.int64) if eta0 is None else eta0.astype(np.int64)
    out = np.empty((N, L, 2 + n), np.int64)
    for k in range(L):
        _, out[:, k, :2], eta = step(eta, X[:, k])
        out[:, k, 2:] = eta
    return out


#: steps of full-scale road input that charge the preview filter before an eta column is probed
_ETA_CHARGE_STEPS = 200


def sensitivity_vectors(design: FixedPointDesign, per_constant: int = 2, seed: int = 0,
                        candidates: int = 32768) -> tuple[np.ndarray, np.ndarray]:
    """Short blocks that expose a change of ONE LSB (+1 and -1) in any single generated constant.

    For every coefficient of the gain rows (``K_r_j``) and of the filter rows (``AD_i_j``, ``BD_i``),
    candidate blocks (init, then a few steps) are searched with an exact int64 batch model for ones
    whose forces or eta differ when that coefficient alone is changed by +-1; ``per_constant`` of them
    are kept per coefficient and sign.  The shifts are large (2^-41 for the gain rows of Controller I),
    so random inputs almost never reveal such a change: the gain candidates put one large input
    (``|in_j|`` up to 2^31) against a cancelling one, so the force stays unsaturated while the changed
    product moves the accumulator by ``in_j``; for an eta column, :data:`_ETA_CHARGE_STEPS` steps of
    full-scale road velocity charge the filter first and the last step cancels the eta contribution.

    Returns
    -------
    (ops, inputs) : as :func:`make_vectors` (each block: ``OP_INIT_STEP`` then ``OP_STEP`` s).
    """
    rng = np.random.default_rng(seed)
    n, m = design.n_eta, design.n_in
    K = np.array([r.coeffs for r in design.gain_rows], np.int64)
    ks = [r.shift for r in design.gain_rows]
    F = np.array([r.coeffs for r in design.filter_rows], np.int64).reshape(n, n + 1)
    fs = [r.shift for r in design.filter_rows]
    env = _envelope(design)
    targets = [("K", r, j) for r in range(2) for j in range(8 + n)] + [("F", i, j) for i in range(n)
                                                                        for j in range(n + 1)]
    blocks: list[Any] = []

    def cancel(x: np.ndarray, r: int, pull: np.ndarray, exclude: int) -> None:
        i = max((c for c in range(8) if c != exclude), key=lambda c: abs(int(K[r, c])))
        x[:, i] = np.clip(x[:, i] - np.rint(pull / float(K[r, i])), INT32_MIN, INT32_MAX).astype(np.int64)

    for table, r, j in targets:
        N = candidates
        eta_col = table == "K" and j >= 8
        X = np.rint(rng.uniform(-1, 1, (N, 2, m)) * env * 10.0 ** rng.uniform(-4, -1, (N, 1, 1))).astype(np.int64)
        big = (rng.integers(1 << 30, 1 << 31, N) * rng.choice([-1, 1], N)).astype(np.int64)
        if table == "K" and j < 8:
            other = max(abs(int(K[r, c])) for c in range(8) if c != j)
            scale = min(1.0, 0.99 * other / max(1, abs(int(K[r, j]))))
            X[:, 0, j] = np.rint(big * scale).astype(np.int64)
            cancel(X[:, 0], r, K[r, j] * X[:, 0, j].astype(float), j)
        elif eta_col:
            # charge: full-scale road with sign flips every `period` steps; probe at the step of largest |eta_l|
            R, W, col = 64, _ETA_CHARGE_STEPS, 2 + j - 8
            period = rng.integers(1, W + 1, R)
            sign = np.where((np.arange(W)[None, :] // period[:, None]) % 2 == 0, 1, -1)
            P = np.zeros((R, W, m), np.int64)
            P[:, :, m - 1] = np.clip(big[:R, None] * sign, INT32_MIN, INT32_MAX)
            pre = _simulate(K, ks, F, fs, design.umax_raw, P)
            best = np.abs(pre[:, :, col]).argmax(axis=1)
            idx = np.arange(N) % R
            eta0 = pre[idx, best[idx], 2:]
            X = X[:, :1]
            pull = sum(K[r, 8 + k] * eta0[:, k].astype(float) for k in range(n))
            cancel(X[:, 0], r, pull, -1)
            ref = _simulate(K, ks, F, fs, design.umax_raw, X, eta0).reshape(N, -1)
            for delta in (1, -1):
                K2 = K.copy()
                K2[r, j] += delta
                hit = np.flatnonzero((_simulate(K2, ks, F, fs, design.umax_raw, X, eta0).reshape(N, -1)
                                      != ref).any(axis=1))
                if hit.size < per_constant:
                    log.warning("K[%d,%d]%+d: only %d of %d candidate blocks reveal it", r, j, delta, hit.size, N)
                blocks.extend(np.concatenate([P[idx[h], :best[idx[h]] + 1], X[h]]) for h in hit[:per_constant])
            continue
        else:
            X[:, 0, m - 1] = big
            X[:, 1, m - 1] = big[::-1] // 2
        ref = _simulate(K, ks, F, fs, design.umax_raw, X).reshape(N, -1)
        for delta in (1, -1):
            K2, F2 = K.copy(), F.copy()
            (K2 if table == "K" else F2)[r, j] += delta
            hit = np.flatnonzero((_simulate(K2, ks, F2, fs, design.umax_raw, X).reshape(N, -1) != ref).any(axis=1))
            if hit.size < per_constant:
                log.warning("%s[%d,%d]%+d: only %d of %d candidate blocks reveal it", table, r, j, delta,
                            hit.size, N)
            blocks.extend(X[h] for h in hit[:per_constant])
    ops = np.concatenate([np.array([OP_INIT_STEP] + [OP_STEP] * (len(b) - 1), np.uint32) for b in blocks])
    inputs = np.concatenate(blocks).astype(np.int64)
    return ops, inputs


def _modes() -> dict[str, int]:
    from can_bus.layout import load_database

    sig = load_database().get_message_by_name("ActuatorCmd").get_signal_by_name("Mode")
    return {str(name): int(v) for v, name in (sig.choices or {}).items()}


StepFn = Callable[[FixedPointDesign, Sequence[int], Sequence[int]],
                  tuple[tuple[int, int], tuple[int, int], tuple[int, ...]]]


def model_results(design: FixedPointDesign, ops: np.ndarray, inputs: np.ndarray,
                  step: StepFn = reference_step) -> np.ndarray:
    """What the harness must write, from the Python integer model of the C.

    ``step`` (default :func:`codegen.fxstep.reference_step`) gives the ACTIVE step; init, the
    mode transitions and the fail-safe ramp (:func:`codegen.fxstep.ramp_to_zero`) are modelled
    here as ``suspension_ctrl.c`` does them.
    """
    modes = _modes()
    m_init, m_active, m_fail = modes["INIT"], modes["ACTIVE"], modes["FAIL_SAFE"]
    out = np.zeros(len(ops), RESULT_DTYPE)
    eta: tuple[int, ...] = (0,) * design.n_eta
    force = (0, 0)
    mode = m_init
    rows = inputs.tolist()
    for k, op in enumerate(np.asarray(ops).tolist()):
        if op == OP_INIT_STEP:
            eta, force, mode = (0,) * design.n_eta, (0, 0), m_init
        if op == OP_FAIL_SAFE or mode == m_fail:
            mode = m_fail
            force = (ramp_to_zero(force[0], design.ramp_raw), ramp_to_zero(force[1], design.ramp_raw))
        elif op in (OP_STEP, OP_INIT_STEP):
            _, force, eta = step(design, eta, rows[k])
            mode = m_active
        else:
            raise ValueError(f"op {op} at {k}")
        r = out[k]
        r["force"] = force
        r["state_force"] = force
        r["eta"] = tuple(eta) + (0,) * (2 - len(eta))
        r["mode"] = mode
        r["state_mode"] = mode
    return out


def core_results(core: Any, ops: np.ndarray, inputs: np.ndarray, speeds: np.ndarray | None = None) -> np.ndarray:
    """The records of any controller with the replica's interface (``init``, ``step``, ``fail_safe``,
    ``state``): called as the harness calls the C, its state read after each call; with ``speeds``, each step
    is ``step(inputs[k], speeds[k])`` (the raw VehicleSpeed: the scheduled controller's)."""
    out = np.zeros(len(ops), RESULT_DTYPE)
    rows = np.asarray(inputs).tolist()
    speed = None if speeds is None else np.asarray(speeds).tolist()
    for k, op in enumerate(np.asarray(ops).tolist()):
        if op == OP_INIT_STEP:
            core.init()
        if op == OP_FAIL_SAFE:
            mode, force = core.fail_safe()
        else:
            mode, force = core.step(rows[k]) if speed is None else core.step(rows[k], speed[k])
        st = core.state
        r = out[k]
        r["force"] = force
        r["state_force"] = st.force
        r["eta"] = tuple(st.eta) + (0,) * (2 - len(st.eta))
        r["mode"] = int(mode)
        r["state_mode"] = int(st.mode)
    return out


def replica_results(design: FixedPointDesign | ScheduledDesign, ops: np.ndarray, inputs: np.ndarray,
                    speeds: np.ndarray | None = None) -> np.ndarray:
    """The same records from the firmware replica (:class:`firmware_model.replica.Replica`, or for a schedule
    :class:`firmware_model.sched_replica.ScheduledReplica` stepped at ``speeds``)."""
    from firmware_model.replica import Replica
    from firmware_model.sched_replica import ScheduledReplica

    core = ScheduledReplica(design) if isinstance(design, ScheduledDesign) else Replica(design)
    return core_results(core, ops, inputs, speeds)


def host_results(shared_library: Path, design: FixedPointDesign, ops: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """The same records from the host gcc build (``libsuspension_ctrl.so`` of
    :func:`codegen.build.build_host`), through :class:`firmware_model.c_core.CCore` (ctypes)."""
    from firmware_model.c_core import CCore

    return core_results(CCore(shared_library, design), ops, inputs)


@dataclass(frozen=True)
class Mismatch:
    """The first record where two result arrays differ."""

    index: int
    expected: tuple
    got: tuple

    def __str__(self) -> str:
        names = ("force", "state_force", "eta", "mode", "state_mode")
        fields = [f"{n}: expected {e}, got {g}" for n, e, g in zip(names, self.expected, self.got) if e != g]
        return f"vector {self.index}: " + "; ".join(fields)


def _as_tuple(rec: np.void) -> tuple:
    return (tuple(int(v) for v in rec["force"]), tuple(int(v) for v in rec["state_force"]),
            tuple(int(v) for v in rec["eta"]), int(rec["mode"]), int(rec["state_mode"]))


def first_mismatch(expected: np.ndarray, got: np.ndarray) -> Mismatch | None:
    """``None`` if the two :data:`RESULT_DTYPE` arrays are identical, else the first differing record."""
    if expected.shape != got.shape:
        raise ValueError(f"{expected.shape} vs {got.shape} records")
    diff = np.flatnonzero(expected.view(np.uint8).reshape(len(expected), -1)
                          != got.view(np.uint8).reshape(len(got), -1))
    if diff.size == 0:
        return None
    i = int(diff[0] // RESULT_DTYPE.itemsize)
    return Mismatch(i, _as_tuple(expected[i]), _as_tuple(got[i]))
