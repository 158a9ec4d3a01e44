"""The project's error hierarchy, in one place.

Every package raises these at its public boundary so that the command-line
tools can map them onto exit codes (2 for bad input, 1 for a failed job)
with a one-line message.
"""

from __future__ import annotations


class HelilabError(Exception):
    """Base class of every error helilab raises on purpose."""


class ConfigError(HelilabError, ValueError):
    """An invalid parameter, option or configuration value."""


class LogFormatError(HelilabError, ValueError):
    """A log that cannot be read or fails its checks.

    The message names the file, the signal and the first bad sample.
    ``problems`` holds every problem found, when a check collected several.
    """

    def __init__(self, message: str, problems: list[str] | None = None):
        super().__init__(message)
        self.problems = list(problems) if problems else [message]


class SolverError(HelilabError, RuntimeError):
    """A numerical solver failed; ``status`` carries the solver's own word."""

    def __init__(self, message: str, status: str | int | None = None):
        super().__init__(message)
        self.status = status


class OutputError(HelilabError, OSError):
    """An output could not be written (full disk, no permission...).

    The message names the output that failed; nothing of the output set was
    published (the previous version, if any, is kept). ``errno``, ``strerror``
    and ``filename`` (the output) are those of the OSError it stands for.
    """

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else super().__str__()


class Terminated(KeyboardInterrupt):
    """The process received SIGTERM; raised so that cleanup code runs.

    A subclass of KeyboardInterrupt: code that stops on Ctrl-C stops on it too.
    """

    signum = 15
