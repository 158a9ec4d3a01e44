"""The FMU's variables: names, value references, units, causality.

One table shared by the exporter (modelDescription.xml, heli_config.h), the
checker and :mod:`hw.fmuplant`, so the value references are written once.

Value references::

    0-5      outputs   p, p_dot, e, e_dot, lambda, lambda_dot  (e = e_true - e_offset)
    10-11    inputs    Vf, Vb  (commanded; clamped to [v_min, v_max] inside the model)
    20-22    inputs    tau_p, tau_e, tau_lambda  (disturbance torques, N m)
    30-35    outputs   imu_gx, imu_gy, imu_gz, imu_ax, imu_ay, imu_az  (noise-free IMU,
                       hw.imu.imu_function: body rates rad/s, specific force m/s^2)
    100-198  parameters, every RigParams field in hw.model.THETA_FIELDS order
    199      parameter h_max, the largest RK4 sub-step inside doStep
    200-207  states x_p ... x_lambda_dot (, x_vf, x_vb): true angles and rates
    300-307  their derivatives der(x_...)
    999      time (FMI 3.0 only, the independent variable)
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from hw import model
from hw.imu import IMU_NAMES, IMU_UNITS
from hw.params import FIELD_INFO

MODEL_IDENTIFIER = "heli"

VR_Y = 0
VR_U = 10
VR_D = 20
VR_IMU = 30
VR_THETA = 100
VR_HMAX = 199
VR_X = 200
VR_DX = 300
VR_TIME = 999  # FMI 3 only: the independent variable

#: Default largest RK4 sub-step in doStep: the Python simulator's step.
H_MAX_DEFAULT = 0.002


class Out(IntEnum):
    """Index of each output in the FMU's output vector (value reference OUTPUT_VRS[index])."""

    P = 0
    P_DOT = 1
    E = 2  # encoder elevation e_true - e_offset
    E_DOT = 3
    LAMBDA = 4
    LAMBDA_DOT = 5
    IMU_GX = 6  # body rates (inverse of eq. 22), rad/s
    IMU_GY = 7
    IMU_GZ = 8
    IMU_AX = 9  # specific force (eq. 24 plus the head's acceleration), m/s^2
    IMU_AY = 10
    IMU_AZ = 11


OUTPUTS = (
    ("p", "rad", "pitch angle"),
    ("p_dot", "rad/s", "pitch rate"),
    ("e", "rad", "encoder elevation: true elevation x_e minus e_offset"),
    ("e_dot", "rad/s", "elevation rate"),
    ("lambda", "rad", "travel angle"),
    ("lambda_dot", "rad/s", "travel rate"),
)
IMU_MEANING = ("body angular rate about x (along the arm)", "body angular rate about y",
               "body angular rate about z (down at hover)",
               "specific force along body x (along the arm)", "specific force along body y",
               "specific force along body z (down at hover)")
#: The IMU outputs: hw.imu's names and units, noise- and bias-free.
IMU_OUTPUTS = tuple((nm, unit, f"noise-free IMU: {m}")
                    for nm, unit, m in zip(IMU_NAMES, IMU_UNITS, IMU_MEANING, strict=True))
#: Value reference of each output, in Out order: encoder outputs, then the IMU.
OUTPUT_VRS = (tuple(VR_Y + i for i in range(len(OUTPUTS)))
              + tuple(VR_IMU + i for i in range(len(IMU_OUTPUTS))))
N_OUT = len(OUTPUT_VRS)
INPUTS = (
    ("Vf", "V", "commanded front motor voltage (clamped to [v_min, v_max])"),
    ("Vb", "V", "commanded back motor voltage (clamped to [v_min, v_max])"),
)
DISTURBANCES = (
    ("tau_p", "N m", "external disturbance torque about the pitch axis"),
    ("tau_e", "N m", "external disturbance torque about the elevation axis"),
    ("tau_lambda", "N m", "external disturbance torque about the travel axis"),
)
STATE_MEANING = ("true pitch", "true pitch rate", "true elevation", "true elevation rate",
                 "travel", "travel rate", "effective front motor voltage (lag state)",
                 "effective back motor voltage (lag state)")


@dataclass(frozen=True)
class Variable:
    """One scalar variable of the FMU."""

    name: str
    vr: int
    causality: str  # output | input | parameter | local
    variability: str  # continuous | tunable | fixed
    unit: str
    description: str
    start: float | None = None
    initial: str | None = None  # exact | calculated | None (default)
    derivative_of: int | None = None  # 1-based index of the state
    min: float | None = None  # the range a parameter may be set within (FMI min/max)
    max: float | None = None


#: FMI min/max of each constraint rule of :data:`hw.params.FIELD_INFO`. FMI's bounds are
#: inclusive, so "> 0" gets the smallest positive normal double.
RULE_RANGE = {"pos": (2.2250738585072014e-308, None), "nonneg": (0.0, None),
              "angle": (-1.5707963267948966, 1.5707963267948966), "any": (None, None)}


def state_names(nx: int) -> list[str]:
    return [f"x_{model.STATE_NAMES[i]}" for i in range(nx)]


def variables(theta_start, x_start, h_max: float = H_MAX_DEFAULT) -> list[Variable]:
    """Every variable in modelDescription order (the 1-based index is position + 1)."""
    nx = len(x_start)
    out: list[Variable] = []
    for i, (nm, unit, desc) in enumerate(OUTPUTS):
        out.append(Variable(nm, VR_Y + i, "output", "continuous", unit, desc,
                            initial="calculated"))
    for i, (nm, unit, desc) in enumerate(IMU_OUTPUTS):
        out.append(Variable(nm, VR_IMU + i, "output", "continuous", unit, desc,
                            initial="calculated"))
    for i, (nm, unit, desc) in enumerate(INPUTS):
        out.append(Variable(nm, VR_U + i, "input", "continuous", unit, desc, start=0.0))
    for i, (nm, unit, desc) in enumerate(DISTURBANCES):
        out.append(Variable(nm, VR_D + i, "input", "continuous", unit, desc, start=0.0))
    for i, key in enumerate(model.THETA_FIELDS):
        unit, meaning, rule = FIELD_INFO[key]
        note = {"pos": " (> 0)", "nonneg": " (>= 0)", "angle": " (|x| < pi/2)"}.get(rule, "")
        if key == "tau_m" and nx == model.nx_of(False):
            # the lag is two states of the model: an FMU exported without them cannot
            # grow them at run time, so its tau_m is the constant 0, not a parameter
            out.append(Variable(key, VR_THETA + i, "local", "constant", unit,
                                meaning + "; constant 0 here: this FMU was exported without "
                                "the motor-lag states (export with tau_m > 0 for them)",
                                start=0.0, initial="exact"))
            continue
        if key == "tau_m":
            note += "; stays > 0 (the lag states are fixed at export)"
        lo, hi = RULE_RANGE[rule]
        out.append(Variable(key, VR_THETA + i, "parameter", "tunable", unit, meaning + note,
                            start=float(theta_start[i]), initial="exact", min=lo, max=hi))
    out.append(Variable("h_max", VR_HMAX, "parameter", "fixed", "s",
                        "largest RK4 sub-step inside doStep (> 0)", start=float(h_max),
                        initial="exact", min=RULE_RANGE["pos"][0]))
    first_state = len(out) + 1
    for i, nm in enumerate(state_names(nx)):
        out.append(Variable(nm, VR_X + i, "local", "continuous", model.STATE_UNITS[i],
                            f"state: {STATE_MEANING[i]} (settable initial value)",
                            start=float(x_start[i]), initial="exact"))
    for i, nm in enumerate(state_names(nx)):
        unit = model.STATE_UNITS[i] + "/s" if model.STATE_UNITS[i] != "rad/s" else "rad/s^2"
        out.append(Variable(f"der({nm})", VR_DX + i, "local", "continuous", unit,
                            f"time derivative of {nm}", initial="calculated",
                            derivative_of=first_state + i))
    return out
