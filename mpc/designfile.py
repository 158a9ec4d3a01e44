"""A controller design as the lab's tasks vary it, from a TOML file or options, and its gains
as a MATLAB ``.mat`` file.

The design file (all tables optional; every key has the default shown)::

    params = "heli_3_10"        # parameters designed on: a preset or a TOML path
                                # (relative to this file); default: the plant's
    [pd]                        # PD pitch by pole placement (eq. 8-11)
    poles = [-2.0, -2.0]        # rad/s; a conjugate pair as strings: ["-2+1j", "-2-1j"]
    elevation_pole = 1.2        # rad/s, triple pole of the PID elevation loop
    [lqr]                       # eq. (17-19), x = [p, p_dot, e_dot]
    Q = [100.0, 1.0, 40.0]      # the diagonal, or a full 3 x 3 matrix
    R = [1.0, 1.0]              # the diagonal, or a full 2 x 2 matrix
    [lqri]                      # eq. (20), x = [p, p_dot, e_dot, gamma, zeta]
    Q = [100.0, 1.0, 40.0, 1.0, 100.0]
    R = [1.0, 1.0]
    [mpc]                       # mpc.design.MpcConfig
    design = "present"          # or "lean" (mpc.design.LEAN: its own blocks, so
                                # no horizon or block with it)
    horizon = 1.5               # s (sets n_blocks = horizon / (block dt))
    block = 25                  # loop steps of 2 ms per move block
    Q = [100.0, 1.0, 40.0, 1.0, 100.0]   # per second, on [x; gamma]
    R = [1.0, 1.0]
    p_max = 0.5                 # rad, soft pitch limit
    soft_weight = 3000.0

:func:`write_mat` stores every design's matrices (``pd``, ``lqr``, ``lqri``,
``mpc`` structures) in a MATLAB 5 ``.mat`` file that ``load`` reads in MATLAB
or Octave.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hw import params as hparams
from hw.errors import ConfigError
from hw.files import atomic_path
from hw.sim import PLANT_DT
from mpc import baseline
from mpc.design import DESIGNS, MpcConfig, build, config_for, weights

#: The variable that marks a ``.mat`` written here (and so safe to overwrite).
MARK = "helilab_design"
TABLES = ("pd", "lqr", "lqri", "mpc")
_KEYS = {"pd": {"poles", "elevation_pole"}, "lqr": {"Q", "R"}, "lqri": {"Q", "R"},
         "mpc": {"design", "horizon", "block", "Q", "R", "p_max", "soft_weight"}}


@dataclass(frozen=True)
class Design:
    """The design choices of every controller; None means the controller's default.

    pd_poles (2,) complex rad/s; elevation_pole rad/s; lqr_Q (3, 3), lqr_R (2, 2);
    lqri_Q (5, 5), lqri_R (2, 2); mpc: the :class:`MpcConfig` field changes
    (``block``, ``n_blocks``, ``Q``, ``R``, ``p_max``, ``soft_weight``), and ``design``,
    the name of the design they change (:data:`mpc.design.DESIGNS`).
    """

    params: str | None = None
    pd_poles: tuple[complex, complex] = (-2.0, -2.0)
    elevation_pole: float = 1.2
    lqr_Q: np.ndarray = field(default_factory=lambda: baseline.Q_REPORT.copy())
    lqr_R: np.ndarray = field(default_factory=lambda: baseline.R_REPORT.copy())
    lqri_Q: np.ndarray = field(default_factory=lambda: baseline.Q_REPORT_I.copy())
    lqri_R: np.ndarray = field(default_factory=lambda: baseline.R_REPORT.copy())
    mpc: dict = field(default_factory=dict)
    source: str = "<options>"

    def mpc_config(self, dt: float = PLANT_DT, **base) -> MpcConfig:
        """The MPC's configuration: ``base`` fields, then this design's changes."""
        ch = dict(self.mpc)
        name = ch.pop("design", "present")
        if name != "present" and ({"horizon", "block"} & set(ch)):
            raise ConfigError(f"{self.source}: [mpc] horizon and block set the present "
                              f"design's uniform blocks; design {name!r} has its own")
        cfg = config_for(name, dt=dt, **base)
        horizon = ch.pop("horizon", None)
        cfg = replace(cfg, **ch)
        if horizon is not None:
            n = int(round(horizon / (cfg.block * cfg.dt)))
            if n < 1:
                raise ConfigError(f"{self.source}: MPC horizon {horizon} s is shorter than one "
                                  f"block ({cfg.block} x {cfg.dt * 1e3:g} ms)")
            cfg = replace(cfg, n_blocks=n)
        return cfg


def matrix(value, n: int, what: str) -> np.ndarray:
    """An (n, n) weight from a diagonal list (n,) or a full nested list (n, n)."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be {n} numbers or an {n} x {n} matrix, "
                          f"got {value!r}") from None
    if a.shape == (n,):
        a = np.diag(a)
    if a.shape != (n, n) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{what} must be {n} finite numbers (the diagonal) or an {n} x {n} "
                          f"matrix, got shape {a.shape}")
    return a


def poles(value, what: str) -> tuple[complex, complex]:
    """Two poles from numbers or strings such as ``"-2+1j"``, rad/s."""
    try:
        ps = tuple(complex(str(v).replace(" ", "")) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be two poles such as [-2, -2] or "
                          f"['-2+1j', '-2-1j'], got {value!r}") from None
    if len(ps) != 2 or not all(math.isfinite(abs(p)) for p in ps):
        raise ConfigError(f"{what} must be two finite poles, got {value!r}")
    if any(p.real >= 0 for p in ps):
        raise ConfigError(f"{what} must lie in the left half-plane (real part < 0), got "
                          f"{value!r}")
    return ps[0], ps[1]


def from_mapping(d: dict, source: str = "<mapping>", base: Design | None = None) -> Design:
    """A :class:`Design` from a parsed TOML table (unknown keys are errors)."""
    des = base or Design(source=source)
    unknown = set(d) - set(TABLES) - {"params"}
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {sorted(unknown)} (expected params, "
                          f"{', '.join(f'[{t}]' for t in TABLES)})")
    for t in TABLES:
        tab = d.get(t, {})
        if not isinstance(tab, dict):
            raise ConfigError(f"{source}: {t} must be a table [{t}]")
        bad = set(tab) - _KEYS[t]
        if bad:
            raise ConfigError(f"{source}: [{t}] has unknown key(s) {sorted(bad)} "
                              f"(expected {sorted(_KEYS[t])})")
    ch: dict = {"source": source}
    if "params" in d:
        p = str(d["params"])
        rel = Path(source).parent / p
        ch["params"] = str(rel) if Path(source).exists() and rel.exists() else p
    pd, lq, li, mp = (d.get(t, {}) for t in TABLES)
    if "poles" in pd:
        ch["pd_poles"] = poles(pd["poles"], f"{source}: [pd] poles")
    if "elevation_pole" in pd:
        ch["elevation_pole"] = _positive(pd["elevation_pole"], f"{source}: [pd] elevation_pole")
    for tab, name, n in ((lq, "lqr", 3), (li, "lqri", 5)):
        if "Q" in tab:
            ch[f"{name}_Q"] = matrix(tab["Q"], n, f"{source}: [{name}] Q")
        if "R" in tab:
            ch[f"{name}_R"] = matrix(tab["R"], 2, f"{source}: [{name}] R")
    m = dict(des.mpc)
    if "design" in mp:
        if mp["design"] not in DESIGNS:
            raise ConfigError(f"{source}: [mpc] design must be one of {', '.join(DESIGNS)}, "
                              f"got {mp['design']!r}")
        m["design"] = mp["design"]
    for k in ("horizon", "p_max", "soft_weight"):
        if k in mp:
            m[k] = _positive(mp[k], f"{source}: [mpc] {k}")
    if "block" in mp:
        if isinstance(mp["block"], bool) or not isinstance(mp["block"], int) or mp["block"] < 1:
            raise ConfigError(f"{source}: [mpc] block must be an integer >= 1, got "
                              f"{mp['block']!r}")
        m["block"] = mp["block"]
    if "Q" in mp:
        # 5 x 5 in the pitch mode, 7 x 7 in the travel mode: the size is checked by the build
        n = len(mp["Q"]) if isinstance(mp["Q"], (list, tuple)) else 0
        m["Q"] = matrix(mp["Q"], n, f"{source}: [mpc] Q")
    if "R" in mp:
        m["R"] = matrix(mp["R"], 2, f"{source}: [mpc] R")
    ch["mpc"] = m
    return replace(des, **ch)


def _positive(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 \
            or not math.isfinite(v):
        raise ConfigError(f"{what} must be a finite number > 0, got {v!r}")
    return float(v)


def load(path: str | os.PathLike) -> Design:
    """Read a design TOML (see the module doc)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: design file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return from_mapping(data, str(path))


def is_design_file(spec: str | os.PathLike | None) -> bool:
    """True for a TOML file holding design tables rather than rig parameters."""
    if spec is None or not str(spec).endswith(".toml") or not Path(spec).is_file():
        return False
    try:
        data = tomllib.loads(Path(spec).read_text())
    except (tomllib.TOMLDecodeError, OSError, UnicodeDecodeError):
        return False
    return bool(set(data) & set(TABLES)) or set(data) == {"params"}


# --- the gains ---------------------------------------------------------------------------

def gains(des: Design, rig: hparams.RigParams, dt: float = PLANT_DT) -> dict:
    """Every controller's designed matrices, MATLAB-ready (nested dicts become structs).

    pd: K_pp (V/rad), K_pd (V s/rad), elevation K_ep, K_ed, K_ei; lqr/lqri: K (2, n), F (2, 2),
    P, A, B, C, Q, R; mpc: the lifted block model A, B, the block costs Qb, Sb, Rb,
    terminal P, the unconstrained gain K (2, nz), the target map and the horizon.
    """
    try:
        return _gains(des, rig, dt)
    except ConfigError as exc:
        if str(exc).startswith(des.source):
            raise
        raise ConfigError(f"{des.source}: {exc}") from None


def _gains(des: Design, rig: hparams.RigParams, dt: float) -> dict:
    pd = baseline.PDPitch(rig, poles=des.pd_poles, elevation_pole=des.elevation_pole, dt=dt)
    out: dict = {
        "params": rig.name, "Vs0": rig.Vs0, "dt": dt,
        "pd": {"K_pp": pd.k_pp, "K_pd": pd.k_pd, "K_ep": pd.k_ep, "K_ed": pd.k_ed,
               "K_ei": pd.k_ei, "poles": np.array(des.pd_poles, dtype=complex),
               "elevation_pole": des.elevation_pole},
    }
    for name, fn, q, r in (("lqr", baseline.lqr_design, des.lqr_Q, des.lqr_R),
                           ("lqri", baseline.lqri_design, des.lqri_Q, des.lqri_R)):
        d = fn(rig, q, r)
        out[name] = {"K": d.K, "F": d.F, "P": d.P, "A": d.A, "B": d.B, "C": d.C,
                     "Q": np.asarray(q, float), "R": np.asarray(r, float)}
    cfg = des.mpc_config(dt)
    pred = build(rig, cfg)
    q, r = weights(cfg)
    out["mpc"] = {"A": pred.A, "B": pred.B, "Qb": pred.Qb, "Sb": pred.Sb, "Rb": pred.Rb,
                  "P": pred.P, "K": pred.K, "target": pred.target, "Q": q, "R": r,
                  "block": cfg.block, "n_blocks": cfg.n_blocks, "horizon_s": cfg.horizon,
                  "blocks": np.array(cfg.block_lengths(), float),
                  "p_max": cfg.p_max, "soft_weight": cfg.soft_weight}
    return out


def mat_path_for(toml_path: str | os.PathLike) -> Path:
    """The ``.mat`` beside a design TOML: ``lab/design.toml`` -> ``lab/design.mat``."""
    return Path(toml_path).with_suffix(".mat")


def write_mat(path: str | os.PathLike, data: dict, source: str) -> Path:
    """Write ``data`` (from :func:`gains`) as a MATLAB 5 ``.mat``, atomically.

    Refuses (ConfigError) to replace a ``.mat`` that helilab did not write
    (one without the ``helilab_design`` variable).
    """
    import scipy.io

    path = Path(path)
    if path.exists():
        try:
            theirs = scipy.io.whosmat(path)
        except (ValueError, OSError, TypeError, NotImplementedError):
            theirs = []
        if MARK not in {w[0] for w in theirs}:
            raise ConfigError(f"{path}: exists and was not written by helilab; not "
                              f"overwriting it (move it away or choose another design file)")
    with atomic_path(path) as tmp:
        scipy.io.savemat(tmp, {MARK: f"helilab design from {source}", **data},
                         oned_as="column", do_compression=True)
    return path


# --- command-line options ----------------------------------------------------------------

def _floats(text: str) -> list[float]:
    import argparse

    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") \
            from None


def add_arguments(ap) -> None:
    """The design options of ``heli-sim`` (they override a ``--design`` TOML)."""
    g = ap.add_argument_group(
        "design (override the --design TOML; write negative values as --pd-poles=-2,-2)")
    g.add_argument("--pd-poles", metavar="P1,P2", type=lambda s: s.split(","),
                   help="PD pitch poles, rad/s, e.g. -2,-2 or -2+1j,-2-1j (default -2,-2)")
    g.add_argument("--elevation-pole", type=float, metavar="RAD_S",
                   help="triple pole of the PD run's elevation loop, rad/s (default 1.2)")
    g.add_argument("--lqr-q", type=_floats, metavar="Q1,Q2,Q3",
                   help="LQR Q diagonal on [p, p_dot, e_dot] (default 100,1,40)")
    g.add_argument("--lqr-r", type=_floats, metavar="R1,R2",
                   help="LQR R diagonal on [Vs_tilde, Vd] (default 1,1)")
    g.add_argument("--lqri-q", type=_floats, metavar="Q1,...,Q5",
                   help="LQR+I Q diagonal on [p, p_dot, e_dot, gamma, zeta] "
                        "(default 100,1,40,1,100)")
    g.add_argument("--lqri-r", type=_floats, metavar="R1,R2", help="LQR+I R diagonal (default 1,1)")
    g.add_argument("--mpc-design", choices=DESIGNS,
                   help="MPC design: present or lean (mpc.design.LEAN; default present)")
    g.add_argument("--mpc-horizon", type=float, metavar="S",
                   help=f"MPC prediction horizon, s (default {MpcConfig().horizon:g})")
    g.add_argument("--mpc-block", type=int, metavar="STEPS",
                   help=f"MPC move-blocking length, loop steps (default {MpcConfig.block})")
    g.add_argument("--mpc-q", type=_floats, metavar="Q1,...",
                   help="MPC Q diagonal on [x; gamma] (5 values; 7 for travel-mpc)")
    g.add_argument("--mpc-r", type=_floats, metavar="R1,R2", help="MPC R diagonal (default 1,1)")


def from_args(args, design_spec: str | None) -> Design:
    """The design of ``--design`` (when it is a design TOML) with the options laid over it."""
    des = load(design_spec) if is_design_file(design_spec) else Design()
    tabs: dict = {t: {} for t in TABLES}
    pairs = (("pd", "poles", args.pd_poles), ("pd", "elevation_pole", args.elevation_pole),
             ("lqr", "Q", args.lqr_q), ("lqr", "R", args.lqr_r),
             ("lqri", "Q", args.lqri_q), ("lqri", "R", args.lqri_r),
             ("mpc", "design", args.mpc_design),
             ("mpc", "horizon", args.mpc_horizon), ("mpc", "block", args.mpc_block),
             ("mpc", "Q", args.mpc_q), ("mpc", "R", args.mpc_r))
    for tab, key, val in pairs:
        if val is not None:
            tabs[tab][key] = val
    if not any(tabs.values()):
        return des
    return from_mapping(tabs, "command line", base=des)


def controller_kwargs(des: Design, name: str) -> dict:
    """Constructor arguments of controller ``name`` (:data:`mpc.simcli.CONTROLLERS`)."""
    if name == "pd":
        return {"poles": des.pd_poles, "elevation_pole": des.elevation_pole}
    if name == "lqr":
        return {"Q": des.lqr_Q, "R": des.lqr_R}
    if name == "lqri":
        return {"Q": des.lqri_Q, "R": des.lqri_R}
    return {}
