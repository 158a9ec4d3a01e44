"""What a controller does with a bad sample: hold a safe output, then recover.

A NaN or infinite entry in the state estimate or the reference (a dropped
sensor packet, a diverged estimator) must not reach the control law: a
linear law would pass it to the motors, and an integrator would keep it for
good. The controllers of :mod:`mpc.baseline` and :mod:`mpc.travel` check each
sample with :func:`sample_ok`; on a bad one they skip the law (no integrator
or other state is updated) and return :meth:`OutputHold.bad`; on a good one
the law runs as before and its output passes :meth:`OutputHold.good`. The MPC
(:mod:`mpc.controller`) keeps its own chain (plan, LQR, hover) but the same
rule: the solver never sees a bad sample.

The rules, plain arithmetic for any port:

* a sample is good iff x_hat has 6 entries, r has 4, and all are finite;
* a good output is clamped per motor to [v_min, v_max] and remembered with
  its time;
* on a bad sample the output is the last good one while it is at most
  ``HOLD_S`` old, else the hover voltages ``Vs0 / 2`` per motor (clamped),
  which keep the arm near the elevation it had without any feedback.
"""

from __future__ import annotations

import math

import numpy as np

#: How long a controller repeats its last good output through bad samples, s:
#: a few loop periods of dropped packets ride through on it; a longer outage is
#: flown open loop at the hover voltages.
HOLD_S = 0.1
#: Slack of the hold-time comparison, s: a time built as k dt may land a
#: rounding error beyond a whole number of periods.
HOLD_TOL = 1e-12


def sample_ok(x_hat: np.ndarray, r: np.ndarray) -> bool:
    """Whether x_hat (6,) and r (4,) have their shapes and only finite entries."""
    if x_hat.shape != (6,) or r.shape != (4,):
        return False
    # x.x is finite iff every entry is (one reduction instead of two np.all)
    return math.isfinite(float(x_hat @ x_hat + r @ r))


def sample_lists(x_hat: np.ndarray, r: np.ndarray) -> tuple[list, list] | None:
    """x_hat (6,) and r (4,) as lists of floats when the sample is good, else None.

    The rule of :func:`sample_ok`, the sums of squares taken in plain floats in
    the order of the C port (``heli_shape.c``): a controller's step that works
    on floats anyway checks its sample without numpy.
    """
    if x_hat.shape != (6,) or r.shape != (4,):
        return None
    xs, rs = x_hat.tolist(), r.tolist()
    sx = sr = 0.0
    for a in xs:
        sx += a * a
    for b in rs:
        sr += b * b
    return (xs, rs) if math.isfinite(sx + sr) else None


class OutputHold:
    """The last good motor command and the fallback for bad samples.

    Parameters
    ----------
    hover : float
        The design's hover sum voltage Vs0, V (each motor gets Vs0 / 2).
    v_min, v_max : float
        The per-motor clamp, V.
    hold_s : float
        How long the last good output is repeated, s.
    """

    def __init__(self, hover: float, v_min: float, v_max: float, hold_s: float = HOLD_S):
        self.v_min, self.v_max, self.hold_s = float(v_min), float(v_max), float(hold_s)
        self.hover = self.clamp(np.full(2, hover / 2.0))
        self.reset()

    def reset(self) -> None:
        self._u = self.hover.copy()
        self._t = -math.inf

    def state(self) -> tuple:
        """What :meth:`good` changes, for :meth:`restore`."""
        return self._u, self._t

    def restore(self, state: tuple) -> None:
        self._u, self._t = state

    def clamp(self, u: np.ndarray) -> np.ndarray:
        """[Vf, Vb] clamped to [v_min, v_max] each (NaN stays NaN)."""
        return np.array([min(max(float(u[0]), self.v_min), self.v_max),
                         min(max(float(u[1]), self.v_min), self.v_max)])

    def good(self, t: float, u: np.ndarray) -> np.ndarray:
        """The clamped output of a good sample at time t (s); remembered.

        An output that is not finite (an overflow in the law) is treated as bad.
        """
        u = self.clamp(u)
        if not math.isfinite(float(u[0] + u[1])):
            return self.bad(t)
        self._u, self._t = u, float(t)
        return u.copy()

    def bad(self, t: float) -> np.ndarray:
        """The output for a bad sample at time t (s): the last good one while it
        is at most ``hold_s`` old, else the hover voltages."""
        if t - self._t <= self.hold_s + HOLD_TOL:
            return self._u.copy()
        return self.hover.copy()
