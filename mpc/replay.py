"""Closed-loop replay: a rig log of a known controller, flown again on a model.

A log of the lab's LQR (eq. 17-19) or LQR with integral action (eq. 20, 40)
holds the references the rig was given and the closed loop's answer. The
same controller, designed through :mod:`mpc.baseline` with the log's Q, R
and the Vs0 the group used, is run against the logged references on a plant
model from the logged initial state; the fit % of the simulated against the
logged signals says how well the model predicts the closed loop, which is
what an MPC-vs-LQR comparison on that model rests on.

Two checks come first, on the log alone (:func:`command_check`): the
designed gains applied to the logged states, references and integral states
must give the logged commands Vs_tilde and Vd, and the integral of the
logged tracking error must give the logged integral states. That confirms
the gain structure, the sign conventions and Vs0 before the plant is asked
anything.

The rig's head starts resting on the table; the model has no table, so the
replay adds one (:class:`TablePlant`): an inelastic stop at the logged rest
elevation.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hw import model
from hw import params as hwp
from hw.errors import ConfigError, LogFormatError
from hw.log import Log
from hw.params import RigParams
from hw.references import REF_NAMES, Profile, References
from hw.sim import MEAS_NAMES, PLANT_DT, NativePlant, RunConfig, run_loop
from mpc import baseline
from mpc.envelope import unshaped

#: The group's hover sum voltage (the 17 Oct 2020 KSteinsland logs' Vs_tilde = Vs - 7.5 V).
VS0_KSTEINSLAND = 7.5
#: Signals scored by the replay: the encoder angles, the travel rate and the commands.
SCORED = ("p", "e", "lambda", "lambda_dot", "Vs", "Vd")
CONTROLLERS = ("lqr", "lqri")

_QR_NAME = re.compile(r"Q-([0-9.eE+-]+(?:,[0-9.eE+-]+)*)-R-([0-9.eE+-]+(?:,[0-9.eE+-]+)*)")


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float:
    """NRMSE fit %, ``100 (1 - ||y - yhat|| / ||y - mean y||)`` of two (N,) signals."""
    den = float(np.linalg.norm(y - np.mean(y)))
    return 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / max(den, 1e-300))


def weights_from_name(name: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(Q, R) diagonal matrices from a file name such as ``...-Q-100,1,10-R-1,1.mat``.

    None when the name holds no ``Q-...-R-...`` part.
    """
    m = _QR_NAME.search(Path(name).name)
    if m is None:
        return None
    try:
        q = [float(v) for v in m.group(1).split(",")]
        r = [float(v) for v in m.group(2).split(",")]
    except ValueError:
        return None
    return np.diag(q), np.diag(r)


def parse_weights(text: str, what: str) -> np.ndarray:
    """A diagonal weight matrix from ``"100,1,10"`` (the diagonal); ConfigError otherwise."""
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected comma-separated numbers "
                          f"(the diagonal)") from None
    if not vals:
        raise ConfigError(f"{what} {text!r}: empty")
    return np.diag(vals)


def group_design(vs0: float = VS0_KSTEINSLAND, base: str | RigParams = "report_2019") -> RigParams:
    """The design model of a lab group: ``base`` (Table 1) with Kf from eq. (7b) at ``vs0``.

    The group measured its own hover voltage and took Kf = (2 m_p g l_h -
    m_c g l_c) / (Vs0 l_h) with the report's geometry and point-mass
    inertias, so K1 = Kf l_p / J_p and K2 = Kf l_h / J_e follow (eq. 5).
    The base must have linear thrust (Kf2 = 0) and no elevation spring,
    as eq. (7b) assumes.
    """
    b = hwp.resolve(base)
    if b.Kf2 != 0.0 or b.k_elev != 0.0:
        raise ConfigError(f"design {b.name}: eq. (7b) rescales a linear-thrust model without "
                          f"an elevation spring (Kf2 = {b.Kf2}, k_elev = {b.k_elev}); give "
                          f"such a design or leave out the hover voltage")
    kf = hwp.kf_from_hover(vs0, l_c=b.l_c, l_h=b.l_h, m_p=b.m_p, m_c=b.m_c, g=b.g)
    return b.with_(Kf=kf, name=f"{b.name} (Kf at Vs0 {vs0:g} V)")


def make_controller(kind: str, design: RigParams, Q=None, R=None):
    """The report's LQR (``"lqr"``) or LQR+I (``"lqri"``) on ``design`` at the plant rate."""
    # the group's law alone: their Simulink model shaped no reference and logged the
    # command before the amplifier's clamp (mpc.envelope.unshaped)
    if kind == "lqr":
        return unshaped(baseline.LQR(design, baseline.Q_REPORT if Q is None else Q,
                                     baseline.R_REPORT if R is None else R, dt=PLANT_DT))
    if kind == "lqri":
        return unshaped(baseline.LQRI(design, baseline.Q_REPORT_I if Q is None else Q,
                                      baseline.R_REPORT if R is None else R, dt=PLANT_DT))
    raise ConfigError(f"unknown controller {kind!r}; choose one of {CONTROLLERS}")


def controller_kind(log: Log) -> str:
    """``"lqri"`` when the log holds the integral states gamma and zeta, else ``"lqr"``."""
    return "lqri" if ("gamma" in log and "zeta" in log) else "lqr"


def _law_inputs(log: Log) -> np.ndarray:
    """w = [meas (6); r (4)] of every sample, (N, 10), from the logged signals."""
    missing = [s for s in MEAS_NAMES if s not in log]
    if missing:
        raise LogFormatError(f"{log.meta.get('source', '<log>')}: a replay needs the encoder "
                             f"signals and their rates; missing {missing}")
    cols = [log[s] for s in MEAS_NAMES]
    cols += [log[s] if s in log else np.zeros(log.n) for s in REF_NAMES]
    return np.column_stack(cols)


@dataclass(frozen=True)
class CommandCheck:
    """The designed law applied to the logged states against the logged commands.

    rms, max_abs: (2,) V over [Vs, Vd]; spread: (2,) the std of the logged
    commands, V; integral_rms: (2,) rad, the integral of the logged tracking
    error (the law's own integrator) against the logged gamma, zeta (NaN for
    an LQR log).
    """

    rms: np.ndarray
    max_abs: np.ndarray
    spread: np.ndarray
    integral_rms: np.ndarray

    @property
    def rel(self) -> np.ndarray:
        """rms / spread: 0 is an exact reproduction, 1 no better than a constant."""
        return self.rms / np.maximum(self.spread, 1e-12)

    def as_dict(self) -> dict:
        d = {"rms_V": {"Vs": float(self.rms[0]), "Vd": float(self.rms[1])},
             "max_abs_V": {"Vs": float(self.max_abs[0]), "Vd": float(self.max_abs[1])},
             "logged_std_V": {"Vs": float(self.spread[0]), "Vd": float(self.spread[1])}}
        if np.all(np.isfinite(self.integral_rms)):
            d["integral_rms"] = {"gamma": float(self.integral_rms[0]),
                                 "zeta": float(self.integral_rms[1])}
        return d


def command_check(log: Log, controller) -> CommandCheck:
    """Apply ``controller``'s law to the logged states and references (see module doc).

    For an LQR+I the logged integral states gamma, zeta are the controller
    state; the law's own forward-Euler integral of the logged error is
    compared with them as well.
    """
    for s in ("Vs", "Vd"):
        if s not in log:
            raise LogFormatError(f"{log.meta.get('source', '<log>')}: no logged command {s!r}")
    law = controller.linear_law()
    w = _law_inputs(log)
    v = w @ law.D.T + law.v0
    nz = law.A.shape[0]
    integ = np.full(2, np.nan)
    if nz:
        if not ("gamma" in log and "zeta" in log):
            raise LogFormatError(f"{log.meta.get('source', '<log>')}: an LQR+I check needs the "
                                 f"logged integral states gamma and zeta")
        z_log = np.column_stack([log["gamma"], log["zeta"]])
        v = v + z_log @ law.C.T
        # z+ = A z + B w from z = 0: the running sum of B w (A = I)
        z_own = np.vstack([np.zeros((1, nz)), np.cumsum(w @ law.B.T, axis=0)[:-1]])
        integ = np.sqrt(np.mean((z_own - z_log) ** 2, axis=0))
    y = np.column_stack([log["Vs"], log["Vd"]])
    err = v - y
    return CommandCheck(np.sqrt(np.mean(err**2, axis=0)), np.max(np.abs(err), axis=0),
                        y.std(axis=0), integ)


class TablePlant:
    """A stepper (see :class:`hw.sim.NativePlant`) with the table under the head.

    After every step the true elevation is held at or above ``e_table``
    (rad, true), and a head that reaches it stops (an inelastic contact:
    the downward rate is removed), as the rig's head resting on the table.
    """

    def __init__(self, params: RigParams, e_table: float):
        self._inner = NativePlant(params)
        self.nx = self._inner.nx
        self.e_table = float(e_table)

    def start(self, x0: np.ndarray) -> None:
        self._inner.start(x0)

    def state(self) -> np.ndarray:
        return self._inner.state()

    def sensed(self) -> np.ndarray:
        return self._inner.sensed()

    def xdot(self, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        return self._inner.xdot(u, d)

    def step(self, u: np.ndarray, d: np.ndarray) -> None:
        self._inner.step(u, d)
        x = self._inner.state()
        if x[model.State.E] < self.e_table:
            x[model.State.E] = self.e_table
            x[model.State.E_DOT] = max(float(x[model.State.E_DOT]), 0.0)


def logged_references(log: Log) -> References:
    """The log's references as profiles (linear interpolation between samples)."""
    t = tuple(float(v) for v in log.t - log.t[0])

    def prof(name: str) -> Profile:
        if name not in log:
            return Profile()
        return Profile((("table", t, tuple(float(v) for v in log[name])),))

    return References(p=prof("p_ref"), e_dot=prof("e_dot_ref"), lam=prof("lambda_ref"),
                      e=prof("e_ref"))


def rest_elevation(log: Log) -> float:
    """The encoder elevation of the head resting on the table: the log's lowest, rad."""
    return float(np.min(log["e"]))


def table1_for(log: Log) -> RigParams:
    """The report's Table 1 plant in the log's encoder convention.

    Table 1's e_offset (-31 deg) is the true elevation of the head on the
    table for encoders that read 0 there; a log whose group already
    subtracted an offset reads ``rest_elevation(log)`` there instead, so the
    offset is shifted to keep the report's -31 deg at the table.
    """
    t1 = hwp.preset("report_2019")
    return t1.with_(e_offset=t1.e_offset - rest_elevation(log), name="report_2019")


@dataclass(frozen=True)
class ReplayResult:
    """The simulated closed loop against the logged one.

    fit: {signal: fit %} over :data:`SCORED`; sim: the simulated Log (plant
    rate, canonical names); check: the command check of the same design;
    n: samples compared.
    """

    name: str
    controller: str
    plant: str
    design: str
    fit: dict[str, float]
    check: CommandCheck
    sim: Log = field(repr=False)
    n: int

    def as_dict(self) -> dict:
        return {"log": self.name, "controller": self.controller, "plant": self.plant,
                "design": self.design, "fit_percent": dict(self.fit), "samples": self.n,
                "command_check": self.check.as_dict()}


def replay(log: Log, plant: RigParams, controller, *, kind: str = "",
           design_name: str = "") -> ReplayResult:
    """Run ``controller`` on ``plant`` against the log's references from its initial state.

    The run starts from the first logged sample (angles; the head at rest)
    and lasts as long as the log. Raises LogFormatError when the log lacks
    the signals or does not start at rest on the table.
    """
    src = str(log.meta.get("source", "<log>"))
    w = _law_inputs(log)
    if abs(log.dt - PLANT_DT) > 1e-9:
        raise LogFormatError(f"{src}: sample time {log.dt:g} s; a replay runs at the rig's "
                             f"{PLANT_DT} s")
    e_rest = rest_elevation(log)
    # at rest: the head on the table and the angles still over the first 0.1 s (the
    # logged rates are filter outputs that may still ring from the encoders' zeroing)
    # (still: within three encoder counts of 1.5e-3 rad; the rig's logs move by two)
    still = np.ptp(w[:50, [0, 2, 4]], axis=0).max() < 5e-3
    if log["e"][0] > e_rest + 0.01 or not still:
        raise LogFormatError(f"{src}: the log does not start at rest on the table (e[0] = "
                             f"{log['e'][0]:.3f} rad, lowest {e_rest:.3f} rad); a replay "
                             f"starts from rest")
    cfg = RunConfig(duration=log.n * PLANT_DT, references=logged_references(log),
                    e0=float(log["e"][0]), p0=float(log["p"][0]),
                    lambda0=float(log["lambda"][0]), name=f"replay:{Path(src).name}")
    stepper = TablePlant(plant, e_rest + plant.e_offset)
    sim = run_loop(stepper, plant, controller, cfg)
    n = min(sim.n, log.n)
    fit = {}
    for s in SCORED:
        if s in log:
            fit[s] = fit_percent(log[s][:n], sim[s][:n])
    check = command_check(log, controller)
    return ReplayResult(src, kind or type(controller).__name__, plant.name, design_name, fit,
                        check, sim, int(n))


def plant_for(spec: str, log: Log) -> RigParams:
    """The plant of a replay: a TOML or preset; ``report_2019`` in the log's convention.

    See :func:`table1_for`: the report's Table 1 keeps its -31 deg at the
    table whatever offset the group's encoders already carry.
    """
    if spec == "report_2019":
        return table1_for(log)
    return hwp.resolve(spec)


def plot(log: Log, res: ReplayResult, path) -> None:
    """Logged against replayed pitch, elevation, travel rate and commands (PNG)."""
    from matplotlib.figure import Figure

    from hw.files import save_figure

    sim, n = res.sim, res.n
    rows = (("p", "pitch [rad]"), ("e", "elevation (encoder) [rad]"),
            ("lambda_dot", "travel rate [rad/s]"), ("Vs", "Vs [V]"), ("Vd", "Vd [V]"))
    fig = Figure(figsize=(10, 11))
    axes = fig.subplots(len(rows), 1, sharex=True)
    for ax, (s, label) in zip(axes, rows, strict=True):
        ax.plot(log.t[:n] - log.t[0], log[s][:n], "k", lw=0.8, label="logged")
        ax.plot(sim.t[:n], sim[s][:n], "tab:blue", lw=0.8,
                label=f"replay ({res.fit.get(s, float('nan')):.0f} %)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(f"{Path(res.name).name}: {res.controller} on {res.plant}")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    save_figure(fig, path, dpi=90)


def replay_log(log: Log, plant: str | RigParams, *, kind: str | None = None, Q=None, R=None,
               vs0: float | None = None, design: str | RigParams = "report_2019"
               ) -> ReplayResult:
    """:func:`replay` of a log of the group's own design, everything else from the log.

    ``kind`` defaults to :func:`controller_kind`; Q and R to the file name's
    (:func:`weights_from_name`); ``vs0`` to the layout's; the design is
    :func:`group_design` of ``design``. ``plant`` is a RigParams or a spec for
    :func:`plant_for`. Raises ConfigError when Q, R or Vs0 are neither given
    nor in the log.
    """
    src = str(log.meta.get("source", "<log>"))
    kind = kind or controller_kind(log)
    named = weights_from_name(src)
    Q = Q if Q is not None else (named[0] if named else None)
    R = R if R is not None else (named[1] if named else None)
    if Q is None or R is None:
        raise ConfigError(f"{src}: no Q-...-R-... in the file name; give Q and R (--Q, --R)")
    vs0 = vs0 if vs0 is not None else log.meta.get("vs0_used_by_source")
    if vs0 is None:
        raise ConfigError(f"{src}: the layout names no Vs0; give it (--vs0)")
    des = group_design(float(vs0), design)
    ctrl = make_controller(kind, des, Q, R)
    pl = plant if isinstance(plant, RigParams) else plant_for(plant, log)
    return replay(log, pl, ctrl, kind=kind, design_name=des.name)
