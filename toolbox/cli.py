"""The ``toolbox`` command line: a thin layer over documented Python functions.

Each subcommand lives in ``toolbox/commands/<name>.py`` with ``configure(parser)`` and
``run(args) -> int``; only the chosen one is imported, so ``toolbox --help`` stays fast.

Exit codes (``toolbox.errors.ExitCode``): 0 every requirement holds (the run completed), 1 a
requirement fails (the run diverged), 2 bad input or an error the user can act on (one line on
stderr, no traceback), 3 an internal error (one line saying so and where the traceback was
saved), 130 interrupted, 141 stdout closed by its reader. Warnings of the numerical libraries
never reach the terminal raw: they are counted in one line (``WMR_TOOLBOX_DEBUG=1`` shows them,
and tracebacks, as they are).
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys
from pathlib import Path

from toolbox import __version__

COMMANDS: dict[str, str] = {
    "simulate": "run a design on the nonlinear model; write CSV and plots",
    "check": "evaluate the requirements of designs (exit 1 when any fails)",
    "design": "design PID gains on the root locus or the Bode plot",
    "compare": "run a design's polar+PID loop and its MPC side by side",
    "report": "write browsable HTML reports for designs",
    "sweep": "Monte-Carlo and worst case over a design's [uncertainty] (yield per requirement)",
}
EXIT_CODES = """exit status:
  0    every requirement holds (or the command succeeded)
  1    a requirement fails (simulate: the run diverged)
  2    bad input, or an error you can act on (one line on stderr)
  3    internal error (a bug: one line says where the traceback was saved)
  130  interrupted; 141 the reader of the output went away (e.g. | head)"""


def _top_parser() -> argparse.ArgumentParser:
    lines = "\n".join(f"  {name:10s} {text}" for name, text in COMMANDS.items())
    parser = argparse.ArgumentParser(
        prog="toolbox",
        description="Design, analyse and verify wheeled mobile robot controllers.",
        epilog=f"commands:\n{lines}\n\nRun 'toolbox COMMAND --help' for a command's options."
               f"\n\n{EXIT_CODES}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"toolbox {__version__}")
    parser.add_argument("command", choices=sorted(COMMANDS), metavar="COMMAND")
    return parser


def say(args: argparse.Namespace, kind: str, message: str) -> None:
    """One line on stderr: ``toolbox <command>: <kind>: <message>`` (escaped, one line)."""
    from toolbox.errors import printable

    prog = getattr(args, "prog", "toolbox")
    print(f"{prog}: {kind}: {printable(str(message), 2000)}", file=sys.stderr, flush=True)


def warn_design(args: argparse.Namespace, design) -> None:
    """Print a loaded design's warnings (e.g. a degree key that looks like radians)."""
    for message in getattr(design, "warnings", ()):
        say(args, "warning", message)


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except BrokenPipeError:  # e.g. `toolbox simulate --help | head -1`
        from toolbox.errors import ExitCode

        _silence_stdout()
        return ExitCode.PIPE_CLOSED


# The toolbox's linear algebra is on small matrices (tens of states, stacks of them): a BLAS
# thread pool costs more than it gains there, and beside --jobs workers it oversubscribes the
# cores (toolbox check designs/ on 2 cores: serial 7.6-9.0 s with OpenBLAS's default threads,
# 6.2-6.5 s with one). A value the user set is kept.
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded_blas() -> None:
    """One BLAS thread per process, unless the environment says otherwise; only before NumPy
    is imported (its pool is sized then)."""
    if "numpy" not in sys.modules:
        for name in BLAS_THREADS:
            os.environ.setdefault(name, "1")


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    single_threaded_blas()
    top = _top_parser()
    if not argv or argv[0].startswith("-"):
        top.parse_args(argv or ["--help"])  # prints help/version and exits
        return 2
    name = argv[0]
    if name not in COMMANDS:
        top.print_usage(sys.stderr)
        print(f"toolbox: error: unknown command {name!r}; commands: {', '.join(COMMANDS)}",
              file=sys.stderr)
        return 2
    module = importlib.import_module(f"toolbox.commands.{name}")
    parser = argparse.ArgumentParser(prog=f"toolbox {name}", description=COMMANDS[name],
                                     epilog=EXIT_CODES,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    module.configure(parser)
    args = parser.parse_args(argv[1:])
    args.prog = f"toolbox {name}"
    return run_command(module.run, args)


def run_command(run, args: argparse.Namespace) -> int:
    """``run(args)`` with the toolbox's exit codes, one-line errors and hidden warnings."""
    import warnings

    from toolbox.errors import ExitCode, ToolboxError, printable

    debug = os.environ.get("WMR_TOOLBOX_DEBUG", "") not in ("", "0")
    with warnings.catch_warnings(record=not debug) as caught:
        try:
            code = int(run(args))
        except ToolboxError as exc:
            say(args, "error", exc)
            code = ExitCode.BAD_INPUT
        except KeyboardInterrupt:
            say(args, "error", "interrupted")
            code = ExitCode.INTERRUPTED
        except BrokenPipeError:
            _silence_stdout()
            return ExitCode.PIPE_CLOSED
        except MemoryError:  # the machine's limit, not a bug: the user can act on it
            say(args, "error", "out of memory: the run needs more memory than this process "
                "may use (shorten the duration, lower the samples, or raise the limit)")
            code = ExitCode.BAD_INPUT
        except OSError as exc:
            if exc.errno not in ENVIRONMENT_ERRNOS:
                if debug:
                    raise
                say(args, "internal error", f"{type(exc).__name__}: {exc} (a bug in the "
                    f"toolbox, not in your input; the traceback is in "
                    f"{save_traceback(args, exc)})")
                code = ExitCode.INTERNAL
            else:  # a full disk, a read-only or vanished file system: the user's to fix
                where = f" ({printable(str(exc.filename), 120)})" if exc.filename else ""
                say(args, "error", f"{exc.strerror or exc}{where}")
                code = ExitCode.BAD_INPUT
        except Exception as exc:  # a bug: one line, the traceback to a file
            if debug:
                raise
            say(args, "internal error", f"{type(exc).__name__}: {exc} (a bug in the toolbox, "
                f"not in your input; the traceback is in {save_traceback(args, exc)})")
            code = ExitCode.INTERNAL
    if caught:
        first = caught[0]
        say(args, "note", f"{len(caught)} warning(s) of the numerical libraries hidden "
            f"(first: {first.category.__name__}: {first.message}); WMR_TOOLBOX_DEBUG=1 shows "
            "them")
    return code


# errors of the machine the user can fix (a full disk or quota, a read-only file system, a
# permission, a file system that went away): exit 2 with their own words, never "a bug"
ENVIRONMENT_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM,
                      errno.EIO, errno.ENODEV, errno.ESTALE}


def save_traceback(args: argparse.Namespace, exc: BaseException) -> str:
    """Write ``exc``'s traceback to the toolbox's cache folder (``crashes/``); its path."""
    import tempfile
    import time
    import traceback

    text = (f"{getattr(args, 'prog', 'toolbox')} {__version__}\nargv: {sys.argv!r}\n\n"
            + "".join(traceback.format_exception(exc)))
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = f"crash-{stamp}-{os.getpid()}.txt"
    for folder in (_crash_dir(), Path(tempfile.gettempdir())):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / name
            path.write_text(text, encoding="utf-8")
            return str(path)
        except OSError:
            continue
    return "(nowhere: no writable folder)"


def _crash_dir() -> Path:
    try:
        from toolbox.compiled import cache_dir

        return cache_dir() / "crashes"
    except Exception:  # the crash may be in importing CasADi itself
        return Path.home() / ".cache" / "wmr-toolbox" / "crashes"


def _silence_stdout() -> None:
    """The reader of stdout went away: point stdout at /dev/null so that the interpreter's
    final flush does not raise again (the Python documentation's recipe for SIGPIPE)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass
