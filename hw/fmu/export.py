"""Export the rig's plant as an FMU (FMI 2.0 ME + CS, or FMI 3.0 ME + CS).

The equations come from :func:`hw.model.dynamics` only: CasADi generates
``heli_model.c`` (the RK4 step of :func:`hw.model.rk4_step`, the right-hand
side, the encoder outputs, the noise-free IMU of :func:`hw.imu.imu_function`
and the Jacobian of [xdot; y] with respect to [x; u; d] for the exact
directional derivatives, y = [encoder outputs; IMU]). A hand-written core
(``heli_core.c``) and FMI wrapper (``fmi2_wrapper.c`` / ``fmi3_wrapper.c``)
call them. The data the C side needs (value references, start values,
parameter rules from :data:`hw.params.FIELD_INFO`) is written to
``heli_config.h`` from the same tables as the model description.

The FMU holds ``binaries/linux64/heli.so`` (only the ``fmi2*``/``fmi3*``
symbols exported) and every C source in ``sources/``. The model's libm
functions are looked up at instantiation (``heli_libm.c``, :func:`libm_shim`),
so the binary, and any rebuild of ``sources/`` with or without ``-lm``, binds
no libm symbol at load time.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import math
import os
import shutil
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from xml.sax.saxutils import quoteattr

import casadi as ca
import numpy as np

from hw import model
from hw.errors import ConfigError, SolverError
from hw.files import atomic_path, check_file_target, sigterm_raises
from hw.fmu import layout
from hw.imu import imu_function
from hw.native import c_compiler, run_compiler
from hw.params import RigParams, resolve

#: Base-unit exponents (kg, m, s, A, rad) of every unit the FMU uses.
UNITS: dict[str, dict[str, int]] = {
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s^2": {"rad": 1, "s": -2},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "V/s": {"kg": 1, "m": 2, "s": -4, "A": -1},
    "N m": {"kg": 1, "m": 2, "s": -2},
    "N/V": {"m": -1, "s": 1, "A": 1},
    "N/V^2": {"kg": -1, "m": -3, "s": 4, "A": 2},
    "1": {},
    "N m s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "m": {"m": 1},
    "kg": {"kg": 1},
    "kg m^2": {"kg": 1, "m": 2},
    "s": {"s": 1},
    "m/s^2": {"m": 1, "s": -2},
    "1/(rad s^2)": {"rad": -1, "s": -2},
}
LOG_CATEGORIES = (("logStatusError", "errors with their reason"),
                  ("logStatusWarning", "warnings"),
                  ("logCalls", "every FMI call (debug logging on)"))
SOURCES = ("heli_model.c", "heli_core.c", "heli_libm.c")
HEADERS = ("heli_model.h", "heli_core.h", "heli_config.h", "heli_libm.h")
#: The hand-written FMI layer of each version (C files are compiled, headers copied).
WRAPPER_FILES = {2: ("fmi2_wrapper.c",),
                 3: ("fmi3_wrapper.c", "fmi3_unused.c", "fmi3_instance.h")}
FMI_HEADERS = {2: ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"),
               3: ("fmi3Functions.h", "fmi3FunctionTypes.h", "fmi3PlatformTypes.h")}
DEFAULT_STOP_TIME = 10.0


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_fmu` wrote."""

    path: Path
    fmi_version: int
    guid: str
    nx: int
    motor_lag: bool
    seconds: float


# --- CasADi functions ------------------------------------------------------------------

def model_functions(motor_lag: bool) -> list[ca.Function]:
    """The five generated functions: heli_rk4, heli_rhs, heli_out, heli_imu, heli_jac."""
    nx = model.nx_of(motor_lag)
    rk4 = model.rk4_step(motor_lag, 1)
    rhs = model.dynamics(motor_lag)
    imu = imu_function(motor_lag)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", model.NU)
    th = ca.SX.sym("theta", model.N_THETA)
    d = ca.SX.sym("d", model.ND)
    y = output_expr(x, th)
    out = ca.Function("heli_out", [x, th], [y], ["x", "theta"], ["y"])
    jac = ca.densify(ca.jacobian(_all_unknowns(motor_lag, x, u, th, d), ca.vertcat(x, u, d)))
    jf = ca.Function("heli_jac", [x, u, th, d], [jac], ["x", "u", "theta", "d"], ["J"])
    return [rk4, rhs, out, imu, jf]


def _all_unknowns(motor_lag: bool, x, u, th, d):
    """[xdot; y], y = [encoder outputs; IMU] in layout.Out order: the Jacobian's rows."""
    return ca.vertcat(model.dynamics(motor_lag)(x, u, th, d), output_expr(x, th),
                      imu_function(motor_lag)(x, u, th, d))


def output_expr(x, th):
    """y = [p, p_dot, e_enc, e_dot, lambda, lambda_dot] from hw.model.encoders."""
    ang = model.encoders()(x[:6], th)
    return ca.vertcat(ang[0], x[model.State.P_DOT], ang[1], x[model.State.E_DOT], ang[2],
                      x[model.State.LAMBDA_DOT])


def jacobian_pattern(motor_lag: bool) -> np.ndarray:
    """Structural non-zeros of d[xdot; y]/d[x; u; d], bool (nx + N_OUT, nx + 5)."""
    nx = model.nx_of(motor_lag)
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", model.NU)
    th = ca.SX.sym("theta", model.N_THETA)
    d = ca.SX.sym("d", model.ND)
    z = _all_unknowns(motor_lag, x, u, th, d)
    sp = ca.jacobian(z, ca.vertcat(x, u, d)).sparsity()
    return np.array(ca.DM(sp, 1).full(), dtype=bool)


#: Wrapped around the generated C: its functions (and CasADi's helpers) stay
#: internal to the FMU binary even when rebuilt without -fvisibility=hidden.
HIDE_BEGIN = ("/* helilab: everything in this file is internal to the FMU binary; only the\n"
              " * fmi* functions of the wrapper are exported. The system header comes\n"
              " * first so that libm's functions keep their default visibility. */\n"
              "#include <math.h>\n"
              "#include \"heli_libm.h\"\n"
              "#if defined(__GNUC__)\n#pragma GCC visibility push(hidden)\n#endif\n")
HIDE_END = "\n#if defined(__GNUC__)\n#pragma GCC visibility pop\n#endif\n"


def generate_model_c(motor_lag: bool, out_dir: Path) -> None:
    """heli_model.c/.h: CasADi's code for :func:`model_functions`, nothing added but
    the visibility pragmas around it."""
    cg = ca.CodeGenerator("heli_model.c", {"with_header": True, "casadi_int": "long long int"})
    for f in model_functions(motor_lag):
        cg.add(f)
    cg.generate(str(out_dir) + os.sep)
    c_file = out_dir / "heli_model.c"
    text = c_file.read_text()
    c_file.write_text(HIDE_BEGIN + text + HIDE_END)
    header, source = libm_shim(libm_used(text))
    (out_dir / "heli_libm.h").write_text(header)
    (out_dir / "heli_libm.c").write_text(source)


#: The C99 <math.h> functions generated code may call, with their arity. fabs is
#: not among them: compilers expand it inline.
LIBM_FUNCS: dict[str, int] = {
    "sin": 1, "cos": 1, "tan": 1, "asin": 1, "acos": 1, "atan": 1, "atan2": 2, "sinh": 1,
    "cosh": 1, "tanh": 1, "exp": 1, "expm1": 1, "log": 1, "log10": 1, "log1p": 1, "pow": 2,
    "sqrt": 1, "cbrt": 1, "hypot": 2, "fmin": 2, "fmax": 2, "floor": 1, "ceil": 1,
    "round": 1, "fmod": 2, "erf": 1, "erfc": 1, "copysign": 2,
}


def libm_used(c_text: str) -> list[str]:
    """The functions of :data:`LIBM_FUNCS` that ``c_text`` calls, sorted."""
    import re

    return sorted(f for f in LIBM_FUNCS if re.search(rf"(?<![A-Za-z_0-9]){f}\(", c_text))


def libm_shim(names: list[str]) -> tuple[str, str]:
    """heli_libm.h and heli_libm.c: the generated code's libm calls through pointers.

    A binary rebuilt from ``sources/`` by a build that does not link libm (fmpy's
    CMake build ignores buildDescription's ``<Library name="m"/>``, and FMI 2 has no
    way to ask) would leave ``sin`` etc. undefined, and an importer without libm
    loaded fails on them. So heli_model.c calls them through pointers that
    ``heli_libm_init`` (called at instantiation) takes from ``libm.so.6`` (opened
    for the purpose; already loaded in most hosts), or else from whatever the
    process resolves the name to.
    """
    def proto(f, ptr):
        args = ", ".join(["double"] * LIBM_FUNCS[f])
        return f"double ({ptr})({args})"

    h = ["/* Generated by hw.fmu.export: do not edit. The libm functions of heli_model.c,",
         " * called through pointers that heli_libm_init() resolves (see heli_libm.c). */",
         "#ifndef HELI_LIBM_H", "#define HELI_LIBM_H", "#include <math.h>",
         "/* 0 when every function was found, else 1 (idempotent) */",
         "int heli_libm_init(void);"]
    for f in names:
        params = ", ".join(f"a{i}" for i in range(LIBM_FUNCS[f]))
        h += [f"extern {proto(f, '*heli_m_' + f)};", f"#define {f}({params}) heli_m_{f}({params})"]
    h += ["#endif", ""]
    c = ["/* Generated by hw.fmu.export: do not edit. */",
         "#define _GNU_SOURCE", "#include <dlfcn.h>", "#include <stddef.h>", "",
         '#include "heli_libm.h"', "",
         "#if defined(__GNUC__)", "#pragma GCC visibility push(hidden)", "#endif", ""]
    c += [f"{proto(f, '*heli_m_' + f)} = NULL;" for f in names]
    c += ["", "/* libm.so.6's own function, else whatever the process resolves the name to */",
          "static void *find(void *lib, const char *name) {",
          "    void *f = lib ? dlsym(lib, name) : NULL;",
          "    return f ? f : dlsym(RTLD_DEFAULT, name);", "}", "",
          "int heli_libm_init(void) {",
          "    static void *lib; /* kept loaded for the life of the process */",
          '    if (!lib) lib = dlopen("libm.so.6", RTLD_NOW | RTLD_LOCAL);']
    for f in names:
        c += [f'    heli_m_{f} = ({proto(f, "*")})find(lib, "{f}");',
              f"    if (!heli_m_{f}) return 1;"]
    c += ["    return 0;", "}", "", "#if defined(__GNUC__)", "#pragma GCC visibility pop",
          "#endif", ""]
    return "\n".join(h), "\n".join(c)


# --- heli_config.h ---------------------------------------------------------------------

def _c_double(v: float) -> str:
    return repr(float(v))


def config_header(params: RigParams, guid: str) -> str:
    lag = model.has_lag(params)
    nx = model.nx_of(lag)
    fs = model_functions(lag)
    sz = {k: max(getattr(f, f"sz_{k}")() for f in fs) for k in ("arg", "res", "iw", "w")}
    rule = {"pos": "p", "nonneg": "n", "angle": "g", "any": "a"}
    from hw.params import FIELD_INFO

    theta = model.theta_of(params)
    x0 = model.rest_state(params)
    lines = [
        "/* Generated by hw.fmu.export from hw.model and hw.params: do not edit. */",
        "#ifndef HELI_CONFIG_H", "#define HELI_CONFIG_H",
        f'#define HELI_GUID "{guid}"',
        f'#define HELI_MODEL_ID "{layout.MODEL_IDENTIFIER}"',
        f"#define HELI_LAG {int(lag)}",
        f"#define HELI_NX {nx}", f"#define HELI_NTHETA {model.N_THETA}",
        f"#define HELI_NU {model.NU}", f"#define HELI_ND {model.ND}",
        f"#define HELI_NY {layout.N_OUT}", f"#define HELI_NY_ENC {len(layout.OUTPUTS)}",
        f"#define HELI_NY_IMU {len(layout.IMU_OUTPUTS)}",
        "#define HELI_NV (HELI_NX + HELI_NU + HELI_ND)", "#define HELI_NZ (HELI_NX + HELI_NY)",
        f"#define HELI_SZ_ARG {max(sz['arg'], 5)}", f"#define HELI_SZ_RES {max(sz['res'], 1)}",
        f"#define HELI_SZ_IW {max(sz['iw'], 1)}", f"#define HELI_SZ_W {max(sz['w'], 1)}",
        f"#define HELI_VR_Y {layout.VR_Y}", f"#define HELI_VR_U {layout.VR_U}",
        f"#define HELI_VR_D {layout.VR_D}", f"#define HELI_VR_IMU {layout.VR_IMU}",
        f"#define HELI_VR_THETA {layout.VR_THETA}",
        f"#define HELI_VR_HMAX {layout.VR_HMAX}", f"#define HELI_VR_X {layout.VR_X}",
        f"#define HELI_VR_DX {layout.VR_DX}", f"#define HELI_VR_TIME {layout.VR_TIME}",
        f"#define HELI_H_MAX_START {_c_double(layout.H_MAX_DEFAULT)}",
    ]
    for key in ("tau_m", "v_min", "v_max", "m_c", "l_c", "m_p", "l_h"):
        lines.append(f"#define HELI_TH_{key.upper()} {model.THETA_INDEX[key]}")
    lines += cross_rules_c()
    names = ", ".join(f'"{k}"' for k in model.THETA_FIELDS)
    rules = ", ".join(f"'{rule[FIELD_INFO[k][2]]}'" for k in model.THETA_FIELDS)
    lines += [
        f"static const char *const heli_theta_names[HELI_NTHETA] = {{{names}}};",
        f"static const char heli_theta_rule[HELI_NTHETA] = {{{rules}}};",
        "static const double heli_theta_start[HELI_NTHETA] = {"
        + ", ".join(_c_double(v) for v in theta) + "};",
        "static const double heli_x_start[HELI_NX] = {"
        + ", ".join(_c_double(v) for v in x0) + "};",
        "#endif", "",
    ]
    return "\n".join(lines)


def _c_rule(expr: str) -> str:
    """A :data:`hw.params.CROSS_RULES` expression in C, on the parameter vector t."""
    import re

    from hw.params import E_STOP

    words = {"and": "&&", "or": "||", "sin": "sin", "pi": repr(math.pi), "E_STOP": repr(E_STOP)}

    def sub(m: re.Match) -> str:
        w = m.group(0)
        if w in model.THETA_INDEX:
            return f"t[{model.THETA_INDEX[w]}]"
        if w in words:
            return words[w]
        raise ConfigError(f"hw.params.CROSS_RULES: {w!r} has no C form (in {expr!r})")

    c = re.sub(r"(?<![0-9.eE])[A-Za-z_][A-Za-z_0-9]*", sub, expr)
    # sin of a constant folded here: the check needs no libm call
    return re.sub(r"sin\(([0-9.eE+-]+)\)", lambda m: repr(math.sin(float(m.group(1)))), c)


def cross_rules_c() -> list[str]:
    """``heli_cross_rules(t, why, n)``: the checks of :data:`hw.params.CROSS_RULES` in C.

    Returns 0 when the parameter vector t (THETA_FIELDS order) passes them all,
    else 1 with the rule's meaning and the values it read in ``why``.
    """
    from hw.params import CROSS_RULES, E_STOP, rule_fields

    out = ["#include <math.h>", "#include <stdio.h>",
           "/* hw.params.CROSS_RULES, translated by hw.fmu.export */",
           "static inline int heli_cross_rules(const double *t, char *why, size_t n) {"]
    for expr, meaning in CROSS_RULES:
        flds = rule_fields(expr)
        note = f" (E_STOP = {E_STOP:g} rad)" if "E_STOP" in expr else ""
        text = (f"parameters: {meaning}{note}".replace("%", "%%") + ", got "
                + ", ".join(f"{k}=%g" for k in flds)).replace("\\", "\\\\").replace('"', '\\"')
        args = "".join(f", t[{model.THETA_INDEX[k]}]" for k in flds)
        out += [f"    if (!({_c_rule(expr)})) {{",
                f'        snprintf(why, n, "{text}"{args});', "        return 1;", "    }"]
    out += ["    return 0;", "}"]
    return out


# --- modelDescription.xml --------------------------------------------------------------

def _attrs(**kw) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in kw.items() if v is not None)


def _unit_defs() -> list[str]:
    out = ["  <UnitDefinitions>"]
    for name, exps in UNITS.items():
        out.append(f"    <Unit name={quoteattr(name)}><BaseUnit {_attrs(**exps)}/></Unit>")
    out.append("  </UnitDefinitions>")
    return out


def dependency_vrs(params: RigParams) -> tuple[list, list]:
    """ModelStructure from the Jacobian's pattern, by value reference.

    Returns (outputs, derivatives), each a list of (vr, [vr of the states
    and inputs it depends on]).
    """
    lag = model.has_lag(params)
    nx = model.nx_of(lag)
    pat = jacobian_pattern(lag)
    cols = ([layout.VR_X + i for i in range(nx)] + [layout.VR_U + i for i in range(model.NU)]
            + [layout.VR_D + i for i in range(model.ND)])

    def deps(row):
        return [cols[j] for j in np.flatnonzero(pat[row])]

    outputs = [(vr, deps(nx + i)) for i, vr in enumerate(layout.OUTPUT_VRS)]
    derivs = [(layout.VR_DX + i, deps(i)) for i in range(nx)]
    return outputs, derivs


def _dependencies(params: RigParams, variables: list[layout.Variable]):
    """ModelStructure rows for FMI 2: (index, deps) with 1-based variable indices."""
    index = {v.vr: i + 1 for i, v in enumerate(variables)}
    outputs, derivs = dependency_vrs(params)
    return ([(index[vr], sorted(index[d] for d in ds)) for vr, ds in outputs],
            [(index[vr], sorted(index[d] for d in ds)) for vr, ds in derivs])


def model_description_fmi2(params: RigParams, guid: str) -> str:
    lag = model.has_lag(params)
    vs = layout.variables(model.theta_of(params), model.rest_state(params))
    files = "".join(f'<File name="{f}"/>' for f in (*SOURCES, *wrapper_sources(2)))
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    caps = dict(modelIdentifier=layout.MODEL_IDENTIFIER, canGetAndSetFMUstate="true",
                canSerializeFMUstate="true", providesDirectionalDerivative="true",
                canNotUseMemoryManagementFunctions="false")
    desc = (f"3-DOF lab helicopter plant (hw.model, rig {params.name}, "
            f"{'with' if lag else 'without'} motor lag); outputs e = true elevation - e_offset")
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           "<fmiModelDescription " + _attrs(
               fmiVersion="2.0", modelName="heli", guid=guid, description=desc,
               generationTool="helilab hw.fmu", generationDateAndTime=now,
               **about(),
               variableNamingConvention="structured", numberOfEventIndicators="0") + ">",
           f"  <ModelExchange {_attrs(**caps, completedIntegratorStepNotNeeded='true')}>"
           f"<SourceFiles>{files}</SourceFiles></ModelExchange>",
           "  <CoSimulation " + _attrs(**caps, canHandleVariableCommunicationStepSize="true",
                                       canInterpolateInputs="false",
                                       maxOutputDerivativeOrder="0")
           + f"><SourceFiles>{files}</SourceFiles></CoSimulation>"]
    out += _unit_defs()
    out.append("  <LogCategories>")
    out += [f"    <Category {_attrs(name=n, description=d)}/>" for n, d in LOG_CATEGORIES]
    out.append("  </LogCategories>")
    out.append(f'  <DefaultExperiment startTime="0.0" stopTime="{DEFAULT_STOP_TIME}" '
               f'stepSize="{layout.H_MAX_DEFAULT}"/>')
    out.append("  <ModelVariables>")
    for i, v in enumerate(vs):
        out.append(f"    <!-- {i + 1} -->")
        out.append("    <ScalarVariable " + _attrs(
            name=v.name, valueReference=v.vr, description=v.description,
            causality=v.causality, variability=v.variability, initial=v.initial) + ">")
        real = _attrs(unit=v.unit, start=None if v.start is None else repr(v.start),
                      derivative=v.derivative_of,
                      min=None if v.min is None else repr(v.min),
                      max=None if v.max is None else repr(v.max))
        out.append(f"      <Real {real}/>")
        out.append("    </ScalarVariable>")
    out.append("  </ModelVariables>")
    outputs, derivs = _dependencies(params, vs)
    out.append("  <ModelStructure>")
    out.append("    <Outputs>")
    out += [f'      <Unknown index="{i}" dependencies="{" ".join(map(str, d))}"/>'
            for i, d in outputs]
    out.append("    </Outputs>")
    out.append("    <Derivatives>")
    out += [f'      <Unknown index="{i}" dependencies="{" ".join(map(str, d))}"/>'
            for i, d in derivs]
    out.append("    </Derivatives>")
    out.append("    <InitialUnknowns>")
    out += [f'      <Unknown index="{i}"/>' for i in sorted(i for i, _ in outputs + derivs)]
    out.append("    </InitialUnknowns>")
    out.append("  </ModelStructure>")
    out.append("</fmiModelDescription>")
    return "\n".join(out) + "\n"


def about() -> dict[str, str]:
    """The FMU's ``author``, ``version``, ``copyright`` and ``license`` (helilab's own)."""
    from importlib import metadata

    try:
        md = metadata.metadata("helilab")
        version, author = md["Version"], md.get("Author") or md.get("Author-email") or ""
        lic = md.get("License") or md.get("License-Expression") or ""
    except metadata.PackageNotFoundError:  # a source tree without the install
        version, author, lic = "unknown", "", ""
    author = author or "The helilab authors"
    return {"author": author, "version": version,
            "copyright": f"Copyright (c) 2026 {author}",
            "license": f"{lic or 'MIT'} (the LICENSE file of helilab)"}


def documentation_html(params: RigParams, variables: list[layout.Variable]) -> str:
    """``documentation/index.html`` of the FMU: what it is, its variables, its license."""
    from html import escape

    info = about()
    rows = "\n".join(
        f"<tr><td>{escape(v.name)}</td><td>{v.vr}</td><td>{v.causality}</td>"
        f"<td>{escape(v.unit)}</td><td>{'' if v.start is None else f'{v.start:.6g}'}</td>"
        f"<td>{'' if v.min is None else f'{v.min:.6g}'}</td>"
        f"<td>{'' if v.max is None else f'{v.max:.6g}'}</td>"
        f"<td>{escape(v.description)}</td></tr>"
        for v in variables if v.causality != "local")
    lag = "with" if model.has_lag(params) else "without"
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>heli: 3-DOF lab helicopter</title></head>
<body>
<h1>heli: the 3-DOF laboratory helicopter</h1>
<p>The nonlinear plant of helilab's <code>hw.model</code> (the 2019 TTK4115 lab report's
eq. 2 with the extended terms), exported for rig <code>{escape(params.name)}</code>,
{lag} motor lag. Inputs: the commanded motor voltages <code>Vf</code>, <code>Vb</code>
(clamped to [v_min, v_max] as on the rig) and three disturbance torques. Outputs: the
encoder angles (<code>e</code> is the true elevation minus <code>e_offset</code>), the
true rates and the noise-free IMU signals. Co-simulation integrates with RK4 sub-steps
of at most <code>h_max</code>; every rig parameter is tunable. The C sources are in
<code>sources/</code>.</p>
<h2>Variables</h2>
<table border="1">
<tr><th>name</th><th>value reference</th><th>causality</th><th>unit</th><th>start</th>
<th>min</th><th>max</th><th>description</th></tr>
{rows}
</table>
<p>Version {escape(info["version"])}. {escape(info["copyright"])}.
License: {escape(info["license"])}.</p>
</body></html>
"""


# --- build -----------------------------------------------------------------------------

def fmi_header_dir() -> Path:
    """Directory of the FMI headers shipped with the installed fmpy."""
    import fmpy

    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise SolverError(f"FMI headers not found in {d} (is fmpy installed?)")
    return d


def wrapper_sources(fmi: int) -> tuple[str, ...]:
    """The C files of the FMI layer of version ``fmi``."""
    return tuple(f for f in WRAPPER_FILES[fmi] if f.endswith(".c"))


def _template(name: str) -> str:
    return resources.files("hw.fmu").joinpath(name).read_text()


VERSION_SCRIPT = "{{\n  global: {prefix}*;\n  local: *;\n}};\n"


def compile_library(src: Path, fmi: int, out: Path) -> None:
    """Compile the sources in ``src`` into the shared library ``out``."""
    vscript = src.parent / "exports.map"
    vscript.write_text(VERSION_SCRIPT.format(prefix=f"fmi{fmi}"))
    cmd = [c_compiler(), "-O2", "-std=gnu11", "-fPIC", "-shared", "-fvisibility=hidden",
           "-DCASADI_SYMBOL_EXPORT=", "-Wall", "-Wno-unused-parameter",
           "-Wno-unused-variable", "-Wno-unused-function", f"-I{src}",
           *(str(src / f) for f in (*SOURCES, *wrapper_sources(fmi))),
           # no -lm: with -z defs the link fails if any libm symbol is left unshimmed
           f"-Wl,--version-script={vscript}", "-Wl,-z,defs", "-o", str(out)]
    proc = run_compiler(cmd, src.parent)
    if proc.returncode != 0:
        raise SolverError(f"compiling the FMU failed: {proc.stderr.strip()[:2000]}")


def _guid(params: RigParams, fmi: int) -> str:
    h = hashlib.sha256()
    h.update(repr((fmi, model.theta_of(params).tolist(), model.has_lag(params))).encode())
    for name in ("heli_core.c", "heli_core.h", *WRAPPER_FILES[fmi]):
        h.update(_template(name).encode())
    h.update(ca.__version__.encode())
    return "{" + str(uuid.UUID(h.hexdigest()[:32])) + "}"


def build_tree(params: RigParams, root: Path, fmi: int = 2) -> str:
    """Lay out the unzipped FMU in ``root``; returns its GUID (instantiationToken)."""
    lag = model.has_lag(params)
    guid = _guid(params, fmi)
    src = root / "sources"
    src.mkdir(parents=True)
    generate_model_c(lag, src)
    (src / "heli_config.h").write_text(config_header(params, guid))
    for name in ("heli_core.c", "heli_core.h", *WRAPPER_FILES[fmi]):
        (src / name).write_text(_template(name))
    hdr = fmi_header_dir()
    for name in FMI_HEADERS[fmi]:
        shutil.copyfile(hdr / name, src / name)
    if fmi == 2:
        md = model_description_fmi2(params, guid)
        bin_dir = root / "binaries" / "linux64"
    else:
        from hw.fmu.fmi3 import build_description_fmi3, model_description_fmi3

        md = model_description_fmi3(params, guid)
        (src / "buildDescription.xml").write_text(build_description_fmi3())
        bin_dir = root / "binaries" / "x86_64-linux"
    (root / "modelDescription.xml").write_text(md)
    (root / "documentation").mkdir()
    (root / "documentation" / "index.html").write_text(documentation_html(
        params, layout.variables(model.theta_of(params), model.rest_state(params))))
    bin_dir.mkdir(parents=True)
    with tempfile.TemporaryDirectory() as work:
        build_src = Path(work, "src")
        shutil.copytree(src, build_src)
        compile_library(build_src, fmi, bin_dir / f"{layout.MODEL_IDENTIFIER}.so")
    return guid


def export_fmu(params: str | os.PathLike | RigParams, out: str | os.PathLike,
               fmi: int = 2) -> ExportResult:
    """Build ``out`` (.fmu) for ``params`` (RigParams, preset name or TOML path).

    The motor-lag structure (tau_m > 0: two more states) is fixed here from
    ``params``; every field stays a tunable parameter. The file appears
    atomically (temp file + rename). Raises ConfigError for bad input,
    SolverError when the compiler fails.
    """
    import time

    t0 = time.perf_counter()
    if fmi not in (2, 3):
        raise ConfigError(f"FMI version must be 2 or 3, got {fmi}")
    p = resolve(params)
    out = Path(out)
    if out.suffix != ".fmu":
        raise ConfigError(f"output file must end in .fmu, got {out}")
    check_file_target(out, "FMU")
    # SIGTERM raises inside, so the build folder and the temporary archive are removed
    with sigterm_raises(), tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp, "fmu")
        guid = build_tree(p, root, fmi)
        with atomic_path(out, suffix=".tmp", what="FMU") as tmp_fmu:
            with zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zf:
                for f in sorted(root.rglob("*")):
                    if f.is_file():
                        zf.write(f, f.relative_to(root).as_posix())
    return ExportResult(out, fmi, guid, model.nx_of(model.has_lag(p)), model.has_lag(p),
                        time.perf_counter() - t0)
