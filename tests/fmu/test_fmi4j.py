"""An importer not written in Python: FMI4j (Java) runs the FMU, hw.sim checks its numbers.

The Maven project ``fmi4j/`` (FMI4j ``fmi-import`` from Maven Central) is
built into a temporary directory; downloads are cached in ``~/.m2``.
"""

from __future__ import annotations

import io
import shutil
import subprocess

import numpy as np
import pytest

from hw import model, params, sim
from hw.fmu.check import check_inputs
from tests.conftest import REPO

pytestmark = pytest.mark.slow

MISSING = [t for t in ("java", "mvn") if shutil.which(t) is None]


@pytest.fixture(scope="module")
def runner_jar(tmp_path_factory):
    if MISSING:
        pytest.skip(f"FMI4j test needs {' and '.join(MISSING)} on PATH (CI has both)")
    build = tmp_path_factory.mktemp("fmi4j-build")
    proc = subprocess.run(["mvn", "-q", "-B", "-f", str(REPO / "fmi4j" / "pom.xml"), "package",
                           f"-Dheli.build.dir={build}"], capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return build / "heli-fmi4j-0.1.0-jar-with-dependencies.jar"


def run_fmi4j(jar, fmu, u, dt, tmp_path, **settings):
    inputs = tmp_path / "u.csv"
    np.savetxt(inputs, u, delimiter=",", fmt="%.17g")
    cmd = ["java", "-jar", str(jar), str(fmu), str(inputs), repr(dt)]
    cmd += [f"{k}={v!r}" for k, v in settings.items()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = np.genfromtxt(io.StringIO(proc.stdout), delimiter=",", names=True)
    return data


@pytest.mark.parametrize("which", ["heli_fmu", "lag_fmu"])
def test_fmi4j_loads_sets_steps_and_matches_python(which, request, runner_jar, lag_params,
                                                   tmp_path):
    fmu = request.getfixturevalue(which)
    base = params.preset("report_2019") if which == "heli_fmu" else lag_params
    p = base.with_(J_p=0.05)  # the parameter FMI4j sets
    u = check_inputs(p, 800, seed=5)
    x0 = model.rest_state(p, e_encoder=0.1)
    got = run_fmi4j(runner_jar, fmu, u, sim.PLANT_DT, tmp_path, J_p=0.05,
                    x_e=float(x0[model.State.E]))
    ref = sim.simulate_inputs(p, x0, u)
    assert got.shape == (801,)
    for i, nm in enumerate(model.STATE_NAMES[:ref.shape[1]]):
        # printed with 17 digits: exact round trip; the same generated RK4 code runs
        np.testing.assert_allclose(got[f"x_{nm}"], ref[:, i], rtol=0, atol=1e-8, err_msg=nm)
    np.testing.assert_allclose(got["e"], ref[:, model.State.E] - p.e_offset, rtol=0, atol=1e-8)
    np.testing.assert_allclose(got["time"][-1], 800 * sim.PLANT_DT, rtol=1e-12)
    # J_p was really set: the default J_p gives a different pitch trajectory
    other = sim.simulate_inputs(base, x0, u)
    assert np.max(np.abs(other[:, 0] - got["x_p"])) > 1e-3
