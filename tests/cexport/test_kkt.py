"""heli_kkt: the MPC tree's dense linear algebra inside OSQP's generated solver.

The equality with the Python MPC (test_mpc.py) holds with it; these tests bind
it to OSQP's own sparse C code of the same tree, check that its AVX2 and
generic builds agree to the bit, that skipping the solve loop's unread
bookkeeping changes no bit, and check the routing of OSQP's products.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from hw import params
from hw.errors import SolverError
from mpc.cexport.export import CFLAGS, KERNELS, TRIMS, export, route_kernels, trim_info
from mpc.controller import MpcController
from mpc.design import DESIGNS, config_for

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=DESIGNS)
def mpc_tree(request, c_build):
    """The MPC tree of each design: the present QP (62 x 98) and the lean one (8 x 12)."""
    design = params.preset("report_2019")
    return c_build(design, MpcController(design, config_for(request.param)))


def _inputs(n=600, hold=30, seed=5):
    """(n, 11) [t, x_hat (6), r (4)]: states and references that jump every ``hold``
    steps (each jump a cold problem for the warm start: long solves, clamps, soft
    limits), held in between (the warm start converging)."""
    rng = np.random.default_rng(seed)
    rows = np.zeros((n, 11))
    lo = np.array([-0.5, -1.5, -0.35, -0.6, -0.5, -0.5, -0.6, -0.4, 0.0, 0.0])
    hi = np.array([0.5, 1.5, 0.25, 0.6, 0.5, 0.5, 0.6, 0.4, 0.0, 0.0])
    for k in range(n):
        if k % hold == 0:
            v = rng.uniform(lo, hi)
        rows[k, 0] = 0.002 * k
        rows[k, 1:] = v
    return rows


def _replay(tree, tmp_path, name, extra_flags, rows):
    """Commands and iterations, (n, 3), of a copy of ``tree`` built with ``extra_flags``."""
    folder = tmp_path / name
    shutil.copytree(tree, folder, ignore=shutil.ignore_patterns("*.o", "*.a", "*.so",
                                                                "heli_ctrl_replay"))
    flags = f"{CFLAGS} {extra_flags}".strip()
    res = subprocess.run(["make", "-s", f"CFLAGS={flags}", "heli_ctrl_replay"], cwd=folder,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    src, dst = tmp_path / f"{name}.in", tmp_path / f"{name}.out"
    rows.tofile(src)
    subprocess.run([str(folder / "heli_ctrl_replay"), "control", str(src), str(dst)],
                   check=True)
    return np.fromfile(dst).reshape(-1, 5)[:, 2:]


@pytest.fixture(scope="module")
def replays(mpc_tree, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("kkt")
    rows = _inputs()
    return {name: _replay(mpc_tree, tmp, name, flags, rows)
            for name, flags in (("dense", ""), ("generic", "-DHELI_KKT_NO_CLONES"),
                                ("sparse", "-DHELI_KKT_OFF"),
                                ("full_info", "-DHELI_OSQP_FULL_INFO"))}


def test_dense_solve_equals_osqp_sparse_code(replays):
    """The reduced KKT solve and the dense products against OSQP's own LDL' and CSC
    code on the same workspace: the same iterations every step, the same commands but
    for the order of sums (measured ~1e-13 V present, ~6e-14 V lean; 1e-9 V leaves
    room for the solves that run to the iteration cap, where rounding accumulates
    over 80 iterations)."""
    d, s = replays["dense"], replays["sparse"]
    np.testing.assert_array_equal(d[:, 2], s[:, 2])
    np.testing.assert_allclose(d[:, :2], s[:, :2], rtol=0, atol=1e-9)
    assert np.any(d[:, 2] >= 80) and np.any(d[:, 2] <= 10)  # capped and warm solves met
    assert np.ptp(d[:, :2]) > 5.0  # the clamp at both ends, not a quiet hover


def test_generic_and_vector_builds_give_the_same_bits(replays):
    """The range loops are elementwise with a*b + c unfused: the AVX2 clone (where the
    CPU has it) and the generic build compute every entry alike."""
    np.testing.assert_array_equal(replays["dense"], replays["generic"])


def test_trimmed_bookkeeping_gives_the_same_bits(replays, mpc_tree):
    """Without OSQP's unread bookkeeping (export.TRIMS) the solver computes the same
    iterates: commands and iterations to the bit, capped solves included."""
    np.testing.assert_array_equal(replays["dense"], replays["full_info"])
    for name, old, new in TRIMS:
        text = (mpc_tree / "osqp" / "src" / name).read_text()
        assert text.count("#ifdef HELI_OSQP_FULL_INFO") == 1
        assert f"HELI_OSQP_FULL_INFO\n{old}#else\n{new}#endif" in text


def test_an_unknown_solve_loop_is_refused(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in {n for n, _, _ in TRIMS}:
        (src / name).write_text("int f(void) { return 0; }\n")
    with pytest.raises(SolverError, match="is not the one heli_kkt trims"):
        trim_info(tmp_path)
    assert "HELI_OSQP" not in (src / "auxil.c").read_text()  # left as it was


def test_matrix_c_calls_the_dense_products(mpc_tree):
    text = (mpc_tree / "osqp" / "src" / "matrix.c").read_text()
    assert '#include "heli_kkt.h"' in text
    for name in KERNELS:
        assert f"{name}(" not in text.replace(f"heli_kkt_{name[4:]}(", "")
    assert sum(text.count(f"heli_kkt_{name[4:]}(") for name in KERNELS) == 4


def test_an_unknown_matrix_c_is_refused(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    (src / "matrix.c").write_text('#include "csc_math.h"\nvoid f(void) { csc_Axpy(0); }\n')
    with pytest.raises(SolverError, match="matrix.c is not the one heli_kkt routes"):
        route_kernels(tmp_path)
    assert "heli_kkt" not in (src / "matrix.c").read_text()  # left as it was


def test_linear_export_over_an_mpc_one_drops_the_solver(tmp_path):
    """Exporting the LQR+I into a folder that held an MPC export: OSQP's tree and the
    dense kernels go (the FMU compiles every .c of the folder), and it builds."""
    from mpc.cexport.export import ExportSpec

    design = params.preset("report_2019")
    out = tmp_path / "ctrl"
    export(design, ExportSpec(controller="mpc"), out, build_lib=False)
    assert (out / "osqp").is_dir() and (out / "heli_kkt.c").exists()
    export(design, ExportSpec(controller="lqri"), out)
    assert not (out / "osqp").exists() and not (out / "heli_kkt.c").exists()
    assert (out / "libheli_ctrl.so").exists()
