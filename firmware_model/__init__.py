"""firmware_model: the Python replica of the ECU firmware (bit-exact with the generated C) and the float reference.

Modules
-------
:mod:`firmware_model.replica`
    :class:`~firmware_model.replica.Replica` (the C step in exact integers, state inspectable) and
    :class:`~firmware_model.replica.BatchReplica` (many controllers at once in numpy int64).
:mod:`firmware_model.loop`
    :class:`~firmware_model.loop.FirmwareLoop`: CAN in, E2E and plausibility checks, the mode rules
    (init -> active -> fail-safe, recovery), CAN out; tick by tick or over a python-can bus.
:mod:`firmware_model.float_ref`
    :class:`~firmware_model.float_ref.FloatController`: the same law in float64, no quantisation.
:mod:`firmware_model.c_core`
    :class:`~firmware_model.c_core.CCore`: the compiled C step through ctypes, with the replica's interface.
"""

import suspension_core  # noqa: F401  (first: the numerics pin, suspension_core.numerics, before numpy)

__all__: list[str] = []
