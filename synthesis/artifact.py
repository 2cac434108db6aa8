"""``gain.json``: the designed gain as data (K, its state order and units, gamma, solver record,
certificate, spec hash, package versions).  Written atomically; read back strictly."""

from __future__ import annotations

import importlib.metadata
import json
import math
import os
import platform
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from suspension.errors import ArtifactError

__all__ = ["FORMAT", "GainArtifact", "write_gain", "read_gain", "package_versions"]

FORMAT = "suspension-gain/1"
_PKGS = ("numpy", "scipy", "cvxpy", "clarabel", "suspension-ecu")


def package_versions() -> dict[str, str]:
    """Versions of Python and the packages that shape a design."""
    out = {"python": platform.python_version()}
    for p in _PKGS:
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = "not installed"
    return out


@dataclass(frozen=True)
class GainArtifact:
    """What ``gain.json`` holds, typed."""

    name: str
    controller: str
    label: str
    spec_hash: str
    K: np.ndarray
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...]
    gamma: float
    preview: bool
    tau_certified_s: tuple[float, float]
    masses_kg: tuple[float, float]
    w_l2_bound: float | None
    solver: dict
    lmi_margins: dict
    certificate: dict
    spec: dict
    versions: dict
    #: design method ("paper" for Theorem 2 / the BRL; files written before methods existed read as "paper")
    method: str = "paper"
    #: method-specific record (gamma of the criterion, H2 bound, what each bound covers)
    design_extra: dict = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["K"] = [[float(x) for x in row] for row in self.K]
        return {"format": FORMAT, **d}


def write_gain(path: Path, art: GainArtifact) -> Path:
    """Write atomically (temp file + rename): a reader never sees half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(art.to_json(), indent=2, sort_keys=False, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=".gain-", suffix=".json", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _req(d: dict, key: str, typ, path: Path):
    if key not in d:
        raise ArtifactError(f"{path}: missing key {key!r} (not a {FORMAT} file?)")
    v = d[key]
    if typ is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if not isinstance(v, typ) or (typ is float and not math.isfinite(v)):
        raise ArtifactError(f"{path}: {key} = {v!r}: expected {getattr(typ, '__name__', typ)}")
    return v


def read_gain(path: str | Path) -> GainArtifact:
    """Read and validate ``gain.json``; any corruption gives a one-line :class:`ArtifactError`."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ArtifactError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ArtifactError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(d, dict):
        raise ArtifactError(f"{path}: expected a JSON object")
    fmt = d.get("format")
    if fmt != FORMAT:
        raise ArtifactError(f"{path}: format = {fmt!r}: expected {FORMAT!r}")
    names = tuple(_req(d, "state_names", list, path))
    K = _req(d, "K", list, path)
    try:
        Karr = np.array(K, dtype=float)
    except (TypeError, ValueError):
        raise ArtifactError(f"{path}: K is not a numeric matrix") from None
    if Karr.ndim != 2 or Karr.shape != (2, len(names)):
        raise ArtifactError(f"{path}: K has shape {Karr.shape}: expected (2, {len(names)}) for the state order given")
    if not np.all(np.isfinite(Karr)):
        raise ArtifactError(f"{path}: K has non-finite entries")
    gamma = _req(d, "gamma", float, path)
    if not gamma > 0:
        raise ArtifactError(f"{path}: gamma = {gamma!r}: expected > 0")
    return GainArtifact(
        name=_req(d, "name", str, path), controller=_req(d, "controller", str, path),
        label=_req(d, "label", str, path), spec_hash=_req(d, "spec_hash", str, path), K=Karr,
        state_names=names, state_units=tuple(_req(d, "state_units", list, path)),
        input_names=tuple(_req(d, "input_names", list, path)), gamma=gamma,
        preview=_req(d, "preview", bool, path), tau_certified_s=tuple(_req(d, "tau_certified_s", list, path)),
        masses_kg=tuple(_req(d, "masses_kg", list, path)), w_l2_bound=d.get("w_l2_bound"),
        solver=_req(d, "solver", dict, path), lmi_margins=_req(d, "lmi_margins", dict, path),
        certificate=_req(d, "certificate", dict, path), spec=_req(d, "spec", dict, path),
        versions=_req(d, "versions", dict, path), method=_opt_str(d, "method", "paper", path),
        design_extra=_opt_dict(d, "design_extra", path))


def _opt_str(d: dict, key: str, default: str, path: Path) -> str:
    v = d.get(key, default)
    if not isinstance(v, str):
        raise ArtifactError(f"{path}: {key} = {v!r}: expected str")
    return v


def _opt_dict(d: dict, key: str, path: Path) -> dict:
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ArtifactError(f"{path}: {key} = {v!r}: expected dict")
    return v
