"""C controllers by name, for ``heli-sim --controller`` and ``heli-compare --controller``.

``c_controller("mpc-c", design, cfg)`` designs the Python controller,
exports it (cached per machine by the content of its tables, so a design is
compiled once) and returns the :class:`~mpc.cexport.binding.CController`
that runs the built library.
"""

from __future__ import annotations

from hw.errors import ConfigError
from hw.params import RigParams
from hw.sim import PLANT_DT

C_CONTROLLERS = ("mpc-c", "lqri-c", "lqr-c")


def c_controller(name: str, design: RigParams, cfg=None, dt: float = PLANT_DT,
                 keep_steps: int | None = None):
    """The exported C form of controller ``name`` (one of :data:`C_CONTROLLERS`);
    ``keep_steps``: as :class:`~mpc.cexport.binding.CController`'s."""
    from mpc import baseline
    from mpc.cexport.binding import CController
    from mpc.cexport.export import cached_build
    from mpc.controller import MpcController
    from mpc.design import MpcConfig

    if name not in C_CONTROLLERS:
        raise ConfigError(f"unknown C controller {name!r}; choose one of {C_CONTROLLERS}")
    if dt != PLANT_DT:
        raise ConfigError(f"the C controllers run at the loop period {PLANT_DT} s, got {dt}")
    if name == "mpc-c":
        py = MpcController(design, cfg or MpcConfig())
    elif name == "lqri-c":
        py = baseline.LQRI(design)
    else:
        py = baseline.LQR(design)
    return CController(cached_build(design, py, None), keep_steps=keep_steps)
