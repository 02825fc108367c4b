"""Compiled C twins of the MPC's CasADi functions, through ``toolbox.compiled``'s disk cache.

The MPC asks for -O1 (the unrolled condensing compiles 3-4x faster than at -O2, for 18 us
against 14 us per call, measured) and, since ``jit = true`` was asked for, a failed compile is
an error rather than a silent fall-back.
"""

from __future__ import annotations

import casadi as ca

from toolbox import compiled
from toolbox.errors import SolverError


def cached_compile(fn: ca.Function, level: str = "-O1") -> ca.Function:
    """``fn`` as compiled C, compiled once per machine and loaded in milliseconds afterwards;
    ``fn`` itself without a C compiler (or with WMR_TOOLBOX_COMPILE=0)."""
    if compiled.compiler() is None:
        return fn
    out, account = compiled.compile_function(fn, level)
    if out is None:
        raise SolverError(f"could not compile the MPC's QP data (jit = true): {account}")
    return out
