"""One exception tree for the toolbox; the CLI maps its branches to exit codes.

Exit codes of every command (``toolbox.cli``):

- ``OK`` (0): every requirement holds (or the command has none and succeeded);
- ``FAILED`` (1): a requirement fails (``check``, ``report``), or a run fails (``simulate`` of
  a run that diverged or went non-finite);
- ``BAD_INPUT`` (2): bad input or an error the user can act on (a ``ToolboxError``: a design
  file that is not valid, an output that cannot be written, a degenerate design);
- ``INTERNAL`` (3): an internal error (a bug): one line says so and where the traceback went;
- ``INTERRUPTED`` (130): Ctrl-C; ``PIPE_CLOSED`` (141): the reader of stdout went away
  (``toolbox simulate FILE | head -3``), as for any Unix tool stopped by SIGPIPE.

Messages echo user input through ``shown`` and ``printable``: long values are cut and control
characters escaped, so that one mistake is one readable line whatever the file holds.
"""

from __future__ import annotations

import reprlib
from enum import IntEnum
from typing import Any


class ExitCode(IntEnum):
    OK = 0
    FAILED = 1
    BAD_INPUT = 2
    INTERNAL = 3
    INTERRUPTED = 130
    PIPE_CLOSED = 141


MAX_SHOWN = 80  # characters of a user value echoed in a message


def printable(text: str, limit: int | None = None) -> str:
    """``text`` with control and other non-printable characters escaped (``\\x1b``,
    ``\\n``, ``\\u202e``), cut to ``limit`` characters with a note of the full length."""
    if not text.isprintable():
        text = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii")
                       for c in text)
    if limit is not None and len(text) > limit:
        keep = max(limit - 25, 10)
        text = f"{text[:keep]}... ({len(text)} characters)"
    return text


_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 4
_REPR.maxstring = 60
_REPR.maxother = 60
_REPR.maxlong = 40


def shown(value: Any, limit: int = MAX_SHOWN) -> str:
    """A short, one-line, escaped ``repr`` of a user value (deep nesting and long strings cut)."""
    if isinstance(value, str) and len(value) > limit:
        return printable(repr(value[: limit - 25]) + "...", None) + f" ({len(value)} characters)"
    try:
        text = _REPR.repr(value)
    except (RecursionError, ValueError):  # pathological nesting, or an int too long to print
        text = f"<{type(value).__name__}>"
    return printable(text, limit)


class ToolboxError(Exception):
    """Root of every error the toolbox raises on purpose (exit code 2 on the command line)."""


class DesignError(ToolboxError, ValueError):
    """A design file, or a value given in place of one, is not what is expected.

    The message reads ``<file>: <dotted.key> must <rule>, got <value>``; file, key and value
    are escaped and cut (``printable``, ``shown``), so it is always one line.
    """

    def __init__(self, where: str, key: str, rule: str, got: object = None) -> None:
        self.where = where
        self.key = key
        self.rule = rule
        self.got = got
        place, name = printable(str(where), 200), printable(str(key), 120)
        text = f"{place}: {name} {rule}" if key else f"{place}: {rule}"
        if got is not None:
            text += f", got {shown(got)}"
        super().__init__(printable(text, 1000))


class ParameterError(ToolboxError, ValueError):
    """A physical parameter is out of range (e.g. a negative mass)."""


class SimulationError(ToolboxError, RuntimeError):
    """A simulation could not be carried out (not a divergence: that is a result)."""


class SolverError(ToolboxError, RuntimeError):
    """A numerical solver (CasADi, IPOPT, a QP solver) failed; chained from the backend error."""


class OutputError(ToolboxError):
    """An output file cannot be written (missing or read-only folder, a folder in its place)."""


class AnalysisError(ToolboxError, ArithmeticError):
    """The analysis of a valid design failed numerically (a degenerate loop); chained from the
    backend error."""
