"""The exported design as C tables: ``heli_ctrl_dims.h`` and ``heli_ctrl_data.c``.

Every number the C runtime (``heli_ctrl.c``) uses is read here from the
Python controller and estimator objects themselves (the law of
:class:`mpc.baseline.LQRI`, the QP matrices of :class:`mpc.qp.CondensedQp`,
the gains of :class:`estimation.kalman.FixedGainFilter`), never recomputed,
so the C and the Python controller cannot drift apart. Floats are written
with ``repr`` (shortest round-trip form): the C tables hold the same doubles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hw.errors import ConfigError
from hw.sim import PLANT_DT, rate_filter_coeffs

CTRL_LINEAR, CTRL_MPC = 0, 1
EST_NONE, EST_KALMAN = 0, 1
KF_GAP, KF_PERIODIC, KF_TV = 0, 1, 2
#: Row kinds of the MPC's constraint rows (heli_ctrl.c): which tunable gives l0/u0.
ROW_FIXED, ROW_MOTOR, ROW_P_LO, ROW_P_HI, ROW_E_LO, ROW_E_HI = range(6)


@dataclass
class Tables:
    """Dimensions (macros), scalars and arrays of one export."""

    dims: dict[str, int] = field(default_factory=dict)
    scalars: dict[str, float | int] = field(default_factory=dict)
    ints: dict[str, list[int]] = field(default_factory=dict)  # inline int arrays
    arrays: dict[str, np.ndarray] = field(default_factory=dict)  # double tables
    int_arrays: dict[str, np.ndarray] = field(default_factory=dict)  # int tables
    bias: np.ndarray = field(default_factory=lambda: np.zeros(6))  # IMU bias gyro, acc
    env: np.ndarray = field(default_factory=lambda: np.zeros(0))  # reference envelope
    hold: tuple[float, float] = (0.0, 0.0)  # the guard's hold time and its slack, s


def _common(t: Tables, design, dt: float) -> None:
    c, wc = rate_filter_coeffs()
    t.scalars.update(dt=dt, Vs0=design.Vs0, v_min=design.v_min, v_max=design.v_max,
                     e_offset=design.e_offset, rate_c=c, rate_wc=wc)


def linear_tables(t: Tables, ctrl) -> None:
    """The :class:`hw.sim.LinearLaw` of a baseline controller (PD, LQR, LQR+I)."""
    law = ctrl.linear_law()
    nz = law.A.shape[0]
    t.dims["HELI_LAW_NZ"] = nz
    t.scalars["ctrl_kind"] = CTRL_LINEAR
    for name, m in (("law_A", law.A), ("law_B", law.B), ("law_C", law.C), ("law_D", law.D),
                    ("law_v0", law.v0)):
        t.arrays[name] = np.asarray(m, float)


def mpc_tables(t: Tables, ctrl) -> None:
    """The condensed QP of :class:`mpc.controller.MpcController` and its surroundings."""
    qp, pred, cfg, lay = ctrl.qp, ctrl.pred, ctrl.cfg, ctrl.qp.layout
    if len(ctrl._idx) > 5:
        raise ConfigError(f"the C MPC handles up to 5 states, got {len(ctrl._idx)}")
    nu = 2 * lay.n_blocks
    t.dims.update(HELI_MPC_N=lay.n, HELI_MPC_M=lay.m, HELI_MPC_NC=lay.nc,
                  HELI_MPC_NX=pred.nx, HELI_MPC_NB=lay.n_blocks, HELI_MPC_NPI=lay.n_pi,
                  HELI_MPC_N_SOFT=int(qp.soft_rows.size),
                  HELI_MPC_N_SLACK=int(qp.slack_rows.size),
                  HELI_MPC_HAS_E=int(cfg.e_limits is not None))
    e_lo, e_hi = cfg.e_limits if cfg.e_limits is not None else (0.0, 0.0)
    t.scalars.update(ctrl_kind=CTRL_MPC, mode=int(cfg.mode), e_dot_index=pred.e_dot_index,
                     p_index=pred.p_index, pi_e0=lay.pi_e0, pi_edot=lay.pi_edot,
                     pi_pref=lay.pi_pref, pi_uref=lay.pi_uref, pi_uprev=lay.pi_uprev,
                     p_max=cfg.p_max, e_min=e_lo, e_max=e_hi, mpc_dt=ctrl.dt)
    # MpcController._diverging: the slack variables in rad (CondensedQp.slack) against
    # the room between the soft limits and the rig's stops (divergence_limits)
    design = ctrl.design
    t.scalars.update(slack_p=lay.slack_p, slack_e=lay.slack_e,
                     slack_scale=1.0 / cfg.soft_weight, p_stop=design.p_stop,
                     e_stop_low=design.e_stop_low, e_stop_high=design.e_stop_high)
    t.ints.update(idx=list(ctrl._idx) + [0] * (5 - len(ctrl._idx)), trk=list(ctrl._trk),
                  ch=list(ctrl._ch))
    t.arrays.update(target=pred.target, K=pred.K, F=qp.F, Gl=qp.Gl, Gu=qp.Gu, l0=qp.l0,
                    u0=qp.u0, q0=qp.q0, Eu=qp.Eu, Fu=qp.Fu, U_unc=qp.U_unc,
                    block_t=ctrl._t_blocks)  # the plan fallback's block starts (non-uniform)
    if qp.F.shape != (nu, lay.nc):
        raise ConfigError(f"QP linear-term map must be ({nu}, {lay.nc}), got {qp.F.shape}")
    kinds = _row_kinds(qp, cfg)
    t.int_arrays.update(row_kind=kinds, soft_rows=qp.soft_rows.astype(int),
                        slack_rows=qp.slack_rows.astype(int))


def _row_kinds(qp, cfg) -> np.ndarray:
    """Row kind of every QP row, checked against the QP's own bounds.

    mpc.qp adds the motor rows first, then per pitch point a lower and an
    upper row, then per elevation point a lower and an upper row.
    """
    m = qp.A.shape[0]
    kinds = np.zeros(m, int)
    kinds[qp.layout.motor_rows] = ROW_MOTOR
    soft = qp.soft_rows
    n_p = 2 * len(cfg.pitch_points())
    kinds[soft[:n_p:2]], kinds[soft[1:n_p:2]] = ROW_P_LO, ROW_P_HI
    kinds[soft[n_p::2]], kinds[soft[n_p + 1::2]] = ROW_E_LO, ROW_E_HI
    # rebuild l0/u0 as the C does and insist on bit equality: a layout change in
    # mpc.qp must fail here, not give a C controller with other limits
    pred = qp.pred
    half = 0.5 * pred.Vs0
    lo, hi = qp.l0.copy(), qp.u0.copy()
    lo[kinds == ROW_MOTOR], hi[kinds == ROW_MOTOR] = pred.v_min - half, pred.v_max - half
    lo[kinds == ROW_P_LO], hi[kinds == ROW_P_HI] = -cfg.p_max, cfg.p_max
    if cfg.e_limits is not None:
        lo[kinds == ROW_E_LO], hi[kinds == ROW_E_HI] = cfg.e_limits
    if not (np.array_equal(lo, qp.l0) and np.array_equal(hi, qp.u0)):
        raise ConfigError("the QP's row layout is not the one the C runtime expects "
                          "(motor rows, then pitch and elevation soft rows in pairs)")
    return kinds


def kalman_tables(t: Tables, est) -> None:
    """The filter of :class:`estimation.estimators.KalmanEstimator` and its IMU conversion."""
    from estimation.kalman import FixedGainFilter

    model, f = est.model, est.filter
    t.scalars.update(est_kind=EST_KALMAN, l_h=est.design.l_h)
    t.arrays.update(kf_A=model.A, kf_B=model.B, kf_C=model.C, kf_Q=model.Q, kf_R=model.R)
    t.bias = np.concatenate([est.bias.gyro, est.bias.acc])
    if isinstance(f, FixedGainFilter):
        t.scalars["kf_kind"] = KF_PERIODIC if f._phase_mode else KF_GAP
        t.dims["HELI_KF_G"] = f._gains.shape[0]
        t.arrays.update(kf_gains=f._gains, kf_H=f._H, kf_Hp=f._Hp)
    else:
        t.scalars["kf_kind"] = KF_TV
        t.dims["HELI_KF_HAS_TV"] = 1
        t.arrays["kf_P0"] = f._P0
    if model.dt != PLANT_DT:
        raise ConfigError(f"the C filter runs at the loop period {PLANT_DT} s, got {model.dt}")


def shape_tables(t: Tables, ctrl) -> None:
    """The entrance and exit of ``ctrl`` (heli_shape.c): the envelope it shapes its
    reference with (:mod:`mpc.envelope`) and the bad-sample hold (:mod:`mpc.guard`).

    The envelope is the vector the Python controller itself uses: the compiled
    law's ``ref_env`` for the baseline laws, the MPC's own copy; a law without
    shaping (:func:`mpc.envelope.unshaped`) exports the open envelope (+-inf).
    """
    from mpc import guard
    from mpc.envelope import N_ENV, OPEN, shape_reference

    law = getattr(ctrl, "law", None)
    if law is not None and hasattr(law, "ref_env"):
        if law.ref_shape is None:
            env = OPEN.as_vector()
        elif law.ref_shape is not shape_reference:
            raise ConfigError(f"the C controller shapes references with "
                              f"mpc.envelope.shape_reference only, got {law.ref_shape!r}")
        else:
            env = law.ref_env
    else:
        env = getattr(ctrl, "_env", None)
    env = np.asarray(env, float)
    if env.shape != (N_ENV,) or np.any(np.isnan(env)):
        raise ConfigError(f"the reference envelope must be {N_ENV} numbers (inf: no bound), "
                          f"got {env}")
    t.env = env
    hold = getattr(ctrl, "_hold", None)
    t.hold = (float(hold.hold_s if hold is not None else guard.HOLD_S), float(guard.HOLD_TOL))


def shape_defines() -> list[str]:
    """The layouts heli_shape.c indexes, from the Python enums and the envelope's fields."""
    from dataclasses import fields

    from hw.references import Ref
    from hw.sim import Meas
    from mpc.envelope import N_ENV, Envelope

    lines = [f"#define HELI_N_ENV {N_ENV}"]
    lines += [f"#define HELI_ENV_{f.name.upper()} {i}" for i, f in enumerate(fields(Envelope))]
    lines += [f"#define HELI_REF_{r.name} {int(r)}" for r in Ref]
    lines += [f"#define HELI_MEAS_{m.name} {int(m)}" for m in Meas]
    return lines


def _c_env(v: float) -> str:
    """A double of the envelope: +-inf as C99's INFINITY (no bound)."""
    return ("-INFINITY" if v < 0 else "INFINITY") if np.isinf(v) else _c(v)


DIM_NAMES = ("HELI_LAW_NZ", "HELI_MPC_N", "HELI_MPC_M", "HELI_MPC_NC", "HELI_MPC_NX",
             "HELI_MPC_NB", "HELI_MPC_NPI", "HELI_MPC_N_SOFT", "HELI_MPC_N_SLACK",
             "HELI_MPC_HAS_E", "HELI_KF_G", "HELI_KF_HAS_TV")
POINTERS = ("law_A", "law_B", "law_C", "law_D", "law_v0", "target", "K", "F", "Gl", "Gu",
            "l0", "u0", "q0", "Eu", "Fu", "U_unc", "block_t", "row_kind", "soft_rows", "slack_rows",
            "kf_A", "kf_B", "kf_C", "kf_Q", "kf_R", "kf_P0", "kf_gains", "kf_H", "kf_Hp")
SCALARS = ("ctrl_kind", "est_kind", "dt", "Vs0", "v_min", "v_max", "e_offset", "rate_c",
           "rate_wc", "mode", "e_dot_index", "p_index", "pi_e0", "pi_edot", "pi_pref",
           "pi_uref", "pi_uprev", "p_max", "e_min", "e_max", "mpc_dt", "slack_p", "slack_e",
           "slack_scale", "p_stop", "e_stop_low", "e_stop_high", "kf_kind", "l_h")


def build_tables(design, ctrl, est=None) -> Tables:
    """Tables of controller ``ctrl`` (a baseline law or an MPC) behind ``est`` (or none)."""
    from mpc.controller import MpcController

    t = Tables()
    t.scalars.update(est_kind=EST_NONE)
    _common(t, design, ctrl.dt)
    if isinstance(ctrl, MpcController):
        mpc_tables(t, ctrl)
    elif hasattr(ctrl, "linear_law"):
        linear_tables(t, ctrl)
    else:
        raise ConfigError(f"no C form for controller {type(ctrl).__name__}")
    if est is not None:
        kalman_tables(t, est)
    shape_tables(t, ctrl)
    for name, arr in t.arrays.items():
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"exported table {name} has non-finite entries")
    return t


def _c(v: float) -> str:
    r = repr(float(v))
    return r if ("." in r or "e" in r or "n" in r) else r + ".0"


def dims_header(t: Tables) -> str:
    lines = ["/* Sizes of this export (generated by mpc.cexport). */",
             "#ifndef HELI_CTRL_DIMS_H", "#define HELI_CTRL_DIMS_H"]
    lines += [f"#define {n} {int(t.dims.get(n, 0))}" for n in DIM_NAMES]
    lines += shape_defines()
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def data_source(t: Tables, provenance: str) -> str:
    """``heli_ctrl_data.c``: the tables and the ``heli_ctrl_data`` instance."""
    out = ["/* The designed controller's numbers (generated by mpc.cexport).",
           f" * {provenance}", " */", "#include <math.h> /* INFINITY */", "",
           '#include "heli_ctrl.h"', ""]
    for name, arr in t.arrays.items():
        flat = np.asarray(arr, float).reshape(-1)  # row-major, as the C indexes it
        body = ",\n  ".join(", ".join(_c(v) for v in flat[i:i + 4])
                            for i in range(0, flat.size, 4))
        out.append(f"static const double t_{name}[{flat.size}] = {{\n  {body}\n}};")
    for name, arr in t.int_arrays.items():
        flat = np.asarray(arr, int).reshape(-1)
        vals = ", ".join(str(int(v)) for v in flat) if flat.size else "0"
        out.append(f"static const int t_{name}[{max(flat.size, 1)}] = {{{vals}}};")
    out.append("")
    out.append("const heli_ctrl_data_t heli_ctrl_data = {")
    for name in SCALARS:
        v = t.scalars.get(name, 0)
        out.append(f"  .{name} = {_c(v) if isinstance(v, float) else int(v)},")
    for name, vals in t.ints.items():
        out.append(f"  .{name} = {{{', '.join(str(int(v)) for v in vals)}}},")
    out.append(f"  .bias = {{{', '.join(_c(v) for v in t.bias)}}},")
    out.append(f"  .shape = {{.env = {{{', '.join(_c_env(v) for v in t.env)}}}, "
               f".hold_s = {_c(t.hold[0])}, .hold_tol = {_c(t.hold[1])}}},")
    for name in POINTERS:
        if name in t.arrays or name in t.int_arrays:
            out.append(f"  .{name} = t_{name},")
    out.append("};")
    return "\n".join(out) + "\n"
