"""Compiled C twins of the MPC's CasADi functions, through ``toolbox.compiled``'s disk cache.

The MPC asks for -O1 (the unrolled condensing compiles 3-4x faster than at -O2, for 18 us
against 14 us per call, measured) and, since ``jit = true`` was asked for, a failed compile is
an error rather than a silent fall-back.
"""

from __future__ import annotations

import logging

import casadi as ca

from toolbox import compiled
from toolbox.errors import SolverError

LOG = logging.getLogger("toolbox.mpc")


def cached_compile(fn: ca.Function, level: str = "-O1", required: bool = True,
                   announce: bool = True, expand: bool = False) -> ca.Function:
    """``fn`` as compiled C, compiled once per machine and loaded in milliseconds afterwards;
    ``fn`` itself without a C compiler (or with WMR_TOOLBOX_COMPILE=0). The first build of a
    structure logs one line (a warning of the ``toolbox.mpc`` logger, which Python prints
    on stderr when no handler is set up): it takes seconds. A failed compile is an error when
    ``required`` (jit = true), else the interpreted function, with a warning.
    ``expand``: ``fn`` is an MX definition whose expansion is compiled (and interpreted
    without a compiler), see ``compiled.cached_path``."""
    if compiled.compiler() is None:
        return fn.expand() if expand else fn
    if announce:
        announce_first_build([(fn, level, expand)])
    out, account = compiled.compile_function(fn, level, expand=expand)
    if out is None:
        if required:
            raise SolverError(f"could not compile the MPC's QP data (jit = true): {account}")
        LOG.warning("toolbox: the MPC runs interpreted: %s", account)
        return fn.expand() if expand else fn
    return out


def announce_first_build(functions: list[tuple[ca.Function, str, bool]]) -> None:
    """One log line if any of (function, level, expand) is not compiled yet on this
    machine (``cached_compile``'s arguments)."""
    paths = [compiled.cached_path(fn, level, expand) for fn, level, expand in functions]
    todo = [fn.name() for (fn, _, _), p in zip(functions, paths, strict=True)
            if p is not None and not p.exists()]
    if todo:
        LOG.warning("toolbox: first build of this MPC structure on this machine: compiling "
                    "%s to C (seconds, once; cached under %s; WMR_TOOLBOX_COMPILE=0 skips it)",
                    ", ".join(todo), compiled.cache_dir())
