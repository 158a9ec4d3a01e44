"""Validation that tells where a model holds: per session, per band, and across sessions.

A pooled fit % over many logs hides where a model fails: one rig flown on
another day, low in the elevation range, or with the arm turning fast. This
module scores the 0.5 s-ahead prediction (:func:`ident.metrics.ahead`)
separately

* per **session** (a group of logs of one day and layout: the encoders are
  zeroed at each start, so a session shares its offsets),
* per **elevation band** (the encoder elevation at the window start) and
* per **travel-rate band** (the mean |travel rate| over the window),

and runs leave-one-session-out cross-validation (:func:`loso`): fit on every
session but one, score on the one left out, for each session in turn. That
is the honest test of a model meant for sessions it has not seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hw.errors import ConfigError, SolverError
from hw.params import RigParams
from ident import consistency, metrics
from ident import experiment as xp

#: Default elevation band edges, encoder rad (the KSteinsland rig rests at -0.53 and
#: flies between about -0.4 and 0.1; part 1 near 0.0).
E_EDGES = (-0.4, -0.25, -0.1, 0.05)
#: Default travel-rate band edges, |rad/s| (slow, turning, spinning).
RATE_EDGES = (0.3, 0.8)
#: A band with fewer windows is reported without a score (NaN): too few to mean anything.
MIN_WINDOWS = 8


@dataclass(frozen=True)
class BandScore:
    """The 0.5 s change fit % (3,) [p, e, lambda] of the windows in one band.

    kind: ``"elevation"`` (encoder rad) or ``"travel_rate"`` (|rad/s|);
    low/high: the band's edges (+-inf at the ends); n_windows.
    """

    kind: str
    low: float
    high: float
    n_windows: int
    ahead_change: np.ndarray

    @property
    def label(self) -> str:
        unit = "rad" if self.kind == "elevation" else "rad/s"
        return f"{self.kind} [{self.low:g}, {self.high:g}) {unit}"

    def as_dict(self) -> dict:
        return {"kind": self.kind, "low": self.low, "high": self.high,
                "n_windows": self.n_windows,
                "ahead_change": {k: float(v) for k, v in
                                 zip(xp.OUT_NAMES, self.ahead_change, strict=True)}}


@dataclass(frozen=True)
class SessionScore:
    """One session's scores: pooled fit % over its logs, and its bands."""

    name: str
    logs: tuple[str, ...]
    pooled: metrics.LogFit
    bands: tuple[BandScore, ...]

    def as_dict(self) -> dict:
        return {"session": self.name, "logs": list(self.logs), "pooled": self.pooled.as_dict(),
                "bands": [b.as_dict() for b in self.bands]}


@dataclass(frozen=True)
class Validation:
    """Scores of one parameter set: per session, and every session pooled."""

    params: str
    sessions: tuple[SessionScore, ...]
    overall: metrics.LogFit
    bands: tuple[BandScore, ...]
    #: logs not scored: their commands contradict their motion (:mod:`ident.consistency`)
    inconsistent: tuple[consistency.Contradiction, ...] = ()

    def worst_band(self, channel: int = xp.OUT_E) -> BandScore | None:
        """The scored band (all sessions pooled) with the lowest fit of ``channel``."""
        scored = [b for b in self.bands if np.isfinite(b.ahead_change[channel])]
        return min(scored, key=lambda b: b.ahead_change[channel]) if scored else None

    def as_dict(self) -> dict:
        return {"params": self.params, "overall": self.overall.as_dict(),
                "bands": [b.as_dict() for b in self.bands],
                "sessions": [s.as_dict() for s in self.sessions],
                "not_scored": [c.reason() for c in self.inconsistent]}


def _edges(edges) -> np.ndarray:
    e = np.asarray(edges, dtype=float).reshape(-1)
    if e.size and (not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0)):
        raise ConfigError(f"band edges must be finite and increasing, got {list(e)}")
    return np.concatenate([[-math.inf], e, [math.inf]])


def band_scores(params: RigParams, exps: list[xp.Experiment], *, e_edges=E_EDGES,
                rate_edges=RATE_EDGES, horizon_s: float = 0.5,
                every_s: float = 0.25) -> tuple[BandScore, ...]:
    """Change fit % per elevation band and per travel-rate band over the windows of ``exps``.

    A window belongs to the elevation band of its start (encoder elevation)
    and to the travel-rate band of its mean |travel rate| (measured travel
    change over the horizon). Bands with fewer than MIN_WINDOWS windows get NaN.
    """
    parts = [metrics.ahead(params, ex, horizon_s, every_s) for ex in exps]
    y0 = np.vstack([p[0] for p in parts] + [np.zeros((0, 3))])
    y1 = np.vstack([p[1] for p in parts] + [np.zeros((0, 3))])
    yh = np.vstack([p[2] for p in parts] + [np.zeros((0, 3))])
    rate = np.abs(y1[:, xp.OUT_LAMBDA] - y0[:, xp.OUT_LAMBDA]) / horizon_s
    out = []
    for kind, val, edges in (("elevation", y0[:, xp.OUT_E], _edges(e_edges)),
                             ("travel_rate", rate, _edges(rate_edges))):
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = (val >= lo) & (val < hi)
            n = int(m.sum())
            fit = (metrics.nrmse_fit(y1[m] - y0[m], yh[m] - y0[m]) if n >= MIN_WINDOWS
                   else np.full(3, np.nan))
            out.append(BandScore(kind, float(lo), float(hi), n, fit))
    return tuple(out)


def score(params: RigParams, sessions: dict[str, list[xp.Experiment]], *,
          consistent_only: bool = True,
          left_out: tuple[consistency.Contradiction, ...] = (), **band_kw) -> Validation:
    """Per-session and per-band scores of ``params`` (see module doc).

    ``sessions`` maps a session name to its experiments (at least one
    session with at least one experiment). ``band_kw`` goes to :func:`band_scores`.
    Logs whose commands contradict their motion are not scored (no model can
    explain them); they are listed in ``inconsistent``. ``consistent_only``
    False scores them too. ``left_out``: contradictions the caller found
    already (its sessions hold the other logs); they are listed as not scored.
    """
    if not sessions or not any(sessions.values()):
        raise ConfigError("validation needs at least one session with logs")
    per, bad, every = [], list(left_out), []
    for name, exps in sessions.items():
        if not exps:
            raise ConfigError(f"session {name!r} has no logs")
        if consistent_only:
            exps, b = consistency.split(exps, params)
            bad += b
            if not exps:
                raise ConfigError(f"session {name!r}: no log to score: {b[0].reason()}")
        every += exps
        per.append(SessionScore(name, tuple(ex.name for ex in exps),
                                metrics.pooled_fit(params, exps), band_scores(params, exps,
                                                                               **band_kw)))
    return Validation(params.name, tuple(per), metrics.pooled_fit(params, every),
                      band_scores(params, every, **band_kw), tuple(bad))


@dataclass(frozen=True)
class Fold:
    """One fold of :func:`loso`: the session held out, and the fit's scores on it.

    ``error`` is the fit's failure (then params and validation are None).
    """

    held_out: str
    train: tuple[str, ...]
    params: RigParams | None
    validation: Validation | None
    converged: bool
    error: str = ""

    def as_dict(self) -> dict:
        return {"held_out": self.held_out, "train": list(self.train),
                "converged": self.converged, "error": self.error or None,
                "params": self.params.as_dict() if self.params else None,
                "scores": self.validation.as_dict() if self.validation else None}


@dataclass(frozen=True)
class CrossValidation:
    """Leave-one-session-out folds and the held-out fit pooled over every fold's windows."""

    folds: tuple[Fold, ...]
    pooled_change: np.ndarray = field(repr=False)  # (3,) change fit % over all held-out windows

    @property
    def trusted(self) -> bool:
        """Every fold's fit converged (otherwise the scores say little)."""
        return all(f.converged and not f.error for f in self.folds)

    def as_dict(self) -> dict:
        return {"folds": [f.as_dict() for f in self.folds],
                "pooled_ahead_change": {k: float(v) for k, v in
                                        zip(xp.OUT_NAMES, self.pooled_change, strict=True)}}


def loso(sessions: dict[str, list[xp.Experiment]], rig, cfg=None, *,
         structure: str | None = None, fit_fn=None, **band_kw) -> CrossValidation:
    """Leave-one-session-out cross-validation of a fit.

    For each session: fit ``rig`` (preset or RigParams) on every other
    session's experiments with ``cfg`` (:class:`ident.problem.FitConfig`) and
    ``structure``, then score the fit on the session left out (:func:`score`).
    ``fit_fn(train_exps) -> FitResult`` replaces the fit (e.g. a multi-session
    fit with per-session offsets). Needs at least two sessions. A fold whose
    fit fails (SolverError) is kept with its error and left out of the pooled
    score (NaN when every fold failed).
    """

    if len(sessions) < 2:
        raise ConfigError(f"leave-one-session-out needs at least two sessions, got "
                          f"{len(sessions)}")
    if fit_fn is None:
        from ident import fitting

        def fit_fn(train):
            return fitting.fit(train, rig, cfg, structure=structure)

    folds, parts = [], []
    for held in sessions:
        train = [ex for name, exps in sessions.items() if name != held for ex in exps]
        names = tuple(n for n in sessions if n != held)
        try:
            res = fit_fn(train)
        except SolverError as exc:
            folds.append(Fold(held, names, None, None, False, str(exc)))
            continue
        val = score(res.params, {held: sessions[held]}, **band_kw)
        folds.append(Fold(held, names, res.params, val, bool(res.solution.converged)))
        scored = set(val.sessions[0].logs) if val.sessions else set()
        parts += [metrics.ahead(res.params, ex) for ex in sessions[held] if ex.name in scored]
    if not parts:
        return CrossValidation(tuple(folds), np.full(3, np.nan))
    y0 = np.vstack([p[0] for p in parts])
    y1 = np.vstack([p[1] for p in parts])
    yh = np.vstack([p[2] for p in parts])
    return CrossValidation(tuple(folds), metrics.nrmse_fit(y1 - y0, yh - y0))
