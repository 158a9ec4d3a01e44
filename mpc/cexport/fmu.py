"""The exported controller as an FMI 2.0 Co-Simulation FMU.

The FMU holds the exported C tree under ``sources/`` (runtime, tables,
OSQP's generated solver, the FMI layer ``fmi2_ctrl.c``) and
``binaries/linux64/heli_ctrl.so`` built from them (only the ``fmi2*``
symbols exported). Its variables are listed in ``fmi2_ctrl.c``; the
tunables (soft limits, clamp, IMU bias) are the ones the controller can
change without a new design. The FMI headers and the symbol map are those
of :mod:`hw.fmu.export`.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from importlib import resources
from pathlib import Path
from xml.sax.saxutils import quoteattr

from hw.errors import ConfigError, SolverError
from hw.files import atomic_path
from hw.fmu.export import FMI_HEADERS, UNITS, VERSION_SCRIPT, fmi_header_dir
from hw.imu import IMU_NAMES, IMU_UNITS
from hw.native import c_compiler
from hw.references import REF_NAMES, REF_UNITS
from mpc.cexport.export import CFLAGS, TOOLS

MODEL_IDENTIFIER = "heli_ctrl"
WRAPPER = "fmi2_ctrl.c"

#: (value reference, name, unit, description) of the Real inputs.
REAL_INPUTS = ([(0, "enc_p", "rad", "encoder pitch"),
                (1, "enc_e", "rad", "encoder elevation (true elevation - e_offset)"),
                (2, "enc_lambda", "rad", "encoder travel")]
               + [(3 + i, nm, un, "raw IMU reading, used when imu_new")
                  for i, (nm, un) in enumerate(zip(IMU_NAMES, IMU_UNITS, strict=True))]
               + [(10 + i, nm, un, "reference") for i, (nm, un)
                  in enumerate(zip(REF_NAMES, REF_UNITS, strict=True))])
REAL_OUTPUTS = [(20, "Vf", "V", "front motor voltage command"),
                (21, "Vb", "V", "back motor voltage command")]
INT_OUTPUTS = [(0, "source", "which law gave the command: 0 QP, 1 plan, 2 LQR fallback, "
                             "3 hover, 4 linear law"),
               (1, "cause", "why not the QP: 0 none, 1 iteration cap, 2 solver status, "
                            "3 non-finite, 5 bad input, 6 plan beyond the stops, "
                            "7 not initialised"),
               (2, "iterations", "OSQP iterations of the last step"),
               (3, "held", "bits: 1, 2, 4 encoder p, e, lambda held; 8 an IMU entry "
                           "dropped; 16 the law skipped, the guard's command"),
               (4, "ref_shaped", "bits: the reference channel shaped to the envelope: "
                                 "1 p, 2 e_dot, 4 lambda, 8 e")]
TUNABLES = ([(30, "p_max", "rad", "soft pitch limit (MPC)"),
             (31, "e_min", "rad", "soft elevation limit, low (MPC, true elevation)"),
             (32, "e_max", "rad", "soft elevation limit, high (MPC, true elevation)"),
             (33, "v_min", "V", "per-motor clamp, low"),
             (34, "v_max", "V", "per-motor clamp, high")]
            + [(35 + i, f"bias_{nm[4:]}", un, "IMU bias removed before the conversion")
               for i, (nm, un) in enumerate(zip(IMU_NAMES, IMU_UNITS, strict=True))])


def _sources(tree: Path) -> list[str]:
    """The C sources and headers of ``tree`` the FMU is built from (relative paths,
    sorted): the runtime, the generated data, heli_kkt and OSQP's solver where the
    tree has them; not the tree's own programs (export.TOOLS)."""
    return sorted(p.relative_to(tree).as_posix() for p in tree.rglob("*")
                  if p.suffix in (".c", ".h") and p.name not in TOOLS)


def _guid(tree: Path) -> str:
    """A GUID from every source the FMU's binary is compiled from, and the wrapper."""
    h = hashlib.sha256()
    for name in _sources(tree):
        h.update(name.encode() + b"\0")
        h.update((tree / name).read_bytes())
    h.update(resources.files("mpc.cexport").joinpath(WRAPPER).read_bytes())
    return "{" + str(uuid.UUID(h.hexdigest()[:32])) + "}"


def model_description(guid: str, starts: dict[int, float], dt: float, sources: list[str],
                      info: dict) -> str:
    a = quoteattr
    units = sorted({u for _, _, u, _ in REAL_INPUTS + REAL_OUTPUTS + TUNABLES} | {"s"})
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="2.0" modelName="heli_ctrl" guid={a(guid)} '
           f'description={a("helilab controller: " + json.dumps(info, sort_keys=True))} '
           'generationTool="helilab mpc.cexport" variableNamingConvention="flat" '
           'numberOfEventIndicators="0">',
           f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
           'canHandleVariableCommunicationStepSize="true" canBeInstantiatedOnlyOncePerProcess='
           f'"{"true" if info.get("controller") == "mpc" else "false"}" '
           'canNotUseMemoryManagementFunctions="false" canGetAndSetFMUstate="false" '
           'canSerializeFMUstate="false" providesDirectionalDerivative="false">',
           "    <SourceFiles>"]
    out += [f'      <File name={a(s)}/>' for s in sources]
    out += ["    </SourceFiles>", "  </CoSimulation>", "  <UnitDefinitions>"]
    for u in units:
        base = " ".join(f'{k}="{v}"' for k, v in UNITS[u].items())
        out.append(f"    <Unit name={a(u)}><BaseUnit {base}/></Unit>")
    out += ["  </UnitDefinitions>", "  <LogCategories>",
            '    <Category name="logStatusError"/>', "  </LogCategories>",
            f'  <DefaultExperiment startTime="0" stepSize="{dt!r}"/>', "  <ModelVariables>"]
    index, outputs = 0, []

    def var(name, vr, causality, variability, kind, desc, extra=""):
        nonlocal index
        index += 1
        out.append(f'    <ScalarVariable name={a(name)} valueReference="{vr}" '
                   f'causality="{causality}" variability="{variability}" description={a(desc)}>'
                   f"<{kind}{extra}/></ScalarVariable>")
        return index

    for vr, nm, un, desc in REAL_INPUTS:
        var(nm, vr, "input", "continuous", "Real", desc, f' unit="{un}" start="0.0"')
    var("imu_new", 0, "input", "discrete", "Boolean", "a new IMU sample this step",
        ' start="false"')
    for vr, nm, un, desc in REAL_OUTPUTS:
        outputs.append(var(nm, vr, "output", "discrete", "Real", desc, f' unit="{un}"'))
    for vr, nm, desc in INT_OUTPUTS:
        outputs.append(var(nm, vr, "output", "discrete", "Integer", desc))
    for vr, nm, un, desc in TUNABLES:
        var(nm, vr, "parameter", "tunable", "Real", desc,
            f' unit="{un}" start="{starts[vr]!r}"')
    var("dt", 50, "parameter", "fixed", "Real", "controller period (a doStep is a whole "
        "number of them)", f' unit="s" start="{dt!r}"')
    out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    out += [f'      <Unknown index="{i}" dependencies=""/>' for i in outputs]
    out += ["    </Outputs>", "    <InitialUnknowns>"]
    out += [f'      <Unknown index="{i}" dependencies=""/>' for i in outputs]
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>"]
    return "\n".join(out) + "\n"


def _starts(tree: Path) -> tuple[dict[int, float], float]:
    """Start values of the tunables and dt, read from the built library itself."""
    from mpc.cexport.binding import CController

    c = CController(tree)
    try:
        return {vr: c.get_param(vr - 30) for vr, *_ in TUNABLES}, c.dt
    finally:
        c.release()


def export_ctrl_fmu(tree: Path, out: Path) -> Path:
    """Build the controller FMU ``out`` from an exported and built C tree ``tree``."""
    tree, out = Path(tree), Path(out)
    if not (tree / "export.json").exists():
        raise ConfigError(f"{tree} is not an exported controller tree (no export.json)")
    if out.suffix != ".fmu":
        raise ConfigError(f"the FMU file must end in .fmu, got {out}")
    info = json.loads((tree / "export.json").read_text())
    info.pop("dims", None)
    starts, dt = _starts(tree)
    guid = _guid(tree)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp, "fmu")
        src = root / "sources"
        shutil.copytree(tree, src, ignore=shutil.ignore_patterns(
            "*.o", "*.a", "*.so", "heli_ctrl_replay", "heli_ctrl_fuzz", "export.json"))
        (src / WRAPPER).write_text(resources.files("mpc.cexport").joinpath(WRAPPER).read_text())
        (src / "heli_ctrl_fmu.h").write_text(f'#define HELI_CTRL_GUID "{guid}"\n')
        hdr = fmi_header_dir()
        for name in FMI_HEADERS[2]:
            shutil.copyfile(hdr / name, src / name)
        c_files = [f for f in _sources(src) if f.endswith(".c")]
        (root / "modelDescription.xml").write_text(
            model_description(guid, starts, dt, c_files, info))
        bin_dir = root / "binaries" / "linux64"
        bin_dir.mkdir(parents=True)
        vscript = Path(tmp, "exports.map")
        vscript.write_text(VERSION_SCRIPT.format(prefix="fmi2"))
        inc = [f"-I{src}", f"-I{src / 'osqp'}", f"-I{src / 'osqp/inc/public'}",
               f"-I{src / 'osqp/inc/private'}"]
        cmd = [c_compiler(), *CFLAGS.split(), "-shared", *inc,  # the flags of the tree's make
               *(str(src / f) for f in c_files), f"-Wl,--version-script={vscript}",
               "-Wl,-z,defs", "-o", str(bin_dir / f"{MODEL_IDENTIFIER}.so"), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SolverError(f"compiling the controller FMU failed: {proc.stderr[-2000:]}")
        with atomic_path(out) as tmp_fmu, zipfile.ZipFile(tmp_fmu, "w",
                                                          zipfile.ZIP_DEFLATED) as zf:
            for f in sorted(root.rglob("*")):
                if f.is_file():
                    zf.write(f, f.relative_to(root).as_posix())
    return out


class FmuController:
    """A controller FMU driven through fmpy behind the :class:`hw.sim.Controller` protocol.

    ``step(t, x_hat, r)`` sets the encoder angles (x_hat[0, 2, 4]), no IMU sample
    and the references, runs ``doStep(t, dt)`` and returns [Vf, Vb]. With
    :class:`hw.fmuplant.FmuPlant` as the stepper of :func:`hw.sim.run_loop`, the
    loop is a plant FMU and a controller FMU co-simulated through fmpy's FMI calls.
    """

    def __init__(self, path: str | Path, instance_name: str = "ctrl"):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.path = Path(path)
        self.md = read_model_description(str(self.path))
        self._dir = extract(str(self.path))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate()
        self.dt = float(self.fmu.getReal([50])[0])
        self._started = False
        self._in_vrs = [0, 1, 2, 10, 11, 12, 13]

    def reset(self) -> None:
        if self._started:
            self.fmu.reset()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self._started = True

    def step(self, t: float, x_hat, r):
        import numpy as np

        self.fmu.setReal(self._in_vrs, [float(x_hat[0]), float(x_hat[2]), float(x_hat[4]),
                                        *(float(v) for v in r)])
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=self.dt)
        return np.array(self.fmu.getReal([20, 21]))

    def status(self) -> list[int]:
        """[source, cause, iterations] of the last step."""
        return list(self.fmu.getInteger([0, 1, 2]))

    def flags(self) -> list[int]:
        """[held, ref_shaped] bits of the last step (heli_ctrl.h)."""
        return list(self.fmu.getInteger([3, 4]))

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)
