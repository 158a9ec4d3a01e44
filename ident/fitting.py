"""The one-call identification: logs in, parameters with statistics out.

:func:`fit` runs the problem of :mod:`ident.problem`, the statistics of
:mod:`ident.stats` and the fit % of :mod:`ident.metrics`; :func:`select_structure`
chooses the model terms by their fit on held-out logs; :func:`demo_fit`
makes the built-in synthetic demo and fits it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace

import numpy as np

from hw import params as hwp
from hw.errors import ConfigError, SolverError
from hw.log import Log
from hw.params import RigParams
from hw.rig import session as rig_session
from ident import consistency, metrics, problem, stats
from ident import experiment as xp

#: Candidate model structures (free parameters beyond the default set), simplest first.
STRUCTURES: dict[str, tuple[str, ...]] = {
    "report": problem.DEFAULT_FREE,
    "lag": problem.DEFAULT_FREE + ("tau_m",),
    "lag+pendulum": problem.DEFAULT_FREE + ("tau_m", "k_pitch"),
    "lag+pendulum+coulomb": problem.DEFAULT_FREE + ("tau_m", "k_pitch", "c_p", "c_e",
                                                    "c_lambda"),
    "lag+pendulum+spring": problem.DEFAULT_FREE + ("tau_m", "k_pitch", "k_elev"),
    "lag+pendulum+spring+quad": problem.DEFAULT_FREE + ("tau_m", "k_pitch", "k_elev", "Kf2"),
    # + the arm's geometry off one line: its product of inertia (a centrifugal torque on the
    # elevation of a turning arm) and the rotors' thrust tilt at a zero pitch reading
    # (held out on 17 Oct, fitted on part 1: elevation 74.4 % against 68.2 % without them),
    # and the rotors' flapping moment on the pitch of a turning arm (held out, 1 s
    # segments: pitch 71.2 % against 65.2 % and 68.3 % against 65.0 % without it)
    "envelope": problem.DEFAULT_FREE + ("tau_m", "k_pitch", "k_elev", "Kf2", "J_xz", "p_tilt",
                                        "k_flap"),
    # + the weaker thrust of a propeller driven backwards (held out: +0.3 and +1.0 points of
    # pitch on the two KSteinsland checks, but k_rev 0.02 from one fit and 0.65 from the
    # other: the logs drive a motor below 0 V too rarely to pin it)
    "envelope+reverse": problem.DEFAULT_FREE + ("tau_m", "k_pitch", "k_elev", "Kf2", "J_xz",
                                                "p_tilt", "k_flap", "k_rev"),
}
#: Start of the quadratic thrust term after the linear-thrust fit, N/V^2.
KF2_START = 0.002
#: Terms that may be pruned (fixed at 0) when the data drives them to zero.
PRUNABLE = frozenset({"d_p", "d_e", "d_lambda", "c_p", "c_e", "c_lambda", "Kf2"})
#: A richer structure must lift the held-out score by this much (fit % points) to be chosen.
PARSIMONY_POINTS = 1.0


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit`.

    params: fitted RigParams; solution: the solver's raw result; stats: the
    statistics; log_fits: fit % per fitted log; hover: quasi-static hover
    check; structure: the name of the model structure (free set);
    inconsistent: the logs left out because their commands contradict their
    motion (:mod:`ident.consistency`).
    """

    params: RigParams
    solution: problem.Solution = field(repr=False)
    stats: stats.FitStats = field(repr=False)
    log_fits: tuple[metrics.LogFit, ...]
    hover: dict
    structure: str
    sources: tuple[str, ...]
    inconsistent: tuple[consistency.Contradiction, ...] = ()

    def summary(self) -> dict:
        """Everything as plain JSON-able data."""
        sol = self.solution
        return {
            "structure": self.structure, "free": list(sol.free), "sources": list(self.sources),
            "params": self.params.as_dict(),
            "estimates": {p.name: p.as_dict() for p in self.stats.params},
            "correlation": {"names": list(sol.free), "matrix": self.stats.corr.tolist()},
            "residual_variance": self.stats.s2, "dof": self.stats.dof,
            "residual_scale_rad": dict(zip(xp.OUT_NAMES, sol.sigma.tolist(), strict=True)),
            "hover_sigma_V": sol.sigma_hover, "hover": self.hover,
            "samples_per_independent": dict(zip(xp.OUT_NAMES,
                                                sol.samples_per_independent.tolist(),
                                                strict=True)),
            "warnings": list(self.stats.warnings),
            "left_out": [c.reason() for c in self.inconsistent],
            "weak_directions": list(self.stats.weak_directions),
            "whiteness": self.stats.whiteness,
            "fit_percent": [f.as_dict() for f in self.log_fits],
            "sessions": {"names": list(sol.sessions), "e_offset": sol.session_offsets},
            "prior": None if sol.prior is None else sol.prior.as_dict(),
            "information_share": {p.name: p.share for p in self.stats.params},
            "solver": {"iterations": sol.iterations, "converged": sol.converged,
                       "seconds": sol.seconds, "segments": sol.segments.n,
                       "n_residuals": sol.n_res, "n_unknowns": sol.n_par},
        }

    def toml_tables(self) -> dict[str, dict[str, object]]:
        """Extra TOML tables for :func:`hw.params.save`: provenance and statistics."""
        prov = {"structure": self.structure, "free": list(self.solution.free),
                "logs": list(self.sources), "converged": self.solution.converged,
                "hover_measured_V": self.hover["measured_V"],
                "hover_model_V": self.hover["model_V"]}
        prov["prior"] = "none (maximum likelihood)" if self.solution.prior is None else "MAP"
        ps = [p for p in self.stats.params if "@" not in p.name]
        se = {p.name: p.std_err for p in ps}
        lo = {p.name: p.ci_low for p in ps}
        hi = {p.name: p.ci_high for p in ps}
        out = {"provenance": prov, "std_err": se, "ci95_low": lo, "ci95_high": hi}
        if len(self.solution.sessions) > 1:
            # the TOML writer (tomli-w) quotes a session name as a key needs
            out["session_e_offset"] = dict(self.solution.session_offsets)
        return out

    def table(self) -> list[dict]:
        """The estimates as rows (name, value, unit, std_err, ci95_low, ci95_high, rel_std_pct,
        at_bound, meaning); ``pandas.DataFrame(result.table())`` for a frame."""
        from ident.figures import parameter_rows

        return parameter_rows(self)


def experiments(logs: list[Log | xp.Experiment],
                travel_rate_max: float | None = None) -> list[xp.Experiment]:
    """Experiments from Logs (Experiments pass through); see :func:`ident.experiment.from_log`.

    A rig session with lost samples gives one Experiment per gap-free stretch
    longer than the warm-up (:func:`hw.rig.session.stretches`).
    """
    out = []
    for lg in logs:
        if isinstance(lg, xp.Experiment):
            out.append(lg)
            continue
        parts = rig_session.stretches(lg, xp.WARMUP_S)
        for part in parts:
            name = None
            if len(parts) > 1:
                a, b = part.meta["stretch"]
                name = f"{part.meta.get('source', '<log>')} [{a:.3f}-{b:.3f} s]"
            out.append(xp.from_log(part, name=name, travel_rate_max=travel_rate_max))
    return out


def fit(logs: list[Log | xp.Experiment], rig: str | RigParams,
        cfg: problem.FitConfig | None = None, *, structure: str | None = None,
        prune: bool = True, warm: problem.Solution | None = None,
        linear: FitResult | None = None) -> FitResult:
    """Identify the free parameters of ``rig`` (a preset name or RigParams) from logs.

    ``structure`` names an entry of STRUCTURES and overrides ``cfg.free``.
    ``prune``: damping/friction terms that end at their zero bound are fixed
    at 0 and the rest refitted, so that no reported parameter sits at a bound.
    A free quadratic thrust term ``Kf2`` (without a start value) is fitted by
    continuation: first the linear-thrust fit, then Kf2 freed from it.
    ``warm``: a previous solution on the same logs whose segment states start this fit.
    ``linear``: the continuation's linear-thrust fit of the same logs, which this
    fit frees Kf2 from; when the data drives Kf2 alone to its zero bound, the
    pruned refit would be that fit again, and it is returned instead.
    Raises ConfigError / LogFormatError on bad input, SolverError on failure.
    """
    base = hwp.resolve(rig)
    cfg = cfg or problem.FitConfig()
    if cfg.arm_rotation and base.k_cf == 0.0:
        base = base.with_(k_cf=1.0)  # the rigid arm's own dynamics, not a fitted term
    if structure is not None:
        if structure not in STRUCTURES:
            raise ConfigError(f"unknown structure {structure!r}; choose one of "
                                  f"{list(STRUCTURES)}")
        cfg = replace(cfg, free=STRUCTURES[structure])
    exps = experiments(logs, cfg.travel_rate_max)
    bad: list[consistency.Contradiction] = []
    if cfg.drop_inconsistent:
        # once, before any continuation stage: the stages then fit the same logs
        exps, bad = _consistent(exps, base, cfg)
        cfg = replace(cfg, drop_inconsistent=False)
    if "Kf2" in cfg.free and "Kf2" not in cfg.start:
        # Kf and Kf2 trade off: from a cold start the shooting stages diverge (measured
        # on the KSteinsland logs), from the linear-thrust solution they converge
        lin = fit(exps, base, replace(cfg, free=tuple(k for k in cfg.free if k != "Kf2")),
                  prune=prune)
        if cfg.progress:
            cfg.progress("freeing the quadratic thrust term Kf2 from the linear-thrust fit")
        phys = tuple(k for k in lin.solution.free if "@" not in k)
        start = ({k: getattr(lin.params, k) for k in phys} | lin.solution.start_extra()
                 | {"Kf2": KF2_START})
        res = fit(exps, lin.params.with_(name=base.name),
                  replace(cfg, free=phys + ("Kf2",), start=start, warm_segments=()),
                  prune=prune, warm=lin.solution, linear=lin)
        # terms pruned in either stage (the second may prune Kf2 itself)
        pruned = [r.structure.split(" without ")[1] for r in (lin, res)
                  if " without " in r.structure]
        name = (structure or "custom") + (" without " + ",".join(pruned) if pruned else "")
        return replace(res, structure=name, inconsistent=tuple(bad))
    exps = [_cut(ex, base, cfg) for ex in exps]
    sol = problem.solve(base, exps, cfg, warm=warm)
    st = stats.compute(sol)
    pruned: list[str] = []
    while prune:
        # a damping or friction term the data drives to its zero bound is absent:
        # fix it at 0 and refit the rest (structure selection by the data itself)
        zero = [p.name for p in st.params if p.at_bound == "lower" and p.name in PRUNABLE]
        if not zero or len(zero) == len(cfg.free):
            break
        if linear is not None and not pruned and zero == ["Kf2"] and base.Kf2 == 0.0:
            # the data drives the quadratic term to 0: the refit with Kf2 fixed at 0 is the
            # linear-thrust fit itself (same free set, same logs, Kf2 = 0 there too)
            return replace(linear,
                           structure=linear.structure.split(" without ")[0] + " without Kf2")
        pruned += zero
        if cfg.progress:
            cfg.progress(f"fixing {zero} at 0 (at their zero bound) and refitting")
        base = sol.params.with_(name=base.name, **{k: 0.0 for k in zero})
        cfg = replace(cfg, free=tuple(k for k in cfg.free if k not in zero),
                      start={k: v for k, v in cfg.start.items() if k not in zero}
                      | sol.start_extra(), warm_segments=())
        sol = problem.solve(base, exps, cfg, warm=sol)
        st = stats.compute(sol)
    fits = tuple(metrics.log_fit(session_params(sol, ex), ex) for ex in exps)
    name = structure or next((k for k, v in STRUCTURES.items() if v == tuple(cfg.free)),
                             "custom")
    if pruned:
        name += " without " + ",".join(pruned)
    hover = metrics.hover_check(sol.params, exps, offsets=sol.session_offsets)
    return FitResult(sol.params, sol, st, fits, hover, name, tuple(ex.name for ex in exps),
                     tuple(bad))


def _cut(ex: xp.Experiment, base: RigParams, cfg: problem.FitConfig) -> xp.Experiment:
    # the model fitted has no stops: no segment may run through a contact
    return xp.cut_stops(ex, base, offset_known="e_offset" not in cfg.free)


def _consistent(exps: list[xp.Experiment], base: RigParams, cfg: problem.FitConfig
                ) -> tuple[list[xp.Experiment], list[consistency.Contradiction]]:
    """The experiments whose commands agree with their motion, and the others' reasons.

    Judged on the samples the fit would use (stops cut), with the motor lag it
    starts from (a fit that frees tau_m starts at the lag of ``problem.START``
    when the base has none: judged without the lag, the effective voltages
    would follow the commands at once and a log the lagged model explains
    would be left out); returns the experiments uncut, for the fit stages to
    cut with their own start. Raises SolverError when no log is left.
    """
    tau = cfg.start.get("tau_m", base.tau_m)
    if "tau_m" in cfg.free and tau <= 0.0:
        tau = problem.START["tau_m"]
    judge = base.with_(tau_m=tau)
    _, bad = consistency.split([_cut(ex, base, cfg) for ex in exps], judge)
    for c in bad:
        if cfg.progress:
            cfg.progress(f"left out: {c.reason()}")
    names = {c.log for c in bad}
    kept = [ex for ex in exps if ex.name not in names]
    if not kept:
        raise SolverError(f"nothing to identify: every log's commands contradict its "
                          f"motion, e.g. {bad[0].reason()}", "inconsistent")
    return kept, bad


def session_params(sol: problem.Solution, ex: xp.Experiment) -> RigParams:
    """The fitted parameters with the e_offset of ``ex``'s session (its own, when fitted)."""
    off = sol.session_offsets.get(str(ex.meta.get("session", "")))
    return sol.params if off is None else sol.params.with_(e_offset=off)


def score(fit_pct: metrics.LogFit) -> float:
    """Held-out score of a structure: mean 0.5 s-ahead change fit of pitch and elevation."""
    return float(np.mean(fit_pct.ahead_change[:2]))


def select_structure(train: list, held_out: list, rig: str | RigParams,
                     cfg: problem.FitConfig | None = None,
                     names: tuple[str, ...] = tuple(STRUCTURES)) -> tuple[str, dict]:
    """Fit each structure on ``train`` and pick the best on ``held_out``.

    A richer structure wins only when it lifts the held-out score by
    PARSIMONY_POINTS. Returns (chosen name, {name: {"score", "fit", "result"}}).
    """
    cfg = cfg or problem.FitConfig()
    tr, ho = experiments(train), experiments(held_out)
    table: dict[str, dict] = {}
    best, best_score = None, -math.inf
    for name in names:
        res = fit(tr, rig, cfg, structure=name)
        pf = metrics.pooled_fit(res.params, ho)
        sc = score(pf)
        table[name] = {"score": sc, "fit": pf.as_dict(), "result": res}
        if cfg.progress:
            cfg.progress(f"structure {name}: held-out score {sc:.1f} %")
        if best is None or sc > best_score + PARSIMONY_POINTS:
            best, best_score = name, sc
    return best, table


def validate(params: RigParams, logs: list, *, reference: RigParams | None = None,
             travel_rate_max: float | None = None,
             split: tuple[list[xp.Experiment], list[consistency.Contradiction]] | None = None
             ) -> dict:
    """Fit % of ``params`` on logs (held out), with ``reference`` (default Table 1) beside.

    Returns {"logs": [...per log...], "pooled": ..., "reference": ...}. Every
    log is scored on its own; the pooled scores and the hover check leave out
    the logs whose commands contradict their motion (``not_scored``, their
    reasons; :mod:`ident.consistency`). ``split``: that division of the logs'
    experiments when the caller has made it already (it is not repeated).
    Raises SolverError when every log contradicts its motion.
    """
    exps = experiments(logs, travel_rate_max)
    ref = reference or hwp.preset("report_2019")
    ok, bad = split if split is not None else consistency.split(exps, params)
    if not ok:
        raise SolverError(f"nothing to score: {bad[0].reason()}", "inconsistent")
    return {"params": params.name, "reference": ref.name,
            "logs": [metrics.log_fit(params, ex).as_dict() for ex in exps],
            "pooled": metrics.pooled_fit(params, ok).as_dict(),
            "reference_logs": [metrics.log_fit(ref, ex).as_dict() for ex in exps],
            "reference_pooled": metrics.pooled_fit(ref, ok).as_dict(),
            "hover": metrics.hover_check(params, ok),
            "not_scored": [c.reason() for c in bad]}


def demo_logs(n: int = 2, duration: float = 30.0, seed: int = 0) -> list[Log]:
    """The built-in demo: ``n`` synthetic rig logs (see :mod:`ident.synthetic`)."""
    from ident import synthetic

    return synthetic.demo_logs(n, duration=duration, seed=seed)


#: Marker kind of the demo's output folder (see :func:`hw.files.check_output_dir`).
DEMO_KIND = "heli-ident demo"


def demo_fit(out_dir: str | os.PathLike | None = None, *, duration: float = 30.0,
             seed: int = 0, force: bool = False, progress=None) -> FitResult:
    """Make the synthetic demo logs, fit them, and (with ``out_dir``) write the results.

    Fits the full structure (lag, pendulum, Coulomb friction) on two 30 s logs
    of the synthetic rig, anchored on the heli 3-10 geometry. ``out_dir`` gets
    ``fit.toml`` and a ``report/`` folder (plots, statistics JSON), replaced
    whole; a non-empty folder helilab did not write is refused unless ``force``.
    ``progress`` is :attr:`ident.problem.FitConfig.progress`.
    """
    logs = demo_logs(2, duration, seed)
    res = fit(logs, "heli_3_10", problem.FitConfig(progress=progress),
              structure="lag+pendulum+coulomb")
    if out_dir is not None:
        from hw.files import output_dir
        from ident import report

        # one folder, replaced whole: fit.toml and report/ are from the same fit
        with output_dir(out_dir, DEMO_KIND, force=force) as tmp:
            (tmp / "fit.toml").write_text(report.params_toml(res), encoding="utf-8")
            (tmp / "report").mkdir()
            report.fill_report(res, experiments(logs), tmp / "report")
    return res
