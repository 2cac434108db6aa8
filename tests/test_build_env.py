"""``CC`` / ``CFLAGS`` (and ``ARM_CC`` / ``ARM_CFLAGS``) are honoured by every C build: the generated C, the
compiled plant and the lockstep engine (each in a fresh cache), the Cortex-M4 build; a compiler that is not
there, or flags a shell could not split, are one-line errors naming the variable."""

from __future__ import annotations

import shutil
import stat
from pathlib import Path

import pytest

from codegen import build, render
from codegen.fixedpoint import design_from_artifact
from suspension_core.errors import ToolchainError
from synthesis.artifact import read_gain

DATA = Path(__file__).parent / "data"
FLAG = "-DSUSPENSION_BUILD_ENV_PROBE=1"


@pytest.fixture
def wrapper(tmp_path, monkeypatch):
    """A compiler wrapper that logs each command line, then runs gcc; ``CC`` points at it, ``CFLAGS`` adds a
    define, and the build cache is empty."""
    log = tmp_path / "cc.log"
    cc = tmp_path / "logging-cc"
    cc.write_text(f'#!/bin/sh\necho "$@" >> "{log}"\nexec gcc "$@"\n')
    cc.chmod(cc.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("CFLAGS", f"{FLAG} -O1")
    monkeypatch.setenv("SUSPENSION_CACHE", str(tmp_path / "cache"))
    return log


def _c_dir(tmp_path: Path) -> Path:
    cfg_d = design_from_artifact(read_gain(DATA / "gain_pang2019_I.json"), 1e-3, 0.2304, 1500.0)
    c = tmp_path / "c"
    c.mkdir()
    for name, text in render.render_all(cfg_d).items():
        (c / name).write_text(text)
    return c


def test_host_build_uses_cc_and_cflags_after_the_projects_flags(tmp_path, wrapper):
    hb = build.build_host(_c_dir(tmp_path), tmp_path / "obj")
    assert hb.compiler.endswith("logging-cc") and hb.flags[-2:] == (FLAG, "-O1")
    assert hb.flags[: len(build.HOST_FLAGS)] == build.HOST_FLAGS          # -Werror and the rest stay
    lines = wrapper.read_text().splitlines()
    assert lines and all(FLAG in ln and "-Werror" in ln for ln in lines)
    assert hb.shared_library is not None and hb.shared_library.is_file()


def test_compiled_plant_and_engine_are_built_with_cc(tmp_path, wrapper):
    from hil import cplant, engine

    lib = cplant.build_library(directory=tmp_path / "plant")
    assert lib.is_file() and any("plant_core.c" in ln and FLAG in ln for ln in wrapper.read_text().splitlines())
    so = engine.build_library()
    assert so.is_file() and str(so).startswith(str(tmp_path / "cache"))
    assert any("lockstep.c" in ln and FLAG in ln for ln in wrapper.read_text().splitlines())


def test_the_generated_c_cache_keys_on_the_flags(tmp_path, wrapper, monkeypatch):
    from firmware_model.c_core import cached_library

    d = design_from_artifact(read_gain(DATA / "gain_pang2019_I.json"), 1e-3, 0.2304, 1500.0)
    first = cached_library(d)
    assert cached_library(d) == first                                     # cached
    monkeypatch.setenv("CFLAGS", "-O2")
    assert cached_library(d) != first                                     # other flags: another build


@pytest.mark.parametrize("env, value, needle", [
    ("CC", "no-such-compiler-x", "CC='no-such-compiler-x': no-such-compiler-x not found on PATH"),
    ("CFLAGS", "-DX='unbalanced", "CFLAGS=\"-DX='unbalanced\": No closing quotation"),
])
def test_bad_compiler_environment_is_one_line(tmp_path, monkeypatch, env, value, needle):
    monkeypatch.setenv(env, value)
    with pytest.raises(ToolchainError) as ei:
        build.build_host(_c_dir(tmp_path), tmp_path / "obj")
    assert needle in str(ei.value) and "\n" not in str(ei.value)


@pytest.mark.skipif(shutil.which(build.ARM_CC) is None or shutil.which(build.ARM_SIZE) is None,
                    reason=f"{build.ARM_CC} not installed (CI installs it with .ci/install-cross)")
def test_arm_build_uses_arm_cc_and_arm_cflags(tmp_path, monkeypatch):
    log = tmp_path / "arm.log"
    cc = tmp_path / "logging-arm-cc"
    cc.write_text(f'#!/bin/sh\necho "$@" >> "{log}"\nexec {shutil.which(build.ARM_CC)} "$@"\n')
    cc.chmod(cc.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("ARM_CC", str(cc))
    monkeypatch.setenv("ARM_CFLAGS", FLAG)
    ab = build.build_arm(_c_dir(tmp_path), tmp_path / "arm")
    assert ab.compiler.endswith("logging-arm-cc") and ab.flags[-1] == FLAG
    assert all(FLAG in ln for ln in log.read_text().splitlines() if "state_size_probe" not in ln)
