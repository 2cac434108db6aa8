"""The export stage: ``gain.json`` -> the fixed-point design, the ECU C and its built objects, as one folder;
and :func:`load_design`, the one loader of the firmware's design for every later stage.

:func:`export_gain` reads the gain and checks it against the configuration (spec hash) and the DBC (the
fingerprint of the frames the gain's inputs and outputs travel in: :func:`can_bus.fingerprint.dbc_record`),
chooses the fixed-point formats (refusing a gain that does not fit), runs the sampled-data check at Ts (both
mass vertices and the nominal mass, every delay on a grid over ``[tau_min, tau_max]``), renders the C and the
cantools pack/unpack code, compiles it with the host compiler (objects + ctypes shared library) and
arm-none-eabi-gcc for Cortex-M4.  Everything is staged in a temporary directory next to the output and
renamed into place only when every step passed, so a refused gain leaves nothing half-written; an output
folder that holds anything but a previous export's files is refused before any work is done.

The folder (default: the gain's own, ``build/<name>/``)::

    c/                 the generated C (what the ECU integrates)
    obj/host, obj/arm  the built objects
    fixedpoint.json    the stage's artifact: the fixed-point design (formats, shifts, coefficients, proven
                       bounds), the gain it was made from and the DBC record, loaded by :func:`load_export`

``fixedpoint.json`` (format ``suspension-fixedpoint/2``) is ``{"format", "gain": {"file", "name",
"checksum"}, "dbc": {"file", "frames", "sha256"}, "design": {...}}``; ``design`` holds every field of
:class:`~codegen.fixedpoint.FixedPointDesign`, integers exactly and floats as their shortest round-trip
decimal, so that loading it gives the design the C was rendered from, equal field by field.

The replica, the HIL, the fault campaign, the fuzzer and the qemu harness get the firmware's design from
:func:`load_design`: the export of the gain when there is one (refused when it is stale: made from another
gain, another DBC or another Ts / preview delay / force limit), otherwise the same design derived in memory
by :func:`~codegen.fixedpoint.design_from_artifact`, the function the export itself uses (tests and studies
run gains they never export).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from codegen.build import ArmBuild, HostBuild
from codegen.fixedpoint import FixedPointDesign, QRow
from suspension_core.config import ProjectConfig
from suspension_core.errors import ArtifactError, ConfigError
from suspension_core.paths import check_replaceable_dir, read_json_object, write_text_atomic

__all__ = ["FIXEDPOINT_FORMAT", "FIXEDPOINT_FILE", "ExportResult", "ExportRecord", "LoadedDesign", "export_gain",
           "fixed_point_to_json", "fixed_point_from_json", "write_export", "load_export", "load_fixed_point",
           "load_design", "DesignFile", "FIXEDPOINT", "DBC_KEYS", "design_to_json", "design_from_json",
           "check_export_current", "export_slots", "install_export", "progress"]

log = logging.getLogger(__name__)

_T = TypeVar("_T")

FIXEDPOINT_FORMAT = "suspension-fixedpoint/2"
#: the fixed-point design's file in an export folder
FIXEDPOINT_FILE = "fixedpoint.json"

_ARRAYS = ("K", "Ad", "Bd")
#: the keys of a DBC record (:func:`can_bus.fingerprint.dbc_record`) in a design file
DBC_KEYS = ("file", "frames", "sha256")


@dataclass(frozen=True)
class DesignFile:
    """The envelope of an export's design file, one for the fixed-gain and the scheduled export: ``{"format",
    <provenance records>, "design"}``.

    Attributes
    ----------
    format : str
        the format tag (``"suspension-fixedpoint/2"``); a file of the same family (the part before ``/``) is a
        previous export's, which an export may replace.
    file : str
        its name in an export folder.
    provenance : tuple of (str, tuple of str)
        each record's key and its keys, in file order (``("gain", ("file", "name", "checksum"))``, then the DBC's).
    command : str
        the command that writes it, named in the errors (``"suspension export"``).
    """

    format: str
    file: str
    provenance: tuple[tuple[str, tuple[str, ...]], ...]
    command: str

    def write(self, path: Path, records: dict[str, dict], design: dict[str, Any]) -> Path:
        """Write the file atomically (:func:`suspension_core.paths.write_text_atomic`): the format, each
        provenance record's keys from ``records``, then the design's JSON object."""
        doc: dict[str, Any] = {"format": self.format}
        doc.update({key: {k: records[key][k] for k in keys} for key, keys in self.provenance})
        doc["design"] = design
        return write_text_atomic(Path(path), json.dumps(doc, indent=1, allow_nan=False) + "\n")

    def read(self, path: str | Path) -> tuple[dict[str, Any], Path]:
        """The file's JSON object with its envelope checked, and the file (``path`` the folder or the file).

        Raises
        ------
        ArtifactError
            missing, unreadable, not JSON, another format, an unknown top-level field or a provenance record
            without exactly its keys (one line, saying what to run).
        """
        p = Path(path)
        if p.is_dir():
            p = p / self.file
        doc = read_json_object(p, missing_hint=f": run `{self.command}` first")
        if doc.get("format") != self.format:
            raise ArtifactError(f"{p}: format {doc.get('format')!r}, expected {self.format!r}: "
                                f"run `{self.command}` again")
        extra = sorted(set(doc) - {"format", "design", *(key for key, _ in self.provenance)})
        if extra:
            raise ArtifactError(f"{p}: unknown fields {', '.join(extra)}")
        for key, keys in self.provenance:
            rec = doc.get(key)
            if not isinstance(rec, dict) or set(rec) != set(keys):
                raise ArtifactError(f"{p}: {key} = {json.dumps(rec)[:60]}: expected an object with {', '.join(keys)}")
        return doc, p

    def check_slot(self, path: Path) -> None:
        """Refuse to overwrite ``path`` unless it is absent or a previous export's file (this format's family).

        Raises
        ------
        ConfigError
        """
        if path.is_symlink() or (path.exists() and not path.is_file()):
            raise ConfigError(f"{str(path)!r}: exists and is not a previous export's {self.file}")
        if path.exists():
            try:
                fmt = read_json_object(path).get("format")
            except ArtifactError:
                fmt = None
            if not (isinstance(fmt, str) and fmt.startswith(self.format.split("/")[0] + "/")):
                raise ConfigError(f"{str(path)!r}: holds a file this command did not write: choose a new or empty "
                                  "directory")


#: the fixed-gain export's design file
FIXEDPOINT = DesignFile(FIXEDPOINT_FORMAT, FIXEDPOINT_FILE,
                        (("gain", ("file", "name", "checksum")), ("dbc", DBC_KEYS)), "suspension export")


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_gain` wrote: the C folder, the file names in it, the fixed-point design (also in
    ``fixedpoint``), the sampled-data check and the builds (``arm`` is None without the Cortex-M4 build)."""

    c_dir: Path
    files: tuple[str, ...]
    design: FixedPointDesign
    fixedpoint: Path
    sampled: Any
    host: HostBuild
    arm: ArmBuild | None


@dataclass(frozen=True)
class ExportRecord:
    """An export's ``fixedpoint.json``: the design and what it was made from.

    Attributes
    ----------
    design : FixedPointDesign
    gain : dict
        ``{"file", "name", "checksum"}`` of the ``gain.json`` exported (its checksum:
        :meth:`synthesis.artifact.GainArtifact.checksum`).
    dbc : dict
        the DBC record the design's formats were chosen for (:func:`can_bus.fingerprint.dbc_record`).
    path : Path
        the file.
    """

    design: FixedPointDesign
    gain: dict
    dbc: dict
    path: Path


@dataclass(frozen=True)
class LoadedDesign:
    """What :func:`load_design` gives: the firmware's design, the gain and where the design came from.

    Attributes
    ----------
    design : FixedPointDesign
    gain : GainArtifact
    export : ExportRecord or None
        the export it was loaded from; None: no export of this gain, derived in memory.
    """

    design: FixedPointDesign
    gain: Any
    export: ExportRecord | None

    def design_file(self, folder: str | Path) -> Path:
        """A ``fixedpoint.json`` of this design for another process to load (:func:`load_export`): the export's
        own file, or (derived in memory) one written into ``folder`` with the gain's and the DBC's record."""
        if self.export is not None:
            return self.export.path
        from can_bus.fingerprint import dbc_record

        return write_export(Path(folder) / FIXEDPOINT_FILE, self.design,
                            {"file": "gain.json", "name": self.gain.name, "checksum": self.gain.checksum()},
                            dbc_record())


def _lists(v: Any) -> Any:
    return [_lists(x) for x in v] if isinstance(v, tuple) else v


def _tuples(v: Any) -> Any:
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def design_to_json(d: Any, arrays: Iterable[str] = (),
                   special: Mapping[str, Callable[[Any], Any]] | None = None) -> dict[str, Any]:
    """The JSON object of the dataclass ``d``'s fields (deterministic: declaration order, exact integers): the
    fields named in ``arrays`` as nested lists of floats, a field in ``special`` by its function, tuples (nested
    too) as lists, anything else as it is."""
    arrays, special = frozenset(arrays), special or {}
    out: dict[str, Any] = {}
    for f in fields(d):
        v = getattr(d, f.name)
        if f.name in arrays:
            v = np.asarray(v, dtype=float).tolist()
        elif f.name in special:
            v = special[f.name](v)
        else:
            v = _lists(v)
        out[f.name] = v
    return out


def design_from_json(doc: Any, cls: Callable[..., _T], source: str, arrays: Iterable[str] = (),
                     special: Mapping[str, Callable[[Any], Any]] | None = None) -> _T:
    """The dataclass ``cls`` of a :func:`design_to_json` object: ``arrays`` back to float arrays, a field in
    ``special`` by its function, lists (nested too) back to tuples.

    Raises
    ------
    ArtifactError
        not an object, a missing or unknown field, a value of the wrong shape (one line naming it).
    """
    if not isinstance(doc, dict):
        raise ArtifactError(f"{source}: design is {type(doc).__name__}, expected an object")
    names = [f.name for f in fields(cls)]  # type: ignore[arg-type]  # cls is a dataclass
    extra = sorted(set(doc) - set(names))
    missing = [n for n in names if n not in doc]
    if extra or missing:
        raise ArtifactError(f"{source}: design fields {'missing ' + ', '.join(missing) if missing else ''}"
                            f"{'; ' if extra and missing else ''}{'unknown ' + ', '.join(extra) if extra else ''}")
    arrays, special = frozenset(arrays), special or {}
    kw: dict[str, Any] = {}
    name = ""
    try:
        for name in names:
            v = doc[name]
            if name in arrays:
                v = np.asarray(v, dtype=float)
            elif name in special:
                v = special[name](v)
            else:
                v = _tuples(v)
            kw[name] = v
    except (TypeError, KeyError, ValueError) as exc:
        raise ArtifactError(f"{source}: field {name}: {exc}") from None
    return cls(**kw)


def _rows_to_json(rows: tuple[QRow, ...]) -> list[dict[str, Any]]:
    return [{g.name: _lists(getattr(r, g.name)) for g in fields(r)} for r in rows]


def _rows_from_json(rows: Any) -> tuple[QRow, ...]:
    """The :class:`QRow` s read from JSON (lists back to tuples)."""
    return tuple(QRow(**{g.name: _tuples(r[g.name]) for g in fields(QRow)}) for r in rows)


_ROWS = {"gain_rows": _rows_to_json, "filter_rows": _rows_to_json}
_ROWS_BACK = {"gain_rows": _rows_from_json, "filter_rows": _rows_from_json}


def fixed_point_to_json(d: FixedPointDesign) -> dict[str, Any]:
    """The JSON object of ``d``'s fields (deterministic: declaration order, exact integers)."""
    return design_to_json(d, _ARRAYS, _ROWS)


def fixed_point_from_json(doc: Any, source: str = "<fixedpoint>") -> FixedPointDesign:
    """The :class:`FixedPointDesign` of a :func:`fixed_point_to_json` object.

    Raises
    ------
    ArtifactError
        not an object, a missing or unknown field, a value of the wrong shape (one line naming it).
    """
    return design_from_json(doc, FixedPointDesign, source, _ARRAYS, _ROWS_BACK)


def write_export(path: Path, d: FixedPointDesign, gain: dict, dbc: dict) -> Path:
    """Write ``fixedpoint.json`` (format in the module docstring) atomically: a temporary file in the same
    folder, then renamed."""
    return FIXEDPOINT.write(path, {"gain": gain, "dbc": dbc}, fixed_point_to_json(d))


def load_export(path: str | Path) -> ExportRecord:
    """An export's ``fixedpoint.json``: ``path`` is the export folder or the file.

    Raises
    ------
    ArtifactError
        missing, unreadable, not JSON, another format, or a field missing or of the wrong shape.
    """
    doc, p = FIXEDPOINT.read(path)
    return ExportRecord(design=fixed_point_from_json(doc.get("design"), str(p)), gain=doc["gain"], dbc=doc["dbc"],
                        path=p)


def load_fixed_point(path: str | Path) -> FixedPointDesign:
    """The fixed-point design of an export (:func:`load_export`'s ``design``)."""
    return load_export(path).design


def check_export_current(path: Path, exported_dbc: dict, dbc: dict, settings: Iterable[tuple[str, Any, Any]],
                         config_label: str | os.PathLike[str], again: str) -> None:
    """Refuse an export made for another DBC (``exported_dbc`` against the current ``dbc`` record) or at other
    settings (each ``(name, exported, configured)`` must be equal).

    Raises
    ------
    ArtifactError
        one line naming ``path``, both values, and ending in ``again`` (what to run).
    """
    if exported_dbc["sha256"] != dbc["sha256"]:
        raise ArtifactError(f"{path}: exported for DBC sha256 {str(exported_dbc['sha256'])[:12]}..., but "
                            f"{dbc['file']!r} is sha256 {dbc['sha256'][:12]}..." + again)
    for name, have, want in settings:
        if have != want:
            raise ArtifactError(f"{path}: exported at {name} = {have!r}, but {config_label} has {want!r}" + again)


def load_design(gain_path: str | Path, cfg: ProjectConfig, *, export: str | Path | None = None,
                config_label: str | os.PathLike[str] = "the configuration") -> LoadedDesign:
    """The firmware's fixed-point design for ``gain_path`` under ``cfg``: the one loader of every later stage.

    The gain is read and checked (spec hash, DBC: :func:`synthesis.artifact.check_gain_matches`).  When the
    export folder (``export``, default the gain's folder) holds a ``fixedpoint.json``, the design is loaded
    from it -- after checking that it was exported from this very gain (checksum), for the current DBC and
    at the configuration's Ts, preview delay and force limit; otherwise the design is derived in memory by
    :func:`~codegen.fixedpoint.design_from_artifact`, as the export would.

    Raises
    ------
    ArtifactError
        a corrupt gain, a spec-hash or DBC mismatch, an unreadable export, a stale export (one line saying
        to run ``suspension export`` again).
    """
    from can_bus.fingerprint import dbc_record
    from codegen.fixedpoint import design_from_artifact
    from synthesis.artifact import check_gain_matches, read_gain

    gain_path = Path(gain_path)
    art = read_gain(gain_path)
    dbc = dbc_record()
    check_gain_matches(art, gain_path, spec_hash=cfg.spec_hash(), config=config_label, dbc=dbc)
    folder = Path(export) if export is not None else gain_path.parent
    if export is None and not (folder / FIXEDPOINT_FILE).exists():
        log.info("%s: no export beside it: fixed-point design derived in memory", gain_path)
        return LoadedDesign(design_from_artifact(art, cfg.controller.Ts, cfg.vehicle.preview_delay,
                                                 cfg.design.umax), art, None)
    rec = load_export(folder)
    d = rec.design
    again = f": run `suspension export --gain {gain_path}` again"
    if rec.gain["checksum"] != art.checksum():
        raise ArtifactError(f"{rec.path}: exported from gain {rec.gain['name']!r} checksum "
                            f"{str(rec.gain['checksum'])[:12]}..., not from {gain_path} ({art.checksum()[:12]}...)"
                            + again)
    check_export_current(rec.path, rec.dbc, dbc, (("Ts", d.Ts, cfg.controller.Ts),
                                                  ("preview_delay", d.preview_delay, cfg.vehicle.preview_delay),
                                                  ("umax", d.umax, cfg.design.umax)), config_label, again)
    log.info("%s: fixed-point design loaded from the export %s", gain_path, rec.path)
    return LoadedDesign(d, art, rec)


def _replace_dir(src: Path, dst: Path) -> None:
    if dst.exists():
        old = dst.with_name(f".{dst.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        dst.rename(old)
        src.rename(dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        src.rename(dst)


def _remove_empty(dirs: list[Path]) -> None:
    for d in dirs:   # deepest first
        try:
            d.rmdir()
        except OSError:
            return


def export_slots(c_dir: Path, design_file: DesignFile) -> tuple[Path, Path]:
    """The object folder and the design file beside the C folder ``c_dir``, refused before any work is done when
    one of the three holds anything but a previous export's files.

    Returns
    -------
    (obj_dir, design_path)

    Raises
    ------
    ConfigError
    """
    obj_dir = c_dir.with_name("obj")
    fp_path = c_dir.with_name(design_file.file)
    check_replaceable_dir(c_dir, "--out", suffixes=(".c", ".h"))
    check_replaceable_dir(obj_dir, "object directory (beside --out)", subdirs=("host", "arm"))
    design_file.check_slot(fp_path)
    return obj_dir, fp_path


def install_export(c_dir: Path, fp_path: Path, files: dict[str, str], write_design: Callable[[Path], object],
                   arm: bool, announce: Callable[[int, str], None]) -> tuple[HostBuild, ArmBuild | None]:
    """Write the generated ``files``, build them (host; Cortex-M4 when ``arm``) and write the design file
    (``write_design(path)``), all in a temporary folder beside ``c_dir``, then rename the C folder, ``obj/``
    beside it and the design file ``fp_path`` into place: only when every step passed, so a refused export
    leaves nothing half-written (the parents of ``c_dir`` it made are removed again).

    Returns
    -------
    (host, arm)
        the builds (the host's paths in the installed ``obj/host``; ``arm`` None without ``arm``).

    Raises
    ------
    ConfigError
        the folder cannot be written.
    ToolchainError
        a compiler is missing or refused the code.
    """
    from codegen.build import build_arm, build_host

    obj_dir = c_dir.with_name("obj")
    created = []   # the parents of --out made here, removed again if the export fails
    a = c_dir.parent
    while not a.exists() and a != a.parent:
        created.append(a)
        a = a.parent
    ok = False
    try:
        c_dir.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=".export-", dir=c_dir.parent))
    except OSError as exc:
        _remove_empty(created)
        raise ConfigError(f"--out {str(c_dir)!r}: cannot write ({exc.strerror or exc})") from None
    try:
        s_c, s_obj = stage / "c", stage / "obj"
        s_c.mkdir()
        for name, text in files.items():
            (s_c / name).write_text(text, encoding="utf-8")
        announce(3, "host build")
        host = build_host(s_c, s_obj / "host")
        if arm:
            announce(4, "Cortex-M4 build")
        arm_build = build_arm(s_c, s_obj / "arm") if arm else None
        write_design(stage / fp_path.name)
        _replace_dir(s_c, c_dir)
        _replace_dir(s_obj, obj_dir)
        os.replace(stage / fp_path.name, fp_path)
        ok = True
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        if not ok:
            _remove_empty(created)
    host = type(host)(host.compiler, host.flags, tuple(obj_dir / "host" / p.name for p in host.objects),
                      obj_dir / "host" / host.shared_library.name if host.shared_library else None)
    return host, arm_build


def progress(on_progress: Callable[[int, int, str], None] | None, n_stages: int) -> Callable[[int, str], None]:
    """``announce(i, what)``: ``on_progress(i, n_stages, what)``, or nothing without a callback."""

    def announce(i: int, what: str) -> None:
        if on_progress is not None:
            on_progress(i, n_stages, what)

    return announce


def export_gain(gain_path: str | Path, cfg: ProjectConfig, out: str | Path | None = None, *, arm: bool = True,
                config_label: str | os.PathLike[str] = "the configuration",
                on_progress: Callable[[int, int, str], None] | None = None) -> ExportResult:
    """Run the export (module docstring).

    Parameters
    ----------
    gain_path
        the ``gain.json`` to export.
    cfg
        the configuration it must match (its spec hash); ``config_label`` names it in messages.
    out
        the C folder (default ``c/`` beside the gain); ``obj/`` and ``fixedpoint.json`` go beside it.
    arm
        also build for Cortex-M4.
    on_progress
        ``on_progress(i, n, what)`` before each stage: the sampled-data check, the C, the host build, the
        Cortex-M4 build.

    Raises
    ------
    ArtifactError
        corrupt gain, spec-hash or DBC mismatch.
    ConfigError
        the sampled-data check refused Ts; an output that cannot be written or holds files the export did not
        write.
    GainOverflowError
        a gain coefficient does not fit its format.
    ToolchainError
        a compiler is missing or refused the code.
    """
    from can_bus.fingerprint import dbc_record
    from codegen.fixedpoint import design_from_artifact
    from codegen.render import render_all
    from synthesis.artifact import check_gain_matches, read_gain
    from synthesis.discretize import check_gain_sampled

    art = read_gain(gain_path)
    dbc = dbc_record()
    check_gain_matches(art, gain_path, spec_hash=cfg.spec_hash(), config=config_label, dbc=dbc)
    c_dir = Path(out) if out is not None else Path(gain_path).resolve().parent / "c"
    _, fp_path = export_slots(c_dir, FIXEDPOINT)
    design = design_from_artifact(art, cfg.controller.Ts, cfg.vehicle.preview_delay, cfg.design.umax)
    announce = progress(on_progress, 4 if arm else 3)
    announce(1, f"sampled-data check at Ts = {cfg.controller.Ts * 1e3:g} ms")
    report = check_gain_sampled(cfg.vehicle, cfg.design, art.K, art.preview, cfg.controller.Ts, gamma=art.gamma,
                                gamma_delays=(art.tau_certified_s[0], art.tau_certified_s[1]))
    announce(2, "the C (templates, cantools)")
    files = render_all(design)
    host, arm_build = install_export(
        c_dir, fp_path, files, lambda p: write_export(p, design, {"file": Path(gain_path).name, "name": art.name,
                                                                   "checksum": art.checksum()}, dbc), arm, announce)
    log.info("export: %s -> %s (%d files, %s)", gain_path, c_dir, len(files), fp_path.name)
    return ExportResult(c_dir=c_dir, files=tuple(sorted(files)), design=design, fixedpoint=fp_path, sampled=report,
                        host=host, arm=arm_build)

