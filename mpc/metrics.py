"""Scores of one closed-loop run: tracking, saturation, limits, effort.

All from the :class:`hw.log.Log` of :func:`hw.sim.run` (true states, the
commanded voltages before the clamp, the references), at the plant's 2 ms.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hw.log import Log
from hw.params import RigParams

SETTLE_BAND = 0.05  # settling band, fraction of the step
SS_WINDOW = 1.0  # s, steady-state window at the end of a step segment
#: How far the nonlinear plant may exceed the MPC's soft pitch limit, rad: the
#: limit is imposed on the linear prediction at block ends (every 50-100 ms),
#: so intersample peaks and model error show on the true pitch.
SOFT_MARGIN = 0.01
#: "The two agree" where nothing is active: primary IAE within 5 % (move
#: blocking and the lifted 50 ms design against the continuous LQR+I).
AGREE_REL = 0.05


@dataclass(frozen=True)
class RunMetrics:
    """Scores of one run (SI units; times in s).

    iae: {channel: integral of |y - r| dt}; overshoot: fraction of the first
    step of the primary channel; settling: time from that step until the
    error stays within 5 % of it (nan when it never does before the next
    reference change); ss_error: mean y - r over the last second of that
    segment; sat_time: time any motor command is at or beyond its clamp;
    p_violation / e_violation: largest excess over the pitch limit / outside
    the elevation limits (true angles), rad; effort: integral of
    (Vs - Vs0)^2 + Vd^2 of the applied (clamped) voltages, V^2 s.
    """

    iae: dict[str, float]
    overshoot: float
    settling: float
    ss_error: float
    sat_time: float
    p_violation: float
    e_violation: float
    max_abs_p: float
    effort: float

    def as_dict(self) -> dict:
        return asdict(self)


def _first_step(r: np.ndarray, tol: float = 1e-9):
    """(start index, end index, amplitude, final value) of the first jump of r."""
    d = np.abs(np.diff(r)) > tol
    idx = np.nonzero(d)[0]
    if idx.size == 0:
        return None
    k0 = int(idx[0]) + 1
    k1 = int(idx[1]) + 1 if idx.size > 1 else r.size
    return k0, k1, float(r[k0] - r[k0 - 1]), float(r[k0])


def score(log: Log, plant: RigParams, channels, p_max: float,
          e_limits: tuple[float, float] | None) -> RunMetrics:
    """Metrics of ``log`` for the (state, reference) ``channels``, the first primary."""
    s, dt = log.signals, float(log.t[1] - log.t[0])
    iae = {y: float(np.sum(np.abs(s[y] - s[r])) * dt) for y, r in channels}
    y, r = s[channels[0][0]], s[channels[0][1]]
    over = settle = sse = float("nan")
    st = _first_step(r)
    if st is not None:
        k0, k1, amp, final = st
        seg = (y[k0:k1] - final) * np.sign(amp)
        over = float(max(0.0, seg.max()) / abs(amp))
        outside = np.nonzero(np.abs(seg) > SETTLE_BAND * abs(amp))[0]
        if outside.size == 0:
            settle = 0.0
        elif outside[-1] < seg.size - 1:
            settle = float((outside[-1] + 1) * dt)
        n_ss = min(int(SS_WINDOW / dt), k1 - k0)
        sse = float(np.mean(y[k1 - n_ss:k1] - final))
    vf, vb = s["Vf"], s["Vb"]
    at = ((vf >= plant.v_max) | (vf <= plant.v_min) | (vb >= plant.v_max) | (vb <= plant.v_min))
    vfc = np.clip(vf, plant.v_min, plant.v_max)
    vbc = np.clip(vb, plant.v_min, plant.v_max)
    effort = float(np.sum((vfc + vbc - plant.Vs0) ** 2 + (vbc - vfc) ** 2) * dt)
    p = s["x_p"]
    pv = float(max(0.0, np.max(np.abs(p)) - p_max))
    ev = 0.0
    if e_limits is not None:
        e = s["x_e"]
        ev = float(max(0.0, np.max(e) - e_limits[1], e_limits[0] - np.min(e)))
    return RunMetrics(iae=iae, overshoot=over, settling=settle, ss_error=sse,
                      sat_time=float(np.sum(at) * dt), p_violation=pv, e_violation=ev,
                      max_abs_p=float(np.max(np.abs(p))), effort=effort)
