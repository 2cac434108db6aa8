"""Robust preview active-suspension tool chain: the ``suspension`` command (the CLI shell; the error tree, the
config schema and the typed configuration are in :mod:`suspension_core`).

It imports :mod:`suspension_core` first, which pins numpy's SIMD dispatch and OpenBLAS's kernels before anything
of the shell imports numpy (:mod:`suspension_core.numerics`)."""

import suspension_core  # noqa: F401  (first: the numerics pin, before numpy is imported)

__version__ = "0.1.0"
