"""Why the ride frontier is where it is: what no certification of a time-varying delay can beat.

A certified ``gamma`` for every ``tau(t)`` in ``[tau_min, tau_max]`` bounds in particular the H-infinity norm at
every **constant** delay of the range (constant delays are admissible signals).  So the best ride comfort of any
gain whose constant-delay norms stay below ``gamma`` is an upper limit of what a certified design can deliver,
whatever its certificate: the **constant-delay relaxation**.  :func:`relaxed_frontier` traces it by the tuning
of :mod:`synthesis.tune` (exact gradients) with the cap on the exact constant-delay norm enforced by a large
penalty and tightened until :func:`synthesis.certificate.certify` (the independent sweep, 11 delays x 5 masses)
confirms it, for several pitch weights, bump margins and starts.

It is a local optimisation of a nonconvex problem, so a relaxed point is *one* gain that meets the
relaxation, not the optimum of it: the frontier it traces is evidence (each point measured, its gain stored),
not a proof of impossibility.  The other side, :func:`synthesis.worstdelay.worst_delay_gain`, shows how much
of the certified ``gamma`` the time-varying delay really costs for a given gain (a lower bound by an
adversarial delay signal).  ``python benchmarks/bench_ride.py --bounds`` records both
(benchmarks/results/ride_bounds.json, synthesis/METHODS.md).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from suspension_core.params import DesignSpec, VehicleParams
from synthesis.certificate import certify
from synthesis.tune import TuneProblem, TuneSettings, tune_gain

__all__ = ["RelaxedPoint", "relaxed_point", "relaxed_frontier", "best_balanced"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RelaxedPoint:
    """One gain of the constant-delay relaxation: its settings, exact worst constant-delay norm and predicted
    comfort (mean RMS ratios over the tuning's masses and delays, as :class:`synthesis.ride.FrontierPoint`)."""

    gamma_cap: float
    w_phi: float
    bump_margin: float
    start: str
    constant_norm: float          # worst H-infinity norm over constant delays x masses (certify's sweep)
    cap_met: bool                 # constant_norm <= gamma_cap (the relaxation holds)
    predicted_rz: float
    predicted_rp: float
    bump: dict
    rounds: int
    time_s: float
    K: np.ndarray


def relaxed_point(p: VehicleParams, spec: DesignSpec, gamma_cap: float, *, w_phi: float, bump_margin: float = 0.85,
                  K0: np.ndarray | None = None, start: str = "passive", rounds: int = 3, maxiter: int = 400,
                  penalty: float = 1e5) -> RelaxedPoint:
    """The tuning of :mod:`synthesis.tune` from ``K0`` (default the passive car) with no small-gain cap and the
    constant-delay H-infinity cap ``gamma_cap`` (``inf``: none); when the exact worst constant-delay norm
    exceeds ``gamma_cap`` the tuning's grid cap is lowered in proportion and the tuning continues from its
    last gain, up to ``rounds`` times.  ``cap_met`` says whether the returned gain satisfies the relaxation."""
    t0 = time.perf_counter()
    K = np.zeros((2, 10)) if K0 is None else np.asarray(K0, float)
    cap, norm, r, pb, k = gamma_cap, math.inf, None, None, 0
    for k in range(1, rounds + 1):
        s = TuneSettings(hinf_cap=cap, w_phi=w_phi, penalty=penalty, maxiter=maxiter, bump_margin=bump_margin)
        pb = TuneProblem(p, spec, s)
        r = tune_gain(p, spec, K, s, problem=pb)
        K = r.K
        norm = certify(p, spec, K, 1.0, controller="I", preview=True).worst_norm
        log.info("relaxed point (cap %.4g, w_phi %g, bump %.2f, %s) round %d: constant-delay norm %.4f, "
                 "ratios %.3f / %.3f", gamma_cap, w_phi, bump_margin, start, k, norm, r.rms_ratio["d2zc"],
                 r.rms_ratio["d2phi"])
        if not math.isfinite(gamma_cap) or norm <= gamma_cap:
            break
        cap *= gamma_cap / norm
    assert pb is not None and r is not None   # rounds >= 1
    rz, rp = pb.ride_ratios(K)            # the last round's precomputed responses (masses, RMS delays)
    return RelaxedPoint(gamma_cap=float(gamma_cap), w_phi=float(w_phi), bump_margin=float(bump_margin), start=start,
                        constant_norm=float(norm), cap_met=bool(norm <= gamma_cap), predicted_rz=float(rz.mean()),
                        predicted_rp=float(rp.mean()), bump=dict(r.bump), rounds=k,
                        time_s=time.perf_counter() - t0, K=K)


def relaxed_frontier(p: VehicleParams, spec: DesignSpec, gamma_cap: float, *, w_phis=(1.5, 2.5, 4.0, 8.0),
                     bump_margins=(0.85, 0.98), starts: dict | None = None, **kw) -> list[RelaxedPoint]:
    """:func:`relaxed_point` for every pitch weight x bump margin x start (``starts``: name -> gain; default
    the passive car only)."""
    starts = {"passive": None} if starts is None else starts
    return [relaxed_point(p, spec, gamma_cap, w_phi=w, bump_margin=b, K0=K0, start=name, **kw)
            for w in w_phis for b in bump_margins for name, K0 in starts.items()]


def best_balanced(points: list[RelaxedPoint]) -> RelaxedPoint | None:
    """The point meeting its cap with the smallest ``max(rz, rp)`` (None if none meets it)."""
    ok = [q for q in points if q.cap_met]
    return min(ok, key=lambda q: max(q.predicted_rz, q.predicted_rp)) if ok else None

