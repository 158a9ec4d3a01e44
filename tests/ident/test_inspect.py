"""heli-ident inspect: what a log holds, and advice on a wrong row map."""

import json

import numpy as np
import pytest
import scipy.io
from matplotlib.figure import Figure

from hw.log import DEFAULT_UNITS
from ident import cli
from ident import inspect as I

#: The ksteinsland_part1 row map, as a layout file (rows 0..9).
ROWS = {"t": 0, "p_ref": 1, "Vd": 2, "Vs": 3, "lambda": 4, "lambda_dot": 5, "p": 6,
        "p_dot": 7, "e": 8, "e_dot": 9}


def _layout(path, swap=(), **extra):
    sig = dict(ROWS)
    for a, b in swap:
        sig[a], sig[b] = sig[b], sig[a]
    lines = ['name = "test"', 'variable = "data"'] + [f"{k} = {v!r}" for k, v in extra.items()]
    lines += ["[signals]"] + [f"{k} = {v}" for k, v in sig.items()]
    path.write_text("\n".join(lines).replace("'", '"') + "\n")
    return path


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    """A 20 s "To File" matrix shaped like a flight: 1 s on the table, take-off, pitch and
    elevation motion, travel winding up; rates are the exact derivatives, Vd the pitch
    acceleration over K1 (eq. 2a)."""
    d = tmp_path_factory.mktemp("inspect")
    t = np.arange(0, 20, 0.002)
    up = np.clip((t - 1.0) / 2.0, 0, 1)
    e = -0.5 + 0.5 * (0.5 - 0.5 * np.cos(np.pi * up)) + 0.05 * np.sin(0.7 * t) * up
    p = 0.2 * np.sin(0.9 * t) * up ** 2 + 0.05 * np.sin(3.1 * t) * up ** 2
    lam = 0.3 * np.maximum(t - 3, 0) ** 1.2
    g = np.gradient
    p_dot, e_dot, lam_dot = g(p, t), g(e, t), g(lam, t)
    vd = g(p_dot, t) / 0.58
    vs = np.where(t < 1.0, 0.0, 7.5 + 0.4 * np.sin(0.3 * t))
    p_ref = np.where(t > 5, 0.2, 0.0)
    data = np.vstack([t, p_ref, vd, vs, lam, lam_dot, p, p_dot, e, e_dot])
    scipy.io.savemat(d / "run.mat", {"data": data})
    return d / "run.mat"


def test_a_clean_log_reads_with_no_advice(log_file, tmp_path, capsys):
    lay = _layout(tmp_path / "ok.toml", rig="heli_3_10")
    png = tmp_path / "log.png"
    rc = cli.main(["inspect", str(log_file), "--layout", str(lay), "--plot", str(png),
                   "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0, out["advice"] + out["problems"]
    assert out["ok"] and out["n"] == 10_000
    assert out["dt_s"] == pytest.approx(0.002, rel=1e-9)  # a 2 ms grid from arange
    assert out["duration_s"] == pytest.approx(19.998, rel=1e-9)
    sig = {s["name"]: s for s in out["signals"]}
    assert sig["e"]["min"] == pytest.approx(-0.5) and sig["e"]["unit"] == "rad"
    assert sig["Vf"]["unit"] == "V" and sig["p_dot"]["unit"] == "rad/s"
    # the head leaves the table at 1 s: the fitted stretch starts after it (and the warm-up)
    (a, b), = out["segments_s"]
    assert 1.0 < a < 1.5 and b == pytest.approx(19.998, abs=0.01)
    assert out["glitch_times_s"] == []
    assert png.stat().st_size > 20_000


def test_text_report_names_everything(log_file, tmp_path, capsys):
    rc = cli.main(["inspect", str(log_file), "--layout", str(_layout(tmp_path / "a.toml"))])
    text = capsys.readouterr().out
    assert rc == 0
    for word in ("10000 samples", "sample time 2 ms", "duration 19.998 s", "flight segments",
                 "glitches: none", "hover windows", "the row map looks right"):
        assert word in text
    for name in ROWS:
        if name != "t":
            assert f"\n  {name} " in text


@pytest.mark.parametrize(("swap", "want"), [
    ((("p", "e"),), ["row 8 mapped as 'p' does not look like pitch", "set p = 6",
                     "set e = 8"]),
    ((("Vs", "Vd"),), ["rows 2 (mapped as 'Vs') and 3 (mapped as 'Vd') look swapped",
                       "set Vd = 2, Vs = 3"]),
    ((("p_dot", "e_dot"),), ["row 9 mapped as 'p_dot' is not the derivative of row 6",
                             "set p_dot = 7", "set e_dot = 9"]),
])
def test_a_wrong_row_map_gets_advice_pointing_the_right_way(log_file, tmp_path, capsys, swap,
                                                            want):
    rc = cli.main(["inspect", str(log_file), "--layout", str(_layout(tmp_path / "w.toml",
                                                                     swap))])
    text = capsys.readouterr().out
    assert rc == 1
    for w in want:
        assert w in text, text


def test_vs_tilde_against_vd_by_the_pitch_acceleration(log_file, tmp_path):
    # both near 0 V: only eq. (2a) tells them apart
    raw = scipy.io.loadmat(log_file)["data"]
    raw[3] -= 7.5
    scipy.io.savemat(tmp_path / "tilde.mat", {"data": raw})
    ok = I.inspect(tmp_path / "tilde.mat", _layout(tmp_path / "t.toml", sum_voltage="Vs_tilde",
                                                   vs0=7.5))
    assert ok.ok, ok.advice
    bad = I.inspect(tmp_path / "tilde.mat", _layout(tmp_path / "b.toml", (("Vs", "Vd"),),
                                                    sum_voltage="Vs_tilde", vs0=7.5))
    assert any("look swapped" in a and "pitch acceleration" in a for a in bad.advice)


def test_plot_is_a_figure_with_units_and_legends(log_file, tmp_path):
    import matplotlib

    backend = matplotlib.get_backend()
    fig = I.plot(I.inspect(log_file, _layout(tmp_path / "p.toml")))
    assert isinstance(fig, Figure) and matplotlib.get_backend() == backend
    for ax in fig.axes:
        assert "[" in ax.get_ylabel() and ax.get_legend() is not None
    assert fig.axes[-1].get_xlabel() == "t [s]"


def test_unreadable_input_exit_2(tmp_path, capsys):
    assert cli.main(["inspect", str(tmp_path / "none.mat"), "--layout",
                     "ksteinsland_part1"]) == 2
    assert "log file not found" in capsys.readouterr().err
    (tmp_path / "junk.mat").write_bytes(b"not a mat file at all" * 10)
    assert cli.main(["inspect", str(tmp_path / "junk.mat"), "--layout",
                     "ksteinsland_part1"]) == 2
    assert "junk.mat" in capsys.readouterr().err


@pytest.mark.realdata
@pytest.mark.slow
def test_every_shipped_layout_on_its_real_logs(real_data):
    from tests.conftest import layout_for

    manifest = json.loads((real_data / "manifest.json").read_text())
    seen = set()
    for m in manifest:
        lay = layout_for(m["file"])
        ins = I.inspect(real_data / m["file"], lay)
        assert ins.ok, (m["file"], ins.advice, ins.problems)
        assert ins.dt == pytest.approx(m["sample_time_s"], rel=1e-6)  # a 500 Hz clock
        assert ins.duration == pytest.approx(m["duration_s"], abs=ins.dt)
        names = {s.name: s for s in ins.signals}
        assert set(m["signals"].values()) <= set(names) | {"t"}
        for s in names.values():
            assert s.unit == DEFAULT_UNITS.get(s.name, "")
            assert s.min <= s.mean <= s.max
        if m["has_voltages"]:
            assert ins.segments and sum(b - a for a, b in ins.segments) > 3.0
        if lay not in seen:  # one plot per family
            seen.add(lay)
            fig = I.plot(ins)
            assert all(ax.get_legend() is not None for ax in fig.axes)
    assert len(seen) == 7


@pytest.mark.realdata
def test_real_swapped_rows_get_advice(real_data, tmp_path):
    f = real_data / "KSteinsland/1_monovariable_control/data.m25__ang45.mat"
    ins = I.inspect(f, _layout(tmp_path / "s.toml", (("p", "e"), ("Vs", "Vd"))))
    text = "\n".join(ins.advice)
    assert "row 8 mapped as 'p' does not look like pitch" in text and "set p = 6" in text
    assert "set Vd = 2, Vs = 3" in text


def test_a_glitch_is_found_and_named(log_file, tmp_path, capsys):
    raw = scipy.io.loadmat(log_file)["data"]
    raw[3, 5000] = 1e4  # one Vs sample far outside any physical range, at t = 10 s
    scipy.io.savemat(tmp_path / "glitch.mat", {"data": raw})
    ins = I.inspect(tmp_path / "glitch.mat", _layout(tmp_path / "g.toml"))
    assert ins.glitch_times == (10.0,)
    assert any("voltage glitch" in p and "sample 5000" in p for p in ins.problems)
    # the fitted stretches leave the glitch out, with its guard either side
    assert all(not (a <= 10.0 <= b) for a, b in ins.segments) and len(ins.segments) == 2
    assert not ins.advice  # the row map itself is right
    rc = cli.main(["inspect", str(tmp_path / "glitch.mat"), "--layout",
                   str(tmp_path / "g.toml")])
    assert rc == 1 and "glitches: 1 sample(s), first at 10.000 s" in capsys.readouterr().out


def test_a_run_split_over_two_files(log_file, tmp_path, capsys):
    raw = scipy.io.loadmat(log_file)["data"]
    scipy.io.savemat(tmp_path / "enc.mat", {"enc": raw[[0, 4, 5, 6, 7, 8, 9]]})
    scipy.io.savemat(tmp_path / "cmd.mat", {"cmd": raw[[0, 2, 3]]})
    lay = tmp_path / "pair.toml"
    lay.write_text('name = "pair"\n'
                   '[[part]]\nvariable = "enc"\n[part.signals]\n'
                   't = 0\nlambda = 1\nlambda_dot = 2\np = 3\np_dot = 4\ne = 5\ne_dot = 6\n'
                   '[[part]]\nvariable = "cmd"\n[part.signals]\nt = 0\nVd = 1\nVs = 2\n')
    rc = cli.main(["inspect", f"{tmp_path / 'enc.mat'}+{tmp_path / 'cmd.mat'}", "--layout",
                   str(lay), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["n"] == 10_000
    assert {"p", "e", "lambda", "Vs", "Vd", "Vf", "Vb"} <= {s["name"] for s in out["signals"]}
    assert len(out["segments_s"]) == 1


def test_travel_mapped_as_pitch_is_not_blamed_on_degrees(log_file, tmp_path, capsys):
    raw = scipy.io.loadmat(log_file)["data"]
    raw[4] *= 3.0  # travel winds up past the stops a pitch could reach (> 3.5 rad)
    scipy.io.savemat(tmp_path / "wound.mat", {"data": raw})
    rc = cli.main(["inspect", str(tmp_path / "wound.mat"), "--layout",
                   str(_layout(tmp_path / "s.toml", (("p", "lambda"),)))])
    text = capsys.readouterr().out
    assert rc == 1
    assert "row 4 mapped as 'p' does not look like pitch" in text and "set p = 6" in text
    # the reader itself points at the row map, not at the unit
    assert "looks like degrees" not in text and "check the [signals] row map" in text
    assert text.index("advice:") < text.index("problem:")
