"""Can a fit be trusted? Excitation of the logs before, and the result after.

A log of the rig held still (at hover, or on the ground with zero input)
carries no information about the dynamics: every parameter explains it
equally well, the residuals are the noise alone, and a Gauss-Newton fit
returns its start values with meaningless intervals. These checks say so,
naming the logs or the parameters and why, instead of reporting such a
fit as a result.
"""

from __future__ import annotations

import math

import numpy as np

from hw.log import Log

#: Below these standard deviations a signal is taken as not moving: V for the
#: commands (a tenth of the 0.5 V steps of the lab's excitation), rad for the
#: angles (3x the encoder's 1.5e-3 rad resolution).
STILL_V = 0.05
STILL_RAD = 5e-3


def _std(log: Log, name: str) -> float | None:
    if name not in log:
        return None
    v = log[name]
    v = v[np.isfinite(v)]
    return float(np.std(v)) if v.size else None


def excitation_problems(logs: list) -> list[str]:
    """One line per log that cannot identify anything, saying why (empty if all can).

    A log is unexcited when neither command (Vs, Vd) varies by more than
    :data:`STILL_V` (std), or when neither angle (p, e) varies by more than
    :data:`STILL_RAD`.
    """
    out = []
    for lg in logs:
        if not isinstance(lg, Log):
            continue
        src = lg.meta.get("source", "<log>")
        vs = [s for s in (_std(lg, "Vs"), _std(lg, "Vd")) if s is not None]
        ang = [s for s in (_std(lg, "p"), _std(lg, "e")) if s is not None]
        if "Vs" in lg and np.all(lg["Vs"] == 0) and ("Vd" not in lg or np.all(lg["Vd"] == 0)):
            out.append(f"{src}: the commanded voltages Vs and Vd are zero throughout: the "
                       f"rig never flew, so no parameter can be identified from this log")
        elif vs and max(vs) < STILL_V:
            out.append(f"{src}: the commands hardly vary (std of Vs, Vd "
                       f"{', '.join(f'{s:.3g}' for s in vs)} V < {STILL_V} V): the rig was "
                       f"not excited, so its dynamics (every parameter) cannot be identified; "
                       f"use a log with steps or a multisine on the voltages")
        elif ang and max(ang) < STILL_RAD:
            out.append(f"{src}: the angles hardly move (std of p, e "
                       f"{', '.join(f'{s:.2g}' for s in ang)} rad < {STILL_RAD} rad): the rig "
                       f"was held still, so its dynamics cannot be identified")
    return out


def result_problems(result) -> list[str]:
    """Why a finished fit cannot be trusted (empty if it can).

    Not converged within the iteration cap; parameters whose standard error
    is zero, negative or not finite (the information matrix is singular or
    the residuals are zero: the data do not determine them); fit % of p or e
    not finite.
    """
    out = []
    sol = result.solution
    if not sol.converged:
        out.append(f"the fit did not converge (the solver stopped without converging at "
                   f"the iteration cap, --max-iter; {sol.iterations} iterations in all; the "
                   f"estimates are not a minimum): raise --max-iter, or accept it with "
                   f"--accept-unconverged")
    bad = [p.name for p in result.stats.params
           if not (math.isfinite(p.std_err) and p.std_err > 0
                   and math.isfinite(p.ci_low) and math.isfinite(p.ci_high)
                   and p.ci_high > p.ci_low)]
    if bad:
        out.append(f"parameters {bad} are not determined by the logs (zero or undefined "
                   f"standard error, zero-width interval): the logs do not excite them; "
                   f"fix them (--free) or add logs with other manoeuvres")
    for f in result.log_fits:
        # p and e only: a log whose arm does not turn has no travel fit %
        vals = [*f.free_run[:2], *(f.ahead_change[:2] if f.n_windows else ())]
        if not all(math.isfinite(v) for v in vals):
            out.append(f"{f.name}: the fit % is not finite (the model's prediction of this "
                       f"log diverges or the log is constant)")
    return out
