"""The real-time link to the rig's Simulink/QUARC model, and a stand-in rig on loopback.

Modules: ``packet`` (the datagram layout), ``net`` (UDP sockets with kernel
receive time stamps, the tick clock), ``session`` (block-appended session
logs), ``server`` (the 500 Hz controller loop with its safety checks),
``standin`` (the simulated rig), ``stalls`` (a probe of the machine's
scheduling stalls). The controllers come from the command
(``heli-rig`` in :mod:`mpc.rigcli`) as step functions: this package never
imports ``mpc`` or ``estimation``. Importing the package is free.
"""

from __future__ import annotations

__all__ = ["packet", "net", "session", "server", "standin", "stalls"]
