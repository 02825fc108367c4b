"""Many robots per compiled call: C generated from the closed loop's CasADi instructions.

CasADi's own ``map``/``mapaccum`` code re-evaluates, every step, what depends only on the
parameters (1 - b dT / M, dT / eps, ...: every number is an input of the loop), and copies the
state through its work vectors between steps. Here the SX step ``f(z, ext, p) -> (z_next,
picked)`` is read instruction by instruction and written out as straight-line C on vectors
of LANES robots:
- instructions that depend only on ``p`` and ``ext`` (constant during a run) are computed
  once per group of robots, before their time loop;
- the others run each step on vector variables the compiler keeps in SIMD registers.
Each robot's operations are the same IEEE operations in the same order as CasADi's virtual
machine and its generated C (the same C expressions, ``-ffp-contract=off``, no fast-math), so
the results are bit-identical to the interpreted loop (``tests/test_robust_scenario.py``).
An instruction this generator does not know makes ``generate`` return None: the caller then
uses CasADi's map (same results, slower).
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import os
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

LANES = 4  # robots computed together in SIMD registers; batches are padded to a multiple
FLAGS = ("-O2", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared")

# Every operation as C on vectors of LANES robots (GCC/Clang vector extensions). Arithmetic is
# IEEE per lane, the same as the scalar code; a comparison yields a lane mask (-1 / 0) that is
# turned into the 1.0 / 0.0 CasADi computes; a select keeps a value's bits where its
# condition is nonzero (NaN included, as C's ``c ? x : 0``). Functions of the C library are
# called lane by lane, so every robot gets exactly the scalar libm result.
_BINARY = {
    ca.OP_ADD: "({a}+{b})", ca.OP_SUB: "({a}-{b})", ca.OP_MUL: "({a}*{b})",
    ca.OP_DIV: "({a}/{b})", ca.OP_LT: "B2D({a}<{b})", ca.OP_LE: "B2D({a}<={b})",
    ca.OP_EQ: "B2D({a}=={b})", ca.OP_NE: "B2D({a}!={b})",
    ca.OP_AND: "B2D((({a})!=ZERO)&(({b})!=ZERO))", ca.OP_OR: "B2D((({a})!=ZERO)|(({b})!=ZERO))",
    ca.OP_IF_ELSE_ZERO: "SEL({a},{b})", ca.OP_FMIN: "L2(fmin,{a},{b})",
    ca.OP_FMAX: "L2(fmax,{a},{b})", ca.OP_POW: "L2(pow,{a},{b})",
    ca.OP_CONSTPOW: "L2(pow,{a},{b})", ca.OP_FMOD: "L2(fmod,{a},{b})",
    ca.OP_ATAN2: "L2(atan2,{a},{b})", ca.OP_HYPOT: "L2(hypot,{a},{b})",
    ca.OP_COPYSIGN: "L2(copysign,{a},{b})", ca.OP_REMAINDER: "L2(remainder,{a},{b})",
}
_UNARY = {
    ca.OP_ASSIGN: "{a}", ca.OP_NEG: "(-{a})", ca.OP_NOT: "B2D(({a})==ZERO)",
    ca.OP_SQ: "({a}*{a})", ca.OP_TWICE: "(TWO*{a})", ca.OP_INV: "(ONE/{a})",
    ca.OP_FABS: "ABS({a})", ca.OP_SQRT: "L1(sqrt,{a})", ca.OP_EXP: "L1(exp,{a})",
    ca.OP_LOG: "L1(log,{a})", ca.OP_SIN: "L1(sin,{a})", ca.OP_COS: "L1(cos,{a})",
    ca.OP_TAN: "L1(tan,{a})", ca.OP_ASIN: "L1(asin,{a})", ca.OP_ACOS: "L1(acos,{a})",
    ca.OP_ATAN: "L1(atan,{a})", ca.OP_SINH: "L1(sinh,{a})", ca.OP_COSH: "L1(cosh,{a})",
    ca.OP_TANH: "L1(tanh,{a})", ca.OP_FLOOR: "L1(floor,{a})", ca.OP_CEIL: "L1(ceil,{a})",
    ca.OP_ERF: "L1(erf,{a})", ca.OP_LOG1P: "L1(log1p,{a})", ca.OP_EXPM1: "L1(expm1,{a})",
    ca.OP_SIGN: "L1(sign1,{a})",
}
_PRELUDE = f"""#include <math.h>
typedef double vd __attribute__((vector_size({8 * LANES})));
typedef long long vi __attribute__((vector_size({8 * LANES})));
static const vd ZERO = {{{", ".join(["0.0"] * LANES)}}};
static const vd ONE = {{{", ".join(["1.0"] * LANES)}}};
static const vd TWO = {{{", ".join(["2.0"] * LANES)}}};
#define B2D(mask) ((vd)((vi)(mask) & (vi)ONE))
#define SEL(c, x) ((vd)((vi)((c) != ZERO) & (vi)(x)))
#define ABS(x) ((vd)((vi)(x) & ~(vi)(-ZERO)))
static double sign1(double x) {{ return x<0 ? -1 : x>0 ? 1 : x; }}
""" + "#define L1(f, a) ((vd){" + ", ".join(f"f((a)[{i}])" for i in range(LANES)) + "})\n" \
    + "#define L2(f, a, b) ((vd){" + ", ".join(f"f((a)[{i}], (b)[{i}])" for i in range(LANES)) \
    + "})\n"


def _lanes(expr: str) -> str:
    """A vector of LANES consecutive robots' entries of ``expr`` (an array index in j)."""
    return "((vd){" + ", ".join(expr.replace("+ j]", f"+ j + {i}]") for i in range(LANES)) + "})"


def generate(step: ca.Function, limits: np.ndarray, name: str = "robust_batch"
             ) -> str | None:
    """C source of ``name(z0, ext, p, z_out, logs, bad, B, m)`` running ``step`` (an SX
    function (z, ext, p) -> (z_next, picked)) m steps for B robots (B a multiple of LANES).
    Arrays are variable-major: z0[i * B + j] is state i of robot j; logs[(q * B + j) * m + s]
    is picked signal q of robot j after step s; bad[j] is the first step after which a state
    i of robot j was not finite or beyond ``limits[i]`` (``ClosedLoop.divergence_limits``,
    the simulator's rule; inf: finite is enough), -1 if none. None when an instruction is
    not supported."""
    if not step.is_a("SXFunction"):
        return None
    n_z = step.nnz_in(0)
    limits = np.asarray(limits, dtype=float)
    if limits.shape != (n_z,):
        raise ValueError(f"need one divergence limit per state ({n_z}), got {limits.shape}")
    static_code: list[str] = []
    step_code: list[str] = []
    where: dict[int, str] = {}  # work slot -> the C variable holding its current value
    is_static: dict[int, bool] = {}
    n_static = 0
    slots: set[int] = set()
    for k in range(step.n_instructions()):
        op = step.instruction_id(k)
        ins = step.instruction_input(k)
        outs = step.instruction_output(k)
        if op == ca.OP_INPUT:
            src, idx = ins[0], ins[1]
            if src == 0:
                where[outs[0]], is_static[outs[0]] = f"x{idx}", False
                continue
            expr = _lanes(f"ext[{idx} * B + j]" if src == 1 else f"p[{idx} * B + j]")
            static = True
        elif op == ca.OP_OUTPUT:
            value = where[ins[0]]
            out, idx = outs[0], outs[1]
            if out == 0:
                step_code.append(f"n{idx} = {value};")
            else:
                step_code.append(" ".join(f"logs[({idx} * B + j + {i}) * m + s] = "
                                          f"({value})[{i}];" for i in range(LANES)))
            continue
        elif op == ca.OP_CONST:
            value = float(step.instruction_constant(k))
            lit = repr(value) if np.isfinite(value) else \
                ("NAN" if np.isnan(value) else ("INFINITY" if value > 0 else "(-INFINITY)"))
            expr = "((vd){" + ", ".join([lit] * LANES) + "})"
            static = True
        elif op in _BINARY:
            expr = _BINARY[op].format(a=where[ins[0]], b=where[ins[1]])
            static = is_static[ins[0]] and is_static[ins[1]]
        elif op in _UNARY:
            expr = _UNARY[op].format(a=where[ins[0]])
            static = is_static[ins[0]]
        else:
            return None
        o = outs[0]
        if static:
            target = f"h{n_static}"
            n_static += 1
            static_code.append(f"const vd {target} = {expr};")
        else:
            target = f"w{o}"
            slots.add(o)
            step_code.append(f"{target} = {expr};")
        where[o], is_static[o] = target, static
    decl_w = ("vd " + ", ".join(f"w{i}" for i in sorted(slots)) + ";") if slots else ""
    decl_z = ("vd " + ", ".join(f"x{i}, n{i}" for i in range(n_z)) + ";") if n_z else ""
    load = " ".join(f"x{i} = {_lanes(f'z0[{i} * B + j]')};" for i in range(n_z))
    carry = " ".join(f"x{i} = n{i};" for i in range(n_z))
    store = " ".join(f"z_out[{i} * B + j + {k}] = x{i}[{k}];" for i in range(n_z)
                     for k in range(LANES))
    def _within(i: int) -> str:
        if math.isinf(limits[i]):  # x - x is 0 exactly when x is finite (NaN otherwise)
            return f"((n{i} - n{i}) == ZERO)"
        lim = f"((vd){{{', '.join([repr(float(limits[i]))] * LANES)}}})"
        return f"(ABS(n{i}) <= {lim})"

    within = " & ".join(_within(i) for i in range(n_z)) or "(ONE == ONE)"
    nl = "\n      "
    return _PRELUDE + f"""
/* generated by toolbox.robust.batchc from {step.name()}: {LANES} robots at a time; what
   depends only on their parameters is computed once, before their time loop */
int {name}(const double* z0, const double* ext, const double* p, double* z_out,
           double* logs, int* bad, int B, int m) {{
  int j, s, l;
  (void)ext; (void)logs;
  for (j = 0; j < B; j += {LANES}) {{
    {decl_z}
    int first_bad[{LANES}];
    for (l = 0; l < {LANES}; l++) first_bad[l] = -1;
    {load}
    {nl.join(static_code)}
    for (s = 0; s < m; s++) {{
      {decl_w}
      vi ok;
      {nl.join(step_code)}
      ok = {within};
      for (l = 0; l < {LANES}; l++) if (first_bad[l] < 0 && !ok[l]) first_bad[l] = s;
      {carry}
    }}
    for (l = 0; l < {LANES}; l++) bad[j + l] = first_bad[l];
    {store}
  }}
  return 0;
}}
"""


def _simd_flags() -> tuple[str, ...]:
    """-mavx2 where this CPU has it (4 lanes in one register; the same IEEE results as
    SSE2, which splits each operation in two). Part of the cache key: a file compiled for
    AVX2 is never loaded on a machine without it."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="ignore") as f:
            info = f.read()
    except OSError:
        return ()
    return ("-mavx2",) if " avx2" in info else ()


class CompiledBatch:
    """The generated function compiled and loaded (ctypes); ``None`` from ``load`` when no
    C compiler is there or compiling fails (the caller keeps CasADi's map)."""

    def __init__(self, lib: ctypes.CDLL, name: str, n_z: int, n_ext: int, n_pick: int,
                 engine: str) -> None:
        self._fn = getattr(lib, name)
        ptr = ctypes.POINTER(ctypes.c_double)
        self._fn.argtypes = [ptr, ptr, ptr, ptr, ptr, ctypes.POINTER(ctypes.c_int),
                             ctypes.c_int, ctypes.c_int]
        self._fn.restype = ctypes.c_int
        self._lib = lib
        self.n_z, self.n_ext, self.n_pick = n_z, n_ext, n_pick
        self.engine = engine

    def __call__(self, z: np.ndarray, ext: np.ndarray, p: np.ndarray, m: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z after m steps (n_z, B), picked (n_pick, B, m), first diverged step (B,) or
        -1); B = z.shape[1], padded here to a multiple of LANES with copies of robot 0."""
        b0 = z.shape[1]
        pad = -b0 % LANES
        if pad:
            z, ext, p = (np.concatenate([a, np.repeat(a[:, :1], pad, axis=1)], axis=1)
                         if a.size else np.zeros((a.shape[0], b0 + pad)) for a in (z, ext, p))
        b = z.shape[1]
        z = np.ascontiguousarray(z, dtype=float)
        ext = np.ascontiguousarray(ext if ext.size else np.zeros((1, b)), dtype=float)
        p = np.ascontiguousarray(p, dtype=float)
        z_out = np.empty_like(z)
        logs = np.empty((max(self.n_pick, 1), b, m))
        bad = np.empty(b, dtype=np.intc)
        ptr = ctypes.POINTER(ctypes.c_double)
        self._fn(z.ctypes.data_as(ptr), ext.ctypes.data_as(ptr), p.ctypes.data_as(ptr),
                 z_out.ctypes.data_as(ptr), logs.ctypes.data_as(ptr),
                 bad.ctypes.data_as(ctypes.POINTER(ctypes.c_int)), b, m)
        return z_out[:, :b0], logs[: self.n_pick, :b0], bad[:b0]


def sweep_compiler() -> str | None:
    """The C compiler for the sweeps' code, or None (compiling turned off, or none there).

    ``WMR_TOOLBOX_COMPILE_SWEEP`` (when set) decides for sweeps instead of
    ``WMR_TOOLBOX_COMPILE``: a report's workers leave their short simulations interpreted but
    keep the sweeps compiled."""
    import shutil

    from toolbox.compiled import compiler

    choice = os.environ.get("WMR_TOOLBOX_COMPILE_SWEEP")
    if choice is None:
        return compiler()
    if choice == "0":
        return None
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def compile_shared(source: str, prefix: str, cc: str | None = None) -> ctypes.CDLL | None:
    """C ``source`` compiled by ``cc`` (default ``sweep_compiler()``) to a shared library
    (cached on disk by content, compiler and flags, as ``compiled.py``) and loaded; None when
    no C compiler is there or it fails."""
    from toolbox.compiled import COMPILE_TIMEOUT_S, LOG, cache_dir, install, verified

    cc = sweep_compiler() if cc is None else cc
    if cc is None:
        return None
    flags = (*FLAGS, *_simd_flags())
    key = hashlib.sha256((source + " ".join((cc, *flags))).encode()).hexdigest()[:20]
    folder = cache_dir()
    so_path = folder / f"{prefix}_{key}.so"
    if not verified(so_path):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                c_path = Path(tmp) / f"{prefix}.c"
                c_path.write_text(source)
                tmp_so = Path(tmp) / f"{prefix}.so"
                proc = subprocess.run([cc, *flags, str(c_path), "-o", str(tmp_so), "-lm"],
                                      capture_output=True, text=True,
                                      timeout=COMPILE_TIMEOUT_S)
                if proc.returncode != 0:
                    return None
                install(tmp_so, so_path)
        except subprocess.TimeoutExpired:
            LOG.warning("toolbox: note: compiling %s took more than %g s: the sweep runs "
                        "without it (the same numbers)", prefix, COMPILE_TIMEOUT_S)
            return None
        except (OSError, subprocess.SubprocessError):
            return None
    try:
        return ctypes.CDLL(str(so_path))
    except OSError:
        return None


def load(step: ca.Function, limits: np.ndarray) -> CompiledBatch | None:
    """Generate, compile (``compile_shared``) and load; ``limits``: the divergence limit of
    each state (``generate``)."""
    source = generate(step, limits)
    if source is None:
        return None
    lib = compile_shared(source, "robust_batch")
    if lib is None:
        return None
    return CompiledBatch(lib, "robust_batch", step.nnz_in(0), step.nnz_in(1), step.nnz_out(1),
                         f"batched C, {LANES} robots a vector ({Path(lib._name).name})")
