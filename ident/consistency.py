"""Logs whose commands cannot be what the motors got.

A fit explains the logged angles by the logged commands. Where the two
contradict every thrust curve, no model can explain the log, and a fit or a
score that includes it measures the log, not the model: one such log of the
17 Oct 2020 KSteinsland session carried half of the held-out elevation error
of a two-session fit (the commands of both motors sit at -3 to -5 V for
half a second while the arm climbs ever faster).

The test is model-free. A motor pushes up only with a positive voltage (any
thrust curve with F(0) = 0 that grows with the voltage, eq. 1 and its
quadratic extension), and the head outweighs the counterweight (the rig's
net gravity torque is negative, :attr:`hw.params.RigParams.gravity_torque`),
so without upward thrust a rising arm slows down. A window of
:data:`WINDOW_S` in which both motors' effective voltages (the commands
through the rig's clamp and motor lag) stay at or below zero while the
elevation rate is positive and grows by more than :data:`RATE_GAIN` is a
contradiction. The restoring torque near the table (``k_elev``) does not
change that: on the fitted rigs it stays below half the gravity torque.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hw.params import RigParams
from ident import experiment as xp

#: Length of the tested windows, s (a tenth of the rig's slowest elevation swings).
WINDOW_S = 0.2
#: Growth of the elevation rate over a window beyond which it is not noise, rad/s (the
#: rate of a local quadratic over +-50 ms of 1.5e-3 rad encoder steps is good to ~5e-3).
RATE_GAIN = 0.02
#: Half-width of the local quadratic giving the elevation rate, s.
RATE_HALF_S = 0.05


@dataclass(frozen=True)
class Contradiction:
    """A log whose commands contradict its motion: where first and how often."""

    log: str
    t0: float
    t1: float
    n_windows: int

    def reason(self) -> str:
        return (f"{self.log}: from t = {self.t0:.2f} s to {self.t1:.2f} s both motors are "
                f"commanded at or below 0 V while the arm climbs faster and faster "
                f"({self.n_windows} window(s) of {WINDOW_S} s): the logged commands are not "
                f"what the motors got")


def _rates(y: np.ndarray, dt: float) -> np.ndarray:
    """Elevation rate at every sample, rad/s: slope of a local quadratic (Savitzky-Golay)."""
    from scipy.signal import savgol_filter

    half = max(int(round(RATE_HALF_S / dt)), 2)
    if y.size < 2 * half + 1:
        return np.gradient(y, dt)
    return savgol_filter(y, 2 * half + 1, 2, deriv=1, delta=dt)


def contradiction(ex: xp.Experiment, params: RigParams) -> Contradiction | None:
    """The first contradicting window of ``ex`` (and their count), or None.

    ``params`` gives the clamp and the motor lag (tau_m; none when 0) that
    turn the commands into the motors' effective voltages. Only usable
    samples are tested (not the head on the table, not glitches).
    """
    if params.tau_m > 0:
        v = xp.lag_states(ex, params.tau_m, params.v_min, params.v_max)
    else:
        v = np.clip(ex.u, params.v_min, params.v_max)
    rate = _rates(ex.y[:, xp.OUT_E], ex.dt)
    n = max(int(round(WINDOW_S / ex.dt)), 2)
    hits = []
    for k in range(0, ex.n - n, n):
        sl = slice(k, k + n)
        if (ex.usable[sl].all() and (v[sl] <= 0.0).all() and rate[k] > 0.0
                and rate[k + n - 1] - rate[k] > RATE_GAIN):
            hits.append(k)
    if not hits:
        return None
    return Contradiction(ex.name, float(ex.t[hits[0]] - ex.t[0]),
                         float(ex.t[hits[0] + n - 1] - ex.t[0]), len(hits))


def split(exps: list[xp.Experiment], params: RigParams
          ) -> tuple[list[xp.Experiment], list[Contradiction]]:
    """(the experiments whose commands are consistent, the contradictions of the others)."""
    kept, bad = [], []
    for ex in exps:
        c = contradiction(ex, params)
        if c is None:
            kept.append(ex)
        else:
            bad.append(c)
    return kept, bad
