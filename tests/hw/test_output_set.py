"""Output sets: whole or absent, never over foreign data, modes from the umask.

The corpus is generated: every kind of existing target (nothing, an empty
folder, someone's files, a helilab output of the same or another kind, a
file, a symbolic link, the current folder and its parent), with and without
``force``, each written successfully and with a failure in the middle. For
each case the tree outside the output is snapshot before and after.
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hw import files, params
from hw.errors import ConfigError, OutputError
from tests.cli.corpus import snapshot

KIND = "test output"


def _make_target(root: Path, state: str) -> Path:
    """Create the pre-existing state of the output path; returns the path to pass."""
    out = root / "out"
    if state == "new":
        pass
    elif state == "empty":
        out.mkdir()
    elif state == "foreign":
        out.mkdir()
        (out / "thesis.tex").write_text("months of work")
    elif state == "same_kind":
        out.mkdir()
        (out / "old.txt").write_text("old run")
        (out / files.MARKER).write_text(json.dumps({"kind": KIND}))
    elif state == "other_kind":
        out.mkdir()
        (out / "log.npz").write_text("a run")
        (out / files.MARKER).write_text(json.dumps({"kind": "heli-sim run"}))
    elif state == "file":
        out.write_text("a file")
    elif state == "symlink":
        (root / "real").mkdir()
        (root / "real" / "x.txt").write_text("x")
        out.symlink_to(root / "real")
    elif state == "under_file":
        (root / "f").write_text("a file")
        return root / "f" / "out"
    elif state == "cwd":
        return Path(".")
    elif state == "cwd_parent":
        return Path("..")
    return out


STATES = ("new", "empty", "foreign", "same_kind", "other_kind", "file", "symlink",
          "under_file", "cwd", "cwd_parent")
#: Which states may be replaced: without force, and with it.
ALLOWED = {False: {"new", "empty", "same_kind"},
           True: {"new", "empty", "same_kind", "foreign", "other_kind", "symlink"}}


def _write_set(dest: Path, fail: str | None) -> None:
    (dest / "a.txt").write_text("new a")
    (dest / "sub").mkdir()
    (dest / "sub" / "b.txt").write_text("new b")
    if fail == "error":
        raise RuntimeError("crash in the middle of the set")
    if fail == "oserror":
        raise OSError(errno.ENOSPC, "No space left on device", str(dest / "sub" / "b.txt"))


@pytest.mark.parametrize("force", [False, True])
@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("fail", [None, "error", "oserror"])
def test_output_folder_corpus(tmp_path, monkeypatch, state, force, fail):
    root = tmp_path / "work"
    (root / "deep").mkdir(parents=True)
    (root / "keep.txt").write_text("unrelated")
    monkeypatch.chdir(root / "deep" if state == "cwd_parent" else root)
    target = _make_target(root, state)
    before = snapshot(tmp_path)
    allowed = state in ALLOWED[force]
    out = Path(os.path.abspath(target))
    if not allowed:
        with pytest.raises(ConfigError) as exc:
            with files.output_dir(target, KIND, force=force, what="--out") as d:
                _write_set(d, fail)
        msg = str(exc.value)
        assert "\n" not in msg and msg.startswith(f"--out {target}")
        assert snapshot(tmp_path) == before  # nothing created, changed or deleted
        return
    if fail is None:
        with files.output_dir(target, KIND, force=force) as d:
            _write_set(d, fail)
        assert (out / "a.txt").read_text() == "new a"
        assert (out / "sub" / "b.txt").read_text() == "new b"
        assert files.read_marker(out)["kind"] == KIND
        assert not (out / "old.txt").exists()  # replaced whole, not merged
        after = snapshot(tmp_path, skip=out)
        before_outside = {k: v for k, v in before.items()
                          if not (tmp_path / k == out or out in (tmp_path / k).parents)}
        if state == "symlink":  # the link is replaced, the folder it pointed to is kept
            assert (root / "real" / "x.txt").read_text() == "x"
        assert after == before_outside
        return
    err = RuntimeError if fail == "error" else OutputError
    with pytest.raises(err) as exc:
        with files.output_dir(target, KIND, force=force, what="--out") as d:
            _write_set(d, fail)
    if fail == "oserror":
        msg = str(exc.value)
        # names the final output that failed, not the temporary
        assert f"{out}/sub/b.txt" in msg and "No space left" in msg and "helilab-tmp" not in msg
    assert snapshot(tmp_path) == before  # old output (or none) intact, no temp left


def test_output_set_publishes_folder_and_file_together(tmp_path):
    rep, toml = tmp_path / "rep", tmp_path / "fit.toml"
    with pytest.raises(RuntimeError):
        with files.output_set() as outs:
            outs.file(toml).write_text("x = 1\n")
            (outs.folder(rep, KIND) / "p.png").write_bytes(b"png")
            raise RuntimeError("the report failed after the TOML was written")
    assert list(tmp_path.iterdir()) == []  # neither, not one of the two
    with files.output_set() as outs:
        outs.file(toml).write_text("x = 1\n")
        (outs.folder(rep, KIND) / "p.png").write_bytes(b"png")
    assert toml.read_text() == "x = 1\n" and (rep / "p.png").read_bytes() == b"png"


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_modes_follow_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        files.atomic_write_text(tmp_path / "single.txt", "x")
        with files.output_dir(tmp_path / "set", KIND) as d:
            (d / "f.txt").write_text("y")
            (d / "sub").mkdir()
            (d / "sub" / "g.txt").write_text("z")
    finally:
        os.umask(old)
    fmode, dmode = 0o666 & ~mask, 0o777 & ~mask
    for f in (tmp_path / "single.txt", tmp_path / "set" / "f.txt",
              tmp_path / "set" / "sub" / "g.txt", tmp_path / "set" / files.MARKER):
        assert stat.S_IMODE(f.stat().st_mode) == fmode, f
    for d in (tmp_path / "set", tmp_path / "set" / "sub"):
        assert stat.S_IMODE(d.stat().st_mode) == dmode, d


def test_atomic_file_refuses_a_folder(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(ConfigError, match="is a folder"):
        files.atomic_write_text(tmp_path / "d", "x", what="--out")
    assert list((tmp_path / "d").iterdir()) == []


_SLOW_WRITER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from hw import files
    with files.output_dir(sys.argv[1], "test output") as d:
        for i in range(200):
            (d / f"f{i:03d}.txt").write_text("new")
            if i == 5:
                print("writing", flush=True)
            time.sleep(0.01)
""")


def test_sigterm_mid_write_leaves_the_old_folder(tmp_path):
    out = tmp_path / "out"
    with files.output_dir(out, KIND) as d:
        (d / "old.txt").write_text("old")
    before = snapshot(tmp_path)
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_WRITER, str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    proc.terminate()
    _, err = proc.communicate(timeout=30)
    assert proc.returncode != 0
    assert snapshot(tmp_path) == before  # the old folder, whole; no temporary left


# --- TOML that reads back -------------------------------------------------------------

_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                    st.integers(-2**53, 2**53), st.text(max_size=30),
                    st.lists(st.floats(allow_nan=False), max_size=4))


def _same(a, b) -> bool:
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


@settings(max_examples=150, deadline=None)
@given(name=st.text(max_size=40),
       tables=st.dictionaries(st.text(min_size=1, max_size=12),
                              st.dictionaries(st.text(min_size=1, max_size=12), _values,
                                              max_size=4), max_size=3))
def test_every_written_toml_reads_back(name, tables):
    p = params.preset("heli_3_10").with_(name=name)
    tables = {k: v for k, v in tables.items() if k not in params.TOML_KEYS and k != "name"}
    text = params.to_toml(p, comment="a comment\nwith two lines", extra=tables)
    data = tomllib.loads(text)
    assert data["name"] == name
    back = params.from_mapping(data, source="<test>")
    assert back.name == name and back.as_dict() == p.as_dict()
    for t, vals in tables.items():
        for k, v in vals.items():
            assert _same(v, data[t][k]), (t, k, v, data[t][k])


def test_rig_name_with_quote_and_backslash_round_trips(tmp_path):
    p = params.preset("heli_3_10").with_(name='lab "B" \\ rig\nno. 2')
    params.save(p, tmp_path / "p.toml")
    assert params.load(tmp_path / "p.toml").name == p.name


def test_temporaries_are_hidden_siblings(tmp_path):
    with files.output_set() as outs:
        tmp = outs.folder(tmp_path / "o", KIND)
        assert tmp.name.startswith(".o.") and tmp.name.endswith(".helilab-tmp")
        assert tmp.parent == tmp_path
    assert (tmp_path / "o").is_dir() and not tmp.exists()


def test_temporaries_of_a_killed_run_are_swept_when_stale(tmp_path):
    stale = tmp_path / ".o.abc123.helilab-tmp"
    stale.mkdir()
    (stale / "half.png").write_bytes(b"half")
    fresh = tmp_path / ".o.def456.helilab-tmp"
    fresh.mkdir()
    other = tmp_path / ".other.abc.helilab-tmp"  # another output's: not this run's to sweep
    other.mkdir()
    old = time.time() - files.STALE_S - 60
    for p in (stale, other):
        os.utime(p, (old, old))
    with files.output_dir(tmp_path / "o", KIND) as d:
        (d / "f.txt").write_text("x")
    assert not stale.exists() and fresh.exists() and other.exists()
