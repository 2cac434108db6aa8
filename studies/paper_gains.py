"""The gains printed in the seed paper, evaluated in this project's model.

Pang, Wang, Zhang, Xu (2019), J. Franklin Inst. 356:1899-1923, Section 4 prints three state-feedback
gains: K1 (Controller I, preview + delay, x 10^5, 2 x 10), K2 (Controller II, no preview + delay,
x 10^4, 2 x 8) and K3 (Controller III, preview, designed without the delay, x 10^4, 2 x 10).  They
are copied below **as literal constants** (nothing is parsed from the seed at run time), digit for
digit from the text dump ``shared/seed/pang2019-robust-preview-suspension.txt`` (the paragraphs
"denoted as Controller I with the control gain matrix K1 as ...", "Controller II with the control gain
matrix K2 as ..." and "Controller III with control gain matrix K3 given by ...").  The dump keeps
the minus signs of these matrices; the exponent of each scale factor is printed after the matrix
("10 x ... 5" is 10^5).

State ordering
--------------
The paper does not say in which order the printed columns are.  Two orderings are evaluated:

* ``A``: the paper's eq. 3 state vector, ``x = [zs - zu; dzs; zu - zr; dzu]`` (front, rear in each
  pair), then ``eta1, eta2`` of the Pade preview filter -- the same order as this project's
  :data:`vehicle.halfcar.AUG_STATE_NAMES`.  This is the **assumed** ordering.
* ``B``: ``[zs - zu; zu - zr; dzs; dzu]`` then ``eta``.  The printed columns suggest it: in K1 and K2
  columns 3-4 are ten times larger than columns 1-2 (as a tyre-deflection gain would be, the tyre
  being ten times stiffer than the spring) and columns 5-6 are almost exactly minus columns 7-8
  (a gain on the relative velocity dzs - dzu).

Each ordering is evaluated with the printed sign and, as a diagnostic, with ``u -> -u`` (the paper's
force sign convention is not stated either).  Units are taken to be SI (N/m, N s/m, N/(m/s), N/(m/s^2)).

Examples
--------
>>> PAPER_GAINS[0].matrix().shape
(2, 10)
>>> float(in_project_order(PAPER_GAINS[1], "B")[0, 2])     # printed column 5 (0.0309e4) becomes dzsf
309.0
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from suspension_core.errors import CertificateError, ConfigError
from vehicle.halfcar import AUG_STATE_NAMES, AUG_STATE_UNITS, STATE_NAMES, STATE_UNITS

__all__ = ["PAPER_GAMMA_I", "PaperGain", "PAPER_GAINS", "ORDERINGS", "ORDERING_DESCRIPTIONS",
           "in_project_order", "PaperGainEvaluation", "evaluate_paper_gain", "evaluate_paper_gains",
           "paper_gain_artifact"]

log = logging.getLogger(__name__)

#: gamma_min = 8.5394, the paper's H-infinity bound for Controller I (Section 4)
PAPER_GAMMA_I = 8.5394

# Seed, Section 4: "Controller I with the control gain matrix K1 as K1 = 10^5 x [ ... ]"
_K1 = ((0.2424, 0.0268, -2.8172, -0.2496, 0.0134, 0.0012, -0.0131, -0.0012, -0.0006, -0.0001),
       (0.0276, 0.3520, -0.3079, -3.4087, 0.0015, 0.0159, -0.0015, -0.0155, -0.0022, -0.0002))
# Seed, Section 4: "Controller II with the control gain matrix K2 as K2 = 10^4 x [ ... ]"
_K2 = ((0.5587, -0.4670, -6.1985, 4.2726, 0.0309, -0.0211, -0.0313, 0.0213),
       (0.5575, -0.4620, -6.1828, 4.2300, 0.0308, -0.0209, -0.0311, 0.0209))
# Seed, Section 4: "Controller III with control gain matrix K3 given by K3 = 10^4 x [ ... ]"
_K3 = ((-0.1696, -0.0494, 5.8767, 0.1608, -0.2574, -0.0526, -0.0460, -0.0096, -0.0682, -0.0094),
       (-0.0514, 0.5371, 0.0358, 4.2435, -0.0455, -0.1806, -0.0043, -0.0480, -0.5883, -0.0603))


@dataclass(frozen=True)
class PaperGain:
    """One printed gain: ``scale * printed``, columns in the (unknown) printed order."""

    name: str
    controller: str
    printed: tuple[tuple[float, ...], ...]
    scale: float

    @property
    def preview(self) -> bool:
        """Ten columns: the eight plant states and the two preview-filter states."""
        return len(self.printed[0]) == 10

    def matrix(self) -> np.ndarray:
        """The gain as printed, in SI units, shape (2, 8) or (2, 10)."""
        return self.scale * np.array(self.printed, dtype=float)


PAPER_GAINS: tuple[PaperGain, ...] = (
    PaperGain("K1", "I", _K1, 1e5),
    PaperGain("K2", "II", _K2, 1e4),
    PaperGain("K3", "III", _K3, 1e4),
)

#: printed column order of the eight plant states (the preview states follow as eta1, eta2)
ORDERINGS: dict[str, tuple[str, ...]] = {
    "A": STATE_NAMES,
    "B": ("zsf-zuf", "zsr-zur", "zuf-zrf", "zur-zrr", "dzsf", "dzsr", "dzuf", "dzur"),
}
ORDERING_DESCRIPTIONS: dict[str, str] = {
    "A": "[zs-zu, dzs, zu-zr, dzu, eta] (paper eq. 3, this project's order; assumed)",
    "B": "[zs-zu, zu-zr, dzs, dzu, eta] (suggested by the printed column magnitudes)",
}


def in_project_order(gain: PaperGain, ordering: str = "A", sign: int = 1) -> np.ndarray:
    """The printed gain with its columns moved to this project's state order (times ``sign``).

    Raises
    ------
    ConfigError
        unknown ordering or a sign other than +1 / -1.
    """
    if ordering not in ORDERINGS:
        raise ConfigError(f"state ordering {ordering!r}: expected one of {', '.join(ORDERINGS)}")
    if sign not in (1, -1):
        raise ConfigError(f"sign {sign!r}: expected 1 or -1")
    names = ORDERINGS[ordering] + (("eta1", "eta2") if gain.preview else ())
    project = AUG_STATE_NAMES if gain.preview else STATE_NAMES
    M = gain.matrix()
    K = np.zeros_like(M)
    for j, name in enumerate(names):
        K[:, project.index(name)] = M[:, j]
    return float(sign) * K


@dataclass(frozen=True)
class PaperGainEvaluation:
    """What a printed gain does in this model.

    Attributes
    ----------
    gain, controller, ordering : str
    sign : int
        +1 as printed, -1 with ``u -> -u``.
    K : ndarray
        the gain in this project's state order, SI units.
    spectral_abscissa : float
        largest real part of the eigenvalues of ``Ag + Bg2 K`` at the nominal mass, tau = 0 (1/s):
        negative means stable without delay.
    tau0 : CertificateResult or None
        the project's certificate evaluated at tau = 0 over the mass grid.
    delay : CertificateResult or None
        the project's certificate over the delay grid [tau_min, tau_max] x masses.
    nominal_ms : float
    error : str or None
        why the certificate could not be evaluated (e.g. a Nyquist grid too large).
    """

    gain: str
    controller: str
    ordering: str
    sign: int
    K: np.ndarray
    spectral_abscissa: float
    tau0: Any
    delay: Any
    nominal_ms: float
    error: str | None = None

    @property
    def key(self) -> str:
        """Short id, e.g. ``K2A`` (printed sign) or ``K2A-neg``."""
        return f"{self.gain}{self.ordering}" + ("" if self.sign == 1 else "-neg")

    def _stable_at_nominal(self, res) -> bool:
        if res is None:
            return False
        j = min(range(len(res.masses)), key=lambda i: abs(res.masses[i] - self.nominal_ms))
        return all(row[j] for row in res.stable)

    @property
    def stable_tau0_nominal(self) -> bool:
        """Stable without delay at the nominal mass (HIL with tau = 0 is meaningful)."""
        return self._stable_at_nominal(self.tau0)

    @property
    def stable_delay_nominal(self) -> bool:
        """Stable at every delay of the grid at the nominal mass (HIL with tau(t) is meaningful)."""
        return self._stable_at_nominal(self.delay)


def _certify(cfg, K: np.ndarray, taus: Sequence[float] | None, label: str):
    from synthesis.certificate import certify

    return certify(cfg.vehicle, cfg.design, K, PAPER_GAMMA_I, controller=label, taus=taus)


def evaluate_paper_gain(cfg, gain: PaperGain, ordering: str = "A", sign: int = 1) -> PaperGainEvaluation:
    """Stability and worst-case gain ``||T_z1w||_inf`` of ``gain`` with the project's certificate.

    The certificate's ``gamma`` is set to :data:`PAPER_GAMMA_I` only so that it can run; the report
    compares the worst-case norm with the paper's gamma for K1 alone (the paper prints no gamma for
    K2, K3).
    """
    from synthesis.polytope import model_at

    K = in_project_order(gain, ordering, sign)
    model = model_at(cfg.vehicle, cfg.design, cfg.vehicle.ms, gain.preview)
    abscissa = float(np.max(np.linalg.eigvals(model.Ag + model.Bg2 @ K).real))
    label = f"{gain.name}{ordering}" + ("" if sign == 1 else "-neg")
    tau0 = delay = None
    error = None
    try:
        tau0 = _certify(cfg, K, (0.0,), label)
        delay = _certify(cfg, K, None, label)
    except CertificateError as exc:
        error = str(exc)
        log.warning("paper gain %s: certificate not evaluable: %s", label, exc)
    return PaperGainEvaluation(gain=gain.name, controller=gain.controller, ordering=ordering, sign=sign, K=K,
                               spectral_abscissa=abscissa, tau0=tau0, delay=delay, nominal_ms=float(cfg.vehicle.ms),
                               error=error)


def evaluate_paper_gains(cfg, orderings: Sequence[str] = ("A", "B"), signs: Sequence[int] = (1, -1)
                         ) -> list[PaperGainEvaluation]:
    """:func:`evaluate_paper_gain` for every printed gain, ordering and sign (in that nesting)."""
    return [evaluate_paper_gain(cfg, g, o, s) for g in PAPER_GAINS for o in orderings for s in signs]


def _summary(res) -> dict[str, Any] | None:
    if res is None:
        return None
    return {"passed": bool(res.passed), "gamma": res.gamma, "worst_norm": res.worst_norm,
            "worst_tau_s": res.worst_tau, "worst_ms_kg": res.worst_ms,
            "worst_omega_rad_s": None if math.isnan(res.worst_omega) else res.worst_omega,
            "all_stable": bool(res.all_stable), "uncontrolled_norm": res.uncontrolled_norm,
            "taus_s": list(res.taus), "masses_kg": list(res.masses), "rtol": res.rtol,
            "method": "frequency sweep with exact delay exp(-j w tau); generalised Nyquist stability",
            "note": f"gamma = {PAPER_GAMMA_I} is the paper's gamma_min for Controller I, a reference value only"}


def paper_gain_artifact(cfg, ev: PaperGainEvaluation):
    """A :class:`~synthesis.artifact.GainArtifact` for a printed gain, so that the HIL can run it.

    Its ``gamma`` is the paper's 8.5394 (a reference, not a certificate of this model); its
    ``certificate`` section is the evaluation above (``passed`` false unless it really holds).
    """
    from can_bus.fingerprint import dbc_record
    from synthesis.artifact import GainArtifact, package_versions

    preview = ev.K.shape[1] == 10
    return GainArtifact(
        name=f"{cfg.name}_paper_{ev.key}", controller=f"paper-{ev.key}",
        label=f"the paper's printed {ev.gain} (Controller {ev.controller}), state order "
              f"{ORDERING_DESCRIPTIONS[ev.ordering]}" + ("" if ev.sign == 1 else ", u -> -u"),
        spec_hash=cfg.spec_hash(), K=ev.K,
        state_names=AUG_STATE_NAMES if preview else STATE_NAMES,
        state_units=AUG_STATE_UNITS if preview else STATE_UNITS,
        input_names=("uf [N]", "ur [N]"), gamma=PAPER_GAMMA_I, preview=preview,
        tau_certified_s=(0.0, 0.0), masses_kg=(cfg.design.ms_min, cfg.design.ms_max), w_l2_bound=None,
        solver={"solver": "none: printed in Pang et al. (2019), Section 4"}, lmi_margins={},
        certificate=_summary(ev.delay) or {"passed": False, "error": ev.error},
        spec={"vehicle": asdict(cfg.vehicle), "design": asdict(cfg.design)}, versions=package_versions(),
        dbc=dbc_record())
