"""What the fit knows besides the logs: priors and physical consistency (a MAP estimate).

Where the logs cannot pin a parameter, a least-squares fit lets it drift to
whatever compensates the model's errors (the KSteinsland part 1 fit put
``J_lambda`` below ``J_e``, so the travel inertia of a turning arm vanished
before the elevation stops). A :class:`Prior` adds residual rows to the fit,
each ``(value - mean) / sd``, which makes the fit a maximum a posteriori
estimate under Gaussian priors:

* the point-mass inertias of Table 1 (:func:`hw.params.point_mass_inertias`),
  with a relative uncertainty (log-normal: the rods, the motor housings and
  the shafts add inertia the point masses lack, so the prior is wide);
* the true elevation of the head resting on the table, which turns every
  session's rest reading of the encoder into a prior on its ``e_offset``
  (the lab report finds -31 deg, the KSteinsland accelerometer -0.505 rad);
* weak zero-mean priors on the restoring torques and the motor lag;
* the arm's consistency: ``J_lambda`` exceeds ``J_e`` by about the head's own
  inertia (the rotors' share ``J_p``: for point masses the difference is
  exactly ``2 m_p l_p^2``), as a prior on ``J_lambda - J_e - J_p``, and the
  travel inertia ``J_lambda - k_cf J_e sin^2 e`` stays above
  ``TRAVEL_MARGIN * J_p`` at every elevation, as a one-sided penalty.

Each row carries its source so that :mod:`ident.stats` can say how much of a
parameter's information comes from the logs and how much from the prior.
The quasi-static hover voltages and the accelerometer's elevation offset are
measurements, not priors: they stay rows of the fit with or without a Prior.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hw import model
from hw.errors import ConfigError
from hw.params import RigParams, point_mass_inertias

#: True elevation of the head resting on the table, rad, and its uncertainty
#: across the lab's rigs: the lab report measured -31 deg (-0.541 rad), the
#: KSteinsland accelerometer reads -0.505 rad at rest (shared data README).
REST_ELEVATION = (-0.52, 0.05)
#: Relative (1 sd, log scale) uncertainty of the point-mass inertias: the point
#: masses leave out the rods and housings, so the truth is above them, within 2x.
INERTIA_REL_SD = 0.35
#: The travel inertia of the turning arm must stay above this multiple of the
#: head's inertia J_p at every elevation (the FMU and simulator may leave the stops).
TRAVEL_MARGIN = 0.5
#: Weight of the one-sided consistency penalty: a violation of 1 % of J_p costs
#: as much as one standard deviation.
PENALTY_SCALE = 0.01

#: Which manoeuvre excites each parameter (for the message when the logs cannot pin it).
MANOEUVRE: dict[str, str] = {
    "Kf": "hover at several elevations (quasi-static holds low and high)",
    "Kf2": "hover at several elevations and sum voltages (low and high holds)",
    "J_p": "pitch steps both ways", "d_p": "pitch steps both ways",
    "k_pitch": "pitch holds at both signs", "c_p": "slow pitch reversals",
    "J_e": "elevation steps up and down", "d_e": "elevation steps up and down",
    "c_e": "slow elevation reversals",
    "k_elev": "elevation holds across the envelope (low and high bands)",
    "e_offset": "an IMU log at rest (--offset-ref) or elevation holds across the envelope",
    "J_lambda": "travel steps (travel rate changes)", "d_lambda": "travel steps and coasting",
    "c_lambda": "slow travel reversals",
    "tau_m": "fast pitch reversals (voltage steps)",
    "k_cf": "steady travel at several rates at low and high elevation",
    "J_xz": "steady travel at several rates (hover while the arm turns)",
    "p_tilt": "pitch holds at both signs while hovering",
    "k_rev": "fast pitch steps that drive one motor below 0 V",
    "k_flap": "pitch and travel steps while the arm turns at several rates, both ways",
}


def manoeuvre_of(name: str) -> str:
    """The manoeuvre that pins parameter ``name`` (session offsets share e_offset's)."""
    return MANOEUVRE.get(name.split("@")[0], "other manoeuvres")


@dataclass(frozen=True)
class Prior:
    """Gaussian prior of a MAP fit.

    terms: name -> (mean, sd) in natural units; for a log-scale parameter
    (inertias, Kf, tau_m) sd is relative (the sd of its logarithm).
    rest_elevation: (mean, sd) rad of the true elevation at rest; each
    session's e_offset gets the prior ``rest_elevation - its rest reading``
    (None: no such prior). consistency: the arm's inertia relations (see
    module doc).
    """

    terms: dict[str, tuple[float, float]] = field(default_factory=dict)
    rest_elevation: tuple[float, float] | None = REST_ELEVATION
    consistency: bool = True

    def __post_init__(self) -> None:
        for k, (_, sd) in self.terms.items():
            if not (math.isfinite(sd) and sd > 0):
                raise ConfigError(f"prior on {k}: sd must be a positive number, got {sd}")

    def as_dict(self) -> dict:
        """Plain data for stats.json."""
        return {"terms": {k: {"mean": m, "sd": s} for k, (m, s) in self.terms.items()},
                "rest_elevation": (None if self.rest_elevation is None else
                                   {"mean": self.rest_elevation[0],
                                    "sd": self.rest_elevation[1]}),
                "consistency": self.consistency, "inertia_rel_sd_default": INERTIA_REL_SD,
                "travel_margin_Jp": TRAVEL_MARGIN}


def default_prior(base: RigParams) -> Prior:
    """The documented prior of the CLI's MAP fit for the geometry of ``base``.

    Point-mass inertias (relative sd INERTIA_REL_SD), the rest elevation
    REST_ELEVATION, tau_m 0.1 s (relative sd 1: a factor e either way),
    k_pitch 0 +- 0.2 N m and k_elev 0 +- 1.0 N m (a centre of mass 1 cm
    below the pitch axis, 3 cm below the elevation axis), J_xz 0 +- 0.1 kg m^2
    (the head's 1.44 kg 10 cm off the arm line at 0.66 m) and p_tilt
    0 +- 0.1 rad (6 deg), k_rev 0.5 +- 0.5 (a propeller driven backwards pushes
    a fraction of its forward thrust), k_flap 0 +- 0.05 s (per m/s of edgewise flow, a moment
    of the thrust at a 5 cm lever), and the consistency relations.
    """
    jp, je, jl = point_mass_inertias(base.l_c, base.l_h, base.l_p, base.m_p, base.m_c)
    return Prior(terms={"J_p": (jp, INERTIA_REL_SD), "J_e": (je, INERTIA_REL_SD),
                        "J_lambda": (jl, INERTIA_REL_SD), "tau_m": (0.1, 1.0),
                        "k_pitch": (0.0, 0.2), "k_elev": (0.0, 1.0),
                        "J_xz": (0.0, 0.1), "p_tilt": (0.0, 0.1), "k_rev": (0.5, 0.5),
                        "k_flap": (0.0, 0.05)})


def with_overrides(prior: Prior, items: dict[str, tuple[float, float]]) -> Prior:
    """A copy with some terms replaced (``e_offset`` replaces the rest-elevation prior)."""
    return Prior(terms=dict(prior.terms) | items, rest_elevation=prior.rest_elevation,
                 consistency=prior.consistency)


def rows(prior: Prior, theta: np.ndarray, free: tuple[str, ...], is_log: dict[str, bool],
         offsets: np.ndarray, rest: np.ndarray, jp_anchor: float) -> tuple[list, list]:
    """Prior residual rows at ``theta`` and their sources.

    theta: (N_THETA,) model parameters; free: the free names (only free
    parameters get rows); offsets (nsess,) each session's e_offset, rad;
    rest (nsess,) each session's encoder reading at rest (NaN: unknown);
    jp_anchor: the point-mass J_p, kg m^2 (the scale of the consistency rows).
    Returns (rows, sources) with sources "prior" or "consistency".
    """
    t = {k: theta[i] for i, k in enumerate(model.THETA_FIELDS)}
    r, src = [], []
    for k, (mean, sd) in prior.terms.items():
        if k not in free or k == "e_offset":
            continue
        if is_log[k]:
            r.append((math.log(max(t[k], 1e-300)) - math.log(mean)) / sd)
        else:
            r.append((t[k] - mean) / sd)
        src.append("prior")
    if "e_offset" in free:
        if "e_offset" in prior.terms:
            mean, sd = prior.terms["e_offset"]
            r += [float(v) for v in (offsets - mean) / sd]
            src += ["prior"] * offsets.size
        elif prior.rest_elevation is not None:
            mean, sd = prior.rest_elevation
            for off, e_rest in zip(offsets, rest, strict=True):
                if math.isfinite(e_rest):  # true elevation at rest = reading + offset
                    r.append((e_rest + off - mean) / sd)
                    src.append("prior")
    if prior.consistency and ({"J_e", "J_lambda"} & set(free)):
        sd = 0.5 * jp_anchor
        # the arm's travel inertia at e = 0 is its elevation inertia plus the head's own
        r.append((t["J_lambda"] - t["J_e"] - t["J_p"]) / sd)
        # ... and the turning arm's travel inertia stays positive, with margin, at any e
        # (a lower bound of J(e) over e: sin^2 e <= 1 and |sin 2e| <= 1, see hw.model)
        gap = (t["J_lambda"] - t["k_cf"] * (t["J_e"] + abs(t["J_xz"]))
               - TRAVEL_MARGIN * t["J_p"])
        r.append(min(gap, 0.0) / (PENALTY_SCALE * jp_anchor))
        src += ["consistency", "consistency"]
    return r, src


#: Typical scale of the linear-scale parameters, so that their sensitivities
#: compare with a relative change of a log-scale one.
LINEAR_SCALE = {"e_offset": 0.1, "k_pitch": 0.01, "d_p": 0.01, "d_e": 0.05, "d_lambda": 0.05,
                "c_p": 0.005, "c_e": 0.01, "c_lambda": 0.01, "k_elev": 0.1,
                "k_cf": 0.1, "Kf2": 0.01, "J_xz": 0.02, "p_tilt": 0.02,
                "k_rev": 0.1, "k_flap": 0.005}


def z_scale(free: tuple[str, ...], linear: frozenset[str]) -> np.ndarray:
    """Scale of each fitting coordinate (1 for log-scale parameters), (nf,)."""
    return np.array([LINEAR_SCALE.get(k.split("@")[0], 1.0) if k.split("@")[0] in linear
                     else 1.0 for k in free])


def weakest(info: np.ndarray, free: tuple[str, ...], linear: frozenset[str] | None = None,
            n: int = 3) -> list[str]:
    """The parameters of the least informed direction of ``info`` (nf, nf), largest first."""
    from ident.problem import LINEAR

    scale = z_scale(free, LINEAR if linear is None else linear)
    m = info * np.outer(scale, scale)
    if not np.all(np.isfinite(m)):
        return list(free[:n])
    ev, evec = np.linalg.eigh(m)
    v = evec[:, 0]
    top = np.argsort(-np.abs(v))[:n]
    return [free[i] for i in top if abs(v[i]) > 0.1]


def manoeuvres(names: list[str]) -> str:
    """The manoeuvres that pin ``names``, joined for a message."""
    return "; ".join(dict.fromkeys(f"{manoeuvre_of(k)} (for {k})" for k in names))
