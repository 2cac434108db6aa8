"""Run a command inside a user-mode Linux kernel with a SocketCAN ``vcan0`` (:func:`umlrun.runner.run`,
``scripts/uml-run``): real SocketCAN on hosts whose kernel has no CAN.  Infrastructure, neither CAN protocol
nor control: it imports nothing of the project.

Modules by job: :mod:`umlrun.host` (the UML kernel, its CAN modules and the tools; the error tree),
:mod:`umlrun.xstate` (the XSAVE shim for AVX-512/AMX hosts), :mod:`umlrun.guest` (the guest's init script and
environment), :mod:`umlrun.runner` (boot, live output, result, cleanup) and :mod:`umlrun.cli` (the command
line of ``scripts/uml-run``, installed as the ``uml-run`` command).  Beside it, for kernels that have vcan:
:mod:`umlrun.vcan` (the ``vcan-up`` command, ``scripts/vcan-up``: the packaged ``vcan_up.sh``)."""
