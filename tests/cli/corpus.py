"""What every bad-input case of the CLI corpora asserts, in one place.

:func:`run_case` calls a command's ``main(argv)`` in process inside a work
folder, snapshots the folder tree before and after, and checks: the exit
code, one error line on stderr that starts with the command's name and
names the argument or file, no traceback, and nothing created, changed or
deleted outside the outputs the case allows.
"""

from __future__ import annotations

import hashlib
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hw import log as hwlog

#: A CSV layout of the canonical signals; ``{extra}`` takes top-level lines, ``{signals}``
#: more [signals] lines.
CSV_LAYOUT = """\
name = "corpus"
format = "csv"
required = ["t", "p", "e", "lambda", "Vs", "Vd"]
{extra}
[signals]
t = "t"
p = "p"
e = "e"
lambda = "lambda"
Vs = "Vs"
Vd = "Vd"
{signals}
"""


def snapshot(root: Path, skip: Path | None = None) -> dict[str, str]:
    """Every path under ``root`` (but ``skip`` and below) -> content hash, "dir" or the
    link target."""
    out = {}
    for dirpath, dirnames, names in os.walk(root, followlinks=False):
        for n in dirnames + names:
            p = Path(dirpath, n)
            if skip is not None and (p == skip or skip in p.parents):
                continue
            rel = str(p.relative_to(root))
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@dataclass(frozen=True)
class Case:
    """One bad input: the argv, the exit code and what the message must name."""

    name: str
    argv: tuple[str, ...]
    code: int
    names: tuple[str, ...]  # substrings the error line must hold (the argument, file...)


def run_case(main: Callable[[list[str]], int], prog: str, case: Case, work: Path,
             capsys) -> str:
    """Run ``case`` in ``work`` and assert the common properties; returns the error line."""
    before = snapshot(work)
    cwd = os.getcwd()
    os.chdir(work)
    try:
        rc = main(list(case.argv))
    finally:
        os.chdir(cwd)
    cap = capsys.readouterr()
    assert rc == case.code, (case.name, rc, cap.err)
    assert "Traceback" not in cap.err and "Traceback" not in cap.out, case.name
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert lines, (case.name, "no message")
    err = lines[-1]
    assert re.match(rf"{prog}( [a-z]+)?: ", err), (case.name, err)
    for n in case.names:
        assert n in err, (case.name, n, err)
    assert snapshot(work) == before, (case.name, "files changed")
    return err


def clean_signals(n: int = 2000, dt: float = 0.002, seed: int = 0) -> dict[str, np.ndarray]:
    """A plausible flying rig log (rad, V), shape (n,) each: t and the six fit signals."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    return {"t": t, "p": 0.2 * np.sin(3 * t) + 0.001 * rng.normal(size=n),
            "e": -0.1 + 0.05 * np.sin(0.7 * t), "lambda": 0.3 * np.sin(0.2 * t),
            "Vs": 7.0 + 0.5 * np.sin(2 * t), "Vd": 0.4 * np.sign(np.sin(5 * t))} | _fb(t)


def _fb(t: np.ndarray) -> dict[str, np.ndarray]:
    vs, vd = 7.0 + 0.5 * np.sin(2 * t), 0.4 * np.sign(np.sin(5 * t))
    return {"Vf": (vs - vd) / 2, "Vb": (vs + vd) / 2}  # Vs = Vf + Vb, Vd = Vb - Vf


def save_npz(path: Path, sig: dict[str, np.ndarray], **meta) -> Path:
    s = dict(sig)
    t = s.pop("t")
    hwlog.save(hwlog.Log(t, s, meta=meta), path)
    return path
