"""C-compiled twins of CasADi functions, cached on disk by content.

The closed loop's CasADi VM costs about 1.3 us per step; compiled C runs the same IEEE
operations in the same order in about 0.2 us. ``-ffp-contract=off`` forbids fused multiply-adds
and no ``-ffast-math`` is used, so compiled and interpreted results are bit-identical (a test
checks it). Every number of a design is an input of the function, so one compiled file serves
every design of the same structure.

The cache folder is ``$WMR_TOOLBOX_CACHE`` or ``$XDG_CACHE_HOME/wmr-toolbox`` (default
``~/.cache/wmr-toolbox``). ``WMR_TOOLBOX_COMPILE=0`` turns compilation off. Without a C
compiler, or when compiling fails, the caller keeps the interpreted function; the reason is
returned, never hidden.

A cached file is never loaded on trust: its SHA-256 is recorded beside it (``<file>.sha256``)
before it is moved into place, and checked before it is loaded (``verified``). A file that
does not match (a flipped byte, a truncated copy, a file of a version that kept no record) is
removed with one note, and built again: loading a damaged shared library could crash the
process or compute other numbers.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

FLAGS = ("-ffp-contract=off", "-fPIC", "-shared")
LOG = logging.getLogger("toolbox.compiled")
# the most one compile may take: the largest (the MPC's condensed QP data at N = 50) takes
# about 20 s here; a compiler that hangs leaves the function interpreted, with one note
COMPILE_TIMEOUT_S = 120.0


def _record(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@functools.cache
def _note_unwritable(folder: str, reason: str) -> None:
    LOG.warning("toolbox: note: the compile cache %s cannot be written (%s): the functions "
                "run interpreted (the same numbers)", folder, reason)


def install(built: Path, so_path: Path) -> None:
    """Move the freshly compiled ``built`` into the cache at ``so_path``, its SHA-256 recorded
    beside it first (atomically, both), so that a reader never finds the file without it."""
    record = _record(so_path)
    tmp_record = built.with_name(built.name + ".sha256")
    tmp_record.write_text(_digest(built) + "\n")
    os.replace(tmp_record, record)
    os.replace(built, so_path)


def verified(so_path: Path) -> bool:
    """Whether the cached ``so_path`` is there and whole (its SHA-256 is the one recorded when
    it was written). A file that is not is removed, with its record and one note, so that the
    caller builds it again."""
    if not so_path.exists():
        return False
    try:
        ok = _record(so_path).read_text().strip() == _digest(so_path)
    except (OSError, UnicodeDecodeError):
        ok = False
    if not ok:
        LOG.warning("toolbox: note: %s in the compile cache did not match its recorded "
                    "SHA-256 (damaged, or written by a version that kept none): removed, "
                    "built again", so_path.name)
        for path in (so_path, _record(so_path)):
            try:
                path.unlink()
            except OSError:
                pass
    return ok


def cache_dir() -> Path:
    if os.environ.get("WMR_TOOLBOX_CACHE"):
        return Path(os.environ["WMR_TOOLBOX_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "wmr-toolbox"


def compiler() -> str | None:
    """The C compiler to use, or None (also when compilation is turned off)."""
    if os.environ.get("WMR_TOOLBOX_COMPILE", "1") == "0":
        return None
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


# (function, its serialisation's SHA-256) by id: asking whether a function is compiled yet and
# then compiling it serialised it twice (a tenth of a second each for the MPC's line search)
_SERIALIZED: dict[int, tuple[ca.Function, hashlib._Hash]] = {}


def _content_hash(fn: ca.Function) -> hashlib._Hash:
    """A SHA-256 fed with ``fn``'s serialisation (a copy: the caller may go on feeding it)."""
    hit = _SERIALIZED.get(id(fn))
    if hit is None or hit[0] is not fn:  # the function itself is kept: its id stays its own
        if len(_SERIALIZED) >= 32:
            _SERIALIZED.pop(next(iter(_SERIALIZED)))
        hit = _SERIALIZED[id(fn)] = (fn, hashlib.sha256(fn.serialize().encode()))
    return hit[1].copy()


def cached_path(fn: ca.Function, level: str = "-O2", expand: bool = False) -> Path | None:
    """Where the compiled twin of ``fn`` (with ``expand``: of ``fn.expand()``) is (or will
    be) cached; None without a compiler.

    The key is a SHA-256 of ``fn``'s serialisation, the compiler, the flags and CasADi's
    version. With ``expand`` it is ``fn``'s own serialisation, not its expansion's: an MX
    function calling SX functions serialises each of them once, where its expansion holds
    every call's operations inlined (the MPC's line search: one rollout instead of two or
    three, 40-53 % of the bytes; its condensed QP data: 20-32 %). The key cannot miss a
    change of what is compiled: the expansion is a function of ``fn``'s content and of
    CasADi's version alone, and both are in the key (with the word "expand", so the two
    kinds of twins never share a key)."""
    if compiler() is None:  # before serialising fn: nothing will be compiled
        return None
    return _cache_file(f"{fn.name()}_", _content_hash(fn), level, ("expand",) if expand else ())


def keyed_path(name: str, key: str, level: str = "-O2") -> Path | None:
    """Where the compiled function ``name`` that ``key`` determines is cached (``key``: text
    that fixes the function completely, such as the serialisation of what it is built from
    and the source of the code that builds it); None without a compiler. A cached function
    is then found without building it first (``load_cached``)."""
    return _cache_file(f"{name}_k", hashlib.sha256(key.encode()), level)


def _cache_file(prefix: str, digest: hashlib._Hash, level: str, recipe: tuple[str, ...] = ()
                ) -> Path | None:
    """The cache file ``prefix`` + the digest of the content (``digest``, fed on here with the
    compiler, the flags, CasADi's version and ``recipe``); None without a compiler."""
    cc = compiler()
    if cc is None:
        return None
    digest.update(" ".join((cc, level, *FLAGS, ca.__version__, *recipe)).encode())
    return cache_dir() / f"{prefix}{digest.hexdigest()[:20]}.so"


def load_cached(name: str, so_path: Path | None) -> tuple[ca.Function | None, str]:
    """(the compiled function at ``so_path``, an account) or (None, "") when it is not there
    or does not load (the caller then builds and compiles it)."""
    if so_path is None or not verified(so_path):
        return None, ""
    try:
        return ca.external(name, str(so_path)), f"compiled C ({so_path.name})"
    except RuntimeError:
        return None, ""


def compile_function(fn: ca.Function, level: str = "-O2", timeout: float = COMPILE_TIMEOUT_S,
                     so_path: Path | None = None, expand: bool = False
                     ) -> tuple[ca.Function | None, str]:
    """(compiled twin or None, a one-line account of what happened).

    ``level`` is the optimisation flag: large unrolled functions (the MPC's condensing)
    compile several times faster at -O1 for a few per cent of speed. ``so_path``: where to
    cache it (``keyed_path``); default: by the content of ``fn`` (``cached_path``).
    ``expand``: compile ``fn.expand()`` (one SX function, its calls inlined), keyed by
    ``fn`` (``cached_path``); the expansion is built only when the file is not cached yet.
    """
    cc = compiler()
    if cc is None:
        return None, "interpreted (no C compiler, or WMR_TOOLBOX_COMPILE=0)"
    flags = (level, *FLAGS)
    so_path = cached_path(fn, level, expand) if so_path is None else so_path
    assert so_path is not None  # a compiler is present
    name = fn.name()
    key = so_path.stem[len(name) + 1:]  # the file's stem, also for a keyed path
    folder = so_path.parent
    if not verified(so_path):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                c_name = f"{name}_{key}.c"
                gen = ca.CodeGenerator(c_name, {"with_header": False})
                gen.add(fn.expand() if expand else fn)
                gen.generate(tmp + os.sep)
                tmp_so = Path(tmp) / f"{name}_{key}.so"
                proc = subprocess.run([cc, *flags, str(Path(tmp) / c_name), "-o", str(tmp_so),
                                       "-lm"], capture_output=True, text=True, timeout=timeout)
                if proc.returncode != 0:
                    first = (proc.stderr.strip().splitlines() or ["no output"])[0]
                    return None, f"interpreted (compiling failed: {first})"
                install(tmp_so, so_path)  # atomic: a concurrent reader never sees half a file
        except subprocess.TimeoutExpired:
            LOG.warning("toolbox: note: compiling %s took more than %g s: it runs interpreted "
                        "(the same numbers)", name, timeout)
            return None, f"interpreted (compiling took more than {timeout:g} s)"
        except OSError as exc:  # a cache folder that cannot be written: one note per folder
            _note_unwritable(str(folder), exc.strerror or str(exc))
            return None, f"interpreted (compiling failed: {exc})"
        except subprocess.SubprocessError as exc:
            return None, f"interpreted (compiling failed: {exc})"
    try:
        return ca.external(name, str(so_path)), f"compiled C ({so_path.name})"
    except RuntimeError as exc:
        return None, f"interpreted (loading the compiled file failed: {exc})"
