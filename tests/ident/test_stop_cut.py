"""The fit's sample selection at the mechanical stops (ident.experiment.cut_stops).

The fitted model has no stops, so every sample where one may act, and the
samples within STOP_GUARD of it, must leave the fit; everything else stays.
"""

from __future__ import annotations

import numpy as np
import pytest

from hw import params
from ident import experiment as xp

DT = 0.002
N = 5000
RIG = params.preset("report_2019")  # stops p_stop 1.9, e_stop_low -0.56, e_stop_high 0.6 rad
GUARD = int(round(xp.STOP_GUARD / DT))


def _experiment(p=None, e=None, rest=float("nan")):
    t = np.arange(N) * DT
    y = np.zeros((N, 3))
    y[:, xp.OUT_E] = 0.3  # encoder elevation clear of both stops with the report's offset
    if p is not None:
        y[:, xp.OUT_P] = p
    if e is not None:
        y[:, xp.OUT_E] = e
    usable = np.ones(N, bool)
    usable[:100] = False  # an earlier cut is kept
    return xp.Experiment("unit", t, np.full((N, 2), 3.5), y, usable, DT, {"e_rest": rest})


def _guarded(at):
    """The expected cut: each index of ``at`` widened by GUARD samples either side."""
    cut = np.zeros(N, bool)
    for k in at:
        cut[max(k - GUARD, 0):k + GUARD + 1] = True
    return cut


def test_the_samples_at_each_stop_and_their_guard_leave_the_fit():
    lo = RIG.e_stop_low - RIG.e_offset  # encoder reading of the table
    hi = RIG.e_stop_high - RIG.e_offset
    p = np.zeros(N)
    p[1000:1010] = RIG.p_stop + 0.01  # against the pitch stop for 20 ms
    p[2000] = -RIG.p_stop  # touching the other one (at the stop counts)
    p[2600] = -RIG.p_stop + 1e-6  # clear of it by a hair: no contact, no cut
    e = np.full(N, 0.3)
    e[3000:3050] = lo - 0.005  # on the table for 0.1 s
    e[4000:4003] = hi + 1e-3  # a touch of the upper stop
    ex = _experiment(p=p, e=e)
    out = xp.cut_stops(ex, RIG)
    at = [*range(1000, 1010), 2000, *range(3000, 3050), *range(4000, 4003)]
    want = ex.usable & ~_guarded(at)
    np.testing.assert_array_equal(out.usable, want)
    assert ex.usable[:100].sum() == 0 and ex.usable[100:].all()  # the input is not changed
    np.testing.assert_array_equal(out.y, ex.y)


def test_no_stops_or_no_contact_leave_the_experiment_as_it_is():
    p = np.zeros(N)
    p[1000] = 2.5
    ex = _experiment(p=p)
    assert xp.cut_stops(ex, RIG.with_(k_stop=0.0)) is ex  # the report's model: no stops
    clear = _experiment()
    assert xp.cut_stops(clear, RIG) is clear


def test_a_fitted_offset_locates_the_elevation_stops_only_by_the_rest_reading():
    lo = RIG.e_stop_low - RIG.e_offset
    span = RIG.e_stop_high - RIG.e_stop_low
    e = np.full(N, 0.3)
    e[1500:1520] = lo - 0.01  # below the table by the base's offset
    e[3500:3510] = lo + span + 0.01  # above the upper stop by the base's offset
    # the offset is fitted and the log starts in the air: no elevation stop is located
    air = _experiment(e=e)
    np.testing.assert_array_equal(xp.cut_stops(air, RIG, offset_known=False).usable,
                                  air.usable)
    # a log that started on the table at 0.1 rad below the base's table reading: the
    # rest places the upper stop span above it (geometry alone), the offset is not used
    rest = lo - 0.1
    on_table = _experiment(e=e, rest=rest)
    out = xp.cut_stops(on_table, RIG, offset_known=False)
    at = np.flatnonzero(e >= rest + span)
    assert at.size == 10  # the excursion at 3500 (the one at 1500 is above the rest reading)
    np.testing.assert_array_equal(out.usable, on_table.usable & ~_guarded(at))
    # with the offset known as well, the lower of the two upper-stop readings cuts
    both = xp.cut_stops(on_table, RIG, offset_known=True)
    at_both = np.flatnonzero((e <= lo) | (e >= rest + span))
    np.testing.assert_array_equal(both.usable, on_table.usable & ~_guarded(at_both))


@pytest.mark.parametrize("k", [0, N - 1])
def test_a_contact_at_either_end_of_the_log_is_cut_without_wrapping(k):
    p = np.zeros(N)
    p[k] = RIG.p_stop
    ex = _experiment(p=p)
    out = xp.cut_stops(ex, RIG)
    np.testing.assert_array_equal(out.usable, ex.usable & ~_guarded([k]))
