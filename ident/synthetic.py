"""A synthetic rig that differs from the report, and the demo logs it makes.

The rig (:func:`synthetic_rig`) has the heli 3-10 geometry but Kf = 0.13 N/V
(the report's eq. 7b gives 0.142), inertias 10-20 % above the point-mass
values of Table 1, viscous and Coulomb friction, a 0.15 s motor lag, a pitch
restoring torque and an elevation offset of -0.5 rad. Its logs are made the
way the lab makes them: a stabilizing feedback (pitch PD, elevation PD,
travel P; written here, so that ``ident`` needs nothing from ``mpc``) flies
the rig through reference steps plus a designed random-phase multisine on
both voltages; the commands are logged before the per-motor clamp; the
logged rates are the rig block's 50/(s+50) derivatives (from ``hw.sim``);
Gaussian encoder noise is added to the logged angles.
"""

from __future__ import annotations

import math

import numpy as np

from hw import sim
from hw.log import Log
from hw.params import RigParams, point_mass_inertias, preset

#: Encoder angle noise of the synthetic logs, rad (the rig's encoders resolve ~1.5e-3 rad).
NOISE_RAD = 1.0e-3


def synthetic_rig(*, friction: bool = True) -> RigParams:
    """The synthetic truth (see module doc); ``friction=False`` drops the Coulomb terms."""
    geo = preset("heli_3_10")
    jp, je, jl = point_mass_inertias(geo.l_c, geo.l_h, geo.l_p, geo.m_p, geo.m_c)
    return geo.with_(Kf=0.13, J_p=1.2 * jp, J_e=1.1 * je, J_lambda=1.15 * jl,
                     e_offset=-0.5, d_p=0.02, d_e=0.08, d_lambda=0.12, tau_m=0.15,
                     k_pitch=0.04, c_p=0.004 if friction else 0.0,
                     c_e=0.02 if friction else 0.0, c_lambda=0.01 if friction else 0.0,
                     k_cf=1.0,
                     # without its stops: the excitation flights dip below the table, and
                     # the fit identifies no contact (it cuts the samples on the table)
                     k_stop=0.0,
                     name="synthetic")


def _multisine(t: np.ndarray, rng: np.random.Generator, f_lo: float, f_hi: float,
               n: int, amp: float) -> np.ndarray:
    """Random-phase multisine, log-spaced frequencies, RMS ``amp``."""
    f = np.geomspace(f_lo, f_hi, n)
    ph = rng.uniform(0, 2 * math.pi, n)
    s = np.sin(2 * math.pi * f[None, :] * t[:, None] + ph[None, :]).sum(axis=1)
    return amp * s / np.sqrt(n / 2.0)


class ExcitationFlight:
    """Stabilizing feedback plus designed excitation (a :class:`hw.sim.Controller`).

    Pitch PD to a pitch reference from a travel P loop, elevation PD around
    the hover voltage of a nominal guess (the controller does not know the
    truth), and a multisine on Vs and Vd. Gains are the report's order of
    magnitude (PD pitch poles ~ -3 rad/s).
    """

    dt = sim.PLANT_DT

    def __init__(self, duration: float, seed: int, vs_hover: float = 8.0):
        rng = np.random.default_rng(seed)
        self.t = np.arange(int(round(duration / self.dt)) + 1) * self.dt
        self.ex_vs = _multisine(self.t, rng, 0.1, 4.0, 12, 0.6)
        self.ex_vd = _multisine(self.t, rng, 0.1, 5.0, 14, 0.8)
        steps = rng.uniform(-0.25, 0.25, int(duration // 4) + 2)
        self.e_ref = steps[(self.t // 4).astype(int)]
        travel = rng.uniform(-0.6, 0.6, int(duration // 6) + 2)
        self.lam_ref = travel[(self.t // 6).astype(int)]
        self.vs_hover = vs_hover

    def reset(self) -> None:
        pass

    def step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        k = min(int(round(t / self.dt)), self.t.size - 1)
        p, pd, e, ed, lam, lamd = x[:6]
        p_ref = float(np.clip(0.6 * (self.lam_ref[k] - lam) - 0.8 * lamd, -0.4, 0.4))
        vd = 8.0 * (p_ref - p) - 2.5 * pd + self.ex_vd[k]
        vs = self.vs_hover + 10.0 * (self.e_ref[k] - e) - 6.0 * ed + self.ex_vs[k]
        return np.array([(vs - vd) / 2.0, (vs + vd) / 2.0])


def make_log(params: RigParams | None = None, *, duration: float = 30.0, seed: int = 0,
             noise: float = NOISE_RAD) -> Log:
    """One synthetic rig log, (duration / 2 ms) samples, canonical signal names.

    Starts in hover (true elevation 0). ``noise`` is the std of the Gaussian
    encoder noise added to p, e, lambda, rad (0 = noise-free).
    """
    params = params or synthetic_rig()
    ctl = ExcitationFlight(duration, seed)
    cfg = sim.RunConfig(duration=duration, e0=-params.e_offset, seed=seed,
                        name=f"synthetic-{seed}")
    log = sim.run(params, ctl, cfg)
    rng = np.random.default_rng(10_000 + seed)
    sig = dict(log.signals)
    for k in ("p", "e", "lambda"):
        sig[k] = sig[k] + noise * rng.standard_normal(log.n)
    meta = dict(log.meta) | {"source": f"synthetic:{seed}", "rig": params.name,
                             "noise_rad": noise, "truth": params.as_dict()}
    return Log(log.t, sig, dict(log.units), meta)


def demo_logs(n: int, *, duration: float = 30.0, seed: int = 0) -> list[Log]:
    """``n`` logs of :func:`synthetic_rig` with seeds ``seed``, ``seed + 1``, ..."""
    truth = synthetic_rig()
    return [make_log(truth, duration=duration, seed=seed + i) for i in range(n)]


def write_demo_logs(out_dir, n: int = 3, *, duration: float = 30.0,
                    seed: int = 0) -> list:
    """Write :func:`demo_logs` as ``synthetic-<seed>.npz`` files; their paths.

    Each file is written atomically (see :func:`hw.log.save`); the folder is created.
    """
    from pathlib import Path

    from hw import log as hwlog

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, lg in enumerate(demo_logs(n, duration=duration, seed=seed), start=seed):
        path = out / f"synthetic-{i}.npz"
        hwlog.save(lg, path)
        paths.append(path)
    return paths
