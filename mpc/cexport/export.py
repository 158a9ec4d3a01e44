"""Write a designed controller as a self-contained C tree and build it.

The tree (``--out DIR`` of ``heli-ctrl export``)::

    heli_ctrl.h        the API (the hand-written runtime)
    heli_ctrl.c        the runtime: measurement front end, linear law or MPC around the QP
    heli_kalman.c/.h   the Kalman filter and the IMU conversion
    heli_ctrl_dims.h   sizes of this design (generated)
    heli_ctrl_data.c   the design's numbers (generated, data.py)
    heli_kkt.c/.h      dense KKT solve and products of the condensed QP (MPC only)
    osqp/              OSQP's own generated solver for the condensed QP (MPC only:
                       ``OSQP.codegen``, embedded mode 1, vector parameters; its
                       matrix.c routes the products with P and A to heli_kkt)
    Makefile           plain gcc build: libheli_ctrl.a, libheli_ctrl.so
    export.json        what was exported, from which parameters

The MPC's QP is generated from the very OSQP workspace the Python
controller set up (:class:`mpc.qp.CondensedQp`), before any solve, so the
generated solver starts where the Python one starts. Its ADMM runs as
generated; the linear algebra of each iteration is heli_kkt's (the reduced
KKT system with its inverse formed once, dense products over the nonzero rows
of each block of columns), which gives the sparse code's iterates up to
rounding. Two pieces of the generated loop's bookkeeping that nothing reads
(:data:`TRIMS`: the residuals of iteration 1, the objective at each check)
are skipped, under a macro that builds the loop as generated.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from hw.errors import ConfigError, SolverError
from hw.native import c_compiler
from hw.params import RigParams
from mpc.cexport import data

CONTROLLERS = ("mpc", "lqri", "lqr")
ESTIMATORS = ("none", "kalman")
KALMAN_GAINS = ("gap", "periodic", "time-varying")
RUNTIME = ("heli_ctrl.h", "heli_ctrl.c", "heli_kalman.h", "heli_kalman.c", "heli_shape.h",
           "heli_shape.c")
#: Runtime of MPC trees only: the dense linear algebra inside OSQP's solver.
MPC_RUNTIME = ("heli_kkt.h", "heli_kkt.c")
#: Programs of the tree: the C-side timing replay and the fuzz driver.
TOOLS = ("heli_ctrl_replay.c", "heli_ctrl_fuzz.c")
LIB = "libheli_ctrl.so"
#: Compiler flags of every build: C99, warnings, no contraction of a*b+c into
#: fused multiply-adds (targets with FMA would otherwise round differently from
#: the design's reference arithmetic); -O3 for the vectorized loops of heli_kkt.c
#: (no -ffast-math: every sum keeps its IEEE order). No -march: the build runs on
#: any CPU of the architecture (heli_kkt.c picks AVX2 at load time where it can).
CFLAGS = "-O3 -std=c99 -Wall -Wextra -ffp-contract=off -fPIC"
#: OSQP's csc_* products that osqp/src/matrix.c of an MPC tree calls through heli_kkt.
KERNELS = ("csc_Axpy_sym_triu", "csc_Axpy", "csc_Atxpy")


@dataclass(frozen=True)
class ExportSpec:
    """What to export: controller, estimator, the MPC's config, the IMU unit's seed."""

    controller: str = "mpc"
    estimator: str = "none"
    kalman_gain: str = "gap"
    mpc: object = None  # mpc.design.MpcConfig or None (defaults)
    seed: int = 0

    def check(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ConfigError(f"controller must be one of {CONTROLLERS}, got {self.controller!r}")
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.kalman_gain not in KALMAN_GAINS:
            raise ConfigError(f"kalman gain must be one of {KALMAN_GAINS}, "
                              f"got {self.kalman_gain!r}")


def make_objects(design: RigParams, spec: ExportSpec):
    """(controller, estimator or None, imu or None): the Python objects of ``spec``."""
    from mpc import baseline
    from mpc.controller import MpcController
    from mpc.design import MpcConfig

    spec.check()
    if spec.controller == "mpc":
        ctrl = MpcController(design, spec.mpc or MpcConfig())
    elif spec.controller == "lqri":
        ctrl = baseline.LQRI(design)
    else:
        ctrl = baseline.LQR(design)
    est = imu = None
    if spec.estimator == "kalman":
        est, imu = kalman_estimator(design, spec.kalman_gain, spec.seed)
    return ctrl, est, imu


def kalman_estimator(design: RigParams, gain: str, seed: int):
    """The loop's Kalman estimator (calibrated as :func:`estimation.factory.make_estimator`)
    with the gain form ``gain``; returns (estimator, imu)."""
    from estimation import kalman
    from estimation.estimators import KalmanEstimator
    from estimation.factory import make_estimator

    est, imu = make_estimator("kalman", design, seed=seed, fast=(gain == "gap"))
    if gain == "periodic":
        pattern = kalman.nominal_pattern(imu.config.rate_hz)
        gains = kalman.periodic_gains(est.model, pattern)
        est = KalmanEstimator(est.model, design, est.bias, gains=gains)
        est.filter = kalman.FixedGainFilter(est.model, gains, phase=True)
    return est, imu


def makefile(has_mpc: bool) -> str:
    osqp = ("OSQP_SRC = heli_kkt.c $(wildcard osqp/src/*.c) osqp/heli_qp_workspace.c\n"
            "INCLUDES = -I. -Iosqp -Iosqp/inc/public -Iosqp/inc/private\n") if has_mpc else (
            "OSQP_SRC =\nINCLUDES = -I.\n")
    return f"""# Plain build of the exported controller (gcc, any C99 compiler).
#   make            libheli_ctrl.a (link into the real-time model) and libheli_ctrl.so
#   make CC=arm-linux-gnueabihf-gcc CFLAGS="-O3 -std=c99 -ffp-contract=off"  cross build
# Keep -ffp-contract=off in any CFLAGS (fused multiply-adds round differently from
# the design). -march=<the target's CPU> may be added for a target known in advance
# (the commands do not change with it); the default build runs on any CPU of its
# architecture. -DHELI_KKT_NO_CLONES: one generic version of heli_kkt.c's loops
# (else GCC on x86-64 glibc also builds an AVX2 one, chosen at load time);
# -DHELI_KKT_OFF: OSQP's own sparse linear algebra (slower, less static memory).
# -DHELI_OSQP_FULL_INFO: OSQP's solve loop with all its bookkeeping, as generated
# (the same iterates; the default skips what the solve never reads).
CC ?= gcc
CFLAGS ?= {CFLAGS}
{osqp}SRC = heli_ctrl.c heli_kalman.c heli_shape.c heli_ctrl_data.c $(OSQP_SRC)
OBJ = $(SRC:.c=.o)

all: libheli_ctrl.a {LIB}

%.o: %.c
\t$(CC) $(CFLAGS) $(INCLUDES) -c $< -o $@

libheli_ctrl.a: $(OBJ)
\tar rcs $@ $^

{LIB}: $(OBJ)
\t$(CC) -shared -Wl,-Bsymbolic -o $@ $^ -lm

# tools: C-side timing on recorded inputs, and the bad-input fuzz driver
heli_ctrl_replay heli_ctrl_fuzz: %: %.c libheli_ctrl.a
\t$(CC) $(CFLAGS) $(INCLUDES) -g -o $@ $< libheli_ctrl.a -lm

clean:
\trm -f $(OBJ) libheli_ctrl.a {LIB} heli_ctrl_replay heli_ctrl_fuzz

.PHONY: all clean
"""


def route_kernels(qdir: Path) -> None:
    """Make OSQP's generated matrix.c call heli_kkt's products (heli_kkt.h) in place
    of its csc_* ones: the same arguments, dense loops for the QP's own P and A."""
    path = qdir / "src" / "matrix.c"
    text = path.read_text()
    pattern = r"\b(" + "|".join(KERNELS) + r")\("
    calls = re.findall(pattern, text)
    include = '#include "csc_math.h"\n'
    # OSQP 1.x's matrix.c calls each product once or twice (Axpy, Atxpy): anything
    # else is another OSQP whose products this routing was not written for
    if sorted(set(calls)) != sorted(KERNELS) or len(calls) != 4 or include not in text:
        raise SolverError(f"OSQP's generated {path.name} is not the one heli_kkt routes "
                          f"(calls found: {calls}); export with the pinned osqp")
    text = re.sub(pattern, lambda mt: "heli_kkt_" + mt.group(1)[4:] + "(", text)
    path.write_text(text.replace(include, include + '#include "heli_kkt.h"\n', 1))


#: Bookkeeping of OSQP's generated solve loop that the direct KKT solve never reads
#: (file, OSQP's text, the text under #ifndef HELI_OSQP_FULL_INFO). The ADMM
#: iterates, the termination tests and the returned info but the gap integral stay
#: as OSQP computes them; -DHELI_OSQP_FULL_INFO builds OSQP's loop as generated.
TRIMS = (
    # the residuals and objective of iteration 1 are there for the indirect
    # solvers' accuracy (OSQP's own comment); every termination check computes
    # its own (update_info before check_termination)
    ("osqp_api.c",
     "    if(can_check_termination || can_print || can_adapt_rho || iter == 1) {\n",
     "    if(can_check_termination || can_print || can_adapt_rho) {\n"),
    # the objective and duality gap at each check are read only by the gap test
    # (check_dualgap); the solve computes them for its returned iterate at the end
    # (has_solution), and at the iteration cap here, so info->obj_val is unchanged
    ("auxil.c",
     "  compute_obj_val_dual_gap(solver, x, y, prim_obj_val, dual_obj_val, dual_gap);\n",
     "  if (solver->settings->check_dualgap || iter >= solver->settings->max_iter)\n"
     "    compute_obj_val_dual_gap(solver, x, y, prim_obj_val, dual_obj_val, dual_gap);\n"),
)


def trim_info(qdir: Path) -> None:
    """Put OSQP's generated loop's unread bookkeeping (:data:`TRIMS`) under
    ``#ifdef HELI_OSQP_FULL_INFO``: the same iterates, fewer products per solve."""
    texts = {}
    for name, old, _ in TRIMS:
        path = qdir / "src" / name
        text = texts.get(name) or path.read_text()
        if text.count(old) != 1:  # another OSQP: leave its loop as generated
            raise SolverError(f"OSQP's generated {name} is not the one heli_kkt trims "
                              f"(no single {old.strip()!r}); export with the pinned osqp")
        texts[name] = text
    for name, old, new in TRIMS:
        texts[name] = texts[name].replace(
            old, f"#ifdef HELI_OSQP_FULL_INFO\n{old}#else\n{new}#endif\n", 1)
    for name, text in texts.items():
        (qdir / "src" / name).write_text(text)


def _runtime_text(name: str) -> str:
    return resources.files("mpc.cexport").joinpath(name).read_text()


def write_tree(out: Path, design: RigParams, ctrl, est, provenance: dict) -> dict:
    """Write the C tree of ``ctrl`` behind ``est`` into ``out`` (created, must be empty
    or hold a previous export). Returns the provenance written to export.json."""
    tables = data.build_tables(design, ctrl, est)
    has_mpc = tables.dims.get("HELI_MPC_N", 0) > 0
    out.mkdir(parents=True, exist_ok=True)
    stale = [p.name for p in out.iterdir() if p.name not in _OURS]
    if stale and not (out / "export.json").exists():
        raise ConfigError(f"--out {out} holds files helilab did not write ({stale[0]} ...); "
                          "give an empty or new folder")
    for name in RUNTIME + TOOLS + (MPC_RUNTIME if has_mpc else ()):
        (out / name).write_text(_runtime_text(name))
    text = json.dumps(provenance, sort_keys=True)
    (out / "heli_ctrl_dims.h").write_text(data.dims_header(tables))
    (out / "heli_ctrl_data.c").write_text(data.data_source(tables, text))
    qdir = out / "osqp"
    if qdir.exists():  # a previous export's solver (of another design, or an MPC one)
        shutil.rmtree(qdir)
    if not has_mpc:
        for name in MPC_RUNTIME:
            (out / name).unlink(missing_ok=True)
    if has_mpc:
        ctrl.qp.solver.codegen(str(qdir), parameters="vectors", extension_name=None,
                               prefix="heli_qp_", force_rewrite=True)
        for extra in ("emosqp.c", "Makefile"):  # OSQP's demo program: not part of the build
            (qdir / extra).unlink(missing_ok=True)
        route_kernels(qdir)
        trim_info(qdir)
    (out / "Makefile").write_text(makefile(has_mpc))
    info = {**provenance, "dims": {k: int(tables.dims.get(k, 0)) for k in data.DIM_NAMES}}
    (out / "export.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    return info


_OURS = {*RUNTIME, *TOOLS, *MPC_RUNTIME, "heli_ctrl_replay", "heli_ctrl_fuzz",
         "heli_ctrl_dims.h", "heli_ctrl_data.c", "osqp", "Makefile", "export.json", LIB,
         "libheli_ctrl.a", "heli_ctrl.o", "heli_kalman.o", "heli_shape.o", "heli_ctrl_data.o",
         "heli_kkt.o"}


def build(out: Path, target: str = LIB) -> Path:
    """Run ``make`` in an exported tree; returns the built library."""
    if shutil.which("make") is None:
        raise SolverError("no make found: install make (and gcc) to build the export")
    res = subprocess.run(["make", "-s", f"CC={c_compiler()}", target], cwd=out,
                         capture_output=True, text=True)
    if res.returncode != 0:
        raise SolverError(f"building {out}/{target} failed: {res.stderr.strip()[-2000:]}")
    return out / target


def export(design: RigParams, spec: ExportSpec, out: Path, *, build_lib: bool = True,
           params_name: str = "") -> dict:
    """Export ``spec`` designed on ``design`` into the folder ``out``, and build it."""
    ctrl, est, _ = make_objects(design, spec)
    prov = {"controller": spec.controller, "estimator": spec.estimator,
            "kalman_gain": spec.kalman_gain if spec.estimator == "kalman" else None,
            "design": design.name, "params": params_name, "imu_seed": spec.seed,
            "mpc": _mpc_dict(ctrl) if spec.controller == "mpc" else None}
    info = write_tree(Path(out), design, ctrl, est, prov)
    if build_lib:
        build(Path(out), "all")
    return info


def _mpc_dict(ctrl) -> dict:
    c = ctrl.cfg
    return {"mode": c.mode.name, "block": c.block, "n_blocks": c.n_blocks,
            "blocks": list(c.block_lengths()), "p_max": c.p_max,
            "e_limits": list(c.e_limits) if c.e_limits is not None else None,
            "soft_weight": c.soft_weight, "prestabilize": c.prestabilize, "du_max": c.du_max}


def cached_build(design: RigParams, ctrl, est, cache: Path | None = None) -> Path:
    """Export ``ctrl``/``est`` into a cache folder keyed by the tables' content and build it.

    For the binding: the same design is exported and compiled once per machine.
    Returns the export folder.
    """
    from hw.native import cache_dir

    tables = data.build_tables(design, ctrl, est)
    key_src = data.dims_header(tables) + data.data_source(tables, "")
    key_src += "".join(_runtime_text(n) for n in RUNTIME + TOOLS + MPC_RUNTIME)
    key_src += c_compiler() + CFLAGS + repr(TRIMS)
    if hasattr(ctrl, "qp"):  # the QP's matrices and settings live in OSQP's workspace
        key_src += ctrl.qp.A.tobytes().hex() + ctrl.qp.H.tobytes().hex()
        key_src += json.dumps(ctrl.cfg.osqp, sort_keys=True)
    key = hashlib.sha256(key_src.encode()).hexdigest()[:16]
    root = (cache or cache_dir()) / "ctrl"
    folder = root / key
    if (folder / LIB).exists():
        return folder
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{key}."))
    try:
        write_tree(tmp, design, ctrl, est, {"cache_key": key})
        build(tmp)
        try:
            tmp.rename(folder)
        except OSError:  # built at the same time elsewhere: keep theirs
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder
