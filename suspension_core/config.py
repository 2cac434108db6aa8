"""Load a configuration TOML into a :class:`ProjectConfig` (strict: unknown/missing keys, types, ranges).

The configurations shipped with the package (``suspension_core/configs/*.toml``, package data read with
:mod:`importlib.resources`, so an installed wheel has them too) are :class:`PackagedConfig` objects;
:data:`DEFAULT_CONFIG` is the seed paper's car.  A path a user gives is always a path (``configs/`` in a
checkout points at the same files).  :func:`write_config_copy` writes an editable copy of a packaged one
(``suspension init``).

Examples
--------
>>> str(DEFAULT_CONFIG)
'packaged pang2019.toml'
>>> "sedan_heavy.toml" in packaged_configs()
True
>>> load_config(DEFAULT_CONFIG).name
'pang2019'
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tomllib
from dataclasses import asdict, dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from suspension_core.errors import ConfigError
from suspension_core.params import CanConfig, ControllerSpec, DesignSpec, VehicleParams
from suspension_core.paths import check_output_dir
from suspension_core.schema import build, check

__all__ = ["ProjectConfig", "PackagedConfig", "load_config", "parse_config", "packaged_configs",
           "write_config_copy", "DEFAULT_CONFIG", "config_argument"]

#: the package and the folder in it that hold the shipped configurations (package data)
_PACKAGE, _FOLDER = "suspension_core", "configs"
#: what a configuration's ``name`` may hold (also the file name of a copy, ``<name>.toml``)
_NAME = re.compile(r"[A-Za-z0-9_.-]+")


def packaged_configs() -> tuple[str, ...]:
    """File names of the configurations shipped with the package, sorted (``pang2019.toml``, ...)."""
    folder = resources.files(_PACKAGE).joinpath(_FOLDER)
    if not folder.is_dir():
        return ()
    return tuple(sorted(e.name for e in folder.iterdir() if e.name.endswith(".toml") and e.is_file()))


@dataclass(frozen=True)
class PackagedConfig:
    """A configuration shipped inside the package: ``suspension_core/configs/<name>``.

    Shown as ``packaged <name>`` (in ``--help`` and in messages) rather than as a path into the
    installation.  It reads like a file (:meth:`read_bytes`, :meth:`read_text`) wherever the package is
    installed; ``os.fspath`` gives the file on disk (an installed wheel or a checkout).

    Examples
    --------
    >>> cfg = PackagedConfig("van_light.toml")
    >>> print(cfg)
    packaged van_light.toml
    >>> cfg.read_text().count("[vehicle]")
    1
    >>> os.path.isfile(cfg)
    True
    """

    name: str

    def __post_init__(self) -> None:
        if not (self.name.endswith(".toml") and _NAME.fullmatch(self.name)):
            raise ConfigError(f"packaged config {self.name!r}: expected a file name <name>.toml "
                              f"(one of {', '.join(packaged_configs()) or 'none: the installation lacks them'})")

    def resource(self) -> Traversable:
        """The packaged file, as :mod:`importlib.resources` gives it."""
        return resources.files(_PACKAGE).joinpath(_FOLDER, self.name)

    def read_bytes(self) -> bytes:
        """The file's bytes.

        Raises
        ------
        ConfigError
            the package does not ship this name (the one-line message lists what it ships).
        """
        try:
            return self.resource().read_bytes()
        except OSError:
            raise ConfigError(f"config {str(self)!r}: not shipped with this installation (expected one of "
                              f"{', '.join(packaged_configs()) or 'none: the installation lacks them'})") from None

    def read_text(self, encoding: str = "utf-8") -> str:
        """The file's text."""
        return self.read_bytes().decode(encoding)

    def __fspath__(self) -> str:
        res = self.resource()
        if not isinstance(res, os.PathLike):
            raise ConfigError(f"config {str(self)!r}: the package is not installed as files; read it with read_bytes()")
        return os.fspath(res)

    def __str__(self) -> str:
        return f"packaged {self.name}"


#: the seed paper's car (Pang et al. 2019, Table 1): what every command uses without ``--config``
DEFAULT_CONFIG = PackagedConfig("pang2019.toml")


def config_argument(config: Any) -> str:
    """The command-line words that select ``config`` again, for a message that says what to run: ``""`` for
    the default, else `` --config <path>`` (a packaged one by its file).

    Examples
    --------
    >>> config_argument(DEFAULT_CONFIG), config_argument("cars/my_van.toml")
    ('', ' --config cars/my_van.toml')
    """
    if config == DEFAULT_CONFIG:
        return ""
    return f" --config {os.fspath(config) if isinstance(config, PackagedConfig) else config}"


@dataclass(frozen=True)
class ProjectConfig:
    """Everything a configuration file holds."""

    name: str
    vehicle: VehicleParams
    design: DesignSpec
    controller: ControllerSpec
    can: CanConfig

    def spec_hash(self) -> str:
        """SHA-256 of what determines a gain (vehicle + design), canonical JSON."""
        blob = json.dumps({"vehicle": asdict(self.vehicle), "design": asdict(self.design)},
                          sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()


def _cross_checks(cfg: ProjectConfig) -> None:
    d, v = cfg.design, cfg.vehicle
    check(d.tau_min_ms <= d.tau_max_ms, "design.tau_min_ms", d.tau_min_ms,
          f"<= design.tau_max_ms = {d.tau_max_ms}")
    check(d.ms_min <= v.ms, "design.ms_min", d.ms_min,
          f"<= vehicle.ms = {v.ms} (the range must contain the nominal mass)")
    check(d.ms_max >= v.ms, "design.ms_max", d.ms_max,
          f">= vehicle.ms = {v.ms} (the range must contain the nominal mass)")
    if isinstance(d.w_l2_bound, str):
        check(d.w_l2_bound == "none", "design.w_l2_bound", d.w_l2_bound, "a positive number or 'none'")
    else:
        check(d.w_l2_bound > 0, "design.w_l2_bound", d.w_l2_bound, "a positive number or 'none'")
    check(cfg.controller.Ts_ms <= max(d.tau_max_ms, 1.0) * 10, "controller.Ts_ms", cfg.controller.Ts_ms,
          "a sample period shorter than ten times the largest delay")
    c = cfg.can
    check(not c.fd or c.data_bitrate_bps >= c.bitrate_bps, "can.data_bitrate_bps", c.data_bitrate_bps,
          f">= can.bitrate_bps = {c.bitrate_bps}")
    check(bool(cfg.name.strip()) and all(c.isalnum() or c in "-_." for c in cfg.name), "name", cfg.name,
          "a non-empty name of letters, digits, '-', '_' or '.'")


def parse_config(data: dict, source: str = "<config>") -> ProjectConfig:
    """Validate an already-parsed TOML document."""
    cfg = build(ProjectConfig, data, "")
    _cross_checks(cfg)
    return cfg


def load_config(path: str | Path | PackagedConfig = DEFAULT_CONFIG) -> ProjectConfig:
    """Read and validate a configuration file (a path, or a :class:`PackagedConfig`).

    Raises
    ------
    ConfigError
        one line naming the file or key and the offending value.
    """
    if isinstance(path, PackagedConfig):
        label, raw = str(path), path.read_bytes()
    else:
        p = Path(path)
        label = str(p)
        try:
            raw = p.read_bytes()
        except OSError as exc:
            raise ConfigError(f"config {label!r}: cannot read ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except ValueError as exc:  # TOMLDecodeError, UnicodeDecodeError, an integer of more than 4300 digits
        raise ConfigError(f"config {label!r}: not valid TOML ({exc})") from None
    return parse_config(data, label)


_NAME_LINE = re.compile(r'^name\s*=\s*"[^"\n]*"[ \t]*(#[^\n]*)?$', re.MULTILINE)


def write_config_copy(folder: str | Path, source: PackagedConfig = DEFAULT_CONFIG, name: str | None = None) -> Path:
    """Write an editable copy of a packaged configuration into ``folder`` (created if missing).

    The copy is ``folder/<name>.toml``; ``name`` (default: the packaged one's) is also written into its
    ``name`` key, which names the build folders (``build/<name>_I-ride/``).  An existing file is never
    replaced; nothing is left behind when the write fails.

    Parameters
    ----------
    folder : path
        where the copy goes.
    source : PackagedConfig
        the configuration to copy (default :data:`DEFAULT_CONFIG`).
    name : str, optional
        the new configuration's name: letters, digits, ``-``, ``_`` or ``.``.

    Returns
    -------
    Path
        the file written.

    Raises
    ------
    ConfigError
        a bad ``name``, a folder that cannot be written, or the file exists already (one line each).

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     out = write_config_copy(folder, name="my_car")
    ...     out.name, load_config(out).name, load_config(out).spec_hash() == load_config(DEFAULT_CONFIG).spec_hash()
    ('my_car.toml', 'my_car', True)
    """
    text = source.read_text()
    if name is not None:
        if not (_NAME.fullmatch(name) and name.strip(".")):
            raise ConfigError(f"name {name!r}: expected a name of letters, digits, '-', '_' or '.'")
        text, n = _NAME_LINE.subn(f'name = "{name}"', text, count=1)
        if n != 1:
            raise ConfigError(f"config {str(source)!r}: no top-level line 'name = \"...\"' to rename")
    stem = name if name is not None else source.name.removesuffix(".toml")
    header = f"# Your copy of the {source} configuration (written by `suspension init`): edit it freely.\n"
    text = header + text
    cfg = parse_config(tomllib.loads(text), str(source))   # the copy must load as it is
    if cfg.name != stem:
        raise ConfigError(f"config {str(source)!r}: its name {cfg.name!r} does not match the file name {stem!r}")
    target = check_output_dir(folder, "DIR") / f"{stem}.toml"
    if target.exists() or target.is_symlink():
        raise ConfigError(f"{str(target)!r}: exists already: not overwritten (choose another DIR or --name)")
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        f = open(target, "x", encoding="utf-8", newline="\n")
    except FileExistsError:
        raise ConfigError(f"{str(target)!r}: exists already: not overwritten (choose another DIR or --name)") from None
    try:
        with f:
            f.write(text)
    except BaseException as exc:
        target.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise ConfigError(f"{str(target)!r}: cannot write ({exc.strerror or exc})") from None
        raise
    return target
