"""Reproducible numerics: one SIMD level for numpy and one kernel set for OpenBLAS on every x86-64 machine.

The ride design (:mod:`synthesis.ride`) tunes its gain by L-BFGS, whose path follows the last bits of its
objective.  Those bits depend on the machine's numerical kernels: numpy dispatches its loops at run time to the
best SIMD level the CPU has (AVX-512 where present), and OpenBLAS picks its kernels by CPU model.  Measured on
an AMD EPYC with AVX-512, with the same pinned packages: ``suspension synth`` of the shipped 45 km/h design gives
certified γ 8.6704 with numpy's AVX-512 loops and 8.46170434621194 (the shipped design, to the last digit)
without them; OpenBLAS's SkylakeX kernels move the 31.9 km/h tuning to 10.44.  Every result is certified by the
same checks either way, but a design should not depend on which machine made it.

:func:`pin_numerics` therefore sets, *before numpy is imported*,

* ``NPY_DISABLE_CPU_FEATURES`` to numpy's AVX-512 dispatch targets (:data:`NUMPY_DISABLED`), so that numpy runs
  its AVX2 (x86-64-v3) loops at most, and
* ``OPENBLAS_CORETYPE=Haswell`` (OpenBLAS's AVX2 kernels) where the CPU has AVX2 and FMA,

on x86-64 Linux only, and never over a value the user has set.  ``SUSPENSION_NATIVE_NUMERICS=1`` leaves both to
the machine.  The base package calls it when it is imported (:mod:`suspension_core`), so the CLI, the tests and
the Dask workers the project starts (which inherit the environment) all run the same kernels; a script that
imports numpy before the project keeps the machine's (:func:`numerics_status` says which is in effect).  A CPU
without AVX2 runs numpy's x86-64-v2 loops and OpenBLAS's own choice: its designs may differ in the last bits.
"""

from __future__ import annotations

import logging
import os
import platform
import sys
from collections.abc import MutableMapping
from pathlib import Path

__all__ = ["NUMPY_DISABLED", "OPENBLAS_CORE", "OPT_OUT", "numerics_status", "pin_numerics"]

log = logging.getLogger(__name__)

#: numpy's AVX-512 dispatch targets (numpy >= 2.4 names; an unknown name is only an ImportWarning of numpy's)
NUMPY_DISABLED = "X86_V4 AVX512_ICL AVX512_SPR"
#: OpenBLAS's kernels on a CPU with AVX2 and FMA
OPENBLAS_CORE = "Haswell"
#: the environment variable that leaves numpy's dispatch and OpenBLAS's kernels to the machine
OPT_OUT = "SUSPENSION_NATIVE_NUMERICS"


def _cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The CPU's feature flags from ``/proc/cpuinfo`` (empty when it cannot be read)."""
    try:
        text = cpuinfo.read_text(encoding="ascii", errors="replace")
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def pin_numerics(environ: MutableMapping[str, str] | None = None, *, machine: str | None = None,
                 flags: set[str] | None = None, numpy_loaded: bool | None = None) -> dict[str, str]:
    """Pin numpy's SIMD dispatch and OpenBLAS's kernels (see the module docstring).

    Parameters
    ----------
    environ : mutable mapping, optional
        the environment to set (default ``os.environ``).
    machine : str, optional
        the machine architecture (default :func:`platform.machine`).
    flags : set of str, optional
        the CPU's feature flags (default: read from ``/proc/cpuinfo``).
    numpy_loaded : bool, optional
        whether numpy is already imported (default: whether it is in ``sys.modules``); then nothing is set,
        since numpy has read its environment already.

    Returns
    -------
    dict
        the variables set (empty when nothing was).
    """
    env = os.environ if environ is None else environ
    arch = (platform.machine() if machine is None else machine).lower()
    loaded = ("numpy" in sys.modules) if numpy_loaded is None else numpy_loaded
    if env.get(OPT_OUT, "") not in ("", "0") or arch not in ("x86_64", "amd64") or loaded:
        return {}
    wanted = {"NPY_DISABLE_CPU_FEATURES": NUMPY_DISABLED}
    cpu = _cpu_flags() if flags is None else flags
    if {"avx2", "fma"} <= cpu:
        wanted["OPENBLAS_CORETYPE"] = OPENBLAS_CORE
    done = {name: value for name, value in wanted.items() if name not in env}
    env.update(done)
    return done


def numerics_status() -> dict[str, str]:
    """What numpy and OpenBLAS run in this process: the two variables (``"native"`` when unset) and numpy's
    enabled AVX-512 targets (empty when numpy is not imported yet or none is enabled)."""
    status = {name: os.environ.get(name, "native") for name in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE")}
    numpy_core = sys.modules.get("numpy._core._multiarray_umath")
    features = getattr(numpy_core, "__cpu_features__", {}) if numpy_core is not None else {}
    status["numpy_avx512"] = " ".join(sorted(k for k in NUMPY_DISABLED.split() if features.get(k)))
    return status
