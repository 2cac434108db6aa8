"""Figures of the comparison report: the paper's Fig. 2-3 (frequency responses) and Fig. 4-7 (time
responses), as deterministic PNGs (matplotlib Agg, no software/date metadata).

Frequency responses (Fig. 2-3)
------------------------------
The paper plots the maximum singular value of the body heave and pitch accelerations against
frequency.  Here the input is the front road velocity ``w = dzrf`` alone (one input, so the maximum
singular value of each output is ``|H(j omega)|``), and the plant is the **true** one: the rear wheel
sees ``dzrr = e^{-j omega d} dzrf`` with the exact wheelbase delay ``d = (a + b)/v``, while a preview
controller runs its Pade filter ``eta`` on ``dzrf`` as the ECU does, and the actuator delay is the exact
``e^{-j omega tau}`` (constant ``tau``): the ride kernel :func:`synthesis.comfort.ride_frequency_response`
(its first two outputs), so every controller (II has no ``eta``) and the uncontrolled car (K = 0) see the
same road.

Examples
--------
>>> from suspension_core.config import load_config
>>> cfg = load_config()
>>> ss = sigma_set(cfg, {}, freq_hz=np.array([1.0]), taus=(0.0,), masses=(690.0,))
>>> ss.labels, ss.curves[("uncontrolled", 690.0, 0.0)][0].shape
(('uncontrolled',), (1,))
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FIG2_FILE", "FIG3_FILE", "TIME_FIGURES", "COMFORT_BANDS_HZ", "SigmaSet",
           "sigma_set", "band_peaks", "plot_sigma_controllers", "plot_sigma_mass", "plot_time_comparison",
           "plot_frontier"]

log = logging.getLogger(__name__)

FIG2_FILE = "fig2_sigma_controllers.png"
FIG3_FILE = "fig3_sigma_mass.png"
#: (road, delay kind) -> file name of the Fig. 4-7-like time-response comparison
TIME_FIGURES = {("bump", "zero"): "fig4_bump_tau0.png", ("bump", "sine"): "fig5_bump_tau.png",
                ("random", "zero"): "fig6_random_tau0.png", ("random", "sine"): "fig7_random_tau.png"}
#: ISO 2631 sensitive ranges quoted by the paper (Section 4.1): 4-8 Hz vertical, 1-2 Hz pitch
COMFORT_BANDS_HZ = {"d2zc": (4.0, 8.0), "d2phi": (1.0, 2.0)}

_COLORS = {"uncontrolled": "k", "I": "tab:red", "II": "tab:blue", "III": "tab:green"}


@dataclass(frozen=True)
class SigmaSet:
    """Frequency responses for the Fig. 2-3 plots.

    ``curves[(label, ms, tau)]`` = (|H_zc|, |H_phi|) on ``freq_hz``; ``stable[(label, ms, tau)]`` is the
    Nyquist verdict of the delayed loop (an unstable loop's curve is not a gain).
    """

    freq_hz: np.ndarray
    labels: tuple[str, ...]
    masses: tuple[float, ...]
    taus: tuple[float, ...]
    curves: dict
    stable: dict

    def envelope(self, label: str, ms: float, taus: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Upper envelope over ``taus`` of (|H_zc|, |H_phi|)."""
        zc = np.max([self.curves[(label, ms, t)][0] for t in taus], axis=0)
        ph = np.max([self.curves[(label, ms, t)][1] for t in taus], axis=0)
        return zc, ph

    def all_stable(self, label: str, ms: float, taus: Sequence[float]) -> bool:
        return all(self.stable[(label, ms, t)] for t in taus)


def sigma_set(cfg, gains: Mapping[str, np.ndarray], *, freq_hz: np.ndarray | None = None,
              taus: Sequence[float] | None = None, masses: Sequence[float] | None = None) -> SigmaSet:
    """Responses of every gain (and ``"uncontrolled"``) at every mass and delay.

    Parameters
    ----------
    cfg : ProjectConfig
    gains : mapping
        label -> K (project state order).  ``"uncontrolled"`` is added.
    freq_hz : ndarray, optional
        default 600 points, 0.1 ... 100 Hz.
    taus : sequence of float, optional
        constant delays, s (default 0 and 6 points over [tau_min, tau_max]).
    masses : sequence of float, optional
        body masses, kg (default ms_min, nominal, ms_max).
    """
    from synthesis.certificate import delay_stability
    from synthesis.comfort import ride_frequency_response
    from synthesis.polytope import model_at

    f = np.logspace(-1, 2, 600) if freq_hz is None else np.asarray(freq_hz, dtype=float)
    sp, v = cfg.design, cfg.vehicle
    if taus is None:
        taus = (0.0,) + tuple(float(t) for t in np.linspace(sp.tau_min, sp.tau_max, 6))
    if masses is None:
        masses = (float(sp.ms_min), float(v.ms), float(sp.ms_max))
    allg = {"uncontrolled": np.zeros((2, 8)), **{k: np.asarray(g, dtype=float) for k, g in gains.items()}}
    curves, stable = {}, {}
    for label, K in allg.items():
        for ms in masses:
            model = model_at(v, sp, ms, K.shape[1] == 10)
            for tau in taus:
                H = ride_frequency_response(v, sp, K, tau, ms, f)
                curves[(label, ms, tau)] = (np.abs(H[:, 0]), np.abs(H[:, 1]))
                stable[(label, ms, tau)] = bool(delay_stability(model, K, tau).stable)
    return SigmaSet(freq_hz=f, labels=tuple(allg), masses=tuple(masses), taus=tuple(taus), curves=curves,
                    stable=stable)


def band_peaks(ss: SigmaSet, label: str, ms: float, taus: Sequence[float]) -> tuple[float, float]:
    """Largest |H_zc| over 4-8 Hz and largest |H_phi| over 1-2 Hz, worst over ``taus``."""
    zc, ph = ss.envelope(label, ms, taus)
    f = ss.freq_hz
    lo, hi = COMFORT_BANDS_HZ["d2zc"]
    b1 = (f >= lo) & (f <= hi)
    lo, hi = COMFORT_BANDS_HZ["d2phi"]
    b2 = (f >= lo) & (f <= hi)
    return float(np.max(zc[b1])), float(np.max(ph[b2]))


# ------------------------------------------------------------------------------------------- plotting
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    """Write the PNG through a temporary file (deterministic: no software metadata)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100, metadata={"Software": None})
    _plt().close(fig)
    tmp.replace(path)
    log.info("wrote %s", path)
    return path


def _shade(ax, which: str) -> None:
    lo, hi = COMFORT_BANDS_HZ[which]
    ax.axvspan(lo, hi, color="0.9", zorder=0)


def _style(ax, which: str) -> None:
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.grid(True, which="both", lw=0.3)
    _shade(ax, which)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("$\\sigma_{max}$ $\\ddot z_c/\\dot z_{rf}$ [1/s]" if which == "d2zc"
                  else "$\\sigma_{max}$ $\\ddot\\varphi/\\dot z_{rf}$ [rad/(m s)]")


def _name(label: str) -> str:
    return "Uncontrolled" if label == "uncontrolled" else f"Controller {label}"


def plot_sigma_controllers(path: Path, ss: SigmaSet, nominal_ms: float) -> Path:
    """Fig. 2: every controller and the uncontrolled car at the nominal mass; top row tau = 0,
    bottom row the upper envelope (line) and range (band) over the constant delays in ``ss.taus``
    other than 0."""
    plt = _plt()
    dtaus = [t for t in ss.taus if t > 0]
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    f = ss.freq_hz
    for label in ss.labels:
        c = _COLORS.get(label, None)
        zc, ph = ss.curves[(label, nominal_ms, 0.0)]
        ok0 = ss.stable[(label, nominal_ms, 0.0)]
        tag = "" if ok0 else " (UNSTABLE)"
        ax[0, 0].plot(f, zc, color=c, lw=1.0, ls="-" if ok0 else ":", label=_name(label) + tag)
        ax[0, 1].plot(f, ph, color=c, lw=1.0, ls="-" if ok0 else ":", label=_name(label) + tag)
        if dtaus:
            okd = ss.all_stable(label, nominal_ms, dtaus)
            tag = "" if okd else " (UNSTABLE in range)"
            for k in (0, 1):
                arr = np.array([ss.curves[(label, nominal_ms, t)][k] for t in dtaus])
                ax[1, k].plot(f, arr.max(axis=0), color=c, lw=1.0, ls="-" if okd else ":",
                              label=_name(label) + tag)
                ax[1, k].fill_between(f, arr.min(axis=0), arr.max(axis=0), color=c, alpha=0.2, lw=0)
    for k, which in enumerate(("d2zc", "d2phi")):
        _style(ax[0, k], which)
        _style(ax[1, k], which)
        ax[0, k].set_title(("(a) body heave" if k == 0 else "(b) pitch") + f" acceleration, τ = 0, "
                           f"ms = {nominal_ms:g} kg", fontsize=10)
        if dtaus:
            ax[1, k].set_title(("(c) body heave" if k == 0 else "(d) pitch") +
                               f" acceleration, τ = {min(dtaus) * 1e3:g}-{max(dtaus) * 1e3:g} ms "
                               f"(max of {len(dtaus)}; band: range)", fontsize=10)
        ax[0, k].legend(fontsize=8, loc="lower left")
        ax[1, k].legend(fontsize=8, loc="lower left")
    fig.suptitle("Maximum singular value, front road velocity to body accelerations (true plant: exact "
                 "wheelbase delay); grey: ISO 2631 sensitive band", fontsize=10)
    return _save(fig, path)


def plot_sigma_mass(path: Path, ss: SigmaSet, label: str) -> Path:
    """Fig. 3: ``label`` and the uncontrolled car at every mass of ``ss``; top row tau = 0, bottom row
    the upper envelope over the non-zero delays."""
    plt = _plt()
    dtaus = [t for t in ss.taus if t > 0]
    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    f = ss.freq_hz
    styles = ("--", "-", ":")
    order = sorted(ss.masses)
    for lab in ("uncontrolled", label):
        c = _COLORS.get(lab, None)
        for i, ms in enumerate(order):
            ls = styles[i % 3] if len(order) == 3 else "-"
            name = f"{_name(lab)}, ms = {ms:g} kg"
            zc, ph = ss.curves[(lab, ms, 0.0)]
            bad = "" if ss.stable[(lab, ms, 0.0)] else " (UNSTABLE)"
            ax[0, 0].plot(f, zc, color=c, ls=ls, lw=1.0, label=name + bad)
            ax[0, 1].plot(f, ph, color=c, ls=ls, lw=1.0, label=name + bad)
            if dtaus:
                ezc, eph = ss.envelope(lab, ms, dtaus)
                bad = "" if ss.all_stable(lab, ms, dtaus) else " (UNSTABLE in range)"
                ax[1, 0].plot(f, ezc, color=c, ls=ls, lw=1.0, label=name + bad)
                ax[1, 1].plot(f, eph, color=c, ls=ls, lw=1.0, label=name + bad)
    for k, which in enumerate(("d2zc", "d2phi")):
        _style(ax[0, k], which)
        _style(ax[1, k], which)
        ax[0, k].set_title(("(a) body heave" if k == 0 else "(b) pitch") + " acceleration, τ = 0", fontsize=10)
        if dtaus:
            ax[1, k].set_title(("(c) body heave" if k == 0 else "(d) pitch") +
                               f" acceleration, max over τ = {min(dtaus) * 1e3:g}-{max(dtaus) * 1e3:g} ms",
                               fontsize=10)
        ax[0, k].legend(fontsize=7, loc="lower left")
        ax[1, k].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Maximum singular value with the body mass at -10 %, nominal, +10 %: {_name(label)} and "
                 "Uncontrolled (true plant)", fontsize=10)
    return _save(fig, path)


def plot_time_comparison(path: Path, runs: Mapping[str, Path], cfg, title: str) -> Path:
    """Fig. 4-7: time responses of several HIL runs on one road, overlaid (label -> run folder).

    Panels: (a) heave and (b) pitch acceleration, (c, d) front/rear suspension deflection, (e, f)
    front/rear dynamic tyre-load ratio, (g, h) front/rear applied force.
    """
    from hil.plots import load_signals

    plt = _plt()
    fig, ax = plt.subplots(4, 2, figsize=(12, 11), sharex=True, constrained_layout=True)
    ft = cfg.vehicle.static_tyre_loads()
    zmax, umax = cfg.design.zmax, cfg.design.umax
    for label, run_dir in runs.items():
        s = load_signals(run_dir)
        t = s["t"]
        c = _COLORS.get(label, None)
        kw = dict(color=c, lw=0.8, label=_name(label))
        ax[0, 0].plot(t, s["d2zc"], **kw)
        ax[0, 1].plot(t, s["d2phi"], **kw)
        ax[1, 0].plot(t, s["defl_f"], **kw)
        ax[1, 1].plot(t, s["defl_r"], **kw)
        ax[2, 0].plot(t, (ft[0] - s["tyre_load_f"]) / ft[0], **kw)
        ax[2, 1].plot(t, (ft[1] - s["tyre_load_r"]) / ft[1], **kw)
        ax[3, 0].plot(t, s["u_applied_f"], **kw)
        ax[3, 1].plot(t, s["u_applied_r"], **kw)
    labels = (("(a) $\\ddot z_c$ [m/s$^2$]", "(b) $\\ddot\\varphi$ [rad/s$^2$]"),
              ("(c) $z_{sf}-z_{uf}$ [m]", "(d) $z_{sr}-z_{ur}$ [m]"),
              ("(e) front dynamic tyre-load ratio", "(f) rear dynamic tyre-load ratio"),
              ("(g) $u_f$ [N]", "(h) $u_r$ [N]"))
    lims = (None, zmax, 1.0, umax)
    for i in range(4):
        for k in range(2):
            a = ax[i, k]
            a.set_ylabel(labels[i][k], fontsize=9)
            a.grid(True, lw=0.3)
            lim = lims[i]
            if lim is not None:
                a.axhline(lim, color="k", ls=":", lw=0.8)
                a.axhline(-lim, color="k", ls=":", lw=0.8)
    for k in range(2):
        ax[3, k].set_xlabel("time [s]")
    ax[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_frontier(path: Path, points: Sequence, gamma_ref: float, hil: Sequence[tuple[float, float]] | None = None,
                  title: str = "", relaxed: Sequence | None = None) -> Path:
    """The ``ride`` design's frontier: certified gamma against the RMS heave and pitch ratios to the passive car,
    predicted (``points``: :class:`synthesis.ride.FrontierPoint`, with a bar down to each gain's worst
    constant-delay norm, below which no certificate of it can go) and, when given, measured in HIL (``hil``: one
    ``(heave ratio, pitch ratio)`` per point) and the constant-delay relaxation (``relaxed``:
    :class:`synthesis.bounds.RelaxedPoint`, at their constant-delay norms); the paper's gamma and the -50 %
    target as lines."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    g = [p.gamma for p in points]
    for k, (attr, lab) in enumerate((("predicted_rz", "RMS z̈c ratio"), ("predicted_rp", "RMS φ̈ ratio"))):
        if hil is not None:
            ax[k].scatter([h[k] for h in hil], g, label="HIL τ(t)")
        ax[k].scatter([getattr(p, attr) for p in points], g, marker="x", label="predicted")
        lows = [getattr(p, "constant_norm", None) for p in points]
        if all(x is not None for x in lows):
            ax[k].vlines([getattr(p, attr) for p in points], lows, g, color="0.6", lw=1.0,
                         label="down to the constant-delay norm")
        if relaxed:
            ax[k].scatter([getattr(q, attr) for q in relaxed], [q.constant_norm for q in relaxed], marker="s",
                          facecolors="none", edgecolors="g", label="constant-delay relaxation")
        ax[k].axhline(gamma_ref, color="r", lw=0.8, label=f"paper's γ {gamma_ref}")
        ax[k].axvline(0.5, color="k", lw=0.8, ls="--", label="−50 % target")
        ax[k].set_xlabel(lab + " (controlled / passive)")
        ax[k].grid(True, alpha=0.3)
    ax[0].set_ylabel("γ (certified: channel LMI, τ(t) any rate)")
    ax[1].legend(fontsize=8)
    fig.suptitle(title or "ride design: certified γ against ride comfort")
    fig.tight_layout()
    return _save(fig, path)
