"""An ordered map over forked worker processes that a caller cannot tell from a serial loop.

``ordered_map(fn, items, jobs)`` returns ``[fn(x) for x in items]``: the same values in the same
order, the first exception (in item order) raised as the loop would raise it, and the warnings
of every call re-issued in this process in item order, so that the caller's warning filters
and counters (the CLI's one ``note:`` line) see what a serial run would show them.

The workers are forked (``fn`` and the items are inherited, never pickled; only the results
come back), so they start in milliseconds with everything this process imported. Where fork
does not exist (Windows), inside a pool's worker, or for one job or one group, the loop runs
here.
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import traceback
import warnings
from collections.abc import Callable, Hashable, Sequence
from typing import Any

# what the forked workers inherit: (fn, items); set just before the pool forks
_JOB: tuple[Callable[[Any], Any], Sequence[Any]] | None = None
# warning actions that show a warning once per location: deferred to the parent, which sees
# every worker's warnings in item order (a worker's own registry would hide some too early)
_ONCE_ACTIONS = ("default", "module", "once")


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return max(1, os.cpu_count() or 1)


def can_fork() -> bool:
    """Whether workers can be forked here: the platform forks, and this process is not itself
    a pool's (daemonic) worker, which may not have children."""
    return "fork" in multiprocessing.get_all_start_methods() and \
        not multiprocessing.current_process().daemon


def ordered_map(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int,
                cost: Callable[[Any], float] | None = None,
                group: Callable[[Any], Hashable] | None = None) -> list[Any]:
    """``[fn(x) for x in items]`` on up to ``jobs`` forked processes. Items with the same
    ``group(x)`` run in one worker, in item order (they share what ``fn`` caches); ``cost(x)``
    (any unit) orders the groups, the costliest first, so that the last to finish is short."""
    keys = [group(x) for x in items] if group is not None else list(range(len(items)))
    tasks: dict[Hashable, list[int]] = {}
    for i, key in enumerate(keys):
        tasks.setdefault(key, []).append(i)
    batches = list(tasks.values())
    jobs = min(jobs, len(batches))
    if jobs <= 1 or not can_fork():
        return [fn(x) for x in items]
    if cost is not None:
        weights = [cost(x) for x in items]
        batches.sort(key=lambda b: -sum(weights[i] for i in b))
    global _JOB
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    outcomes: list[tuple[bool, Any, list] | None] = [None] * len(items)
    _JOB = (fn, items)
    try:
        with warnings.catch_warnings():
            # Python >= 3.12 warns about forking a process with threads (the BLAS's idle
            # pool here; OpenBLAS quiesces it around fork): the workers only compute
            warnings.filterwarnings("ignore", message=r".*fork\(\)", category=DeprecationWarning)
            pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("fork"),
                                       initializer=_worker_init)
            try:
                # submitted in cost order: the workers take them in that order
                futures = [pool.submit(_run_batch, batch) for batch in batches]
                for fut in as_completed(futures):
                    for i, outcome in fut.result():
                        outcomes[i] = outcome
            except BrokenProcessPool as exc:  # a worker killed (a signal, out of memory)
                raise RuntimeError(f"a worker process died ({exc}); --jobs 1 runs the items in "
                                   "this process, where it shows") from None
            except BaseException:  # an interrupt: stop the workers now, not after their item
                for process in list(getattr(pool, "_processes", {}).values()):
                    process.terminate()
                raise
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        _JOB = None
    out = []
    registries = _registries()
    for outcome in outcomes:
        assert outcome is not None  # every index was run
        ok, value, caught = outcome
        for message, category, filename, lineno in caught:
            # the registry of the module that warned, as ``warnings.warn`` would use
            warnings.warn_explicit(message, category, filename, lineno,
                                   registry=registries.setdefault(filename, {}))
        if not ok:
            raise value
        out.append(value)
    return out


def _registries() -> dict[str, dict]:
    """Each loaded module's ``__warningregistry__`` by its file name."""
    import sys

    out: dict[str, dict] = {}
    for module in list(sys.modules.values()):
        filename = getattr(module, "__file__", None)
        if isinstance(filename, str) and isinstance(getattr(module, "__dict__", None), dict):
            out[filename] = module.__dict__.setdefault("__warningregistry__", {})
    return out


def stop_with_parent() -> None:
    """End this worker as soon as the main process ends, even when that one is killed (a
    worker would otherwise finish its item, and a pool's idle worker wait forever): the
    kernel's parent-death signal on Linux, and a thread that watches the parent everywhere."""
    import multiprocessing
    import signal
    import threading
    import time

    # the parent as it was when this process was started: it may have died while this one
    # imported (then getppid() is already another process, and nothing would fire)
    spawner = multiprocessing.parent_process()
    parent = spawner.pid if spawner is not None and spawner.pid else os.getppid()
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the thread below does it
        pass
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(0.05)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="stop-with-parent", daemon=True).start()


def _worker_init() -> None:
    """Ctrl-C reaches the whole process group: the parent stops the pool (workers ignore it);
    a worker ends with its parent. Warning filters that dedupe are made to record every
    warning: the parent dedupes them in item order."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop_with_parent()
    warnings.filters[:] = [("always" if f[0] in _ONCE_ACTIONS else f[0], *f[1:])
                           for f in warnings.filters]
    if warnings.defaultaction in _ONCE_ACTIONS:
        warnings.defaultaction = "always"
    warnings._filters_mutated()  # type: ignore[attr-defined]  # the per-module caches


def _run_batch(batch: list[int]) -> list[tuple[int, tuple[bool, Any, list]]]:
    """Every item of ``batch`` (a failure does not stop the others: the parent raises the
    first failure in item order, which may be another batch's)."""
    assert _JOB is not None
    fn, items = _JOB
    out = []
    for index in batch:
        with warnings.catch_warnings(record=True) as log:  # the worker's filters, recording
            try:
                ok, value = True, fn(items[index])
            except Exception as exc:  # raised in the parent, in item order
                ok, value = False, _portable(exc)
        caught = [(_portable_message(w.message), w.category, w.filename, w.lineno)
                  for w in log]
        out.append((index, (ok, value, caught)))
    return out


def _portable(exc: Exception) -> Exception:
    """``exc`` with its traceback text as a note (a traceback does not cross processes), or
    a RuntimeError saying what it was when it does not pickle."""
    exc.add_note("in a worker process of the toolbox:\n" + "".join(
        traceback.format_exception(exc)).rstrip())
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}\n" + "".join(
            traceback.format_exception(exc)).rstrip())


def _portable_message(message: Warning | str) -> Warning | str:
    try:
        pickle.loads(pickle.dumps(message))
        return message
    except Exception:
        return str(message)
