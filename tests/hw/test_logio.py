"""Reading rig logs through layouts, and every bad-log case of the validation."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

from hw import logio
from hw.errors import LogFormatError
from tests.conftest import layout_for

PART1_ROWS = ("t", "p_ref", "Vd", "Vs", "lambda", "lambda_dot", "p", "p_dot", "e", "e_dot")


def _part1_matrix(rng, n=500, dt=0.002):
    """A clean matrix in the KSteinsland part-1 row order, shape (10, n)."""
    t = np.arange(n) * dt
    m = np.zeros((10, n))
    m[0] = t
    m[1] = 0.1 * np.sign(np.sin(t))
    m[2] = rng.normal(0.0, 1.0, n)  # Vd
    m[3] = 8.0 + rng.normal(0.0, 0.5, n)  # Vs
    m[4] = 0.3 * t
    m[6] = 0.2 * np.sin(3 * t)
    m[8] = -0.53 + 0.1 * t
    return m


def _save(tmp_path, m, name="run.mat", var="data"):
    path = tmp_path / name
    scipy.io.savemat(path, {var: m})
    return path


def test_part1_reads_canonical_signals(tmp_path, rng):
    m = _part1_matrix(rng)
    log = logio.read_log(_save(tmp_path, m), "ksteinsland_part1")
    np.testing.assert_array_equal(log.t, m[0])
    np.testing.assert_array_equal(log["p"], m[6])
    # Vs = Vf + Vb, Vd = Vb - Vf exactly (up to rounding of the halving)
    np.testing.assert_allclose(log["Vf"] + log["Vb"], m[3], atol=1e-12)
    np.testing.assert_allclose(log["Vb"] - log["Vf"], m[2], atol=1e-12)
    assert log.meta["rig"] == "heli_3_10"
    assert log.units["p"] == "rad"


def test_every_shipped_layout_loads():
    names = logio.shipped_layouts()
    assert {"ksteinsland_part1", "ksteinsland_task1_imu", "ksteinsland_task1_ground",
            "ksteinsland_task3_kalman", "pederhly_lab1", "ksteinsland_lqr",
            "ksteinsland_lqri"} <= set(names)
    for name in names:
        assert logio.load_layout(name).name == name


@pytest.mark.realdata
def test_every_real_log_reads_with_its_layout(real_data):
    manifest = json.loads((real_data / "manifest.json").read_text())
    for entry in manifest:
        f = entry["file"]
        lay = logio.load_layout(layout_for(f))
        # the layout's row map is the manifest's (every signal the manifest names)
        rows = {name: int(row) for row, name in entry["signals"].items()}
        assert {k: v for k, v in lay.signals.items() if k in rows} == rows, f
        log = logio.read_log(real_data / f, lay)
        # the manifest's duration, to one sample
        assert log.duration == pytest.approx(entry["duration_s"], abs=0.0021)
        if entry["has_voltages"]:
            assert "Vf" in log and "Vb" in log


# --- bad logs: every case names the file, the signal and the first bad sample ------------

def test_nan_names_signal_and_sample(tmp_path, rng):
    m = _part1_matrix(rng)
    m[6, 123] = np.nan
    path = _save(tmp_path, m)
    with pytest.raises(LogFormatError, match=r"run\.mat: signal 'p': non-finite .* sample 123"):
        logio.read_log(path, "ksteinsland_part1")


def test_inf_in_voltage(tmp_path, rng):
    m = _part1_matrix(rng)
    m[3, 7] = np.inf
    with pytest.raises(LogFormatError, match=r"signal 'Vs': non-finite value \(inf\) at sample 7"):
        logio.read_log(_save(tmp_path, m), "ksteinsland_part1")


def test_time_not_increasing(tmp_path, rng):
    m = _part1_matrix(rng)
    m[0, 200] = m[0, 199]
    with pytest.raises(LogFormatError, match=r"signal 't': time not increasing at sample 200"):
        logio.read_log(_save(tmp_path, m), "ksteinsland_part1")


def test_gap_in_time(tmp_path, rng):
    m = _part1_matrix(rng)
    m[0, 300:] += 0.5
    with pytest.raises(LogFormatError, match=r"signal 't': gap of 0\.502 s before sample 300"):
        logio.read_log(_save(tmp_path, m), "ksteinsland_part1")


def test_rows_of_different_lengths_vars(tmp_path, rng):
    m = _part1_matrix(rng)
    path = tmp_path / "vars.mat"
    scipy.io.savemat(path, {"time": m[0], "pitch": m[6][:-10], "elev": m[8], "trav": m[4]})
    lay = tmp_path / "vars.toml"
    lay.write_text('format = "vars"\n[signals]\nt = "time"\np = "pitch"\ne = "elev"\n'
                   'lambda = "trav"\n')
    with pytest.raises(LogFormatError, match=r"vars\.mat: signal 'p' has 490 samples, time has "
                                             r"500 .*different lengths"):
        logio.read_log(path, lay)


def test_rows_of_different_lengths_csv(tmp_path):
    path = tmp_path / "run.csv"
    path.write_text("t,p,e\n0,0,0\n0.002,0.1\n")
    lay = tmp_path / "csv.toml"
    lay.write_text('format = "csv"\n[signals]\nt = "t"\np = "p"\ne = "e"\n')
    with pytest.raises(LogFormatError, match=r"run\.csv: data row 1 has 2 columns"):
        logio.read_log(path, lay)


def test_struct_time_and_values_of_different_lengths(tmp_path, rng):
    m = _part1_matrix(rng)
    st = {"time": m[0][:, None], "signals": {"values": m[1:, :-5].T, "dimensions": 9}}
    path = tmp_path / "ws.mat"
    scipy.io.savemat(path, {"ws": st})
    lay = tmp_path / "ws.toml"
    lay.write_text('format = "struct"\n[signals]\nt = 0\np = 5\n')
    with pytest.raises(LogFormatError, match=r"signal 'p' has 495 samples, time has 500"):
        logio.read_log(path, lay)


def test_missing_required_signal(tmp_path, rng):
    m = _part1_matrix(rng)[:8]  # rows 8, 9 (e, e_dot) cut off
    with pytest.raises(LogFormatError, match=r"signal 'e': row 8 does not exist"):
        logio.read_log(_save(tmp_path, m), "ksteinsland_part1")
    lay = tmp_path / "short.toml"
    lay.write_text('required = ["t", "p", "e"]\n[signals]\nt = 0\np = 6\n')
    with pytest.raises(LogFormatError, match=r"missing required signal 'e'"):
        logio.read_log(_save(tmp_path, m), lay)


def test_degrees_when_told_radians(tmp_path, rng):
    m = _part1_matrix(rng)
    m[6] = np.rad2deg(m[6])
    m[8] = np.rad2deg(m[8])
    with pytest.raises(LogFormatError, match=r"signal 'p': .* looks like degrees") as exc:
        logio.read_log(_save(tmp_path, m), "ksteinsland_part1")
    # every problem is collected, not only the first
    assert any("signal 'e'" in p for p in exc.value.problems)


def test_degrees_layout_converts(tmp_path, rng):
    m = _part1_matrix(rng)
    ref = m.copy()
    m[[1, 4, 5, 6, 7, 8, 9]] = np.rad2deg(m[[1, 4, 5, 6, 7, 8, 9]])
    lay = tmp_path / "deg.toml"
    base = (logio.resources.files("hw") / "layouts" / "ksteinsland_part1.toml").read_text()
    lay.write_text(base.replace('angle_unit = "rad"', 'angle_unit = "deg"'))
    log = logio.read_log(_save(tmp_path, m), lay)
    np.testing.assert_allclose(log["p"], ref[6], rtol=1e-12)  # exact conversion
    np.testing.assert_allclose(log["lambda_dot"], ref[5], rtol=1e-12)


def test_voltage_glitch_reported_then_allowed(tmp_path, rng):
    m = _part1_matrix(rng)
    m[3, 250] = 1.0e4
    path = _save(tmp_path, m)
    with pytest.raises(LogFormatError, match=r"signal 'Vs': voltage glitch 1e\+04 V at sample 250"):
        logio.read_log(path, "ksteinsland_part1")
    log = logio.read_log(path, "ksteinsland_part1", allow_glitches=True)
    assert log.meta["glitches"] == [250]
    assert log["glitch"][250] == 1.0 and log["glitch"].sum() == 1.0


def test_vs_tilde_adds_vs0_back(tmp_path, rng):
    n = 100
    m = np.zeros((23, n))
    m[0] = np.arange(n) * 0.002
    m[3] = rng.normal(0.0, 0.3, n)  # Vs_tilde
    m[4] = rng.normal(0.0, 0.3, n)  # Vd
    m[19] = -0.53
    log = logio.read_log(_save(tmp_path, m), "ksteinsland_task3_kalman")
    np.testing.assert_allclose(log["Vs"], m[3] + 7.5, atol=1e-12)  # Vs = Vs_tilde + Vs0
    np.testing.assert_allclose(log["Vf"] + log["Vb"], m[3] + 7.5, atol=1e-12)


def test_sign_and_vf_vb_input(tmp_path, rng):
    n = 50
    t = np.arange(n) * 0.002
    vf, vb = rng.uniform(0, 5, n), rng.uniform(0, 5, n)
    path = tmp_path / "fb.csv"
    rows = ["time,pitch,elev,trav,front,back"]
    rows += [f"{t[i]},{0.1},{-0.2},{0.0},{vf[i]},{vb[i]}" for i in range(n)]
    path.write_text("\n".join(rows) + "\n")
    lay = tmp_path / "fb.toml"
    lay.write_text('format = "csv"\nrequired = ["t", "p", "Vf", "Vb"]\n[signals]\nt = "time"\n'
                   'p = "pitch"\ne = "elev"\nlambda = "trav"\nVf = "front"\nVb = "back"\n'
                   '[sign]\np = -1\n')
    log = logio.read_log(path, lay)
    np.testing.assert_allclose(log["p"], -0.1)  # sign flipped
    np.testing.assert_allclose(log["Vs"], vf + vb, rtol=1e-12)
    np.testing.assert_allclose(log["Vd"], vb - vf, rtol=1e-12, atol=1e-12)


def test_pair_of_files_joined_by_time(tmp_path, rng):
    n = 400
    t = np.arange(n) * 0.002
    inputs = np.vstack([t, 8 + np.sin(t), np.cos(t)])  # t, Vs, Vd
    t2 = t[10:] + 0.001  # encoder file starts later, half a sample shifted
    enc = np.vstack([t2, 0.1 * t2, -0.5 + 0.2 * t2, 0.3 * t2])  # t, p, e, lambda
    a, b = _save(tmp_path, inputs, "in.mat"), _save(tmp_path, enc, "enc.mat")
    lay = tmp_path / "pair.toml"
    lay.write_text('name = "pair"\nrequired = ["t", "p", "e", "lambda", "Vs", "Vd"]\n'
                   '[[part]]\n[part.signals]\nt = 0\nVs = 1\nVd = 2\n'
                   '[[part]]\n[part.signals]\nt = 0\np = 1\ne = 2\nlambda = 3\n')
    log = logio.read_log([a, b], lay)
    assert log.t[0] >= t2[0] and log.t[-1] <= t2[-1]  # cropped to the overlap
    np.testing.assert_allclose(log["p"], 0.1 * log.t, atol=1e-12)  # linear signal: exact interp
    np.testing.assert_allclose(log["Vs"], 8 + np.sin(log.t), atol=1e-12)
    with pytest.raises(LogFormatError, match=r"joins 2 files per run, got 1"):
        logio.read_log(a, lay)


def test_bad_layout_and_missing_file(tmp_path):
    with pytest.raises(LogFormatError, match=r"nope: layout not found"):
        logio.load_layout("nope")
    lay = tmp_path / "bad.toml"
    lay.write_text('sum_voltage = "Vs_tilde"\n[signals]\nt = 0\nVs = 1\n')
    with pytest.raises(LogFormatError, match=r"gives no vs0"):
        logio.load_layout(lay)
    with pytest.raises(LogFormatError, match=r"missing\.mat: log file not found"):
        logio.read_log(tmp_path / "missing.mat", "ksteinsland_part1")
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"not a mat file at all")
    with pytest.raises(LogFormatError, match=r"junk\.mat: cannot read"):
        logio.read_log(junk, "ksteinsland_part1")
