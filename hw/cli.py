"""What every ``heli-*`` command shares: flags, the error boundary, JSON, progress.

A command builds its argparse parser and a function ``run(args) -> int`` and
hands both to :func:`main`::

    def main(argv=None) -> int:
        return cli.main("heli-x", build_parser(), _run, argv)

:func:`main` adds the common flags to the parser and to every subcommand
(:func:`add_common`): ``--version``, ``--debug``, ``--quiet``, ``--verbose``,
``--json`` (the machine-readable result on stdout, nothing else there) and
``--json-out FILE`` (the same JSON to a file). It turns every error into one
line on stderr naming the argument or file, with the exit code:

==== ============================================================================
0    done
1    the job failed: a fit that did not converge, a check NOT MET, a full disk
2    bad usage or bad input (option, log, layout, parameter file, output path)
130  interrupted (Ctrl-C); 143 terminated (SIGTERM); outputs are left as before
==== ============================================================================

A traceback is printed only with ``--debug``.
"""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from importlib import metadata

from hw.errors import (
    ConfigError,
    HelilabError,
    LogFormatError,
    OutputError,
    SolverError,
    Terminated,
)
from hw.files import atomic_write_text, check_file_target, sigterm_raises

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPT, EXIT_TERM = 0, 1, 2, 130, 143

#: The one meaning of ``--params`` in heli-sim and heli-compare.
PARAMS_HELP = "plant: parameters of the simulated rig (a preset name or a parameter TOML)"


def version() -> str:
    """helilab's installed version."""
    try:
        return metadata.version("helilab")
    except metadata.PackageNotFoundError:
        return "unknown"


# --- help ----------------------------------------------------------------------------------

_REST = [(re.compile(r":(?:func|class|mod|meth|attr|data):`~?([^`]+)`"), r"\1"),
         (re.compile(r"``([^`]+)``"), r"\1"), (re.compile(r"::\n"), ":\n")]


def plain(text: str) -> str:
    """Docstring text without reST markup (``code``, :func:`x`, ``Examples::``)."""
    for rx, rep in _REST:
        text = rx.sub(rep, text)
    return text


class HelpFormatter(argparse.RawDescriptionHelpFormatter,
                    argparse.ArgumentDefaultsHelpFormatter):
    """Descriptions kept as written (reST markup removed), every default shown."""

    def _fill_text(self, text, width, indent):
        return super()._fill_text(plain(text), width, indent)

    def _get_help_string(self, action):
        text = plain(action.help or "")
        d = action.default
        if "default" in text or d is None or d is False or d is argparse.SUPPRESS or d == []:
            return text
        return text + " (default: %(default)s)"


# --- argument types ------------------------------------------------------------------------

def number(lo: float | None = None, hi: float | None = None, *, unit: str = "",
           integer: bool = False, lo_open: bool = False,
           kind: str | None = None) -> Callable[[str], float]:
    """An argparse type: a finite number in [lo, hi] (``lo_open``: > lo).

    The message of a refused value names the expected kind and the bounds
    with their unit; argparse prefixes the argument's name.
    """
    kind = kind or ("an integer" if integer else "a finite number")
    u = f" {unit}" if unit else ""
    rng = []
    if lo is not None:
        rng.append(f"{'>' if lo_open else '>='} {lo:g}{u}")
    if hi is not None:
        rng.append(f"<= {hi:g}{u}")
    want = f"expected {kind}" + (f" ({' and '.join(rng)})" if rng else "")

    def parse(text: str):
        try:
            v = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{want}, got {text!r}") from None
        if (not math.isfinite(v) or (lo is not None and (v <= lo if lo_open else v < lo))
                or (hi is not None and v > hi)):
            raise argparse.ArgumentTypeError(f"{want}, got {text}")
        return v
    parse.__name__ = "integer" if integer else "number"  # argparse names the type so
    return parse


def positive(hi: float | None = None, unit: str = "") -> Callable[[str], float]:
    """A finite number > 0 (and <= hi)."""
    return number(0.0, hi, unit=unit, lo_open=True, kind="a positive number")


def count(lo: int = 1, hi: int | None = None) -> Callable[[str], int]:
    """An integer in [lo, hi]."""
    return number(lo, hi, integer=True)


def refuse_if_too_big(what: str, n_bytes: float, limit: float = 2 * 2**30) -> None:
    """ConfigError with the figure when a request would allocate beyond ``limit`` bytes."""
    if n_bytes > limit:
        raise ConfigError(f"{what}: needs about {_size(n_bytes)} of memory, more than the "
                          f"{_size(limit)} allowed; ask for less")


def _size(n: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


# --- common flags --------------------------------------------------------------------------

def _has(parser: argparse.ArgumentParser, opt: str) -> bool:
    return opt in parser._option_string_actions


def _subparsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    out = []
    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            for sub in dict.fromkeys(act.choices.values()):
                out += [sub] + _subparsers(sub)
    return out


def add_common(parser: argparse.ArgumentParser, prog: str) -> None:
    """Add the shared flags to ``parser`` and every subcommand; show defaults in help.

    A subcommand that defines one of them itself keeps its own (it must mean
    the same). On subcommands the flags default to SUPPRESS so that a flag
    given before the subcommand is not reset by it.
    """
    if not _has(parser, "--version"):
        parser.add_argument("--version", action="version",
                            version=f"{prog} (helilab) {version()}")
    for i, p in enumerate([parser] + _subparsers(parser)):
        p.formatter_class = HelpFormatter
        d = {} if i == 0 else {"default": argparse.SUPPRESS}
        flags = [("--debug", dict(action="store_true", help="show the traceback of an error")),
                 ("--quiet", dict(action="store_true", help="no progress or notes on stderr")),
                 ("--verbose", dict(action="store_true",
                                    help="more detail on stderr (every solver iteration)")),
                 ("--json", dict(action="store_true",
                                 help="print the machine-readable result on stdout (only it)")),
                 ("--json-out", dict(metavar="FILE",
                                     help="also write the machine-readable result to FILE"))]
        for opt, kw in flags:
            if not _has(p, opt):
                p.add_argument(opt, **(kw | d))
    parser.set_defaults(debug=False, quiet=False, verbose=False, json=False, json_out=None)


def add_force(parser: argparse.ArgumentParser) -> None:
    """``--force``: replace an output folder that helilab did not write."""
    parser.add_argument("--force", action="store_true",
                        help="replace an existing output folder even if helilab did not "
                             "write it (its contents are deleted)")


def emit_json(args: argparse.Namespace, data, text: str | None = None) -> None:
    """The result as JSON: on stdout with ``--json``, to the file of ``--json-out``."""
    if text is None:
        text = json.dumps(_finite(data), indent=2, default=_jsonable)
    if getattr(args, "json_out", None):
        atomic_write_text(args.json_out, text + "\n", what="--json-out")
    if getattr(args, "json", False):
        print(text, flush=True)


def _finite(obj):
    """NaN and inf as null (JSON has no such numbers), through dicts and lists."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _jsonable(o):
    item = getattr(o, "item", None)
    if callable(item):
        return item()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def note(args: argparse.Namespace, prog: str, text: str) -> None:
    """A human note on stderr (silent with ``--quiet``)."""
    if not getattr(args, "quiet", False):
        print(f"{prog}: {text}", file=sys.stderr, flush=True)


# --- progress ------------------------------------------------------------------------------

_ITER = re.compile(r"iteration\s+(\d+): cost ([-+0-9.eEnaif]+)")
_PASS = re.compile(r"^stage (\d+): ")


class Progress:
    """Progress of long work, readable by a person: stages, steps, cost, time left.

    On a terminal each step rewrites one status line; elsewhere (a log file,
    a pipe) every stage and step is its own plain line. Callable with one
    string, so it serves as :attr:`ident.problem.FitConfig.progress`: a
    message ``"iteration N: cost C ..."`` is a step of the current stage,
    any other message starts a new stage.

    Parameters
    ----------
    prog : command name, the prefix of every line.
    quiet : print nothing. verbose : on a non-terminal, print every step
        (otherwise every ``every``-th solver iteration).
    steps_per_stage : the step count a stage is known to stop at (the
        iteration cap); the estimate of the time left is then an upper bound.
    """

    def __init__(self, prog: str, *, quiet: bool = False, verbose: bool = False,
                 stream=None, steps_per_stage: int | None = None, every: int = 10,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.prog, self.quiet, self.verbose = prog, quiet, verbose
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.steps_per_stage, self.every, self.clock = steps_per_stage, every, clock
        self.t0 = clock()
        self.stage_no, self.stage_t0, self._open = 0, self.t0, False

    @classmethod
    def for_args(cls, prog: str, args: argparse.Namespace, **kw) -> Progress:
        return cls(prog, quiet=getattr(args, "quiet", False),
                   verbose=getattr(args, "verbose", False), **kw)

    @property
    def elapsed(self) -> float:
        """Wall time since the reporter was made, s."""
        return self.clock() - self.t0

    def __call__(self, message: str) -> None:
        m = _ITER.search(message)
        if m:
            self.step(int(m.group(1)), self.steps_per_stage, cost=float(m.group(2)))
        else:
            # the solver numbers its re-weighting passes "stage N"; they are stages here
            self.stage(_PASS.sub(r"re-weighting pass \1: ", message.strip()))

    def _write(self, line: str, transient: bool = False) -> None:
        if self.quiet:
            return
        if self.tty:
            self.stream.write("\r\x1b[K" + line + ("" if transient else "\n"))
            self._open = transient
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def stage(self, text: str) -> None:
        """A new stage (warm start, a fit on new segments, pruning, a refit...)."""
        self.stage_no += 1
        self.stage_t0 = self.clock()
        self._write(f"{self.prog}: [{_clock(self.elapsed)}] stage {self.stage_no}: {text}")

    def step(self, i: int, n: int | None = None, *, cost: float | None = None,
             text: str = "") -> None:
        """Step ``i`` (1-based) of ``n`` in the current stage, with its cost."""
        spent = self.clock() - self.stage_t0
        parts = [f"{self.prog}: [{_clock(self.elapsed)}]"]
        if self.stage_no:
            parts.append(f"stage {self.stage_no}")
        parts.append(f"{'iteration' if cost is not None else 'step'} {i}"
                     + (f"/{n}" if n else ""))
        if cost is not None:
            parts.append(f"cost {cost:.6g}")
        if text:
            parts.append(text)
        if n and i > 0:
            left = spent / i * max(n - i, 0)
            bound = "at most " if cost is not None else ""
            parts.append(f"{bound}{_clock(left)} left")
        line = ", ".join(parts[1:])
        line = f"{parts[0]} {line}"
        if (self.tty or self.verbose or cost is None or i % self.every == 0 or i == 1
                or i == n):
            self._write(line, transient=self.tty)

    def done(self, text: str) -> None:
        """The closing line, with the real wall time of the whole job."""
        if self._open and self.tty and not self.quiet:
            self.stream.write("\r\x1b[K")
        self._open = False
        self._write(f"{self.prog}: {text} in {_clock(self.elapsed)} wall time")


def _clock(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.1f} s"
    m, sec = divmod(int(round(s)), 60)
    return f"{m // 60}:{m % 60:02d}:{sec:02d}" if m >= 60 else f"{m}:{sec:02d}"


# --- the error boundary --------------------------------------------------------------------

def _os_error(exc: OSError) -> tuple[int, str]:
    name = f"{exc.filename}: " if exc.filename else ""
    reason = exc.strerror or str(exc)
    bad_path = {errno.ENOENT, errno.EISDIR, errno.ENOTDIR, errno.EACCES, errno.EPERM,
                errno.EROFS, errno.ENAMETOOLONG, errno.ELOOP, errno.EEXIST}
    if exc.errno == errno.EISDIR:
        return EXIT_USAGE, f"{name}is a folder, expected a file"
    if exc.errno in bad_path:
        return EXIT_USAGE, f"{name}{reason}"
    return EXIT_FAILED, f"{name}{reason}"


def classify(exc: BaseException) -> tuple[int, str]:
    """(exit code, one-line message) of an exception raised by a command."""
    if isinstance(exc, Terminated):
        return EXIT_TERM, "terminated (SIGTERM); outputs left as they were"
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPT, "interrupted; outputs left as they were"
    if isinstance(exc, (ConfigError, LogFormatError)):
        return EXIT_USAGE, f"error: {exc}"
    if isinstance(exc, OutputError):
        return EXIT_FAILED, f"error: {exc}"
    if isinstance(exc, SolverError):
        return EXIT_FAILED, f"failed: {exc}"
    if isinstance(exc, HelilabError):
        return EXIT_FAILED, f"failed: {exc}"
    if isinstance(exc, BrokenPipeError):
        return EXIT_FAILED, "error: output closed early (broken pipe)"
    if isinstance(exc, UnicodeDecodeError):
        return EXIT_USAGE, (f"error: a file is not UTF-8 text (byte {exc.start}: "
                            f"{exc.reason})")
    if isinstance(exc, OSError):
        code, msg = _os_error(exc)
        return code, f"error: {msg}"
    if isinstance(exc, MemoryError):
        return EXIT_FAILED, "error: out of memory; ask for a smaller job"
    return EXIT_FAILED, (f"internal error: {type(exc).__name__}: {exc} (a bug; rerun with "
                         f"--debug for the traceback and report it)")


def _first_line(text: str) -> str:
    lines = [ln for ln in str(text).splitlines() if ln.strip()]
    return lines[0] if lines else str(text)


def _quiet_stdout() -> None:
    """After a broken pipe: send further output to /dev/null (no error at exit)."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(prog: str, parser: argparse.ArgumentParser,
         run: Callable[[argparse.Namespace], int], argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, run the command, return its exit code (never raises).

    ``run(args)`` returns 0 or 1 (or raises); errors become one line on
    stderr (see the module doc); ``--debug`` prints the traceback as well.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    add_common(parser, prog)
    try:
        with sigterm_raises():
            try:
                args = parser.parse_args(argv)
            except SystemExit as exc:  # --help, --version: 0; usage errors: 2
                return EXIT_OK if exc.code in (0, None) else EXIT_USAGE
            if getattr(args, "json_out", None):
                check_file_target(args.json_out, "--json-out")  # before the work
            return int(run(args))
    except BaseException as exc:  # noqa: BLE001  (the one boundary of the command)
        if isinstance(exc, SystemExit):
            return int(exc.code) if isinstance(exc.code, int) else EXIT_FAILED
        code, msg = classify(exc)
        if isinstance(exc, BrokenPipeError):
            _quiet_stdout()
        if debug:
            import traceback

            traceback.print_exception(exc, file=sys.stderr)
        try:
            print(f"{prog}: {_first_line(msg)}", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass
        return code
