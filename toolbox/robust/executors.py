"""Where the chunks of a sweep run: one interface, three engines.

A ``ChunkTask`` is plain data (the design's text, a sample range, or explicit parameter
points); ``run_chunk`` evaluates it in whatever process receives it, building that process's
compiled functions on first use (nothing CasADi-specific is ever pickled). Every chunk's result
depends only on its task, so the engines give identical results:
- ``InlineExecutor``: this process, chunk after chunk (small sweeps, ``--workers 1``);
- ``ProcessExecutor``: a local pool of K processes (``--workers K``; the default for larger
  sweeps uses every core);
- ``DaskExecutor``: a running ``dask.distributed`` cluster (``--scheduler ADDRESS``); its
  workers need this package installed (``pip install wmr-toolbox``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from toolbox.errors import ToolboxError

INLINE_MAX_SAMPLES = 512  # up to two chunks: a pool's start-up would cost more than it saves


@dataclass(frozen=True)
class ChunkTask:
    """Samples ``start``..``stop``-1 of the sweep with ``seed`` of the design text ``source``
    (``where`` names it in messages), or the explicit parameter points ``values`` (n, d)."""

    source: str
    where: str
    seed: int
    start: int
    stop: int
    values: np.ndarray | None = None


def run_chunk(task: ChunkTask) -> dict[str, np.ndarray]:
    """Evaluate one chunk in this process: per requirement its values and ``:ok`` flags, and
    ``_values`` the sampled parameters (n, d)."""
    from toolbox.robust.evaluate import evaluator_for
    from toolbox.robust.sampling import draw

    ev = evaluator_for(task.source, task.where)
    values = task.values
    if values is None:
        values = draw(ev.unc, task.seed, task.start, task.stop)
    out: dict[str, np.ndarray] = {}
    for lo in range(0, values.shape[0], ev.batch):
        part = ev.evaluate(values[lo:lo + ev.batch])
        for key, arr in part.items():
            out.setdefault(key, []).append(np.asarray(arr))  # type: ignore[arg-type]
    merged = {k: np.concatenate(v) for k, v in out.items()}  # type: ignore[arg-type]
    merged["_values"] = values
    return merged


class Executor(Protocol):
    """Runs tasks; yields (task index, result) as each finishes, in any order."""

    name: str

    def run(self, tasks: Sequence[ChunkTask]) -> Iterator[tuple[int, dict]]: ...

    def close(self) -> None: ...


class InlineExecutor:
    name = "in-process"

    def run(self, tasks: Sequence[ChunkTask]) -> Iterator[tuple[int, dict]]:
        for i, task in enumerate(tasks):
            yield i, run_chunk(task)

    def close(self) -> None:
        pass


class ProcessExecutor:
    """A pool of ``workers`` fresh processes (spawned: no state inherited from this one)."""

    def __init__(self, workers: int) -> None:
        import multiprocessing

        self.workers = workers
        self.name = f"{workers} local processes"
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(
            "spawn"), initializer=_worker_init)

    def run(self, tasks: Sequence[ChunkTask]) -> Iterator[tuple[int, dict]]:
        from concurrent.futures.process import BrokenProcessPool

        futures = {self._pool.submit(run_chunk, t): i for i, t in enumerate(tasks)}
        try:
            for fut in as_completed(futures):
                try:
                    result = fut.result()
                except BrokenProcessPool as exc:
                    raise ToolboxError(f"a worker process of the sweep died ({exc}); run it "
                                       "with --workers 1 to see why") from None
                yield futures[fut], result
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _worker_init() -> None:
    """A sweep's worker ends with the command that started it, however that one ends (a
    parent-death signal and a watching thread, ``parallel.stop_with_parent``); Ctrl-C is the
    main process's to handle."""
    import signal

    from toolbox.parallel import stop_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop_with_parent()


DASK_CONNECT_S = 15.0  # the most a connection to a scheduler may take (a silent port hangs)
DASK_WORKERS_S = 30.0  # the most the sweep waits for the scheduler's first worker
DASK_PROTOCOLS = ("tcp://", "tls://", "ucx://", "inproc://")


def dask_address(address: str) -> str:
    """``address`` as dask.distributed takes it (``tcp://host:port``; ``host:port`` means
    tcp), or ``ToolboxError`` for anything else (an empty string, a word, a web address)."""
    import re

    text = address.strip()
    if not any(text.startswith(p) for p in DASK_PROTOCOLS):
        if "://" in text:
            raise ToolboxError(f"--scheduler {address!r}: not a dask scheduler address (the "
                               f"protocols are {', '.join(DASK_PROTOCOLS)}; e.g. "
                               "tcp://host:8786)")
        text = "tcp://" + text
    if not text.startswith("inproc://") and not re.fullmatch(
            r"[a-z]+://(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):[0-9]{1,5}", text):
        raise ToolboxError(f"--scheduler {address!r}: expected host:port or "
                           "tcp://host:port (e.g. tcp://127.0.0.1:8786)")
    return text


class DaskExecutor:
    """The chunks as tasks of a running dask.distributed scheduler at ``address``.

    A cluster fault is the user's to act on, never a bug: an address that is not one, a port
    where no scheduler answers within ``DASK_CONNECT_S`` (nothing there, a silent server, a web
    server), a scheduler without a worker for ``DASK_WORKERS_S``, and a scheduler that goes
    away mid-sweep each give one ``ToolboxError`` (exit 2); nothing is written."""

    def __init__(self, address: str, connect_s: float = DASK_CONNECT_S,
                 workers_s: float = DASK_WORKERS_S) -> None:
        import threading
        import time

        try:
            from distributed import Client
        except ImportError as exc:  # a dependency of the project: only a broken install
            raise ToolboxError("--scheduler needs dask.distributed (pip install "
                               "'dask[distributed]')") from exc
        self.address = dask_address(address)
        box: dict = {}

        def connect() -> None:  # in a thread: a silent server can hold the handshake
            try:
                box["client"] = Client(self.address, timeout=f"{connect_s}s")
            except BaseException as exc:
                box["error"] = exc

        thread = threading.Thread(target=connect, daemon=True)
        thread.start()
        wait = 1.5 * connect_s + 1.0  # dask's own timeout, and a margin for its handshake
        thread.join(wait)
        if "client" not in box:
            why = box.get("error")
            what = (f"{type(why).__name__}: {why}" if why is not None
                    else f"no answer within {wait:g} s")
            raise ToolboxError(f"--scheduler {address}: no dask scheduler answers there "
                               f"({what})") from None
        self._client = box["client"]
        end = time.monotonic() + workers_s
        while not self._client.scheduler_info().get("workers"):
            if time.monotonic() > end:
                self._client.close()
                raise ToolboxError(f"--scheduler {address}: the scheduler has no worker "
                                   f"(waited {workers_s:g} s); start one with "
                                   f"'dask worker {self.address}'")
            time.sleep(0.2)
        self.name = f"dask scheduler {self.address}"

    def run(self, tasks: Sequence[ChunkTask]) -> Iterator[tuple[int, dict]]:
        from distributed import as_completed as dask_completed

        futures = [self._client.submit(run_chunk, t, pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in dask_completed(futures):
                try:
                    result = fut.result()
                except ToolboxError:
                    raise
                except Exception as exc:  # the cluster went away, or a worker with it
                    if self._client.status == "running" and _is_task_error(exc):
                        raise
                    raise ToolboxError(f"--scheduler {self.address}: the cluster went away "
                                       f"mid-sweep ({type(exc).__name__}: {exc}); nothing "
                                       "was written") from None
                yield index[fut.key], result
        finally:
            try:
                self._client.cancel(futures)
            except Exception:
                pass

    def close(self) -> None:
        try:
            self._client.close(timeout=5)
        except Exception:
            pass


def _is_task_error(exc: BaseException) -> bool:
    """Whether ``exc`` is the task's own error (a bug, reported as such), not the cluster's."""
    from distributed.comm.core import CommClosedError

    cluster = (CommClosedError, OSError, TimeoutError, EOFError)
    name = type(exc).__name__
    return not isinstance(exc, cluster) and name not in ("CancelledError", "FutureCancelledError",
                                                         "KilledWorker")


def make_executor(samples: int, workers: int | None = None, scheduler: str | None = None
                  ) -> Executor:
    """The engine for a sweep of ``samples``: a Dask cluster when ``scheduler`` is given,
    else ``workers`` local processes (1: in-process); by default in-process up to
    ``INLINE_MAX_SAMPLES`` samples and one process per core beyond. Inside a daemonic process
    (a worker of another pool) the sweep runs in-process: the same results."""
    if scheduler is not None:
        if workers is not None:
            raise ToolboxError("give --workers or --scheduler, not both (the cluster has its "
                               "own workers)")
        return DaskExecutor(scheduler)
    if workers is not None and workers < 1:
        raise ToolboxError(f"--workers must be >= 1, got {workers}")
    if workers is None:
        workers = 1 if samples <= INLINE_MAX_SAMPLES else (os.cpu_count() or 1)
    import multiprocessing

    if multiprocessing.current_process().daemon:
        workers = 1  # a pool's worker (e.g. toolbox report --jobs) cannot start processes
    from toolbox.robust.evaluate import CHUNK

    workers = min(workers, max(1, -(-samples // CHUNK)))
    return InlineExecutor() if workers == 1 else ProcessExecutor(workers)
