"""Packaging (issue 16): the packaged configurations, ``suspension init``, the installed helper commands, honest
metadata (declared imports, floors, the constraints file CI uses) and, slow, a real wheel: every file the
packages read is in it, and the installed copy works from an empty folder."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

from suspension.cli import main
from suspension_core.config import DEFAULT_CONFIG, PackagedConfig, load_config, packaged_configs, write_config_copy
from suspension_core.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
#: the library packages (what the wheel ships)
PACKAGES = ("suspension", "suspension_core", "studies", "hil", "firmware_model", "codegen", "can_bus", "synthesis",
            "vehicle", "umlrun", "sdpipm")
#: the files read from beside the code, by package (each must be in the wheel)
PACKAGE_FILES = (
    "suspension_core/configs/pang2019.toml", "suspension_core/configs/sedan_heavy.toml",
    "suspension_core/configs/van_light.toml", "suspension_core/configs/light_truck.toml",
    "suspension_core/configs/suv_heavy.toml", "can_bus/suspension.dbc",
    "codegen/templates/suspension_ctrl.c.j2", "codegen/templates/suspension_ctrl.h.j2",
    "codegen/templates/suspension_fw.c.j2", "codegen/templates/suspension_fw.h.j2",
    "hil/csrc/lockstep.c", "hil/csrc/plant_core.c",
    "firmware_model/qemu_harness/harness.c", "firmware_model/qemu_harness/mps2_an386.ld",
    "firmware_model/qemu_harness/semihost.h", "firmware_model/qemu_harness/startup.c",
    "umlrun/vcan_up.sh", "studies/specs/sweep.toml", "studies/specs/campaign.toml",
)


def _name(req: str) -> str:
    return re.split(r"[<>=!~;\[ ]", req, maxsplit=1)[0].strip().lower().replace("_", "-")


def _floor(req: str) -> tuple[int, ...] | None:
    m = re.search(r">=\s*([0-9][0-9.]*)", req)
    return tuple(int(x) for x in m.group(1).split(".")) if m else None


def _version(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in re.match(r"[0-9]+(?:\.[0-9]+)*", text).group(0).split("."))


def _third_party_imports(folders: list[Path]) -> set[str]:
    own = set(PACKAGES) | {p.stem for p in (ROOT / "tests").glob("*.py")}
    found: set[str] = set()
    for folder in folders:
        for f in folder.rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    found.update(a.name.split(".")[0] for a in node.names)
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    found.add(node.module.split(".")[0])
    # _typeshed: the standard library's typing-only stubs (imported under TYPE_CHECKING; type checkers provide it)
    return {m for m in found
            if m not in sys.stdlib_module_names and m not in own and m not in ("__future__", "_typeshed")}


def _distributions(modules: set[str]) -> set[str]:
    dists = metadata.packages_distributions()
    out = set()
    for m in modules:
        assert m in dists, f"import {m!r}: no installed distribution provides it"
        out.update(d.lower().replace("_", "-") for d in dists[m])
    return out


# -- the packaged configurations ----------------------------------------------------------------------------

def test_default_config_is_packaged_and_shown_by_name(capsys):
    assert isinstance(DEFAULT_CONFIG, PackagedConfig) and str(DEFAULT_CONFIG) == "packaged pang2019.toml"
    assert set(packaged_configs()) == {"pang2019.toml", "sedan_heavy.toml", "van_light.toml", "light_truck.toml",
                                       "suv_heavy.toml"}
    for command in ("synth", "certify", "export", "hil", "demo", "report"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        assert "(default: packaged pang2019.toml)" in out, command
        assert str(ROOT) not in out and "site-packages" not in out, command


def test_checkout_configs_folder_is_the_packaged_one():
    """``--config configs/pang2019.toml`` keeps working in a checkout: configs/ points at the packaged files."""
    for name in packaged_configs():
        assert (ROOT / "configs" / name).read_bytes() == PackagedConfig(name).read_bytes()
    assert load_config(ROOT / "configs" / "pang2019.toml") == load_config(DEFAULT_CONFIG)


def test_a_packaged_name_is_not_a_path_and_a_path_is_a_path(tmp_path, monkeypatch, capsys):
    with pytest.raises(ConfigError, match="expected a file name"):
        PackagedConfig("../pang2019.toml")
    with pytest.raises(ConfigError, match="not shipped with this installation"):
        load_config(PackagedConfig("nosuch.toml"))
    monkeypatch.chdir(tmp_path)   # a bare name given by the user is a file in the current folder, not the packaged one
    assert main(["certify", "--gain", "g.json", "--config", "pang2019.toml"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "config 'pang2019.toml': cannot read" in err


# -- suspension init ----------------------------------------------------------------------------------------

def test_init_writes_an_editable_copy_and_never_overwrites(tmp_path, capsys):
    assert main(["init", str(tmp_path)]) == 0
    copy = tmp_path / "pang2019.toml"
    assert str(copy) in capsys.readouterr().out
    assert load_config(copy) == load_config(DEFAULT_CONFIG)
    copy.write_text(copy.read_text(encoding="utf-8") + "# mine\n", encoding="utf-8")
    before = copy.read_bytes()
    assert main(["init", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "exists already: not overwritten" in err
    assert copy.read_bytes() == before


def test_init_with_a_name_and_another_car(tmp_path, capsys):
    assert main(["init", str(tmp_path / "cars"), "--from", "van_light.toml", "--name", "my_van"]) == 0
    cfg = load_config(tmp_path / "cars" / "my_van.toml")
    assert cfg.name == "my_van" and cfg.vehicle == load_config(PackagedConfig("van_light.toml")).vehicle
    assert cfg.spec_hash() == load_config(PackagedConfig("van_light.toml")).spec_hash()


@pytest.mark.parametrize("argv, message", [
    (["--name", "my car"], "name 'my car': expected a name of letters"),
    (["--name", ".."], "name '..': expected a name of letters"),
    (["--from", "nosuch.toml"], "invalid choice"),
])
def test_init_refuses_bad_input_in_one_line(tmp_path, capsys, argv, message):
    try:
        rc = main(["init", str(tmp_path), *argv])
    except SystemExit as exc:   # argparse's own refusal
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and message in err and not any(tmp_path.iterdir())


def test_init_into_a_file_is_refused(tmp_path, capsys):
    (tmp_path / "f").write_text("x", encoding="utf-8")
    assert main(["init", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "exists and is not a directory" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]
    with pytest.raises(ConfigError, match="exists and is not a directory"):
        write_config_copy(tmp_path / "f")


# -- the helper commands ------------------------------------------------------------------------------------

def test_helper_commands_are_installed_entry_points():
    scripts = PYPROJECT["project"]["scripts"]
    assert scripts == {"suspension": "suspension.cli:main", "uml-run": "umlrun.cli:main",
                       "vcan-up": "umlrun.vcan:main"}
    import importlib

    for target in scripts.values():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func))


@pytest.mark.parametrize("how", ["entry point", "checkout script"])
def test_vcan_up_refuses_a_bad_name_before_touching_anything(how):
    argv = ([sys.executable, "-m", "umlrun.vcan"] if how == "entry point" else [str(ROOT / "scripts" / "vcan-up")])
    proc = subprocess.run([*argv, "bad name!"], capture_output=True, text=True, timeout=30, check=False)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip() == "vcan-up: bad interface name 'bad name!' (expected [A-Za-z0-9_.-]{1,15})"


# -- metadata -----------------------------------------------------------------------------------------------

def test_build_requirement_fits_the_licence_field():
    project = PYPROJECT["project"]
    assert isinstance(project["license"], str) and project["license"] == "MIT"   # PEP 639 SPDX expression ...
    (setuptools,) = [r for r in PYPROJECT["build-system"]["requires"] if _name(r) == "setuptools"]
    assert _floor(setuptools) >= (77,)                                              # ... needs setuptools 77
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License") and "Copyright (c) 2026" in text


def test_every_import_is_declared_and_every_dependency_used():
    runtime = {_name(r) for r in PYPROJECT["project"]["dependencies"]}
    test_extra = {_name(r) for r in PYPROJECT["project"]["optional-dependencies"]["test"]}
    used = _distributions(_third_party_imports([ROOT / p for p in PACKAGES]))
    assert used <= runtime, f"imported by the library, not declared: {sorted(used - runtime)}"
    # clarabel is imported by cvxpy when a design names the solver CLARABEL (synthesis.ride, synthesis.channel)
    assert runtime - used == {"clarabel"}, f"declared, never imported: {sorted(runtime - used - {'clarabel'})}"
    tests_use = _distributions(_third_party_imports([ROOT / "tests"]))
    assert tests_use <= runtime | test_extra, \
        f"imported by the tests, not declared: {sorted(tests_use - runtime - test_extra)}"


def test_floors_are_the_versions_the_code_needs():
    deps = {_name(r): _floor(r) for r in PYPROJECT["project"]["dependencies"]}
    assert deps["numpy"] >= (2, 0)     # np.trapezoid
    assert deps["cvxpy"] >= (1, 9)     # SvecPSD, TriangleKind (sdpipm.cvxpy_interface)
    assert deps["scipy"] >= (1, 13)    # what cvxpy 1.9 needs


def test_constraints_pin_every_dependency_and_ci_uses_them():
    pins = {}
    for line in (ROOT / "constraints.txt").read_text(encoding="utf-8").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not an exact pin"
            pins[_name(name)] = version.strip()
    reqs = PYPROJECT["project"]["dependencies"] + PYPROJECT["project"]["optional-dependencies"]["test"]
    for r in reqs:
        assert _name(r) in pins, f"{_name(r)} is not pinned in constraints.txt"
        floor = _floor(r)
        assert floor is None or _version(pins[_name(r)]) >= floor, f"{r}: pinned below its floor ({pins[_name(r)]})"
    assert "cantools" in pins   # its version is written into the generated C
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert re.search(r"pip install [^\n]*-c constraints\.txt[^\n]*-e '\.\[test\]'", ci)


# -- a real wheel -------------------------------------------------------------------------------------------

def _copy_tree(dst: Path) -> Path:
    """The checkout's sources without anything generated (pip builds in the source tree)."""
    ignore = shutil.ignore_patterns(".git", ".venv", "build", "runs", "reports", "__pycache__", "*.pyc", "*.egg-info",
                                    ".pytest_cache", ".hypothesis", ".import_linter_cache", "tests", "benchmarks")
    shutil.copytree(ROOT, dst, symlinks=True, ignore=ignore)
    return dst


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    src = _copy_tree(tmp / "src")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(src)],
                          capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (whl,) = (tmp / "dist").glob("suspension_ecu-*.whl")
    return whl


@pytest.mark.slow   # the wheel build: ~10 s
def test_wheel_holds_every_file_the_packages_read(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [f for f in PACKAGE_FILES if f not in names]
    assert not missing, f"not in the wheel: {missing}"
    # and every other file of the packages (code, data; not the Markdown notes)
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*"):
            rel = f.relative_to(ROOT).as_posix()
            if f.is_file() and "__pycache__" not in rel and f.suffix not in (".pyc", ".md"):
                assert rel in names, f"{rel} is not in the wheel"
    assert not any(n.startswith(("tests/", "benchmarks/", "configs/", "scripts/")) for n in names)
    dist_info = next(n.split("/")[0] for n in names if n.endswith(".dist-info/METADATA"))
    meta = zipfile.ZipFile(wheel).read(f"{dist_info}/METADATA").decode()
    assert "License-Expression: MIT" in meta and f"{dist_info}/licenses/LICENSE" in names
    assert "Requires-Dist: cvxpy>=1.9" in meta and "control" not in re.findall(r"Requires-Dist: (\S+)", meta)
    entry_points = zipfile.ZipFile(wheel).read(f"{dist_info}/entry_points.txt").decode()
    for line in ("suspension = suspension.cli:main", "uml-run = umlrun.cli:main", "vcan-up = umlrun.vcan:main"):
        assert line in entry_points


@pytest.mark.slow   # the export builds the C: ~40 s
def test_installed_wheel_works_from_an_empty_folder(wheel, tmp_path):
    """The wheel's own copy (not the checkout) reads its packaged files and writes into the current folder."""
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target", str(site),
                    str(wheel)], check=True, capture_output=True, timeout=300)
    work = tmp_path / "empty"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "suspension.cli", *args], cwd=work, env=env, capture_output=True,
                              text=True, timeout=300, check=False)

    where = subprocess.run([sys.executable, "-c", "import suspension_core.config as c, can_bus.layout as l; "
                            "print(c.DEFAULT_CONFIG.resource()); print(l.DBC_PATH)"],
                           cwd=work, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert all(Path(p).is_file() and Path(p).is_relative_to(site) for p in where), where
    help_text = cli("synth", "--help").stdout
    assert "packaged pang2019.toml" in " ".join(help_text.split()) and str(site) not in help_text
    r = cli("bus", "load")
    assert r.returncode == 0 and "CAN FD 1 / 2 Mbit/s" in r.stdout, r.stderr
    r = cli("init")
    assert r.returncode == 0 and (work / "pang2019.toml").is_file(), r.stderr
    vcan = subprocess.run([sys.executable, "-m", "umlrun.vcan", "bad name!"], cwd=work, env=env, capture_output=True,
                          text=True, timeout=30, check=False)
    assert vcan.returncode == 2 and "bad interface name" in vcan.stderr
    if shutil.which("gcc") is None:
        pytest.skip("no gcc: the export from the installed wheel (templates, cantools C) is not built")
    gain = work / "build" / "pang2019_I" / "gain.json"
    gain.parent.mkdir(parents=True)
    shutil.copy(ROOT / "tests" / "data" / "gain_pang2019_I.json", gain)
    r = cli("export", "--gain", "build/pang2019_I/gain.json", "--no-arm")
    assert r.returncode == 0, r.stderr
    assert (work / "build" / "pang2019_I" / "c" / "suspension_ctrl.c").is_file()
    assert sorted(p.name for p in work.iterdir()) == ["build", "pang2019.toml"]
