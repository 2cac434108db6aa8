"""The numerics pin (suspension_core.numerics): one SIMD level for numpy and one OpenBLAS kernel set on x86-64, set
before numpy is imported, never over the user's values, and left to the machine on request or elsewhere."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from suspension_core.numerics import NUMPY_DISABLED, OPENBLAS_CORE, OPT_OUT, pin_numerics

X86 = platform.machine().lower() in ("x86_64", "amd64")
AVX2 = {"avx2", "fma", "sse4_2"}


def test_pin_sets_both_on_an_avx2_x86():
    env: dict[str, str] = {}
    done = pin_numerics(env, machine="x86_64", flags=AVX2, numpy_loaded=False)
    assert done == env == {"NPY_DISABLE_CPU_FEATURES": NUMPY_DISABLED, "OPENBLAS_CORETYPE": OPENBLAS_CORE}


def test_pin_leaves_openblas_to_a_cpu_without_avx2():
    env: dict[str, str] = {}
    assert pin_numerics(env, machine="x86_64", flags={"sse4_2"}, numpy_loaded=False) == {
        "NPY_DISABLE_CPU_FEATURES": NUMPY_DISABLED}


def test_pin_never_overrides_the_user():
    env = {"NPY_DISABLE_CPU_FEATURES": "", "OPENBLAS_CORETYPE": "SkylakeX"}
    assert pin_numerics(env, machine="x86_64", flags=AVX2, numpy_loaded=False) == {}
    assert env == {"NPY_DISABLE_CPU_FEATURES": "", "OPENBLAS_CORETYPE": "SkylakeX"}


@pytest.mark.parametrize("case", [
    {"environ": {OPT_OUT: "1"}, "machine": "x86_64", "numpy_loaded": False},   # the user's opt-out
    {"environ": {}, "machine": "aarch64", "numpy_loaded": False},              # not x86-64
    {"environ": {}, "machine": "x86_64", "numpy_loaded": True},                # too late: numpy has read its env
])
def test_pin_does_nothing_when_it_should_not(case):
    env = case.pop("environ")
    assert pin_numerics(env, flags=AVX2, **case) == {}
    assert "NPY_DISABLE_CPU_FEATURES" not in env and "OPENBLAS_CORETYPE" not in env


def _status_after_import(extra_env: dict[str, str]) -> dict[str, str]:
    """numerics_status in a fresh interpreter that imports the CLI shell (as the console script does)."""
    env = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", OPT_OUT)}
    env.update(extra_env)
    code = ("import json, suspension.cli, numpy; from suspension_core.numerics import numerics_status; "
            "print(json.dumps(numerics_status()))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


@pytest.mark.skipif(not X86, reason="the pin applies to x86-64 only")
def test_the_cli_runs_without_avx512_loops_and_the_opt_out_restores_them():
    pinned = _status_after_import({})
    assert pinned["NPY_DISABLE_CPU_FEATURES"] == NUMPY_DISABLED and pinned["numpy_avx512"] == ""
    native = _status_after_import({OPT_OUT: "1"})
    assert native["NPY_DISABLE_CPU_FEATURES"] == "native" and native["OPENBLAS_CORETYPE"] == "native"


@pytest.mark.skipif(not X86, reason="the pin applies to x86-64 only")
def test_the_test_process_itself_is_pinned():
    """conftest imports the project before numpy, so the tests run the kernels the CLI runs."""
    if os.environ.get(OPT_OUT, "") not in ("", "0"):
        pytest.skip(f"{OPT_OUT} is set: the tests run the machine's kernels")
    import numpy  # noqa: F401  (imported by then anyway; numerics_status reads its dispatch table)

    from suspension_core.numerics import numerics_status

    assert numerics_status()["numpy_avx512"] == ""
