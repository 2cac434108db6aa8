"""``gain.json``: the designed gain as data (K, its state order and units, gamma, solver record,
certificate, spec hash, DBC fingerprint, package versions, checksum).  Written atomically; read back strictly.

Format ``suspension-gain/2`` adds to ``/1``:

* ``dbc``: ``{"file", "frames", "sha256"}`` of the frames the gain's inputs and outputs travel in
  (:func:`can_bus.fingerprint.dbc_record`, computed by the caller: synthesis does not read the DBC), so a
  gain made for another DBC is refused;
* ``checksum``: SHA-256 of the canonical JSON (sorted keys, no spaces) of every other field, so a
  hand-edited or corrupted file is refused.

:func:`read_gain` type- and range-checks every field; :func:`check_gain_matches` compares a gain with the
configuration (spec hash) and the DBC it is about to be used with.  Files of any other format are refused;
regenerate them with ``suspension synth``.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import os
import platform
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from suspension_core.config import config_argument
from suspension_core.errors import ArtifactError
from suspension_core.paths import write_text_atomic

__all__ = ["FORMAT", "GainArtifact", "write_gain", "read_gain", "check_gain_matches", "canonical_checksum",
           "package_versions", "artifact_name", "gain_path", "checked_gain"]

FORMAT = "suspension-gain/2"
_REGEN = "regenerate it with `suspension synth`"
_HEX64 = re.compile(r"[0-9a-f]{64}")
_PKGS = ("numpy", "scipy", "cvxpy", "clarabel", "suspension-ecu")


def artifact_name(config_name: str, controller: str, method: str = "paper") -> str:
    """``<config name>_<controller>`` for the paper's method, ``<config name>_<controller>-<method>`` otherwise
    (so that e.g. ``build/pang2019_I-comfort`` never clobbers the reproduction ``build/pang2019_I``)."""
    return f"{config_name}_{controller}" + ("" if method == "paper" else f"-{method}")


def gain_path(build_dir: Path, config_name: str, controller: str, method: str = "paper") -> Path:
    """``<build_dir>/<artifact_name(...)>/gain.json``."""
    return Path(build_dir) / artifact_name(config_name, controller, method) / "gain.json"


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
    #: the fingerprint of the frames the gain's inputs and outputs travel in
    #: (:func:`can_bus.fingerprint.dbc_record`, given by the caller: synthesis does not read the DBC)
    dbc: dict = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The file's fields without ``checksum`` (see :func:`write_gain`)."""
        d = asdict(self)
        d["K"] = [[float(x) for x in row] for row in self.K]
        return {"format": FORMAT, **d}

    def checksum(self) -> str:
        """The ``checksum`` its file has (:func:`canonical_checksum` of the fields as a reader parses them back):
        what a later stage records to name the gain it was made from."""
        return canonical_checksum(json.loads(json.dumps(self.to_json(), allow_nan=False)))


def canonical_checksum(fields: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON (sorted keys, no whitespace) of ``fields`` (every field but ``checksum``)."""
    blob = json.dumps(fields, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True)
    return hashlib.sha256(blob.encode("ascii")).hexdigest()


def write_gain(path: Path, art: GainArtifact) -> Path:
    """Write atomically (temp file + rename): a reader never sees half a file.

    The artifact is checked as :func:`read_gain` would check it before anything is written (so it must carry
    its DBC record, ``art.dbc``), and ``checksum`` is added.
    """
    path = Path(path)
    d = art.to_json()
    # the checksum is taken over the fields as a reader will parse them back (floats round-trip exactly)
    parsed = json.loads(json.dumps(d, allow_nan=False))
    _validate(parsed, path)   # never write a file that read_gain would refuse
    d["checksum"] = canonical_checksum(parsed)
    return write_text_atomic(path, json.dumps(d, indent=2, sort_keys=False, allow_nan=False) + "\n",
                             prefix=".gain-")


# ------------------------------------------------------------------------------------------------ reading


def _fail(path: Path, msg: str) -> ArtifactError:
    return ArtifactError(f"{path}: {msg}")


def _show(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 80 else r[:76] + " ..."


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _get(d: dict, key: str, path: Path) -> Any:
    if key not in d:
        raise _fail(path, f"missing key {key!r} (not a {FORMAT} file?); {_REGEN}")
    return d[key]


def _str(d: dict, key: str, path: Path, *, pattern: re.Pattern | None = None) -> str:
    v = _get(d, key, path)
    if not isinstance(v, str) or not v.strip():
        raise _fail(path, f"{key} = {_show(v)}: expected a non-empty string")
    if pattern is not None and not pattern.fullmatch(v):
        raise _fail(path, f"{key} = {_show(v)}: expected {pattern.pattern}")
    return v


def _strs(d: dict, key: str, path: Path, n: int | None) -> tuple[str, ...]:
    v = _get(d, key, path)
    if not isinstance(v, list) or not all(isinstance(x, str) and x.strip() for x in v) or not v:
        raise _fail(path, f"{key} = {_show(v)}: expected a list of non-empty strings")
    if n is not None and len(v) != n:
        raise _fail(path, f"{key} has {len(v)} entries: expected {n}")
    return tuple(v)


def _dict(d: dict, key: str, path: Path, *, optional: bool = False) -> dict:
    v = d.get(key, {}) if optional else _get(d, key, path)
    if not isinstance(v, dict):
        raise _fail(path, f"{key} = {_show(v)}: expected an object")
    return v


def _pair(d: dict, key: str, path: Path, *, positive: bool) -> tuple[float, float]:
    v = _get(d, key, path)
    what = "positive" if positive else "non-negative"
    if not (isinstance(v, list) and len(v) == 2 and all(_num(x) and math.isfinite(x) for x in v)):
        raise _fail(path, f"{key} = {_show(v)}: expected two finite {what} numbers [low, high]")
    lo, hi = float(v[0]), float(v[1])
    if (lo <= 0 if positive else lo < 0) or hi < lo:
        raise _fail(path, f"{key} = {_show(v)}: expected two finite {what} numbers with low <= high")
    return lo, hi


def _matrix(d: dict, path: Path, n: int) -> np.ndarray:
    K = _get(d, "K", path)
    if not (isinstance(K, list) and all(isinstance(r, list) for r in K)):
        raise _fail(path, f"K = {str(K)[:60]}: expected a list of rows")
    for i, row in enumerate(K):
        for j, x in enumerate(row):
            if not _num(x):
                raise _fail(path, f"K[{i},{j}] = {_show(x)}: expected a number")
            if not math.isfinite(x):
                raise _fail(path, f"K[{i},{j}] = {_show(x)}: expected a finite number")
    if len(K) != 2 or any(len(r) != n for r in K):
        lens = sorted({len(r) for r in K})
        shape = f"({len(K)}, {lens[0]})" if len(lens) == 1 else f"{len(K)} rows of lengths {lens}"
        raise _fail(path, f"K has shape {shape}: expected (2, {n}) for the state order given")
    return np.array(K, dtype=float)


def _validate(d: Any, path: Path) -> GainArtifact:
    """Every field of a parsed file, checked; returns the artifact (``d`` already passed format and checksum)."""
    names = _strs(d, "state_names", path, None)
    units = _strs(d, "state_units", path, len(names))
    inputs = _strs(d, "input_names", path, 2)
    K = _matrix(d, path, len(names))
    gamma = _get(d, "gamma", path)
    if not (_num(gamma) and math.isfinite(gamma) and gamma > 0):
        raise _fail(path, f"gamma = {_show(gamma)}: expected a finite number > 0")
    preview = _get(d, "preview", path)
    if not isinstance(preview, bool):
        raise _fail(path, f"preview = {_show(preview)}: expected true or false")
    w = _get(d, "w_l2_bound", path)
    if w is not None and not (_num(w) and math.isfinite(w) and w > 0):
        raise _fail(path, f"w_l2_bound = {_show(w)}: expected a finite number > 0 or null")
    dbc = _dict(d, "dbc", path)
    if set(dbc) != {"file", "frames", "sha256"}:
        raise _fail(path, f"dbc = {_show(dbc)}: expected an object with file, frames and sha256")
    _str(dbc, "file", path)
    _strs(dbc, "frames", path, None)
    _str(dbc, "sha256", path, pattern=_HEX64)
    return GainArtifact(
        name=_str(d, "name", path), controller=_str(d, "controller", path), label=_str(d, "label", path),
        spec_hash=_str(d, "spec_hash", path, pattern=_HEX64), K=K, state_names=names, state_units=units,
        input_names=inputs, gamma=float(gamma), preview=preview,
        tau_certified_s=_pair(d, "tau_certified_s", path, positive=False),
        masses_kg=_pair(d, "masses_kg", path, positive=True), w_l2_bound=None if w is None else float(w),
        solver=_dict(d, "solver", path), lmi_margins=_dict(d, "lmi_margins", path),
        certificate=_dict(d, "certificate", path), spec=_dict(d, "spec", path), versions=_dict(d, "versions", path),
        method=_str(d, "method", path), design_extra=_dict(d, "design_extra", path), dbc=dbc)


_FIELDS = {"format", "checksum", *GainArtifact.__dataclass_fields__}


def read_gain(path: str | Path) -> GainArtifact:
    """Read and validate ``gain.json``; any corruption gives a one-line :class:`ArtifactError`.

    Refused: an unreadable file, invalid JSON, another ``format`` (e.g. ``suspension-gain/1``), a
    missing or wrong ``checksum`` (the file was edited or corrupted), unknown or missing keys, and any
    field of the wrong type or range (K finite 2 x N, names and units lists of N strings, two input
    names, gamma finite > 0, tau_certified_s two finite numbers 0 <= low <= high, masses_kg two
    positive numbers low <= high, w_l2_bound positive or null, the hashes 64 hex digits, ...).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise _fail(path, "is a directory: expected a gain.json file") from None
    except OSError as exc:
        raise _fail(path, f"cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise _fail(path, f"not valid JSON (not UTF-8: {exc.reason} at byte {exc.start}); {_REGEN}") from None
    try:
        d = json.loads(text, parse_constant=lambda c: float(c))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise _fail(path, f"not valid JSON ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                          f"{_REGEN}") from None
    if not isinstance(d, dict):
        raise _fail(path, f"expected a JSON object, found {type(d).__name__}; {_REGEN}")
    fmt = d.get("format")
    if fmt != FORMAT:
        found = _show(fmt) if "format" in d else "no format field"
        raise _fail(path, f"format = {found}: expected {FORMAT!r}; {_REGEN}")
    checksum = d.pop("checksum", None)
    if not isinstance(checksum, str):
        raise _fail(path, f"checksum = {_show(checksum)}: missing or not a string; the file was edited or corrupted; "
                          f"{_REGEN}")
    try:
        actual = canonical_checksum(d)
    except ValueError:   # NaN / Infinity somewhere: the writer never produces them
        actual = None
    if checksum != actual:
        raise _fail(path, f"checksum mismatch: the file was edited or corrupted; {_REGEN}")
    unknown = sorted(set(d) - _FIELDS)
    if unknown:
        raise _fail(path, f"unknown key {_show(unknown[0])}; {_REGEN}")
    return _validate(d, path)


def check_gain_matches(art: GainArtifact, path: str | Path, *, spec_hash: str, config: str | os.PathLike[str],
                       dbc: dict) -> None:
    """Refuse a gain made for another specification or another DBC than the ones it is about to be used with.

    Parameters
    ----------
    art, path
        the gain and its file (named in the message).
    spec_hash, config
        the current configuration's :meth:`~suspension_core.config.ProjectConfig.spec_hash` and its file.
    dbc
        the DBC record of the frames it is about to be used with (:func:`can_bus.fingerprint.dbc_record`).

    Raises
    ------
    ArtifactError
        one line naming both hashes and saying to run ``suspension synth`` again.
    """
    if art.spec_hash != spec_hash:
        raise ArtifactError(f"{path}: spec_hash {art.spec_hash[:12]}... differs from {config} "
                            f"({spec_hash[:12]}...): the gain was designed for another vehicle/design; "
                            f"run `suspension synth{config_argument(config)}` again")
    have = (art.dbc or {}).get("sha256")
    if have != dbc["sha256"]:
        raise ArtifactError(f"{path}: made for DBC {(art.dbc or {}).get('file')!r} sha256 {str(have)[:12]}..., "
                            f"but {dbc['file']!r} is sha256 {dbc['sha256'][:12]}... (frames "
                            f"{', '.join(dbc['frames'])} differ): run `suspension synth` again")


def checked_gain(cfg: Any, config: str | os.PathLike[str], controller: str, gain: str | Path | None = None,
                 build_dir: str | Path = "build", *, dbc: dict) -> Path:
    """The gain.json a command is about to use -- ``gain``, or ``build_dir``'s one of ``controller`` --
    refused before anything is written when it is absent, corrupt, of an old format, edited, or made
    for another specification (``cfg``, read from ``config``) or DBC (``dbc``, the current record: see
    :func:`check_gain_matches`).

    Raises
    ------
    ArtifactError
        one line naming the file and what to do.
    """
    path = Path(gain) if gain is not None else gain_path(Path(build_dir), cfg.name, controller)
    if not path.exists():
        # the paper's design of this controller is the default here; `synth` gives Controller I the ride design
        # unless told --method paper, so the hint says so, and names the ride design when it is there
        method = " --method paper" if gain is None and controller == "I" else ""
        ride = gain_path(Path(build_dir), cfg.name, controller, "ride")
        other = f", or give --gain {ride} (the ride design)" if method and ride.exists() else ""
        where = "" if Path(build_dir) == Path("build") else f" --build-dir {build_dir}"
        raise ArtifactError(f"{path} not found: run `suspension synth --controller {controller}{method}"
                            f"{config_argument(config)}{where}` first{other}")
    check_gain_matches(read_gain(path), path, spec_hash=cfg.spec_hash(), config=config, dbc=dbc)
    return path
