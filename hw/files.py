"""Output files and folders that are whole or absent, and never clobber foreign data.

A reader (or a crashed run) never sees a half-written log, parameter file,
plot, FMU or report: the data goes to a hidden temporary beside the target
and is renamed over it only once complete; on any error, Ctrl-C or SIGTERM
the temporary is removed.

Folders (a fit report, a comparison, a simulation run) are built the same
way by :func:`output_set`: in a temporary sibling that replaces the old
folder in one rename when every file of the set is written. A folder that
helilab wrote carries a marker file (:data:`MARKER`); a non-empty folder
without it is someone else's and is refused unless ``force``. Every file
and folder gets the mode a plain ``open``/``mkdir`` would give (0666 / 0777
less the umask), not the private 0600 of :func:`tempfile.mkstemp`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import glob
import json
import os
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hw.errors import ConfigError, OutputError, Terminated

#: Name of the marker file in every output folder helilab writes.
MARKER = ".helilab-output"
_TMP_SUFFIX = ".helilab-tmp"
#: A temporary of an output set older than this (s) was left by a killed run
#: (SIGKILL, a power cut: no cleanup ran); the next run of the same output removes it.
STALE_S = 24 * 3600.0


def umask() -> int:
    """The process umask, read without changing it where the OS allows."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)  # no read-only query elsewhere: set and restore
    os.umask(mask)
    return mask


def _default_mode(path: Path, is_dir: bool) -> None:
    os.chmod(path, (0o777 if is_dir else 0o666) & ~umask())


@contextmanager
def sigterm_raises() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`hw.errors.Terminated` (so cleanup runs).

    Only the main thread can own signal handlers; elsewhere, or when a
    handler other than the default is installed, the block changes nothing.
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL):
        yield
        return

    def _raise(signum, frame):
        raise Terminated()

    signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM while a set of renames runs (delivered after)."""
    sigs = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def check_file_target(path: str | os.PathLike, what: str = "output") -> None:
    """ConfigError when ``path`` cannot be an output file (a folder, or under a file)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{what} {path}: is a folder; give a file path")
    if path.parent.exists() and not path.parent.is_dir():
        raise ConfigError(f"{what} {path}: {path.parent} is a file, not a folder")


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None,
                what: str = "output") -> Iterator[Path]:
    """A temporary path to write; renamed onto ``path`` when the block succeeds.

    ``suffix`` of the temporary (default: the target's, so tools that infer a
    format from the name, such as matplotlib, keep working). ``what`` names
    the output in error messages (e.g. the option, ``"--out"``).
    """
    path = Path(path)
    check_file_target(path, what)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.",
                               suffix=path.suffix if suffix is None else suffix)
    os.close(fd)
    try:
        with sigterm_raises():
            try:
                yield Path(tmp)
            except OSError as exc:
                raise _output_error(exc, what, path, {Path(tmp): path}) from None
            _default_mode(Path(tmp), False)
            os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes, what: str = "output") -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path, what=what) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str, what: str = "output") -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path, what=what) as tmp:
        tmp.write_text(text, encoding="utf-8")


def save_figure(fig, path: str | os.PathLike, **kwargs) -> None:
    """``fig.savefig`` to ``path`` atomically (format from the target's suffix)."""
    path = Path(path)
    kwargs.setdefault("format", path.suffix.lstrip(".") or "png")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, **kwargs)


# --- output folders ----------------------------------------------------------------------

def read_marker(folder: Path) -> dict | None:
    """The marker of a helilab output folder (``{"kind": ...}``), or None."""
    try:
        data = json.loads((folder / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def check_output_dir(path: str | os.PathLike, kind: str, *, force: bool = False,
                     what: str = "--out") -> Path:
    """Refuse an output folder that must not be replaced; returns it, absolute.

    Refused: an existing file; the current folder or one containing it; a
    symbolic link, or a non-empty folder helilab did not write (no
    :data:`MARKER`) or wrote as another ``kind`` of output, unless ``force``.
    Raises ConfigError naming ``what`` (the option) and the path.
    """
    raw = Path(path)
    out = Path(os.path.abspath(raw))
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{what} {raw}: exists and is not a folder; give a folder path")
    if out.parent.exists() and not out.parent.is_dir():
        raise ConfigError(f"{what} {raw}: {out.parent} is a file, not a folder")
    cwd = Path(os.path.abspath(os.getcwd()))
    if out == cwd or out in cwd.parents or out.parent == out:
        raise ConfigError(f"{what} {raw}: is the current folder or contains it; "
                          f"give a new folder name (e.g. {what} {raw}/{kind.split()[-1]})")
    if force:
        return out
    if out.is_symlink():
        raise ConfigError(f"{what} {raw}: is a symbolic link; give the folder itself or "
                          f"pass --force to replace the link")
    if out.is_dir() and any(out.iterdir()):
        mark = read_marker(out)
        if mark is None:
            raise ConfigError(f"{what} {raw}: folder is not empty and was not written by "
                              f"helilab (no {MARKER}); choose a new folder, or pass --force "
                              f"to replace it")
        if mark.get("kind") != kind:
            raise ConfigError(f"{what} {raw}: holds a helilab {mark.get('kind')!r} output, "
                              f"not a {kind!r}; choose a new folder, or pass --force to "
                              f"replace it")
    return out


def _renameat2_exchange():
    """libc's renameat2(RENAME_EXCHANGE) (Linux), or None where it is missing."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                   ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_EXCHANGE = _renameat2_exchange()
_AT_FDCWD, _RENAME_EXCHANGE = -100, 2


def _swap_in(tmp: Path, out: Path) -> None:
    """Put folder ``tmp`` at ``out``; an existing ``out`` ends at ``tmp`` and is removed.

    With renameat2(RENAME_EXCHANGE) the swap is one atomic step; elsewhere
    two renames, with SIGINT/SIGTERM held between them by the caller.
    """
    if not out.exists() and not out.is_symlink():
        os.rename(tmp, out)
        return
    if out.is_symlink() or not out.is_dir():
        out.unlink()
        os.rename(tmp, out)
        return
    if _EXCHANGE is not None:
        rc = _EXCHANGE(_AT_FDCWD, os.fsencode(tmp), _AT_FDCWD, os.fsencode(out),
                       _RENAME_EXCHANGE)
        if rc == 0:
            shutil.rmtree(tmp)
            return
        err = ctypes.get_errno()
        if err not in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
            raise OSError(err, os.strerror(err), str(out))
    old = tmp.with_name(tmp.name + ".old")
    os.rename(out, old)
    os.rename(tmp, out)
    shutil.rmtree(old)


def _output_error(exc: OSError, what: str, target: Path, tmp_map: dict[Path, Path]):
    """OutputError naming the final output a failed write belonged to."""
    where = target
    name = Path(exc.filename) if exc.filename else None
    if name is not None:
        for tmp, final in tmp_map.items():
            if name == tmp:
                where = final
                break
            try:
                where = final / name.relative_to(tmp)
                break
            except ValueError:
                continue
    reason = exc.strerror or str(exc)
    err = OutputError(f"{what} {where}: cannot write ({reason}); nothing was written, the "
                      f"previous output (if any) is unchanged")
    # keep what an outer output set needs to name the final file
    err.errno, err.strerror, err.filename = exc.errno, reason, str(where)
    return err


def _sweep_stale(out: Path) -> None:
    """Remove this output's own temporaries that a killed run left (older than STALE_S)."""
    now = time.time()
    for p in out.parent.glob(f".{glob.escape(out.name)}.*{_TMP_SUFFIX}*"):
        try:
            if now - p.lstat().st_mtime > STALE_S:
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
        except OSError:
            pass  # another run's, or gone meanwhile: leave it


class OutputSet:
    """Outputs staged in temporaries, published together (see :func:`output_set`)."""

    def __init__(self, force: bool) -> None:
        self.force = force
        self._dirs: list[tuple[Path, Path, str, str]] = []  # tmp, final, kind, what
        self._files: list[tuple[Path, Path, str]] = []  # tmp, final, what

    def folder(self, path: str | os.PathLike, kind: str, what: str = "--out") -> Path:
        """A temporary folder to fill; it becomes ``path`` when the set is published.

        ``kind`` names the output (``"heli-sim run"``) in its marker; a folder
        of another kind, or not helilab's, is refused (see :func:`check_output_dir`).
        """
        out = check_output_dir(path, kind, force=self.force, what=what)
        out.parent.mkdir(parents=True, exist_ok=True)
        _sweep_stale(out)
        tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.",
                                    suffix=_TMP_SUFFIX))
        self._dirs.append((tmp, out, kind, what))
        _default_mode(tmp, True)
        return tmp

    def file(self, path: str | os.PathLike, what: str = "--out") -> Path:
        """A temporary file path (same suffix) that becomes ``path`` on publishing."""
        out = Path(os.path.abspath(path))
        check_file_target(out, what)
        out.parent.mkdir(parents=True, exist_ok=True)
        _sweep_stale(out)
        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.",
                                   suffix=_TMP_SUFFIX + out.suffix)
        os.close(fd)
        self._files.append((Path(tmp), out, what))
        return Path(tmp)

    def _tmp_map(self) -> dict[Path, Path]:
        return {t: f for t, f, *_ in self._dirs} | {t: f for t, f, _ in self._files}

    def publish(self) -> None:
        for tmp, _, kind, _ in self._dirs:
            (tmp / MARKER).write_text(json.dumps({"kind": kind, "by": "helilab"}) + "\n",
                                      encoding="utf-8")
            for root, dirs, names in os.walk(tmp):
                for d in dirs:
                    _default_mode(Path(root, d), True)
                for n in names:
                    _default_mode(Path(root, n), False)
        for tmp, _, _ in self._files:
            _default_mode(tmp, False)
        with _signals_deferred():
            for tmp, out, _, _ in self._dirs:
                _swap_in(tmp, out)
            for tmp, out, _ in self._files:
                os.replace(tmp, out)
        self._dirs, self._files = [], []

    def discard(self) -> None:
        for tmp, *_ in self._dirs:
            shutil.rmtree(tmp, ignore_errors=True)
        for tmp, *_ in self._files:
            tmp.unlink(missing_ok=True)
        self._dirs, self._files = [], []

    def error(self, exc: OSError) -> OutputError:
        what = (self._dirs[0][3] if self._dirs else
                self._files[0][2] if self._files else "output")
        target = (self._dirs[0][1] if self._dirs else
                  self._files[0][1] if self._files else Path(exc.filename or "?"))
        return _output_error(exc, what, target, self._tmp_map())


@contextmanager
def output_set(*, force: bool = False) -> Iterator[OutputSet]:
    """Stage output folders and files; publish all of them when the block succeeds.

    Usage::

        with output_set(force=args.force) as outs:
            d = outs.folder(args.report, "heli-ident report", "--report")
            f = outs.file(args.out, "--out")
            ... write into d and to f ...

    On an exception, Ctrl-C or SIGTERM (which raises
    :class:`hw.errors.Terminated` here) every temporary is removed and the
    previous outputs stay as they were; an OSError becomes an
    :class:`hw.errors.OutputError` naming the output that failed.
    """
    outs = OutputSet(force)
    with sigterm_raises():
        try:
            yield outs
            outs.publish()
        except OSError as exc:
            err = outs.error(exc)
            outs.discard()
            raise err from None
        except BaseException:
            outs.discard()
            raise


@contextmanager
def output_dir(path: str | os.PathLike, kind: str, *, force: bool = False,
               what: str = "--out") -> Iterator[Path]:
    """One output folder built in a temporary sibling (see :func:`output_set`)."""
    with output_set(force=force) as outs:
        yield outs.folder(path, kind, what)
