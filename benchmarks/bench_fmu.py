"""Co-Simulation steps of 2 ms through fmpy's low-level FMU2Slave calls, per second.

Target (issue 6): at least 100,000 steps/s, each step = set Vf, Vb
(fmi2SetReal), fmi2DoStep(2 ms), read the six outputs (fmi2GetReal).
Peer from the same run: the Python simulator's open-loop rate
(:func:`hw.sim.simulate_inputs`: native RK4 step from a Python loop).
Reference quoted by the issue (not measured here): a minimal CasADi-generated
FMI 2 FMU of the same plant reaches about 180,000 steps/s this way on this
kind of machine. Each figure is the best of several repeats after a warm-up.

Run: ``.venv/bin/python benchmarks/bench_fmu.py`` (about 20 s).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from hw import model, params, sim
from hw.fmu import export_fmu, layout

N_STEPS = 200_000
REPEATS = 3
TARGET = 100_000.0
QUOTED_MINIMAL_FMU = 180_000.0


def best_of(fn, repeats: int = REPEATS) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    p = params.preset("report_2019")
    tmp = Path(tempfile.mkdtemp(prefix="bench-fmu-"))
    try:
        t0 = time.perf_counter()
        path = export_fmu(p, tmp / "heli.fmu").path
        t_export = time.perf_counter() - t0
        md = read_model_description(str(path))
        extract(str(path), tmp / "unz")
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(tmp / "unz"), modelIdentifier="heli")
        fmu.instantiate()
        fmu.setupExperiment()
        # start in hover (true elevation 0) so the long run stays at the equilibrium
        fmu.setReal([layout.VR_X + i for i in range(6)], list(model.hover_state(p)))
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        vr_u = [layout.VR_U, layout.VR_U + 1]
        vr_y = [layout.VR_Y + i for i in range(6)]
        u = model.hover_input(p)
        uv = [float(u[0]), float(u[1])]
        h = sim.PLANT_DT
        set_real, do_step, get_real = fmu.setReal, fmu.doStep, fmu.getReal

        def fmu_loop(n=N_STEPS):
            t = 0.0
            for _ in range(n):
                set_real(vr_u, uv)
                do_step(t, h)
                get_real(vr_y)
                t += h

        fmu_loop(2000)
        t_fmu = best_of(fmu_loop)
        y = get_real(vr_y)
        fmu.terminate()
        fmu.freeInstance()

        uu = np.tile(u, (N_STEPS, 1))
        x0 = model.rest_state(p, e_encoder=-p.e_offset)
        sim.simulate_inputs(p, x0, uu[:2000])
        t_sim = best_of(lambda: sim.simulate_inputs(p, x0, uu))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rate_fmu = N_STEPS / t_fmu
    rate_sim = N_STEPS / t_sim
    print(f"export of the FMU: {t_export:.2f} s")
    print(f"FMU Co-Simulation via FMU2Slave (setReal, doStep 2 ms, getReal): "
          f"{rate_fmu:,.0f} steps/s  (target >= {TARGET:,.0f}; {N_STEPS} steps, best of {REPEATS})")
    print(f"Python simulator hw.sim.simulate_inputs, same run:              "
          f"{rate_sim:,.0f} steps/s")
    print(f"ratio FMU / Python simulator: {rate_fmu / rate_sim:.2f}")
    print(f"quoted minimal CasADi FMI 2 FMU (issue 6, not measured here): "
          f"{QUOTED_MINIMAL_FMU:,.0f} steps/s, ratio {rate_fmu / QUOTED_MINIMAL_FMU:.2f}")
    print(f"sanity, outputs after the runs from hover: p = {y[0]:.3g} rad, "
          f"e = {y[2]:.6f} rad (expected -e_offset = {-p.e_offset:.6f})")
    return 0 if rate_fmu >= TARGET else 1


if __name__ == "__main__":
    raise SystemExit(main())
