"""Robust preview active-suspension tool chain: the ``suspension`` command (the CLI shell; the error tree, the
config schema and the typed configuration are in :mod:`suspension_core`)."""

__version__ = "0.1.0"
