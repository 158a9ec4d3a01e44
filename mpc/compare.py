"""Run the scenarios: the MPC and the LQR baseline on the same plant and inputs."""

from __future__ import annotations

from dataclasses import dataclass, field

from hw.log import Log
from hw.params import RigParams
from hw.sim import run
from mpc.baseline import LQRI
from mpc.controller import MpcController
from mpc.design import Mode, MpcConfig
from mpc.metrics import RunMetrics, score
from mpc.scenarios import Loop, Scenario, plant_for
from mpc.travel import TravelLQR

MPC, LQR = "MPC", "LQR"


@dataclass(frozen=True)
class ScenarioResult:
    """Both controllers' metrics (and logs) for one scenario.

    metrics: {"MPC": RunMetrics, "LQR": RunMetrics}, empty when skipped;
    mpc_timing: :meth:`mpc.controller.MpcStats.summary` of the MPC run;
    note: why the scenario was skipped, or "".
    """

    scenario: Scenario
    plant: str
    metrics: dict[str, RunMetrics] = field(default_factory=dict)
    mpc_timing: dict = field(default_factory=dict)
    logs: dict[str, Log] = field(default_factory=dict)
    lqr_name: str = ""
    note: str = ""

    @property
    def skipped(self) -> bool:
        return not self.metrics

    def primary_iae(self, ctrl: str) -> float:
        return self.metrics[ctrl].iae[self.scenario.channels[0][0]]


def _estimators(name: str | None, design: RigParams, seed: int):
    """(estimator, imu) for one run, or (None, None); raises ImportError when the
    estimation package is not there."""
    if name is None:
        return None, None
    from estimation.factory import make_estimator

    return make_estimator(name, design, seed=seed, fast=True)


def controllers(sc: Scenario, design: RigParams, cfg: MpcConfig | None = None,
                c_code: tuple[str, ...] = ()):
    """(MPC, LQR baseline) of a scenario, both designed on ``design``.

    ``c_code``: which of them run as exported C ("mpc-c", "lqri-c"; see
    :mod:`mpc.cexport`); in the travel loop "lqri-c" is its inner LQR+I.
    """
    base = cfg or MpcConfig()
    if sc.loop == Loop.TRAVEL:
        mcfg = MpcConfig(**{**base.__dict__, "mode": Mode.TRAVEL, "Q": None})
        mpc, lqr = MpcController(design, mcfg), TravelLQR(design, p_lim=mcfg.p_max)
    else:
        mcfg = MpcConfig(**{**base.__dict__, "mode": Mode.PITCH_ERATE})
        mpc, lqr = MpcController(design, mcfg), LQRI(design)
    if c_code:
        from mpc.cexport.factory import c_controller

        if "mpc-c" in c_code:
            mpc = c_controller("mpc-c", design, mcfg)
            mpc.cfg = mcfg  # the scores read the limits from it
        if "lqri-c" in c_code:
            if isinstance(lqr, TravelLQR):
                lqr.inner = c_controller("lqri-c", design)
            else:
                lqr = c_controller("lqri-c", design)
    return mpc, lqr


def run_scenario(sc: Scenario, design: RigParams, other: RigParams,
                 cfg: MpcConfig | None = None, c_code: tuple[str, ...] = ()) -> ScenarioResult:
    """Run ``sc`` with both controllers; ``other`` is the mismatched plant."""
    plant = plant_for(sc, design, other)
    # the encoder offset is a calibration read off the rig at rest, not a model
    # parameter to get wrong: the controllers know the plant's (the MPC needs
    # it for the true elevation of its soft limit; the LQR does not use it)
    design = design.with_(e_offset=plant.e_offset)
    mpc, lqr = controllers(sc, design, cfg, c_code)
    rc = sc.run_config(plant)
    metrics, logs = {}, {}
    for name, ctrl in ((MPC, mpc), (LQR, lqr)):
        try:
            est, imu = _estimators(sc.estimator, design, sc.seed)
        except ImportError as exc:
            return ScenarioResult(sc, plant.name, lqr_name=type(lqr).__name__,
                                  note=f"skipped: estimator {sc.estimator!r} unavailable ({exc})")
        log = run(plant, ctrl, rc, estimator=est, imu=imu)
        logs[name] = log
        metrics[name] = score(log, plant, sc.channels, mpc.cfg.p_max, mpc.cfg.e_limits)
    return ScenarioResult(sc, plant.name, metrics=metrics, mpc_timing=mpc.stats().summary(),
                          logs=logs, lqr_name=type(lqr).__name__)


def run_all(scenarios, design: RigParams, other: RigParams, cfg: MpcConfig | None = None,
            progress=None, c_code: tuple[str, ...] = ()) -> list[ScenarioResult]:
    """Run every scenario in order; ``progress(i, n, name)`` is called before each."""
    out = []
    for i, sc in enumerate(scenarios):
        if progress is not None:
            progress(i, len(scenarios), sc.name)
        out.append(run_scenario(sc, design, other, cfg, c_code))
    return out
