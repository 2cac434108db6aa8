"""The ground floor every layer may use (and the CLI shell, :mod:`suspension`, sits on top of): the error tree
(:mod:`suspension_core.errors`), the strict config schema (:mod:`suspension_core.schema`), the typed tables of a
configuration file (:mod:`suspension_core.params`) and the typed :class:`~suspension_core.config.ProjectConfig`
with its loader (:mod:`suspension_core.config`).  It imports nothing of the project above it.

Importing it pins numpy's SIMD dispatch and OpenBLAS's kernels to one level on every x86-64 machine, when numpy
is not imported yet (:func:`suspension_core.numerics.pin_numerics`: designs reproduce across machines)."""

from suspension_core.numerics import pin_numerics

pin_numerics()
