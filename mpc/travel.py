"""Travel tracking with pitch as the travel actuator.

At hover the travel axis is a double integrator driven by pitch:
lambda'' = K3 p (eq. 23a, K3 = Kf Vs0 l_h / J_lambda). Two controllers use it:

* :class:`TravelLQR`: the report's LQR+I pitch/elevation-rate loop (eq. 20)
  inside a travel outer loop, a PD placing the travel poles at a double
  pole -omega on lambda'' = K3 p_c (the inner loop taken as fast), its pitch
  command saturated at the pitch limit (the reference shaped to the design's
  envelope first, :mod:`mpc.envelope`; bad samples held by the inner loop);
* :func:`travel_mpc`: the MPC in :attr:`~mpc.design.Mode.TRAVEL`, which
  predicts travel, pitch and elevation together and keeps pitch inside its
  soft limit by itself.
"""

from __future__ import annotations

import numpy as np

from hw.errors import ConfigError
from hw.params import RigParams
from hw.references import Ref
from hw.sim import PLANT_DT, Meas
from mpc.baseline import LQRI
from mpc.controller import MpcController
from mpc.design import Mode, MpcConfig
from mpc.envelope import envelope_of, shape_reference
from mpc.guard import sample_ok


class TravelLQR:
    """LQR+I on [p, e_dot] with a saturated PD travel loop setting p_c.

    p_c = sat(K_lp (lambda_c - lambda) - K_ld lambda_dot, +-p_lim), with
    K_lp = omega^2 / K3, K_ld = 2 zeta omega / K3.

    Parameters
    ----------
    design : RigParams
        Parameters both loops are designed on.
    omega : float
        Travel bandwidth, rad/s (well below the inner pitch loop's ~2.4 rad/s).
    zeta : float
        Travel damping ratio.
    p_lim : float
        Saturation of the pitch command, rad (the MPC's soft pitch limit).
    """

    def __init__(self, design: RigParams, omega: float = 0.8, zeta: float = 1.0,
                 p_lim: float = 0.5, dt: float = PLANT_DT):
        if not (omega > 0 and zeta > 0 and p_lim > 0):
            raise ConfigError(f"omega, zeta and p_lim must be > 0, got {omega}, {zeta}, {p_lim}")
        self.inner = LQRI(design, dt=dt)
        self.dt = dt
        k3 = design.K3
        self.k_lp, self.k_ld = omega**2 / k3, 2.0 * zeta * omega / k3
        self.p_lim = p_lim
        self.envelope = envelope_of(design)
        self.reset()

    def reset(self) -> None:
        self.inner.reset()

    def pitch_command(self, x_hat: np.ndarray, r: np.ndarray) -> float:
        """The outer loop's saturated pitch reference, rad."""
        pc = (self.k_lp * (r[Ref.LAMBDA] - x_hat[Meas.LAMBDA])
              - self.k_ld * x_hat[Meas.LAMBDA_DOT])
        return float(np.clip(pc, -self.p_lim, self.p_lim))

    def step(self, t: float, x_hat: np.ndarray, r: np.ndarray) -> np.ndarray:
        x_hat, r = np.asarray(x_hat, dtype=float), np.asarray(r, dtype=float)
        if not sample_ok(x_hat, r):
            return self.inner.step(t, x_hat, r)  # the inner loop holds its output
        r_in = shape_reference(r, x_hat, self.envelope)
        r_in[Ref.P] = self.pitch_command(x_hat, r_in)
        return self.inner.step(t, x_hat, r_in)


def travel_mpc(design: RigParams, **changes) -> MpcController:
    """The MPC in travel mode; ``changes`` override :class:`MpcConfig` fields."""
    return MpcController(design, MpcConfig(mode=Mode.TRAVEL, **changes))
