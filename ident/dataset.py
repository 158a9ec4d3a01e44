"""A dataset file: one rig's logs of several sessions, each group with its own layout.

One rig's logs of different days carry different row maps, and the encoders
are zeroed at every start, so a fit over several sessions needs to know, for
each file, its layout and its session. A small TOML says so::

    # KSteinsland rig (heli 3-10): part 1 and the 17 Oct 2020 session
    root = "../shared/data/real"        # optional; relative to this file
    rig = "heli_3_10"                   # optional; the default --rig

    [[logs]]
    session = "part1"
    layout = "ksteinsland_part1"
    files = ["KSteinsland/1_monovariable_control/**/*.mat"]

    [[logs]]
    session = "2020-10-17"
    layout = "ksteinsland_lqr"
    files = ["KSteinsland/2_multivariable_control/task_3_lqr/**/*.mat"]
    exclude = ["**/data-task3/*Q1_*"]   # optional

``files`` are paths or globs (``**`` recursive) relative to ``root``; groups
with the same ``session`` join one session (one day, several layouts). Every
log read gets ``meta["session"]``, which a fit with per-session offsets
(:attr:`ident.problem.FitConfig.session_offsets`) uses.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from hw import logio
from hw.errors import ConfigError
from hw.log import Log


@dataclass(frozen=True)
class Group:
    """Files of one session read through one layout."""

    session: str
    layout: str
    files: tuple[Path, ...]


@dataclass(frozen=True)
class Dataset:
    """The groups of a dataset file and its default rig (None: not given)."""

    source: Path
    groups: tuple[Group, ...]
    rig: str | None = None

    @property
    def sessions(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(g.session for g in self.groups))

    def read(self, *, allow_glitches: bool = False) -> list[Log]:
        """Every log of every group, with ``meta["session"]`` set (LogFormatError on a bad log)."""
        logs = []
        for g in self.groups:
            for f in g.files:
                lg = logio.read_log(f, g.layout, allow_glitches=allow_glitches)
                lg.meta["session"] = g.session
                logs.append(lg)
        return logs


def _expand(root: Path, patterns: list, exclude: list, where: str) -> tuple[Path, ...]:
    out: list[Path] = []
    for pat in patterns:
        if not isinstance(pat, str) or not pat:
            raise ConfigError(f"{where}: files must be non-empty strings, got {pat!r}")
        p = Path(pat)
        if p.is_absolute() or not any(ch in pat for ch in "*?["):
            hits = [p if p.is_absolute() else root / p]
            if not hits[0].exists():
                raise ConfigError(f"{where}: file {pat!r} not found under {root}")
        else:
            hits = sorted(q for q in root.glob(pat) if q.is_file())
            if not hits:
                raise ConfigError(f"{where}: pattern {pat!r} matches no file under {root}")
        out += [h for h in hits if h not in out]
    drop = {q for pat in exclude for q in root.glob(pat)}
    kept = tuple(q for q in out if q not in drop)
    if not kept:
        raise ConfigError(f"{where}: every file is excluded")
    return kept


def load(path: str | os.PathLike) -> Dataset:
    """Read a dataset TOML (see module doc); ConfigError names the file and the entry."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: dataset file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    unknown = set(data) - {"root", "rig", "logs"}
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {sorted(unknown)}; expected root, rig, "
                          f"[[logs]]")
    root = path.parent / str(data.get("root", "."))
    entries = data.get("logs")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{path}: needs at least one [[logs]] table")
    groups = []
    for i, ent in enumerate(entries):
        where = f"{path}: [[logs]] #{i + 1}"
        if not isinstance(ent, dict):
            raise ConfigError(f"{where}: expected a table")
        bad = set(ent) - {"session", "layout", "files", "exclude"}
        if bad:
            raise ConfigError(f"{where}: unknown key(s) {sorted(bad)}")
        for key in ("session", "layout", "files"):
            if key not in ent:
                raise ConfigError(f"{where}: missing key {key!r}")
        files = ent["files"] if isinstance(ent["files"], list) else [ent["files"]]
        exclude = ent.get("exclude", [])
        exclude = exclude if isinstance(exclude, list) else [exclude]
        layout = str(ent["layout"])
        if layout.endswith(".toml"):  # a layout file beside the dataset file
            layout = str(path.parent / layout)
        logio.load_layout(layout)  # a bad layout fails here, naming itself
        groups.append(Group(str(ent["session"]), layout,
                            _expand(root, files, exclude, where)))
    rig = data.get("rig")
    return Dataset(path, tuple(groups), None if rig is None else str(rig))
