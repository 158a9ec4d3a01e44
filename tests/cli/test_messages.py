"""Tracebacks where a message belongs: a generated corpus of malformed files and options.

Every case runs a command's ``main`` in process and must give exit 2 (bad
input) or 1 (failed job) with one line naming the argument or the file, no
traceback, and no file created, changed or deleted (:mod:`tests.cli.corpus`).
A few run as real processes: Ctrl-C (130), SIGTERM (143) and a closed pipe.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from estimation import cli as est_cli
from hw import log as hwlog
from hw.fmu import cli as fmu_cli
from ident import cli as ident_cli
from ident import synthetic
from mpc import cli as cmp_cli
from mpc import simcli
from tests.cli.corpus import CSV_LAYOUT, Case, clean_signals, run_case, save_npz

#: Layout mutations: (case name, extra top-level lines, extra [signals] lines, key named).
LAYOUT_MUTATIONS = [
    ("voltage_limit_str", 'voltage_limit = "high"', "", "voltage_limit"),
    ("voltage_limit_nan", "voltage_limit = nan", "", "voltage_limit"),
    ("voltage_limit_neg", "voltage_limit = -1.0", "", "voltage_limit"),
    ("voltage_limit_bool", "voltage_limit = true", "", "voltage_limit"),
    ("gap_factor_str", 'gap_factor = "x"', "", "gap_factor"),
    ("gap_factor_inf", "gap_factor = inf", "", "gap_factor"),
    ("vs0_str", 'vs0 = "seven"', "", "vs0"),
    ("unknown_key", "voltage_limt = 5.0", "", "unknown key"),
    ("sign_int", "sign = 1", "", "sign"),
    ("sign_bool", "[sign]\nVd = true", "", "sign of 'Vd'"),
    ("sign_two", "[sign]\nVd = 2", "", "sign of 'Vd'"),
    ("format_bad", 'format = "xls"', "", "format"),
    ("angle_unit_bad", 'angle_unit = "grad"', "", "angle_unit"),
    ("sum_voltage_bad", 'sum_voltage = "V"', "", "sum_voltage"),
    ("rig_unknown", 'rig = "heli_99"', "", "rig"),
    ("rig_int", "rig = 3", "", "rig"),
    ("name_int", "name = 5", "", "name"),
    ("variable_list", 'variable = ["a"]', "", "variable"),
    ("tilde_no_vs0", 'sum_voltage = "Vs_tilde"', "", "vs0"),
    ("row_negative", "", "gamma = -1", "'gamma'"),
    ("row_float", "", "gamma = 1.5", "'gamma'"),
    ("part_int", "part = 3", "", "part"),
]


def _required_5(text: str) -> str:
    return text.replace('required = ["t", "p", "e", "lambda", "Vs", "Vd"]', "required = 5")


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """One folder with a clean CSV log, a clean .npz log and every malformed file."""
    w = tmp_path_factory.mktemp("work")
    sig = clean_signals(600)
    cols = list(sig)
    rows = [",".join(cols)] + [",".join(repr(float(sig[c][i])) for c in cols)
                              for i in range(sig["t"].size)]
    (w / "run.csv").write_text("\n".join(rows) + "\n")
    save_npz(w / "run.npz", sig)
    hwlog.save(synthetic.make_log(synthetic.synthetic_rig(), duration=4.0, seed=1),
               w / "syn.npz")
    lay = w / "layouts"
    lay.mkdir()
    for name, extra, sigs, _ in LAYOUT_MUTATIONS:
        text = CSV_LAYOUT.format(extra=extra, signals=sigs)
        if extra.startswith("[sign]"):  # a table must come after the top-level keys
            text = CSV_LAYOUT.format(extra="", signals=sigs) + extra + "\n"
        (lay / f"{name}.toml").write_text(text)
    (lay / "required_5.toml").write_text(_required_5(CSV_LAYOUT.format(extra="", signals="")))
    (lay / "not_toml.toml").write_text("this is = = not toml\n")
    (lay / "latin1.toml").write_bytes('name = "Kj\u00f8ller"\n'.encode("latin-1"))
    (lay / "a_folder.toml").mkdir()
    (w / "params_latin1.toml").write_bytes("name = \"r\u00f8d\"\nKf = 0.14\n".encode("latin-1"))
    (w / "params_dir.toml").mkdir()
    (w / "params_bad.toml").write_text("Kf = 'strong'\n")
    (w / "log_latin1.csv").write_bytes("t,p\n0,\xe9\n".encode("latin-1"))
    (w / "log_dir.npz").mkdir()
    (w / "empty.npz").write_bytes(b"")
    (w / "text.npz").write_text("not a zip archive\n")
    full = (w / "run.npz").read_bytes()
    (w / "truncated.npz").write_bytes(full[: len(full) // 2])
    (w / "out_dir").mkdir()
    (w / "out_dir.fmu").mkdir()
    (w / "a_file").write_text("x")
    return w


def _layout_cases() -> list[Case]:
    cases = [Case(f"layout-{n}", ("fit", "run.csv", "--layout", f"layouts/{n}.toml",
                                  "--out", "fit.toml"), 2, (f"layouts/{n}.toml", key))
             for n, _, _, key in LAYOUT_MUTATIONS]
    cases += [
        Case("layout-required-5", ("fit", "run.csv", "--layout", "layouts/required_5.toml",
                                   "--out", "fit.toml"), 2, ("required_5.toml", "required")),
        Case("layout-not-toml", ("fit", "run.csv", "--layout", "layouts/not_toml.toml",
                                 "--out", "fit.toml"), 2, ("not_toml.toml", "TOML")),
        Case("layout-latin1", ("fit", "run.csv", "--layout", "layouts/latin1.toml",
                               "--out", "fit.toml"), 2, ("latin1.toml", "UTF-8")),
        Case("layout-folder", ("fit", "run.csv", "--layout", "layouts/a_folder.toml",
                               "--out", "fit.toml"), 2, ("a_folder.toml", "folder")),
    ]
    return cases


def _file_cases() -> list[Case]:
    return [
        Case("params-latin1", ("validate", "--params", "params_latin1.toml", "run.npz"), 2,
             ("params_latin1.toml", "UTF-8")),
        Case("params-folder", ("validate", "--params", "params_dir.toml", "run.npz"), 2,
             ("params_dir.toml", "folder")),
        Case("params-bad-value", ("validate", "--params", "params_bad.toml", "run.npz"), 2,
             ("params_bad.toml",)),
        Case("csv-latin1", ("fit", "log_latin1.csv", "--out", "fit.toml"), 2,
             ("log_latin1.csv", "UTF-8")),
        Case("npz-folder", ("fit", "log_dir.npz", "--out", "fit.toml"), 2,
             ("log_dir.npz", "folder")),
        Case("npz-empty", ("fit", "empty.npz", "--out", "fit.toml"), 2, ("empty.npz", "empty")),
        Case("npz-not-zip", ("fit", "text.npz", "--out", "fit.toml"), 2, ("text.npz",)),
        Case("npz-truncated", ("fit", "truncated.npz", "--out", "fit.toml"), 2,
             ("truncated.npz",)),
        Case("npz-missing", ("fit", "nothing.npz", "--out", "fit.toml"), 2,
             ("nothing.npz", "not found")),
        Case("out-is-folder", ("fit", "run.npz", "--out", "out_dir"), 2, ("--out", "out_dir")),
        Case("out-under-file", ("fit", "run.npz", "--out", "a_file/fit.toml"), 2,
             ("--out", "a_file")),
        Case("json-out-folder", ("validate", "--params", "heli_3_10", "run.npz",
                                 "--json-out", "out_dir"), 2, ("--json-out", "out_dir")),
    ]


def _number_cases() -> list[tuple[object, str, Case]]:
    fit = ("fit", "run.npz", "--out", "fit.toml")
    sim = ("--out", "simout")
    cases = [(ident_cli.main, "heli-ident", Case(f"max-iter-{v}", (*fit, "--max-iter", v), 2,
                                                  ("--max-iter",)))
             for v in ("-1", "0", "1.5", "inf")]
    cases += [(ident_cli.main, "heli-ident", Case(f"segment-{v}", (*fit, "--segment", v), 2,
                                                   ("--segment",)))
              for v in ("0", "nan", "-2", "1e9")]
    cases += [(simcli.main, "heli-sim", Case(f"duration-{v}", (*sim, "--duration", v), 2,
                                              ("--duration",)))
              for v in ("inf", "1e9", "nan", "-1", "0", "fast")]
    cases += [(simcli.main, "heli-sim", Case(f"controller-dt-{v}", (*sim, "--controller-dt", v),
                                              2, ("--controller-dt",)))
              for v in ("0", "inf", "10")]
    cases += [(cmp_cli.main, "heli-compare",
               Case("n-blocks-100000", ("--out", "cmp", "--n-blocks", "100000"), 2,
                    ("--n-blocks 100000", "TiB"))),
              (cmp_cli.main, "heli-compare",
               Case("n-blocks-0", ("--out", "cmp", "--n-blocks", "0"), 2, ("--n-blocks",))),
              (cmp_cli.main, "heli-compare",
               Case("block-huge", ("--out", "cmp", "--block", "1e9"), 2, ("--block",))),
              (cmp_cli.main, "heli-compare",
               Case("p-max-inf", ("--out", "cmp", "--p-max", "inf"), 2, ("--p-max",)))]
    cases += [(est_cli.main, "heli-estimate",
               Case(f"detrend-{v}", ("noise", "run.csv", "--layout", "layouts/x.toml",
                                     "--detrend", v), 2, ("--detrend",)))
              for v in ("1e9", "-1", "nan")]
    cases += [(est_cli.main, "heli-estimate",
               Case(f"lags-{v}", ("noise", "run.csv", "--layout", "layouts/x.toml",
                                  "--lags", v), 2, ("--lags",)))
              for v in ("0", "-3", "2.5")]
    cases += [(fmu_cli.main, "heli-fmu",
               Case(f"check-duration-{v}", ("check", "none.fmu", "--duration", v), 2,
                    ("--duration",)))
              for v in ("0.001", "0", "inf", "1e9")]
    return cases


def _other_command_cases() -> list[tuple[object, str, Case]]:
    """The same kinds of bad file, through the other commands' own options."""
    return [
        (simcli.main, "heli-sim", Case("sim-params-folder", ("--params", "params_dir.toml",
                                                             "--out", "s"), 2,
                                       ("params_dir.toml", "folder"))),
        (simcli.main, "heli-sim", Case("sim-params-latin1", ("--params", "params_latin1.toml",
                                                             "--out", "s"), 2,
                                       ("params_latin1.toml", "UTF-8"))),
        (cmp_cli.main, "heli-compare", Case("cmp-design-folder", ("--design", "params_dir.toml",
                                                                  "--out", "c"), 2,
                                            ("params_dir.toml", "folder"))),
        (fmu_cli.main, "heli-fmu", Case("fmu-check-folder", ("check", "log_dir.npz"), 2,
                                        ("log_dir.npz", "folder"))),
        (fmu_cli.main, "heli-fmu", Case("fmu-check-not-zip", ("check", "text.npz"), 2,
                                        ("text.npz", "not a readable FMU"))),
        (fmu_cli.main, "heli-fmu", Case("fmu-export-to-folder", ("export", "--params",
                                                                 "report_2019", "--out",
                                                                 "out_dir.fmu"), 2,
                                        ("out_dir.fmu", "folder"))),
        (fmu_cli.main, "heli-fmu", Case("fmu-export-params-latin1", (
            "export", "--params", "params_latin1.toml", "--out", "h.fmu"), 2,
            ("params_latin1.toml", "UTF-8"))),
        (est_cli.main, "heli-estimate", Case("noise-log-latin1", (
            "noise", "log_latin1.csv", "--layout", "layouts/required_5.toml"), 2,
            ("required_5.toml", "required"))),
        (est_cli.main, "heli-estimate", Case("filter-params-folder", (
            "filter", "run.csv", "--layout", "layouts/latin1.toml", "--params",
            "params_dir.toml"), 2, ("params_dir.toml", "folder"))),
    ]


@pytest.mark.parametrize("main,prog,case", _other_command_cases(),
                         ids=lambda c: getattr(c, "name", ""))
def test_other_commands_corpus(work, capsys, main, prog, case):
    run_case(main, prog, case, work, capsys)


@pytest.mark.parametrize("case", _layout_cases(), ids=lambda c: c.name)
def test_layout_corpus(work, capsys, case):
    run_case(ident_cli.main, "heli-ident", case, work, capsys)


@pytest.mark.parametrize("case", _file_cases(), ids=lambda c: c.name)
def test_file_corpus(work, capsys, case):
    run_case(ident_cli.main, "heli-ident", case, work, capsys)


@pytest.mark.parametrize("main,prog,case", _number_cases(), ids=lambda c: getattr(c, "name", ""))
def test_number_corpus(work, capsys, main, prog, case):
    run_case(main, prog, case, work, capsys)


def test_duration_bound_says_why(work, capsys):
    err = run_case(simcli.main, "heli-sim", Case("d", ("--out", "s", "--duration", "1e9"), 2,
                                                  ("--duration", "3600")), work, capsys)
    assert "1e9" in err


def test_every_command_has_version_and_defaults_in_help(capsys):
    for main, prog, sub in ((ident_cli.main, "heli-ident", ["fit"]),
                            (simcli.main, "heli-sim", []), (cmp_cli.main, "heli-compare", []),
                            (fmu_cli.main, "heli-fmu", ["check"]),
                            (est_cli.main, "heli-estimate", ["noise"])):
        assert main(["--version"]) == 0
        assert capsys.readouterr().out.startswith(f"{prog} (helilab) ")
        assert main([*sub, "--help"]) == 0
        text = capsys.readouterr().out
        assert "(default:" in text and "``" not in text and ":func:" not in text
        for flag in ("--json", "--json-out", "--quiet", "--verbose", "--debug"):
            assert flag in text, (prog, flag)


def test_debug_shows_the_traceback(work, capsys):
    os.chdir(work)
    assert ident_cli.main(["fit", "empty.npz", "--out", "fit.toml", "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("heli-ident: ")


# --- real processes -----------------------------------------------------------------

def _env() -> dict:
    return dict(os.environ, PYTHONUNBUFFERED="1", MPLBACKEND="Agg")


def _default_sigint() -> None:
    # a shell's background job ignores SIGINT, and Python then keeps ignoring it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize("sig,code,word", [(signal.SIGINT, 130, "interrupted"),
                                           (signal.SIGTERM, 143, "terminated")])
def test_signal_during_demo_fit(tmp_path, sig, code, word):
    out = tmp_path / "demo"
    proc = subprocess.Popen([sys.executable, "-m", "ident.cli", "demo", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(), cwd=tmp_path, preexec_fn=_default_sigint)
    first = proc.stderr.readline()  # the first progress line: the job is under way
    assert first.startswith("heli-ident: ")
    time.sleep(1.0)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith(f"heli-ident: {word}")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no output, no temporary


def test_broken_pipe_is_one_line(work):
    proc = subprocess.Popen([sys.executable, "-m", "ident.cli", "validate", "--params",
                             "heli_3_10", str(work / "syn.npz"), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env())
    proc.stdout.close()  # the reader went away (``| head`` that ended)
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "broken pipe" in err
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1
