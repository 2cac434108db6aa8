"""Run a command inside a user-mode Linux kernel with a SocketCAN ``vcan0`` (:mod:`umlrun.runner`,
``scripts/uml-run``): real SocketCAN on hosts whose kernel has no CAN.  Infrastructure, neither CAN protocol
nor control: it imports nothing of the project."""
