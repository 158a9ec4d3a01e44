"""Silent garbage: inputs that used to give exit 0 with a wrong answer, a generated corpus.

Each bad log is made from one clean synthetic rig log by one corruption, in
each container the readers take (the native ``.npz``, a CSV through a
layout); every one must be refused with exit 2 and a line naming the file,
the signal and the first bad sample, and nothing written. Fits that cannot
be trusted (no excitation, the iteration cap) exit 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from hw import log as hwlog
from hw import logio
from hw.errors import LogFormatError
from ident import cli as ident_cli
from ident import synthetic
from tests.cli.corpus import CSV_LAYOUT as CORPUS_CSV_LAYOUT
from tests.cli.corpus import Case, run_case, save_npz

N_BAD = 337  # the first bad sample of every corruption (not 0: the search must find it)

#: corruption name -> (signal, function of the clean array, what the message says)
CORRUPTIONS = {
    "nan-p": ("p", lambda v: _at(v, np.nan), "non-finite"),
    "inf-Vs": ("Vs", lambda v: _at(v, np.inf), "non-finite"),
    "nan-t": ("t", lambda v: _at(v, np.nan), "non-finite"),
    "megavolt-Vd": ("Vd", lambda v: _at(v, 1e6), "voltage glitch"),
    "glitch-98V-Vs": ("Vs", lambda v: _at(v, 98.0), "voltage glitch"),
    "glitch-98V-Vf": ("Vf", lambda v: _at(v, -98.0), "voltage glitch"),
    "time-backwards": ("t", lambda v: _at(v, v[N_BAD - 1] - 0.001), "time not increasing"),
    "time-gap": ("t", lambda v: np.where(np.arange(v.size) >= N_BAD, v + 0.5, v), "gap"),
}


def _at(v: np.ndarray, value: float) -> np.ndarray:
    v = v.copy()
    v[N_BAD] = value
    return v


@pytest.fixture(scope="module")
def clean() -> dict[str, np.ndarray]:
    lg = synthetic.make_log(synthetic.synthetic_rig(), duration=3.0, seed=4)
    return {"t": lg.t, **{k: lg[k] for k in ("p", "e", "lambda", "Vs", "Vd", "Vf", "Vb")}}


#: The canonical CSV layout of the corpus, as it is.
CSV_LAYOUT = CORPUS_CSV_LAYOUT.format(extra="", signals="")


def _write_csv(path, sig: dict[str, np.ndarray]) -> None:
    cols = [c for c in ("t", "p", "e", "lambda", "Vs", "Vd")]
    lines = [",".join(cols)] + [",".join(repr(float(sig[c][i])) for c in cols)
                                for i in range(sig["t"].size)]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def work(tmp_path_factory, clean):
    w = tmp_path_factory.mktemp("garbage")
    (w / "garbage.toml").write_text(CSV_LAYOUT)
    for name, (sig, f, _) in CORRUPTIONS.items():
        bad = dict(clean)
        bad[sig] = f(bad[sig])
        if sig in ("Vf", "Vb"):  # keep the sums consistent with the corrupted motor
            bad["Vs"], bad["Vd"] = bad["Vf"] + bad["Vb"], bad["Vb"] - bad["Vf"]
        save_npz(w / f"{name}.npz", bad)
        _write_csv(w / f"{name}.csv", bad)
    deg = dict(clean, e=np.rad2deg(clean["e"] - 0.5), p=np.rad2deg(clean["p"]))
    save_npz(w / "degrees.npz", deg)
    swap = dict(clean, p=clean["Vs"], Vs=clean["p"])
    save_npz(w / "swapped.npz", swap)
    return w


def _log_cases() -> list[Case]:
    out = []
    for name, (_, _, what) in CORRUPTIONS.items():
        for fmt in ("npz", "csv"):
            lay = ("--layout", "garbage.toml") if fmt == "csv" else ()
            out.append(Case(f"fit-{name}-{fmt}", ("fit", f"{name}.{fmt}", *lay, "--out",
                                                  "fit.toml", "--report", "rep"), 2,
                            (f"{name}.{fmt}", what, f"sample {N_BAD}")))
            out.append(Case(f"validate-{name}-{fmt}", ("validate", "--params", "heli_3_10",
                                                       f"{name}.{fmt}", *lay), 2,
                            (f"{name}.{fmt}", what, f"sample {N_BAD}")))
    return out


@pytest.mark.parametrize("case", _log_cases(), ids=lambda c: c.name)
def test_bad_log_corpus(work, capsys, case):
    err = run_case(ident_cli.main, "heli-ident", case, work, capsys)
    assert "signal '" in err  # names the signal


def test_degrees_get_the_unit_advice(work, capsys):
    err = run_case(ident_cli.main, "heli-ident",
                   Case("deg", ("fit", "degrees.npz", "--out", "f.toml"), 2,
                        ("degrees.npz", "signal '")), work, capsys)
    assert 'angle_unit = "deg"' in err


def test_swapped_rows_get_the_row_map_advice(work, capsys):
    err = run_case(ident_cli.main, "heli-ident",
                   Case("swap", ("fit", "swapped.npz", "--out", "f.toml"), 2,
                        ("swapped.npz", "signal 'p'", "row map")), work, capsys)
    assert "angle_unit" not in err.replace("angle_unit would not fix it", "")
    assert "swapped" in err


def test_98_volt_glitch_caught_by_the_rig_default(clean, tmp_path):
    lay = logio.load_layout("ksteinsland_part1")
    assert lay.voltage_limit is None  # the shipped layout leaves it to the rig
    assert logio.glitch_limit(lay) < 98.0
    bad = dict(clean, Vs=_at(clean["Vs"], 98.0))
    probs, glitch = logio.validate(bad, lay, "x", required=())
    assert glitch is not None and np.flatnonzero(glitch).tolist() == [N_BAD]
    assert any("voltage glitch 98 V at sample 337" in p for p in probs)


@pytest.mark.parametrize("text,key", [("voltage_limit = nan", "voltage_limit"),
                                      ("voltage_limit = -5.0", "voltage_limit")])
def test_layout_cannot_switch_glitch_detection_off(tmp_path, text, key):
    p = tmp_path / "l.toml"
    p.write_text(CSV_LAYOUT.replace('format = "csv"', f'format = "csv"\n{text}'))
    with pytest.raises(LogFormatError, match=key):
        logio.load_layout(p)


def test_negative_row_index_is_refused(tmp_path):
    p = tmp_path / "l.toml"
    p.write_text('name = "x"\n[signals]\nt = 0\np = -1\n')
    with pytest.raises(LogFormatError, match=r"signal 'p': row/column index must be >= 0"):
        logio.load_layout(p)


# --- fits that cannot be trusted ----------------------------------------------------------

def _still(n: int, vs: float, vd: float, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.002
    sig = {"t": t, "p": 1e-3 * rng.normal(size=n), "e": -0.2 + 1e-3 * rng.normal(size=n),
           "lambda": 1e-3 * rng.normal(size=n), "Vs": np.full(n, vs), "Vd": np.full(n, vd)}
    sig["Vf"], sig["Vb"] = (sig["Vs"] - sig["Vd"]) / 2, (sig["Vs"] + sig["Vd"]) / 2
    return sig


@pytest.mark.parametrize("name,vs,why", [("hover", 7.9, "not excited"),
                                         ("zero", 0.0, "never flew")])
def test_unexcited_log_exits_1_naming_why(tmp_path, capsys, name, vs, why):
    save_npz(tmp_path / f"{name}.npz", _still(3000, vs, 0.0, 1))
    err = run_case(ident_cli.main, "heli-ident",
                   Case(name, ("fit", f"{name}.npz", "--out", "fit.toml"), 1,
                        (f"{name}.npz", why, "identif")), tmp_path, capsys)
    assert "nothing to identify" in err


@pytest.mark.slow
def test_iteration_cap_is_a_failure(tmp_path, capsys):
    hwlog.save(synthetic.make_log(synthetic.synthetic_rig(), duration=6.0, seed=2),
               tmp_path / "syn.npz")
    run_case(ident_cli.main, "heli-ident",
             Case("cap", ("fit", "syn.npz", "--out", "fit.toml", "--max-iter", "1"), 1,
                  ("without converging", "--max-iter", "nothing written")), tmp_path, capsys)


def test_undetermined_parameters_and_the_cap_are_named():
    from types import SimpleNamespace

    from ident.stats import ParamStats
    from ident.trust import result_problems

    params = (ParamStats("Kf", 0.14, 0.0, 0.14, 0.14, ""),  # zero-width: claims certainty
              ParamStats("J_p", 0.05, float("nan"), 0.04, 0.06, ""),
              ParamStats("J_e", 1.0, 0.01, 0.98, 1.02, ""))
    fit = SimpleNamespace(solution=SimpleNamespace(converged=False, iterations=60),
                          stats=SimpleNamespace(params=params), log_fits=())
    probs = result_problems(fit)
    assert len(probs) == 2 and "without converging" in probs[0]
    assert "['Kf', 'J_p']" in probs[1] and "J_e" not in probs[1]


def test_unexcited_log_cannot_validate(tmp_path, capsys):
    save_npz(tmp_path / "hover.npz", _still(3000, 7.9, 0.0, 2))
    run_case(ident_cli.main, "heli-ident",
             Case("v", ("validate", "--params", "heli_3_10", "hover.npz"), 1,
                  ("hover.npz", "not excited")), tmp_path, capsys)


def test_rig_defaults_to_the_layouts():
    assert ident_cli._layout_rig("pederhly_lab1", []) == "heli_1_2"
    assert ident_cli._layout_rig("ksteinsland_part1", []) == "heli_3_10"
    lg = hwlog.Log([0.0, 0.002], {}, meta={"rig": "heli_1_2"})
    assert ident_cli._layout_rig(None, [lg]) == "heli_1_2"


@pytest.mark.realdata
@pytest.mark.parametrize("swap", [("Vs = 3", "p = 6"), ("e = 8", "lambda = 4")])
def test_swapped_rows_of_a_real_log_point_at_the_row_map(real_data, tmp_path, capsys, swap):
    from importlib import resources

    text = (resources.files("hw") / "layouts" / "ksteinsland_part1.toml").read_text()
    a, b = swap  # exchange the two rows
    (ka, ra), (kb, rb) = (s.split(" = ") for s in swap)
    text = text.replace(f"\n{a}\n", f"\n{ka} = {rb}\n").replace(f"\n{b}\n", f"\n{kb} = {ra}\n")
    (tmp_path / "swap.toml").write_text(text)
    log = real_data / "KSteinsland/1_monovariable_control/data.m25__ang45.mat"
    err = run_case(ident_cli.main, "heli-ident",
                   Case("swap", ("fit", str(log), "--layout", "swap.toml", "--out", "f.toml"),
                        2, (str(log), "row map")), tmp_path, capsys)
    assert 'angle_unit = "deg"' not in err
