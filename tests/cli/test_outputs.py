"""Data loss and broken outputs, through the commands: a corpus of output targets and faults.

Every command that writes a folder (``heli-ident fit --report``, ``heli-sim
--out``, ``heli-compare --out``, ``heli-ident demo --out``) refuses each kind
of target it must not replace, with exit 2, a line naming the option, and
the tree untouched. Real processes: a write that the OS refuses (a file-size
limit, the way a full disk refuses) exits 1 naming the output and leaves
nothing; SIGTERM during ``heli-compare``'s writing leaves the old folder or
the new one; a killed ``heli-fmu export`` leaves no temporary anywhere.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hw import files
from hw import log as hwlog
from ident import cli as ident_cli
from ident import synthetic
from mpc import cli as cmp_cli
from mpc import simcli
from tests.cli.corpus import Case, run_case, snapshot

#: (command, prog, argv before the output option, the option, the command's marker kind)
WRITERS = [
    (ident_cli.main, "heli-ident", ("fit", "syn.npz", "--out", "fit.toml"), "--report",
     "heli-ident report"),
    (simcli.main, "heli-sim", ("--duration", "0.5"), "--out", "heli-sim run"),
    (cmp_cli.main, "heli-compare", ("--scenarios", "pitch_step"), "--out", "heli-compare"),
    (ident_cli.main, "heli-ident", ("demo",), "--out", "heli-ident demo"),
]

#: kind of target -> (the path argument, what the message must say)
TARGETS = {"foreign": ("t_foreign", "not written by helilab"),
           "file": ("t_file", "not a folder"), "cwd": (".", "current folder"),
           "parent": ("..", "current folder"), "other_kind": ("t_other_kind", "helilab"),
           "under_file": ("plain/out", "is a file"), "symlink": ("t_symlink", "symbolic link")}


def _make(work: Path, kind: str, mine: str) -> None:
    """Create the target of ``kind`` in ``work`` (the folder the command runs in)."""
    t = work / TARGETS[kind][0]
    if kind == "foreign":
        t.mkdir()
        (t / "notes.txt").write_text("a student's notes")
    elif kind == "file":
        t.write_text("a file")
    elif kind == "other_kind":
        t.mkdir()
        (t / "x.bin").write_text("x")
        other = "heli-sim run" if mine != "heli-sim run" else "heli-compare"
        (t / files.MARKER).write_text(json.dumps({"kind": other}))
    elif kind == "under_file":
        (work / "plain").write_text("x")
    elif kind == "symlink":
        (work / "real_dir").mkdir()
        (work / "real_dir" / "keep.txt").write_text("k")
        t.symlink_to(work / "real_dir")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    root = tmp_path_factory.mktemp("outputs")
    w = root / "work"
    w.mkdir()
    hwlog.save(synthetic.make_log(synthetic.synthetic_rig(), duration=4.0, seed=3),
               w / "syn.npz")
    for _, _, _, _, mine in WRITERS:
        sub = w / mine.replace(" ", "_")
        sub.mkdir()
        (sub / "syn.npz").write_bytes((w / "syn.npz").read_bytes())
        for kind in TARGETS:
            _make(sub, kind, mine)
    return w


def _cases():
    for main, prog, argv, opt, mine in WRITERS:
        for kind in TARGETS:
            yield pytest.param(main, prog, argv, opt, mine, kind, id=f"{prog}-{opt}-{kind}")


@pytest.mark.parametrize("main,prog,argv,opt,mine,kind", list(_cases()))
def test_refused_targets(work, capsys, main, prog, argv, opt, mine, kind):
    sub = work / mine.replace(" ", "_")
    arg, says = TARGETS[kind]
    run_case(main, prog, Case(kind, (*argv, opt, arg), 2, (opt, says)), sub, capsys)


def test_force_replaces_a_foreign_folder_and_marks_it(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    assert simcli.main(["--duration", "0.5", "--out", str(out), "--force", "--quiet"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [files.MARKER, "design.mat", "log.npz",
                                                     "plot.png", "summary.json"]
    assert files.read_marker(out)["kind"] == "heli-sim run"
    before = snapshot(tmp_path)
    # a second run replaces its own output without --force; nothing else changes
    assert simcli.main(["--duration", "0.5", "--out", str(out), "--quiet"]) == 0
    assert set(snapshot(tmp_path)) == set(before)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries


def test_cli_outputs_follow_the_umask(tmp_path, capsys):
    old = os.umask(0o022)
    try:
        assert simcli.main(["--duration", "0.5", "--out", str(tmp_path / "r"), "--quiet"]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "r").stat().st_mode) == 0o755
    for f in (tmp_path / "r").iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o644, f.name


def _env(**extra) -> dict:
    return dict(os.environ, PYTHONUNBUFFERED="1", MPLBACKEND="Agg", **extra)


def _file_size_limit():
    # the OS refuses any write past 1 MB (EFBIG), as a full disk refuses one (ENOSPC);
    # the simulator's compiled loop stays below it, a 30 s log does not
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))


@pytest.mark.slow
def test_refused_write_names_the_output_and_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "mpc.simcli", "--duration", "30", "--out",
                           str(out)], capture_output=True, text=True, env=_env(),
                          preexec_fn=_file_size_limit, timeout=300)
    assert proc.returncode == 1, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in proc.stderr
    assert err[0].startswith(f"heli-sim: error: --out {out}/log.npz: cannot write")
    assert "too large" in err[0].lower() and "helilab-tmp" not in err[0]
    assert list(tmp_path.iterdir()) == []  # no half set, no temporary


def _temps(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if "helilab-tmp" in p.name or p.name.endswith(".tmp")]


@pytest.mark.slow
def test_sigterm_while_compare_writes_leaves_old_or_new(tmp_path):
    out = tmp_path / "cmp"
    out.mkdir()
    (out / "metrics.md").write_text("old run")
    (out / files.MARKER).write_text(json.dumps({"kind": "heli-compare"}))
    old = snapshot(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "mpc.cli", "--scenarios", "pitch_step",
                             "--out", str(out), "--quiet"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env=_env())
    t0 = time.monotonic()
    # wait until the new set is being written (its temporary folder holds a file)
    while not any(p.is_file() for p in tmp_path.glob(".cmp.*.helilab-tmp/*")):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < 600
        time.sleep(0.01)
    proc.terminate()
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err
    now = snapshot(tmp_path)
    if proc.returncode == 143:
        assert now == old  # the old folder, whole
    else:  # the set was complete before the signal arrived
        assert proc.returncode in (0, 1)
        names = {p.name for p in out.iterdir()}
        assert {"metrics.md", "metrics.json", "index.html", "pitch_step.png"} <= names
    assert _temps(tmp_path) == []


@pytest.mark.slow
def test_killed_fmu_export_leaves_no_temporary(tmp_path):
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    outdir = tmp_path / "out"
    outdir.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "hw.fmu.cli", "export", "--params",
                             "report_2019", "--out", str(outdir / "heli.fmu")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=_env(TMPDIR=str(tmpdir)))
    t0 = time.monotonic()
    while not any(tmpdir.iterdir()):  # the build folder exists: the export is under way
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < 120
        time.sleep(0.01)
    time.sleep(0.3)
    proc.terminate()
    _, err = proc.communicate(timeout=120)
    assert "Traceback" not in err
    if proc.returncode == 143:
        assert list(outdir.iterdir()) == []
    else:
        assert proc.returncode == 0 and [p.name for p in outdir.iterdir()] == ["heli.fmu"]
    assert list(tmpdir.iterdir()) == []  # the build folder is gone too
