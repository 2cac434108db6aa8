"""The designs the comparison report compares: their labels, and finding and checking their ``gain.json``.

A label is a controller of the paper (``I``, ``II``, ``III``: the paper's method) or ``<C>-<method>`` for a
design beyond the paper (``suspension synth --controller C --method <method>``, e.g. ``I-hinf``); the
uncontrolled car is :data:`UNC`.  :func:`gain_paths` refuses, in one line, a label asked for whose
``gain.json`` is missing or made for another configuration; :func:`find_designs` collects the optional
designs beyond the paper and leaves out a stale one with its reason.

Examples
--------
>>> split_label("I"), split_label("I-hinf")
(('I', 'paper'), ('I', 'hinf'))
>>> display_name("I-ride"), display_name(UNC)
('Controller I (ride)', 'Uncontrolled')
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

from suspension_core.errors import ArtifactError, ConfigError, SuspensionError

__all__ = ["CONTROLLERS", "UNC", "display_name", "find_designs", "gain_paths", "split_label"]

log = logging.getLogger(__name__)

#: the paper's controllers
CONTROLLERS = ("I", "II", "III")
#: the label of the uncontrolled car
UNC = "uncontrolled"


def split_label(label: str) -> tuple[str, str]:
    """A report label -> ``(controller, method)``: ``"I"`` -> ``("I", "paper")``, ``"I-hinf"`` -> ``("I", "hinf")``."""
    c, _, m = label.partition("-")
    return c, (m or "paper")


def display_name(label: str) -> str:
    """How the report names a label: ``Uncontrolled``, ``Controller I``, ``Controller I (hinf)``; any other
    label (a printed gain's key) as it is."""
    if label == UNC:
        return "Uncontrolled"
    c, m = split_label(label)
    if c not in CONTROLLERS:
        return label
    return f"Controller {c}" if m == "paper" else f"Controller {c} ({m})"


def _methods() -> dict[str, str]:
    from synthesis.robust import METHODS

    return METHODS


def gain_paths(cfg, build_dir: Path, controllers: Sequence[str]) -> dict[str, Path]:
    """``label -> gain.json`` for the labels asked for; each must exist and match ``cfg`` (one-line errors).

    Parameters
    ----------
    cfg : ProjectConfig
        the configuration the designs must have been made for.
    build_dir : path
        where ``suspension synth`` wrote them.
    controllers : sequence of str
        the labels, each at most once.

    Returns
    -------
    dict of str to Path
        in the order of ``controllers``.

    Raises
    ------
    ConfigError
        an unknown or repeated label, or a missing ``gain.json`` (naming the ``suspension synth`` command).
    ArtifactError
        a ``gain.json`` that is corrupt or holds another design (spec hash, controller, method, DBC).
    """
    from synthesis.artifact import gain_path

    methods = _methods()
    bad = [c for c in controllers if split_label(c)[0] not in CONTROLLERS or split_label(c)[1] not in methods]
    if bad:
        raise ConfigError(f"controller {bad[0]!r}: expected some of {', '.join(CONTROLLERS)}, or <controller>-<method> "
                          f"with a method of {', '.join(m for m in methods if m != 'paper')} (e.g. I-hinf)")
    if len(set(controllers)) != len(controllers):
        raise ConfigError(f"controllers {list(controllers)!r}: each at most once")
    paths = {c: gain_path(Path(build_dir), cfg.name, *split_label(c)) for c in controllers}
    missing = [c for c, p in paths.items() if not p.is_file()]
    if missing:
        plain = [c for c in missing if split_label(c)[1] == "paper"]
        cmds = ([f"suspension synth --controller {' '.join(plain)}"] if plain else []) + \
            [_synth_command(c) for c in missing if c not in plain]
        raise ConfigError(f"{paths[missing[0]]} not found: run " + " and ".join(f"`{x}`" for x in cmds) + " first"
                          + (f" (also missing: {', '.join(str(paths[c]) for c in missing[1:])})"
                             if len(missing) > 1 else ""))
    for c, p in paths.items():
        _check_design(cfg, c, p)
    return paths


def _synth_command(label: str, force: bool = False) -> str:
    c, m = split_label(label)
    return (f"suspension synth --controller {c}" + ("" if m == "paper" else f" --method {m}")
            + (" --force" if force else ""))


def _check_design(cfg, label: str, path: Path) -> None:
    """Refuse ``path`` unless it holds ``label``'s design for ``cfg`` (spec hash, controller, method, DBC)."""
    from can_bus.fingerprint import dbc_record
    from synthesis.artifact import check_gain_matches, read_gain

    c, m = split_label(label)
    art = read_gain(path)
    if art.spec_hash != cfg.spec_hash():
        raise ArtifactError(f"{path}: spec_hash {art.spec_hash[:12]} does not match config {cfg.name!r} "
                            f"({cfg.spec_hash()[:12]}): run `{_synth_command(label, force=True)}`")
    if art.controller != c:
        raise ArtifactError(f"{path}: holds controller {art.controller!r}, expected {c!r}")
    if art.method != m:
        raise ArtifactError(f"{path}: holds a design of method {art.method!r}, expected {m!r}")
    check_gain_matches(art, path, spec_hash=cfg.spec_hash(), config=cfg.name, dbc=dbc_record())   # and the DBC


def find_designs(cfg, build_dir: Path, controllers: Sequence[str] = CONTROLLERS) -> tuple[list[str], dict[str, str]]:
    """The designs beyond the paper's found in ``build_dir`` for ``controllers``: ``(labels, skipped)``.

    A label ``<C>-<method>`` is found when ``suspension synth --controller C --method <method>`` wrote its
    ``gain.json``; one that does not match ``cfg`` (another spec, DBC or format, or corrupt) is skipped,
    ``skipped`` giving the reason, so that a stale optional design never stops the report.
    """
    from synthesis.artifact import gain_path

    labels: list[str] = []
    skipped: dict[str, str] = {}
    for c in controllers:
        for m in _methods():
            if m == "paper" or split_label(c)[1] != "paper":
                continue
            label = f"{c}-{m}"
            p = gain_path(Path(build_dir), cfg.name, c, m)
            if not p.is_file():
                continue
            try:
                _check_design(cfg, label, p)
            except SuspensionError as exc:
                log.warning("report: leaving out %s: %s", label, exc)
                skipped[label] = str(exc)
                continue
            labels.append(label)
    return labels, skipped
