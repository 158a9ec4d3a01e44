"""Rig parameters, presets and their TOML form.

All values are SI: metres, kilograms, seconds, radians, volts, newtons.
Equation numbers refer to the 2019 TTK4115 lab report.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import asdict, dataclass, fields, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import tomli_w

from hw.errors import ConfigError
from hw.files import atomic_write_text  # noqa: F401  (re-exported for callers)

#: Field name -> (unit, one-line meaning, constraint). Constraint is one of
#: "pos" (> 0), "nonneg" (>= 0), "any" (finite), "angle" (|x| < pi/2).
FIELD_INFO: dict[str, tuple[str, str, str]] = {
    "g": ("m/s^2", "gravitational acceleration", "pos"),
    "l_c": ("m", "elevation axis to counterweight", "pos"),
    "l_h": ("m", "elevation axis to helicopter head", "pos"),
    "l_p": ("m", "pitch axis to each motor", "pos"),
    "m_p": ("kg", "mass of one motor with propeller", "pos"),
    "m_c": ("kg", "counterweight mass", "pos"),
    "Kf": ("N/V", "motor force constant", "pos"),
    "J_p": ("kg m^2", "moment of inertia about the pitch axis", "pos"),
    "J_e": ("kg m^2", "moment of inertia about the elevation axis", "pos"),
    "J_lambda": ("kg m^2", "moment of inertia about the travel axis", "pos"),
    "e_offset": ("rad", "encoder elevation = true elevation - e_offset", "angle"),
    "d_p": ("N m s/rad", "viscous damping, pitch", "nonneg"),
    "d_e": ("N m s/rad", "viscous damping, elevation", "nonneg"),
    "d_lambda": ("N m s/rad", "viscous damping, travel", "nonneg"),
    "v_min": ("V", "lower clamp of each motor voltage", "any"),
    "v_max": ("V", "upper clamp of each motor voltage", "any"),
    "tau_m": ("s", "first-order motor (thrust) lag; 0 = none", "nonneg"),
    "k_pitch": ("N m", "pitch restoring torque -k_pitch sin(p) (head CoM below the axis)", "any"),
    "c_p": ("N m", "Coulomb friction torque, pitch", "nonneg"),
    "c_e": ("N m", "Coulomb friction torque, elevation", "nonneg"),
    "c_lambda": ("N m", "Coulomb friction torque, travel", "nonneg"),
    "k_elev": ("N m", "elevation restoring torque -k_elev sin(e) (cables, counterweight off "
               "the arm line); 0 = none", "any"),
    "Kf2": ("N/V^2", "quadratic thrust term: each motor pushes Kf V + Kf2 V|V| (rotor "
            "thrust grows with the square of its speed); 0 = linear", "any"),
    "k_cf": ("1", "centrifugal and Coriolis coupling of the arm's travel rotation: "
             "1 = rigid arm of point masses, 0 = the report's eq. 2 without it", "nonneg"),
    "p_stop": ("rad", "pitch stops: the head's pitch stays within +-p_stop", "pos"),
    "e_stop_low": ("rad", "true elevation of the lower stop (the head on the table)", "angle"),
    "e_stop_high": ("rad", "true elevation of the upper stop", "angle"),
    "k_stop": ("1/(rad s^2)", "stiffness of the stops: contact acceleration k_stop pen^2 at a "
               "penetration pen (see hw.model.stop_accel); 0 = no stops", "nonneg"),
    "J_xz": ("kg m^2", "product of inertia of the arm in its elevation plane (masses off the "
             "arm line): a centrifugal torque k_cf J_xz cos(2e) lambda'^2 on the elevation; "
             "0 = none", "any"),
    "p_tilt": ("rad", "tilt of the rotors' thrust axis at a zero pitch reading: the thrust "
               "acts at pitch p + p_tilt on the elevation and travel; 0 = none", "angle"),
    "k_rev": ("1", "thrust of a propeller driven backwards (negative voltage) as a fraction "
              "of the forward thrust at the same |V|; 1 = symmetric (the report's eq. 1)",
              "nonneg"),
    "k_flap": ("s", "the rotors' flapping moment on the pitch: k_flap T v for a thrust T in an "
               "in-plane airspeed v = l_h cos(e) lambda' (the arm's travel); 0 = none", "any"),
}

#: The rig's elevation stops, rad: the true elevation stays within +-E_STOP.
E_STOP = 1.0

#: Keys written to and read from TOML, in this order (the foundation's list,
#: then the extended model terms).
TOML_KEYS: tuple[str, ...] = (
    "Kf", "J_p", "J_e", "J_lambda", "e_offset", "d_p", "d_e", "d_lambda",
    "l_c", "l_h", "l_p", "m_p", "m_c", "g", "v_min", "v_max",
    "tau_m", "k_pitch", "c_p", "c_e", "c_lambda", "k_elev", "Kf2", "k_cf",
    "p_stop", "e_stop_low", "e_stop_high", "k_stop", "J_xz", "p_tilt", "k_rev", "k_flap",
)


@dataclass(frozen=True)
class RigParams:
    """Physical parameters of one 3-DOF helicopter rig (SI units).

    Build with :func:`preset` or :func:`load`; every construction is
    validated, so an instance always holds finite, physical values.
    ``name`` is provenance only and does not enter the model.
    """

    l_c: float
    l_h: float
    l_p: float
    m_p: float
    m_c: float
    Kf: float
    J_p: float
    J_e: float
    J_lambda: float
    e_offset: float = 0.0
    d_p: float = 0.0
    d_e: float = 0.0
    d_lambda: float = 0.0
    v_min: float = -5.0
    v_max: float = 5.0
    tau_m: float = 0.0
    k_pitch: float = 0.0
    c_p: float = 0.0
    c_e: float = 0.0
    c_lambda: float = 0.0
    k_elev: float = 0.0
    Kf2: float = 0.0
    k_cf: float = 0.0
    g: float = 9.81
    name: str = "custom"
    # The mechanical stops (hw.model.stop_accel). Pitch: the real logs reach
    # |p| = 1.84 rad (Pederhly) and 1.39 rad (KSteinsland), so the stops lie beyond.
    # Elevation: the head rests on the table at about -31 deg true (lab report,
    # section 1.3: -0.541 rad), less one degree so that a rig at rest with the
    # report's offset starts clear of the contact. The upper stop is not reached in
    # any real log (the highest is 0.87 rad above the table, about +0.33 rad true).
    p_stop: float = 1.9
    e_stop_low: float = -0.56
    e_stop_high: float = 0.6
    k_stop: float = 2.0e4
    # The arm's geometry beyond the point masses on one line (see hw.model): both 0 in
    # the lab report's model.
    J_xz: float = 0.0
    p_tilt: float = 0.0
    # A fixed-pitch propeller spun backwards pushes far less than forwards (1: the report's
    # symmetric eq. 1).
    k_rev: float = 1.0
    # A rotor carried edgewise through the air by the arm's travel tilts its disc back
    # against the flow (blade flapping), a pitch moment with its thrust (0: the report's model).
    k_flap: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "name":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise ConfigError(f"RigParams.{f.name} must be a number, got {value!r}")
            value = float(value)
            object.__setattr__(self, f.name, value)
            rule = FIELD_INFO[f.name][2]
            if not math.isfinite(value):
                raise ConfigError(f"RigParams.{f.name} must be finite, got {value}")
            if rule == "pos" and value <= 0.0:
                raise ConfigError(f"RigParams.{f.name} must be > 0, got {value}")
            if rule == "nonneg" and value < 0.0:
                raise ConfigError(f"RigParams.{f.name} must be >= 0, got {value}")
            if rule == "angle" and abs(value) >= math.pi / 2:
                raise ConfigError(f"RigParams.{f.name} must lie in (-pi/2, pi/2) rad, got {value}")
        if self.v_min >= self.v_max:
            raise ConfigError(f"RigParams.v_min must be < v_max, got {self.v_min} >= {self.v_max}")
        if self.k_cf * (self.J_e * math.sin(E_STOP) ** 2 + abs(self.J_xz)) >= self.J_lambda:
            raise ConfigError(f"RigParams.k_cf: the travel inertia J_lambda - k_cf J_e sin^2 e "
                              f"+ k_cf J_xz sin 2e must stay positive up to the elevation stops "
                              f"(|e| < {E_STOP} rad), got k_cf={self.k_cf} with J_e={self.J_e}, "
                              f"J_xz={self.J_xz}, J_lambda={self.J_lambda}")
        if self.gravity_torque >= 0.0:
            raise ConfigError(
                "RigParams: the head must be heavier than the counterweight "
                f"(2 m_p l_h > m_c l_c), got 2*{self.m_p}*{self.l_h} <= {self.m_c}*{self.l_c}"
            )
        check_cross_rules(self)

    # -- derived constants (eq. 4-7) -------------------------------------------------
    @property
    def gravity_torque(self) -> float:
        """Net gravity torque about the elevation axis at e = 0, N m (eq. 2b).

        m_c g l_c - 2 m_p g l_h; negative, since the head outweighs the counterweight.
        """
        return self.g * (self.m_c * self.l_c - 2.0 * self.m_p * self.l_h)

    @cached_property
    def Kf_hover(self) -> float:
        """Thrust slope of each motor at the hover voltage Vs0/2, N/V.

        Equals Kf for the report's linear thrust; with Kf2 it is
        d(Kf v + Kf2 v|v|)/dv = Kf + Kf2 Vs0, the constant a linear design at
        hover must use (eq. 4 linearized about the operating point).
        """
        return self.Kf + self.Kf2 * self.Vs0

    @property
    def L1(self) -> float:
        """L1 = Kf l_p, N m / V (eq. 4a; Kf at hover, :attr:`Kf_hover`)."""
        return self.Kf_hover * self.l_p

    @property
    def L2(self) -> float:
        """L2 = Kf l_h, N m / V (eq. 4b; Kf at hover)."""
        return self.Kf_hover * self.l_h

    @property
    def L3(self) -> float:
        """L3 = Kf l_h, N m / V (eq. 4c; Kf at hover)."""
        return self.Kf_hover * self.l_h

    @cached_property
    def Vs0(self) -> float:
        """Hover sum voltage at p = e = 0, V (eq. 7a; with Kf2, the root of the thrust curve).

        Cached (the instance is frozen): controllers and estimators read it every step.
        """
        return float(self.hover_vs(-self.e_offset))

    @property
    def K1(self) -> float:
        """K1 = L1 / J_p, rad / (V s^2) (eq. 5a)."""
        return self.L1 / self.J_p

    @property
    def K2(self) -> float:
        """K2 = L2 / J_e, rad / (V s^2) (eq. 5b)."""
        return self.L2 / self.J_e

    @property
    def K3(self) -> float:
        """K3 = Vs0 L3 / J_lambda, 1/s^2 (eq. 5c)."""
        return self.Vs0 * self.L3 / self.J_lambda

    def hover_vs(self, e_encoder=0.0, p=0.0, travel_rate=0.0):
        """Quasi-static sum voltage that holds the arm's elevation still, V (float or array).

        e_encoder: encoder elevation, rad; p: pitch, rad; travel_rate: rad/s
        (scalars or arrays).
        This is what a rig log's slow segments measure, and what pins Kf and
        e_offset together. See :func:`hover_sum_voltage`.
        """
        return hover_sum_voltage(self.Kf, self.Kf2, self.l_h, self.gravity_torque, self.k_elev,
                                 np.asarray(e_encoder) + self.e_offset, p, travel_rate,
                                 self.k_cf, self.J_e, self.J_xz, self.p_tilt)

    def with_(self, **changes: float | str) -> RigParams:
        """A copy with some fields changed (validated)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ConfigError(f"RigParams has no field(s) {sorted(unknown)}")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        """The numeric fields as a dict keyed by the TOML names."""
        d = asdict(self)
        return {k: d[k] for k in TOML_KEYS}


def hover_sum_voltage(Kf, Kf2, l_h, gravity_torque, k_elev, e_true, p=0.0,
                      travel_rate=0.0, k_cf=0.0, J_e=0.0, J_xz=0.0, p_tilt=0.0):
    """Sum voltage Vs = Vf + Vb that holds the arm's elevation still, V.

    Eq. (2b) with p' = e' = 0 and Vf = Vb = v, the arm turning at
    ``travel_rate`` rad/s: 2 (Kf v + Kf2 v^2) l_h cos p = -gravity_torque cos e
    + k_elev sin e + k_cf (J_e sin e cos e - J_xz cos 2e) lambda'^2 (the
    centrifugal torque of :mod:`hw.model`), with cos(p + p_tilt) for cos p.
    With Kf2 = 0 and no travel this is eq. (7a) scaled by cos e. Works on
    floats and numpy arrays alike; the quadratic is solved in the form that
    stays exact as Kf2 -> 0. NaN where no positive voltage holds the arm.
    """
    torque = (-gravity_torque * np.cos(e_true) + k_elev * np.sin(e_true)
              + k_cf * (J_e * np.sin(e_true) * np.cos(e_true) - J_xz * np.cos(2.0 * e_true))
              * np.square(travel_rate))
    force = torque / (2.0 * l_h * np.cos(np.asarray(p) + p_tilt))
    disc = Kf * Kf + 4.0 * Kf2 * force
    with np.errstate(invalid="ignore"):
        v = 2.0 * force / (Kf + np.sqrt(np.where(disc >= 0.0, disc, np.nan)))
    return 2.0 * v


def kf_from_hover(vs0: float, *, l_c: float, l_h: float, m_p: float, m_c: float,
                  g: float = 9.81) -> float:
    """Motor force constant from a measured hover voltage, N/V (eq. 7b).

    Raises ConfigError when vs0 is not positive or the geometry cannot hover.
    """
    if not (math.isfinite(vs0) and vs0 > 0):
        raise ConfigError(f"hover voltage must be a positive number of volts, got {vs0}")
    num = (2.0 * m_p * g * l_h - m_c * g * l_c)
    if num <= 0:
        raise ConfigError("geometry cannot hover: 2 m_p l_h must exceed m_c l_c")
    return num / (vs0 * l_h)


def point_mass_inertias(l_c: float, l_h: float, l_p: float, m_p: float,
                        m_c: float) -> tuple[float, float, float]:
    """(J_p, J_e, J_lambda) of the point-mass model of Table 1, kg m^2.

    J_p = 2 m_p l_p^2, J_e = m_c l_c^2 + 2 m_p l_h^2,
    J_lambda = m_c l_c^2 + 2 m_p (l_h^2 + l_p^2).
    """
    j_p = 2.0 * m_p * l_p**2
    j_e = m_c * l_c**2 + 2.0 * m_p * l_h**2
    j_l = m_c * l_c**2 + 2.0 * m_p * (l_h**2 + l_p**2)
    return j_p, j_e, j_l


def _geometry_preset(name: str, l_c: float, m_p: float, hover_vs: float,
                     e_offset: float) -> RigParams:
    geo = dict(l_c=l_c, l_h=0.66, l_p=0.175, m_p=m_p, m_c=1.92)
    j_p, j_e, j_l = point_mass_inertias(**geo)
    kf = kf_from_hover(hover_vs, l_c=l_c, l_h=geo["l_h"], m_p=m_p, m_c=geo["m_c"])
    return RigParams(**geo, Kf=kf, J_p=j_p, J_e=j_e, J_lambda=j_l, e_offset=e_offset, name=name)


def preset(name: str) -> RigParams:
    """A named parameter set.

    ``report_2019``
        Table 1 of the lab report: Kf = 0.1421 N/V from Vs0 = 7 V (eq. 7b),
        point-mass inertias, e_offset = -31 deg, no friction, no lag.
    ``heli_3_10``
        Helicopters 3-10 (l_c 0.46 m, m_p 0.72 kg), point-mass inertias,
        Kf from eq. (7b) with the 8 V hover Vs of those rigs' logs.
    ``heli_1_2``
        Helicopters 1-2 (l_c 0.40 m, m_p 0.65 kg), point-mass inertias,
        Kf from eq. (7b) with the 6 V hover Vs of those rigs' logs.

    The two rig presets are the known anchor of an identification (geometry
    and masses) with rough starting values for the rest.
    """
    if name == "report_2019":
        return RigParams(l_c=0.46, l_h=0.66, l_p=0.175, m_p=0.72, m_c=1.92, Kf=0.1421,
                         J_p=0.0441, J_e=1.0335, J_lambda=1.0776,
                         e_offset=math.radians(-31.0), name=name)
    if name == "heli_3_10":
        return _geometry_preset(name, l_c=0.46, m_p=0.72, hover_vs=8.0, e_offset=0.0)
    if name == "heli_1_2":
        return _geometry_preset(name, l_c=0.40, m_p=0.65, hover_vs=6.0, e_offset=0.0)
    raise ConfigError(f"unknown rig preset {name!r}; choose one of {PRESETS}")


PRESETS: tuple[str, ...] = ("report_2019", "heli_3_10", "heli_1_2")


def to_toml(params: RigParams, *, comment: str | None = None,
            extra: dict[str, dict[str, object]] | None = None) -> str:
    """TOML text of the parameters: one ``key = value  # unit`` line per field.

    ``extra`` adds tables (e.g. provenance, standard errors) after the keys;
    values are numbers (NaN and inf included), strings, booleans or lists of
    them. Every key and value goes through tomli-w, so any name (quotes,
    backslashes, control characters) reads back with :func:`tomllib.loads`
    to the same values.
    """
    lines = []
    if comment:
        lines += [f"# {c}" for c in comment.splitlines()]
    lines.append(_toml_line("name", params.name))
    for key in TOML_KEYS:
        unit, meaning, _ = FIELD_INFO[key]
        lines.append(f"{_toml_line(key, getattr(params, key))}  # {unit}, {meaning}")
    for table, values in (extra or {}).items():
        lines.append("")
        lines.append(tomli_w.dumps({table: {k: _toml_plain(v) for k, v in values.items()}})
                     .rstrip("\n"))
    return "\n".join(lines) + "\n"


def _toml_plain(v: object) -> object:
    """numpy scalars and tuples as the Python values tomli-w writes."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_toml_plain(x) for x in v]
    if isinstance(v, (int, float, str)):
        return v
    return str(v)


def _toml_line(key: str, value: object) -> str:
    return tomli_w.dumps({key: _toml_plain(value)}).rstrip("\n")


def save(params: RigParams, path: str | os.PathLike, **kwargs) -> None:
    """Write ``params`` as TOML (see :func:`to_toml`), atomically."""
    atomic_write_text(path, to_toml(params, **kwargs))


def from_mapping(data: dict, *, source: str = "<mapping>",
                 base: RigParams | None = None) -> RigParams:
    """RigParams from a dict of TOML keys; missing keys come from ``base``.

    Without ``base`` every geometric and inertial key is required.
    """
    known = set(TOML_KEYS) | {"name"}
    values = {}
    for key, value in data.items():
        if isinstance(value, dict):
            continue  # tables (provenance, statistics) are not parameters
        if key not in known:
            raise ConfigError(f"{source}: unknown parameter key {key!r}")
        values[key] = value
    if base is not None:
        merged = base.as_dict() | {"name": base.name}
        merged.update(values)
        values = merged
    missing = [k for k in ("l_c", "l_h", "l_p", "m_p", "m_c", "Kf", "J_p", "J_e", "J_lambda")
               if k not in values]
    if missing:
        raise ConfigError(f"{source}: missing parameter key(s) {missing}")
    try:
        return RigParams(**values)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load(path: str | os.PathLike, *, base: RigParams | None = None) -> RigParams:
    """Read a parameter file written by :func:`save` (or by hand).

    Raises ConfigError naming the file and the key on any problem.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: parameter file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a parameter file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text (UTF-8) file: byte {exc.start} cannot be "
                          f"decoded") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return from_mapping(data, source=str(path), base=base)


def resolve(spec: str | os.PathLike | RigParams) -> RigParams:
    """A preset name, a TOML path or a RigParams -> RigParams (for CLIs)."""
    if isinstance(spec, RigParams):
        return spec
    s = str(spec)
    if s in PRESETS:
        return preset(s)
    return load(s)


#: The rules that tie fields together, as (expression, meaning). An expression
#: uses field names, numbers, + - * /, comparisons, ``and``, ``or``, ``sin()``,
#: ``pi`` and ``E_STOP`` only: Python evaluates it here (:func:`check_cross_rules`)
#: and :mod:`hw.fmu.export` translates the same text to the C checks of the
#: FMU's parameter setters, so both refuse the same parameter sets.
CROSS_RULES: tuple[tuple[str, str], ...] = (
    ("v_min < v_max", "v_min must be < v_max"),
    ("m_c * l_c < 2.0 * m_p * l_h",
     "the head must be heavier than the counterweight (2 m_p l_h > m_c l_c)"),
    # |sin 2e| <= 1: a bound on the J_xz share that holds whatever its sign
    ("k_cf * (J_e * sin(E_STOP) * sin(E_STOP) + J_xz) < J_lambda and "
     "k_cf * (J_e * sin(E_STOP) * sin(E_STOP) - J_xz) < J_lambda",
     "the travel inertia J_lambda - k_cf J_e sin^2 e + k_cf J_xz sin 2e must stay positive "
     "up to the elevation range |e| < E_STOP"),
    ("e_stop_low < e_stop_high", "e_stop_low must be < e_stop_high"),
    ("k_stop <= 0.0 or (-E_STOP < e_stop_low and e_stop_high < E_STOP)",
     "the elevation stops must lie within +-E_STOP rad (the range the model is checked on)"),
    ("p_stop < pi", "p_stop must be < pi rad"),
)


def rule_fields(expr: str) -> list[str]:
    """The RigParams fields an expression of :data:`CROSS_RULES` reads, in order."""
    import re

    seen: list[str] = []
    for name in re.findall(r"[A-Za-z_][A-Za-z_0-9]*", expr):
        if name in FIELD_INFO and name not in seen:
            seen.append(name)
    return seen


def check_cross_rules(p: RigParams) -> None:
    """Raise ConfigError naming the first rule of :data:`CROSS_RULES` that ``p`` breaks."""
    env = {"sin": math.sin, "pi": math.pi, "E_STOP": E_STOP}
    for expr, meaning in CROSS_RULES:
        values = {k: getattr(p, k) for k in rule_fields(expr)}
        if not eval(expr, {"__builtins__": {}}, env | values):  # noqa: S307 - our own table
            got = ", ".join(f"{k}={v}" for k, v in values.items())
            note = f" (E_STOP = {E_STOP} rad)" if "E_STOP" in expr else ""
            raise ConfigError(f"RigParams: {meaning}{note}, got {got}")
