"""From a configuration to a certified ``build/<name>/gain.json`` (reused when the spec is unchanged)."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from suspension_core.errors import ArtifactError, CertificateError, ConfigError
from synthesis.artifact import GainArtifact, artifact_name, gain_path, package_versions, read_gain, write_gain
from synthesis.certificate import CertificateResult, certify
from synthesis.design import CONTROLLERS, design

__all__ = ["gain_path", "synthesize", "design_extra", "certificate_summary", "certify_artifact", "DEFAULT_METHOD",
           "DEFAULT_SOLVER"]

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


def design_extra(d, method: str) -> dict:
    """``design_extra`` of the artifact: the method's record and ``covers``, what is proven by an LMI and what is
    only checked, for every method."""
    from synthesis.ride import ride_covers

    cert = "frequency sweep, exact e^{-j w tau}, constant delays x masses (necessary condition only)"
    if method == "paper":
        return {"covers": {
            "gamma": "LMI (Theorem 2, synthesis/lmi.py): every time-varying tau(t) in [tau_min, tau_max] (no rate "
                     "bound), every mass of the polytope (Controller III: tau = 0 only)",
            "constraint_rows": "LMI: |deflection|/zmax, tyre-load ratio, |u_i|/umax <= 1 for ||w||_2 <= "
                               "design.w_l2_bound (generalised H2, row by row)",
            "comfort": "not designed for: measured in HIL",
            "certificate": cert,
        }}
    out = dict(d.extra)
    if method == "ride":
        out["covers"] = ride_covers()
        return out
    out["covers"] = {
        "gamma": "LMI: every time-varying tau(t) in [tau_min, tau_max] (no rate bound), every mass of the polytope",
        "constraint_rows": "LMI: |deflection|/zmax, tyre-load ratio <= 1 for ||w||_2 <= design.w_l2_bound; "
                           "|u_i| <= umax for ||w||_2 <= u_w_l2_bound",
        "comfort": "not designed for: measured in HIL",
        "certificate": cert,
        "h2_bound": "guaranteed-cost bound of the H2 functional (see synthesis/wirtinger.py caveat); "
                    "constant delays checked by synthesis.comfort.h2_norm",
    }
    return out


#: the default design method of each controller: the shipped ``ride`` for the preview controller I, the
#: paper's Theorem 2 for II and III (``ride`` designs Controller I only)
DEFAULT_METHOD = {"I": "ride", "II": "paper", "III": "paper"}

#: the default solver of each method (all open source)
DEFAULT_SOLVER = {"paper": "SUSPENSION_IPM", "rcc": "CLARABEL", "ride": "CLARABEL"}


def synthesize(cfg, controller: str, build_dir: Path = Path("build"), *, force: bool = False,
               solver: str | None = None, form: str = "reduced", verbose: bool = False,
               method: str | None = None, dbc: dict,
               on_progress: Callable[[int, int, str], None] | None = None,
               ride_options=None, ride_warm_start=None) -> tuple[GainArtifact, Path, bool]:
    """Design, certify and write the gain; returns ``(artifact, path, reused)``.

    ``dbc`` is the record of the frames the gain's inputs and outputs travel in
    (:func:`can_bus.fingerprint.dbc_record`): the caller computes it (synthesis does not read the DBC) and it is
    stored in the gain, so that the export refuses the gain for another frame layout.  ``on_progress(i, n, what)``
    is called before each stage of the design (``ride``: the tuning, its certification, the descent steps;
    the others: the solve) and before the independent certificate.  ``ride_options``
    (:class:`synthesis.ride.RideOptions`, ``method="ride"`` only; default the shipped design's) are recorded in
    the gain's ``solver.options``; an existing gain is reused only if its record has the same values.
    ``ride_warm_start``: a second start gain of the ride tuning (:func:`synthesis.ride.design_ride`'s
    ``K_warm``); its origin must be named in ``ride_options.warm_start_kmh``, which decides reuse.

    ``method``: ``"paper"`` (Theorem 2 / the BRL, default solver SUSPENSION_IPM, written to
    ``build/<name>_<controller>/``), ``"rcc"`` or ``"ride"`` (default solver CLARABEL, written to
    ``build/<name>_<controller>-<method>/``); default :data:`DEFAULT_METHOD` of the controller.  An existing
    ``gain.json`` with the same spec hash,
    DBC fingerprint, controller, method, solver and formulation is reused unless ``force``; an unreadable,
    edited or old-format one is solved again (with a warning).  Nothing is written when the
    design is infeasible or its certificate fails.
    """
    from synthesis.robust import METHODS, design_method

    if method is None:
        method = DEFAULT_METHOD.get(controller, "paper")
    if method not in METHODS:
        raise ConfigError(f"method = {method!r}: expected one of {', '.join(METHODS)}")
    if solver is None:
        solver = DEFAULT_SOLVER[method]
    if ride_options is not None and method != "ride":
        raise ConfigError(f"ride options are for method 'ride', not {method!r}")
    want = None if ride_options is None else json.loads(json.dumps(asdict(ride_options)))
    path = gain_path(build_dir, cfg.name, controller, method)
    spec_hash = cfg.spec_hash()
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
                    and old.certificate.get("passed")
                    and (want is None or all((old.solver.get("options") or {}).get(k, None) == x
                                             for k, x in want.items()))):
                log.info("reusing %s (spec unchanged: %s)", path, spec_hash[:12])
                return old, path, True
            log.info("spec or settings changed: solving again")
    stages = [1]      # the design's stage count, plus the certificate after it

    def design_stage(i: int, n: int, what: str) -> None:
        stages[0] = n
        if on_progress is not None:
            on_progress(i, n + 1, what)

    if method == "paper":
        design_stage(1, 1, f"Theorem 2 LMIs ({solver})")
        d = design(cfg.vehicle, cfg.design, controller, solver=solver, form=form, verbose=verbose)
        label = CONTROLLERS[controller]["label"]
    else:
        if method != "ride":
            design_stage(1, 1, f"{method} LMIs ({solver})")
        d = design_method(cfg.vehicle, cfg.design, controller, method, solver=solver, verbose=verbose,
                          on_progress=design_stage, ride_options=ride_options,
                          ride_warm_start=ride_warm_start)
        label = f"{CONTROLLERS[controller]['label'].split(' (')[0]} ({METHODS[method]})"
    if on_progress is not None:
        on_progress(stages[0] + 1, stages[0] + 1, "independent certificate (exact delays)")
    cert = certify(cfg.vehicle, cfg.design, d.K, d.gamma, controller=controller, preview=d.preview,
                   delay_free=(controller == "III"))
    if not cert.passed:
        raise CertificateError(cert.failure())
    art = GainArtifact(
        name=artifact_name(cfg.name, controller, method), controller=controller, label=label,
        spec_hash=spec_hash, K=d.K, state_names=tuple(d.state_names), state_units=tuple(d.state_units),
        input_names=("uf [N]", "ur [N]"), gamma=d.gamma, preview=d.preview,
        tau_certified_s=(d.delay_certified[0], d.delay_certified[1]), masses_kg=(d.masses[0], d.masses[1]),
        w_l2_bound=d.w_l2_bound,
        solver=asdict(d.solve), lmi_margins=d.lmi_margins, certificate=certificate_summary(cert),
        spec={"vehicle": asdict(cfg.vehicle), "design": asdict(cfg.design)}, versions=package_versions(),
        method=method, design_extra=design_extra(d, method), dbc=dbc)
    write_gain(path, art)
    return art, path, False
