"""The rig's envelope, and the reference shaping every controller applies first.

A reference the rig cannot follow (a 20 rad travel step, a pitch of 3 rad, an
elevation rate held until the arm hits its stop) is not passed on as it is:
each controller of :mod:`mpc.baseline`, :mod:`mpc.controller` and
:mod:`mpc.travel` first replaces the reference vector r (:class:`hw.references.Ref`
order) by :func:`shape_reference` of it, with the :class:`Envelope` of its
design parameters. The shaping is stateless plain arithmetic (min, max, +, *)
on r and the measured elevation and travel, the same in Python, in the
compiled loop of :mod:`hw.sim` (the same function on CasADi symbols) and in
the exported C controllers (``mpc/cexport/heli_shape.c``).

The envelope (:func:`envelope_of`):

* pitch: ``|p| <= p_max``, the pitch at which the hover thrust needs
  ``THRUST_USE`` of the motors' full thrust to hold the arm (a pitched rotor
  pair lifts ``cos p`` of its thrust: beyond it no controller keeps the
  elevation), and at most ``p_stop - P_STOP_MARGIN``;
* elevation (encoder coordinates): from the lower stop (the table: landing is
  a valid reference) to ``E_MARGIN`` below the upper stop, and at most
  ``E_STEP`` from the measured elevation (a carrot, as for the travel);
* elevation rate: ``|e_dot| <= E_DOT_MAX``, and near either elevation bound
  the rate towards it shrinks linearly with the distance left (``E_GAIN``), so
  that a held rate request brings the arm to rest at the bound;
* travel: the reference lies at most ``TRAVEL_STEP`` from the measured travel
  (a "carrot" that moves with the rig), so a step of any size is flown as a
  sequence of steps the travel loops are designed for.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import casadi as ca
import numpy as np

from hw.params import RigParams
from hw.references import Ref
from hw.sim import Meas

#: Share of the full thrust the hover may need at the pitch limit.
THRUST_USE = 0.85
#: Pitch limit kept from the pitch stops, rad.
P_STOP_MARGIN = 0.2
#: The smallest pitch limit, rad, for a rig that hovers near full thrust.
P_MIN = 0.1
#: Elevation reference margin below the upper stop, rad. The report's LQR has
#: no elevation feedback and a steady elevation-rate error away from hover (its
#: section 3.2): under the rate bound below it settles up to 0.05 rad beyond
#: the bound and overshoots by 0.19 rad (report_2019, a 2 rad/s request).
E_MARGIN = 0.25
#: Largest distance of the elevation reference from the measured elevation, rad:
#: the PID elevation loop of :class:`mpc.baseline.PDPitch` saturates and winds up
#: on a large step (a step from the table to 0.35 rad overshot by 0.27 rad, with
#: this carrot by 0.19 rad; 0.1 rad gave no less).
E_STEP = 0.2
#: Largest elevation-rate reference, rad/s (five times the report's steps).
E_DOT_MAX = 0.5
#: Slope of the elevation-rate bound near an elevation bound, 1/s: high enough
#: that the LQR's steady rate error costs little elevation, low enough for its
#: slow elevation-rate loop (pole near -0.6 rad/s) to follow without hitting
#: the stop (1 and 3 did, 0.5 settled on it).
E_GAIN = 2.0
#: Largest distance of the travel reference from the measured travel, rad (the
#: travel MPC holds its pitch limit on 3 rad steps; half that leaves a margin).
TRAVEL_STEP = 1.5


@dataclass(frozen=True)
class Envelope:
    """The bounds :func:`shape_reference` applies (rad, rad/s, 1/s).

    e_min, e_max are encoder elevations (true elevation - e_offset of the
    design). :meth:`as_vector` gives them in field order, the layout the
    compiled loop and a C port take.
    """

    p_max: float
    e_min: float
    e_max: float
    e_dot_max: float
    e_gain: float
    travel_step: float
    e_step: float

    def as_vector(self) -> np.ndarray:
        """[p_max, e_min, e_max, e_dot_max, e_gain, travel_step, e_step], shape (7,)."""
        return np.array(astuple(self), dtype=float)


N_ENV = 7


def pitch_limit(params: RigParams) -> float:
    """The envelope's pitch limit, rad: ``cos p_max = F_hover / (THRUST_USE F_max)``.

    F is the thrust of one motor (Kf v + Kf2 v|v|) at the hover voltage Vs0/2
    and at v_max; the result lies in [P_MIN, p_stop - P_STOP_MARGIN].
    """
    def thrust(v):
        return params.Kf * v + params.Kf2 * v * abs(v)

    ratio = thrust(params.Vs0 / 2.0) / (THRUST_USE * thrust(params.v_max))
    p = math.acos(min(max(ratio, -1.0), 1.0))
    return max(P_MIN, min(p, params.p_stop - P_STOP_MARGIN))


def envelope_of(params: RigParams) -> Envelope:
    """The envelope of a rig from its parameters and stops (see the module text)."""
    return Envelope(p_max=pitch_limit(params),
                    e_min=params.e_stop_low - params.e_offset,
                    e_max=params.e_stop_high - E_MARGIN - params.e_offset,
                    e_dot_max=E_DOT_MAX, e_gain=E_GAIN, travel_step=TRAVEL_STEP,
                    e_step=E_STEP)


def _symbolic(*v) -> bool:
    return any(isinstance(a, (ca.SX, ca.MX)) for a in v)


def _min(a, b):
    return ca.fmin(a, b) if _symbolic(a, b) else min(a, b)


def _max(a, b):
    return ca.fmax(a, b) if _symbolic(a, b) else max(a, b)


def _clip(a, lo, hi):
    return _min(_max(a, lo), hi)


def shape_reference(r, meas, env):
    """The reference the controller is given: r clipped and shaped to the envelope.

    r (4,) references (Ref order), meas (6,) the controller's measurement or
    estimate (Meas order), env (7,) :meth:`Envelope.as_vector` (or an
    :class:`Envelope`). numpy arrays or CasADi SX/MX alike. Returns (4,)::

        p_s     = clip(r_p, -p_max, p_max)
        e_c     = clip(r_e, e_min, e_max)
        e_s     = e_c                                 if |e_c - e| <= e_step
                  e + clip(e_c - e, -e_step, e_step)  otherwise
        hi      = max(min(e_dot_max, e_gain (e_max - e)), -e_dot_max)
        lo      = min(max(-e_dot_max, e_gain (e_min - e)), e_dot_max)
        e_dot_s = clip(r_e_dot, lo, hi)
        lam_s   = r_lam                               if |r_lam - lam| <= travel_step
                  lam + clip(r_lam - lam, -travel_step, travel_step)   otherwise

    with clip(a, lo, hi) = min(max(a, lo), hi), e = meas[E] and lam =
    meas[LAMBDA]. Inside the envelope r comes back unchanged, bit for bit.
    NaN in r or meas gives NaN: the callers hold their output on bad samples
    (:mod:`mpc.guard`) before they get here.
    """
    if isinstance(env, Envelope):
        env = env.as_vector()
    if _float_arrays(r, meas, env):
        return np.array(shape_floats(r.tolist(), meas.tolist(), env.tolist()))
    p_max, e_min, e_max, e_dot_max, e_gain, step, e_step = (env[i] for i in range(N_ENV))
    e, lam = meas[Meas.E], meas[Meas.LAMBDA]
    p_s = _clip(r[Ref.P], -p_max, p_max)
    e_c = _clip(r[Ref.E], e_min, e_max)
    d_e = e_c - e
    e_s = e + _clip(d_e, -e_step, e_step)
    hi = _max(_min(e_dot_max, e_gain * (e_max - e)), -e_dot_max)
    lo = _min(_max(-e_dot_max, e_gain * (e_min - e)), e_dot_max)
    e_dot_s = _clip(r[Ref.E_DOT], lo, hi)
    d_lam = r[Ref.LAMBDA] - lam
    lam_s = lam + _clip(d_lam, -step, step)
    if _symbolic(r, meas, env):
        # a travel reference within reach is passed exactly (no rounding)
        lam_s = ca.if_else(ca.fabs(d_lam) <= step, r[Ref.LAMBDA], lam_s)
        e_s = ca.if_else(ca.fabs(d_e) <= e_step, e_c, e_s)
        out = [None] * 4
        out[Ref.P], out[Ref.E_DOT], out[Ref.LAMBDA], out[Ref.E] = p_s, e_dot_s, lam_s, e_s
        return ca.vertcat(*out)
    out = np.empty(4)
    out[Ref.P], out[Ref.E_DOT] = p_s, e_dot_s
    out[Ref.E] = e_c if abs(d_e) <= e_step else e_s
    out[Ref.LAMBDA] = r[Ref.LAMBDA] if abs(d_lam) <= step else lam_s
    return out


def _float_arrays(r, meas, env) -> bool:
    t = np.ndarray
    return (type(r) is t and type(meas) is t and type(env) is t and r.ndim == meas.ndim
            == env.ndim == 1 and r.dtype == meas.dtype == env.dtype == np.float64)


def shape_floats(r: list, meas: list, env: list) -> list:
    """:func:`shape_reference` on lists of Python floats (r 4, meas 6, env 7), a list.

    For the controllers' steps (the rig bridge runs them at 500 Hz), where
    numpy scalars and the symbolic checks cost more than the law. The same
    operations in the same order, bit for bit: each builtin ``max(a, b)`` is
    written ``b if b > a else a`` and ``min(a, b)`` ``b if b < a else a``,
    which is what the builtins do (NaN and signed zeros included).
    """
    p_max, e_min, e_max, e_dot_max, e_gain, step, e_step = env[:N_ENV]
    e, lam = meas[Meas.E], meas[Meas.LAMBDA]
    out = [0.0] * 4
    a = r[Ref.P]
    a = -p_max if -p_max > a else a
    out[Ref.P] = p_max if p_max < a else a
    e_c = r[Ref.E]
    e_c = e_min if e_min > e_c else e_c
    e_c = e_max if e_max < e_c else e_c
    d_e = e_c - e
    if abs(d_e) <= e_step:
        out[Ref.E] = e_c
    else:
        a = -e_step if -e_step > d_e else d_e
        out[Ref.E] = e + (e_step if e_step < a else a)
    a = e_gain * (e_max - e)
    hi = a if a < e_dot_max else e_dot_max
    hi = -e_dot_max if -e_dot_max > hi else hi
    a = e_gain * (e_min - e)
    lo = a if a > -e_dot_max else -e_dot_max
    lo = e_dot_max if e_dot_max < lo else lo
    a = r[Ref.E_DOT]
    a = lo if lo > a else a
    out[Ref.E_DOT] = hi if hi < a else a
    d_lam = r[Ref.LAMBDA] - lam
    if abs(d_lam) <= step:
        out[Ref.LAMBDA] = r[Ref.LAMBDA]
    else:
        a = -step if -step > d_lam else d_lam
        out[Ref.LAMBDA] = lam + (step if step < a else a)
    return out


#: The envelope that shapes nothing: every reference passes unchanged.
OPEN = Envelope(p_max=math.inf, e_min=-math.inf, e_max=math.inf, e_dot_max=math.inf,
                e_gain=E_GAIN, travel_step=math.inf, e_step=math.inf)


def unshaped(ctrl):
    """``ctrl`` with its law alone: no reference shaping and no command clamp in the law.

    This is the controller a lab group's Simulink model ran (the rig's
    amplifier clamps each motor after the logged command), the one a replay
    of their logs must fly (:mod:`mpc.replay`); exported to C
    (:mod:`mpc.cexport`) it gives the open envelope, the C law alone (the C
    still clamps). Works on the baseline laws (PD, LQR, LQR+I), the MPC and
    the travel controllers; returns ``ctrl``, changed in place. Bad samples are
    still held (:mod:`mpc.guard`).
    """
    from dataclasses import replace

    ctrl.envelope = OPEN
    if hasattr(ctrl, "_env"):  # the MPC's own copy of the vector
        ctrl._env = OPEN.as_vector()
    law = getattr(ctrl, "law", None)
    if law is not None and hasattr(law, "ref_env"):
        ctrl.law = replace(law, ref_shape=None, ref_env=OPEN.as_vector(), v_limits=None)
    if hasattr(ctrl, "_hold"):  # the bad-sample hold keeps its hover, without the clamp
        ctrl._hold.v_min, ctrl._hold.v_max = -math.inf, math.inf
    if getattr(ctrl, "inner", None) is not None:
        unshaped(ctrl.inner)
    if hasattr(ctrl, "reset"):
        ctrl.reset()
    return ctrl
