"""From a configuration to a certified ``build/<name>/gain.json`` (reused when the spec is unchanged)."""

from __future__ import annotations

import logging
from dataclasses import asdict
from pathlib import Path

from suspension.errors import ArtifactError, CertificateError, ConfigError
from synthesis.artifact import GainArtifact, artifact_name, gain_path, package_versions, read_gain, write_gain
from synthesis.certificate import CertificateResult, certify
from synthesis.design import CONTROLLERS, design

__all__ = ["gain_path", "synthesize", "certificate_summary", "certify_artifact"]

log = logging.getLogger(__name__)


def certificate_summary(r: CertificateResult) -> dict:
    """The JSON-able part of a certificate result."""
    return {
        "passed": bool(r.passed), "gamma": r.gamma, "worst_norm": r.worst_norm, "worst_tau_s": r.worst_tau,
        "worst_ms_kg": r.worst_ms, "worst_omega_rad_s": r.worst_omega, "all_stable": bool(r.all_stable),
        "uncontrolled_norm": r.uncontrolled_norm, "taus_s": list(r.taus), "masses_kg": list(r.masses),
        "rtol": r.rtol, "method": "frequency sweep with exact delay exp(-j w tau); generalised Nyquist stability",
    }


def certify_artifact(cfg, art: GainArtifact) -> CertificateResult:
    """Run the independent certificate on a stored gain (Controller III: its own delay-free claim)."""
    return certify(cfg.vehicle, cfg.design, art.K, art.gamma, controller=art.controller,
                   preview=art.preview, delay_free=(art.controller == "III"))


#: the methods whose guarantee is the fixed-K analysis LMI (synthesis/analysis.py), solved by its solver
ANALYSIS_METHODS = ("comfort", "hinf", "ride")


def _extra(d, method: str) -> dict:
    if method == "paper":
        return {}
    out = dict(d.extra)
    if method in ANALYSIS_METHODS:
        lyap = (" with a vertex-dependent P (the mass is uncertain but constant)" if method == "ride" else "")
        out["covers"] = {
            "gamma": "LMI (synthesis/analysis.py, K fixed, Wirtinger + reciprocally convex" + lyap + "): every "
                     "time-varying tau(t) in [tau_min, tau_max] (no rate bound), every mass of the polytope",
            "constraint_rows": "not an LMI: bump peaks (|u_i| <= bump_margin*umax, deflection, tyre load) checked "
                               "by FFT with exact delays at constant tau in {tau_min, tau_max} x 3 masses",
            "comfort": "stationary RMS on ISO 8608 class B at the spec speed, exact delays, constant-delay x mass "
                       "grid (synthesis/tune.py); a prediction, measured in HIL",
            "certificate": "frequency sweep, exact e^{-j w tau}, constant delays x masses (necessary condition only)",
        }
        return out
    out["covers"] = {
        "gamma": "LMI: every time-varying tau(t) in [tau_min, tau_max] (no rate bound), every mass of the polytope",
        "constraint_rows": "LMI: |deflection|/zmax, tyre-load ratio <= 1 for ||w||_2 <= design.w_l2_bound; "
                           "|u_i| <= umax for ||w||_2 <= u_w_l2_bound",
        "certificate": "frequency sweep, exact e^{-j w tau}, constant delays x masses (necessary condition only)",
        "h2_bound": "guaranteed-cost bound of the H2 functional (see synthesis/wirtinger.py caveat); "
                    "constant delays checked by synthesis.comfort.h2_norm",
    }
    return out


def synthesize(cfg, controller: str, build_dir: Path = Path("build"), *, force: bool = False,
               solver: str | None = None, form: str = "reduced", verbose: bool = False,
               method: str = "paper") -> tuple[GainArtifact, Path, bool]:
    """Design, certify and write the gain; returns ``(artifact, path, reused)``.

    ``method``: ``"paper"`` (Theorem 2 / the BRL, default solver SUSPENSION_IPM), ``"rcc"`` (default
    solver CLARABEL) or one of :data:`ANALYSIS_METHODS` (:mod:`synthesis.robust`, the analysis LMI's
    solver), written to
    ``build/<name>_<controller>-<method>/``.  An existing ``gain.json`` with the same spec hash,
    DBC fingerprint, controller, method, solver and formulation is reused unless ``force``; an unreadable,
    edited or old-format one is solved again (with a warning).  Nothing is written when the
    design is infeasible or its certificate fails.
    """
    from synthesis.robust import METHODS, design_method

    if method not in METHODS:
        raise ConfigError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
    if solver is None:
        if method in ANALYSIS_METHODS:
            from synthesis.robust import _analysis_solver

            solver = _analysis_solver(None)
        else:
            solver = "SUSPENSION_IPM" if method == "paper" else "CLARABEL"
    from can_bus.fingerprint import dbc_record

    path = gain_path(build_dir, cfg.name, controller, method)
    spec_hash = cfg.spec_hash()
    dbc = dbc_record()
    if path.exists() and not force:
        try:
            old = read_gain(path)
        except ArtifactError as exc:
            log.warning("solving again: %s", exc)
        else:
            same_form = old.solver.get("formulation") == form if method == "paper" else True
            if (old.spec_hash == spec_hash and (old.dbc or {}).get("sha256") == dbc["sha256"]
                    and old.controller == controller and old.method == method
                    and old.solver.get("solver") == solver and same_form
                    and old.certificate.get("passed")):
                log.info("reusing %s (spec unchanged: %s)", path, spec_hash[:12])
                return old, path, True
            log.info("spec or settings changed: solving again")
    if method == "paper":
        d = design(cfg.vehicle, cfg.design, controller, solver=solver, form=form, verbose=verbose)
        label = CONTROLLERS[controller]["label"]
    else:
        d = design_method(cfg.vehicle, cfg.design, controller, method, solver=solver, verbose=verbose)
        label = f"{CONTROLLERS[controller]['label'].split(' (')[0]} ({METHODS[method]})"
    cert = certify(cfg.vehicle, cfg.design, d.K, d.gamma, controller=controller, preview=d.preview,
                   delay_free=(controller == "III"))
    if not cert.passed:
        raise CertificateError(cert.failure())
    art = GainArtifact(
        name=artifact_name(cfg.name, controller, method), controller=controller, label=label,
        spec_hash=spec_hash, K=d.K, state_names=tuple(d.state_names), state_units=tuple(d.state_units),
        input_names=("uf [N]", "ur [N]"), gamma=d.gamma, preview=d.preview,
        tau_certified_s=tuple(d.delay_certified), masses_kg=tuple(d.masses), w_l2_bound=d.w_l2_bound,
        solver=asdict(d.solve), lmi_margins=d.lmi_margins, certificate=certificate_summary(cert),
        spec={"vehicle": asdict(cfg.vehicle), "design": asdict(cfg.design)}, versions=package_versions(),
        method=method, design_extra=_extra(d, method), dbc=dbc)
    write_gain(path, art)
    return art, path, False
