"""The comparison scenarios: what is run, on which plant, against which controllers.

Each :class:`Scenario` runs the MPC and the LQR baseline on the nonlinear
plant (:func:`hw.sim.run`) with the same references, disturbance, initial
state and seed. The pitch/elevation-rate scenarios compare the MPC with the
report's LQR+I (eq. 20); the travel scenarios compare the travel MPC with
:class:`mpc.travel.TravelLQR`. Both controllers are designed on the same
design parameters; the plant may differ (``mismatch``, ``thrust_bias``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from hw import references as R
from hw.errors import ConfigError
from hw.params import RigParams
from hw.sim import Disturbance, RunConfig

#: The report's pitch step, 17.2 degrees (section 3.2, fig. 7-9).
REPORT_PITCH_STEP = math.radians(17.2)


class Loop(IntEnum):
    """Which pair of controllers a scenario compares."""

    PITCH_ERATE = 0  # MPC (pitch/elevation-rate mode) vs LQR+I
    TRAVEL = 1  # travel MPC vs LQR+I inside a travel loop


class PlantKind(IntEnum):
    """Which plant a scenario runs on."""

    DESIGN = 0  # the design parameters themselves
    OTHER = 1  # the comparison's other parameter set (identified or perturbed)
    THRUST_BIAS = 2  # the design with 10 % less thrust per volt


@dataclass(frozen=True)
class Scenario:
    """One comparison run.

    channels: (state signal, reference signal) pairs whose errors are scored;
    the first is the primary one (overshoot, settling time). expect_active:
    whether the scenario is meant to drive a limit (clamp or soft limit).
    """

    name: str
    title: str
    loop: Loop
    duration: float
    references: R.References
    channels: tuple[tuple[str, str], ...]
    plant: PlantKind = PlantKind.DESIGN
    disturbance: Disturbance | None = None
    estimator: str | None = None  # estimation.factory name, None = encoders
    expect_active: bool = False
    seed: int = 0

    def run_config(self, plant: RigParams) -> RunConfig:
        """Start at hover (true elevation 0), as the report's step tests do."""
        return RunConfig(duration=self.duration, references=self.references,
                         e0=-plant.e_offset, disturbance=self.disturbance, seed=self.seed,
                         name=self.name)


_PE = (("x_p", "p_ref"), ("x_e_dot", "e_dot_ref"))
_TR = (("x_lambda", "lambda_ref"), ("x_e_dot", "e_dot_ref"))


def _all() -> tuple[Scenario, ...]:
    p172 = REPORT_PITCH_STEP
    return (
        Scenario("pitch_step", "Report pitch step, 17.2 deg", Loop.PITCH_ERATE, 6.0,
                 R.References(p=R.step(p172, 0.5)), _PE),
        Scenario("erate_steps", "Elevation-rate steps +-0.1 rad/s", Loop.PITCH_ERATE, 9.0,
                 R.References(e_dot=R.step(0.1, 0.5) + R.step(-0.2, 3.5) + R.step(0.1, 6.5)),
                 (("x_e_dot", "e_dot_ref"), ("x_p", "p_ref"))),
        Scenario("pitch_large", "Large pitch steps +-0.45 rad (motor clamp)", Loop.PITCH_ERATE,
                 8.0, R.References(p=R.step(0.45, 0.5) + R.step(-0.9, 4.0)), _PE,
                 expect_active=True),
        Scenario("pitch_erate_large", "Pitch 0.45 rad with elevation-rate 0.3 rad/s",
                 Loop.PITCH_ERATE, 8.0,
                 R.References(p=R.step(0.45, 0.5) + R.step(-0.45, 4.0),
                              e_dot=R.step(0.3, 0.5) + R.step(-0.3, 2.0)), _PE,
                 expect_active=True),
        Scenario("travel_step", "Travel step 1 rad", Loop.TRAVEL, 10.0,
                 R.References(lam=R.step(1.0, 0.5)), _TR),
        Scenario("travel_large", "Travel step 3 rad (pitch limit)", Loop.TRAVEL, 12.0,
                 R.References(lam=R.step(3.0, 0.5)), _TR, expect_active=True),
        Scenario("mismatch", "Plant parameters differ from the design", Loop.PITCH_ERATE,
                 8.0, R.References(p=R.step(p172, 0.5), e_dot=R.step(0.1, 4.0) + R.step(-0.1, 6.0)),
                 _PE, plant=PlantKind.OTHER),
        Scenario("mismatch_large", "Mismatched plant, large pitch steps", Loop.PITCH_ERATE,
                 8.0, R.References(p=R.step(0.45, 0.5) + R.step(-0.9, 4.0)), _PE,
                 plant=PlantKind.OTHER, expect_active=True),
        Scenario("thrust_bias", "Thrust bias: plant Kf 10 % low, pitch torque 0.01 N m",
                 Loop.PITCH_ERATE, 30.0, R.References(p=R.step(p172, 0.5)), _PE,
                 plant=PlantKind.THRUST_BIAS,
                 disturbance=Disturbance(pitch=R.constant(0.01))),
        Scenario("disturbance", "Disturbance torques: pitch 0.02 N m, elevation -0.15 N m",
                 Loop.PITCH_ERATE, 10.0, R.References(p=R.step(0.2, 0.5)), _PE,
                 disturbance=Disturbance(pitch=R.step(0.02, 3.0) + R.step(-0.02, 6.0),
                                         elevation=R.step(-0.15, 4.5) + R.step(0.15, 8.0))),
        Scenario("kalman", "Kalman filter with IMU noise in the loop", Loop.PITCH_ERATE, 8.0,
                 R.References(p=R.step(p172, 0.5), e_dot=R.step(0.1, 4.0) + R.step(-0.1, 6.0)),
                 _PE, estimator="kalman", seed=3),
    )


SCENARIOS: dict[str, Scenario] = {s.name: s for s in _all()}


def select(spec: str) -> list[Scenario]:
    """Scenarios named in a comma-separated ``spec``, or ``"all"``."""
    if spec.strip() == "all":
        return list(SCENARIOS.values())
    out = []
    for nm in (s.strip() for s in spec.split(",")):
        if nm not in SCENARIOS:
            raise ConfigError(f"unknown scenario {nm!r}; choose from all, "
                              f"{', '.join(SCENARIOS)}")
        out.append(SCENARIOS[nm])
    if not out:
        raise ConfigError("no scenario selected")
    return out


def perturbed(design: RigParams) -> RigParams:
    """The documented stand-in for identified parameters when none are given.

    Kf -8 %, J_p +15 %, J_e +5 %, J_lambda +10 %, and the damping Table 1
    leaves out (d_p 0.02, d_e 0.08, d_lambda 0.12 N m s/rad): the size of the
    differences an identification on the rig logs finds against Table 1.
    """
    return design.with_(Kf=design.Kf * 0.92, J_p=design.J_p * 1.15, J_e=design.J_e * 1.05,
                        J_lambda=design.J_lambda * 1.10,
                        d_p=0.02, d_e=0.08, d_lambda=0.12,
                        name=f"{design.name}+perturbed")


def plant_for(sc: Scenario, design: RigParams, other: RigParams) -> RigParams:
    """The plant of scenario ``sc``."""
    if sc.plant == PlantKind.OTHER:
        return other
    if sc.plant == PlantKind.THRUST_BIAS:
        return design.with_(Kf=design.Kf * 0.9, name=f"{design.name}-Kf10%")
    return design
