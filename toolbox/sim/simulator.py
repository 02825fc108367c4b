"""Fixed-step closed-loop simulation of a ``ClosedLoop``.

The compiled step runs in CasADi's virtual machine over chunks of steps (``mapaccum``); Python
only joins the chunks, so logging every signal costs nothing per step. Where a controller lives
in Python (``ExternalController``, e.g. the MPC), it is called once per its own period and its
command is held while the compiled loop runs the steps in between.
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable
from typing import Any, Protocol

import casadi as ca
import numpy as np

from toolbox.errors import SimulationError
from toolbox.sim.closedloop import DIVERGENCE_LIMIT, UNITS, ClosedLoop
from toolbox.sim.results import RunStatus, SimulationResult

# the log is allocated whole before the run: at most this many values (8 bytes each, 400 MB);
# design files are held below it by the loader (toolbox/design/rules.py, MAX_STEPS)
MAX_LOG_VALUES = 50_000_000
# mapaccum's construction time grows faster than linearly with its length; 200 steps keep it
# (and the compiled chunk) small while the per-call overhead stays negligible
DEFAULT_CHUNK = 200
# a chunk is compiled only for a run of at least this many steps: compiling one costs 0.2-0.6 s
# of CPU (measured on the shipped designs' 36 chunks) and saves about 1.1 us a step (CasADi's VM
# 1.3 us, compiled C 0.2 us), so it pays from about 5e5 steps; a compiled chunk already in the
# cache is used whatever the run's length (the same numbers, bit for bit)
COMPILE_MIN_STEPS = 500_000


def build_chunk(step: ca.Function, m: int) -> ca.Function:
    """``m`` steps of ``step`` (z, ext, p) -> (z_next, log) as one function of (z, ext, p):
    the states after each step and the log rows, column by column."""
    acc = step.mapaccum("run", m)
    z = ca.MX.sym("z", step.size1_in(0))
    ext = ca.MX.sym("ext", step.size1_in(1))
    p = ca.MX.sym("p", step.size1_in(2))
    outs = acc(z, ca.repmat(ext, 1, m), ca.repmat(p, 1, m))
    return ca.Function(f"closed_loop_run{m}", [z, ext, p], outs)


@functools.cache
def _builder_source() -> str | None:
    """The source of ``build_chunk``: part of a chunk's cache key, so that a change to how a
    chunk is built never loads a chunk built the old way (None: no source to read)."""
    try:
        return inspect.getsource(build_chunk)
    except (OSError, TypeError):
        return None


def chunk_key(step: ca.Function, m: int) -> str | None:
    """Text that fixes ``build_chunk(step, m)`` completely: the step's serialisation (every
    number of a design is an input, so designs of one structure share it), m, the builder's
    source; None without that source (then the chunk is found by its own content)."""
    source = _builder_source()
    return None if source is None else f"{step.serialize()}\n{m}\n{source}"


class ChunkRunner:
    """Runs ``m`` steps of a loop function in one call, through bound numpy buffers.

    ``Function.buffer()`` binds the input and output arrays once, which removes CasADi's
    per-call conversion (it would cost more than the steps themselves).
    """

    def __init__(self, step: ca.Function, m: int, compile: bool = False,
                 build: bool = True) -> None:
        """``compile``: run the compiled twin where one is cached, and (``build``) compile
        it where not."""
        n_z, n_ext, n_p = step.size1_in(0), step.size1_in(1), step.size1_in(2)
        function, engine, so_path = None, "interpreted (CasADi VM)", None
        if compile:
            from toolbox import compiled

            # found by the step it runs, not by its own content: building the chunk (a
            # mapaccum, 5-20 ms) only to hash it cost more than most runs
            key = chunk_key(step, m)
            if key is not None:
                so_path = compiled.keyed_path(f"closed_loop_run{m}", key)
                function, account = compiled.load_cached(f"closed_loop_run{m}", so_path)
                engine = account if function is not None else engine
        self.built = function is None  # False: loaded from the cache, nothing was built
        if function is None:
            function = build_chunk(step, m)
            if compile and build:
                twin, engine = compiled.compile_function(function, so_path=so_path)
                function = twin if twin is not None else function
        self.function = function
        self.engine = engine
        self.m = m
        self.z_in = np.zeros(n_z)
        self.ext_in = np.zeros(n_ext)
        self.p_in = np.zeros(n_p)
        self.z_out = np.zeros(n_z * m)
        self.log_out = np.zeros(step.size1_out(1) * m)
        self._buffer, self._trigger = self.function.buffer()
        self._buffer.set_arg(0, memoryview(self.z_in))
        self._buffer.set_arg(1, memoryview(self.ext_in))
        self._buffer.set_arg(2, memoryview(self.p_in))
        self._buffer.set_res(0, memoryview(self.z_out))
        self._buffer.set_res(1, memoryview(self.log_out))

    def __call__(self, z: np.ndarray, ext: np.ndarray, p: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(states n_z x m, log rows m x n_log) after m steps from z; copies, safe to keep."""
        self.z_in[:] = z
        self.ext_in[:] = ext
        self.p_in[:] = p
        self._trigger()
        states = self.z_out.reshape((-1, self.m), order="F").copy()
        log = self.log_out.reshape((-1, self.m), order="F").T.copy()
        return states, log


class ExternalController(Protocol):
    """A controller called from Python every ``period_steps`` control periods."""

    period_steps: int

    def initial_state(self) -> Any: ...

    def command(
        self, state: Any, t: float, observation: dict[str, float]
    ) -> tuple[np.ndarray, Any, dict[str, Any]]:
        """(command held until the next call, new controller state, info to log)."""
        ...


def steps_for(duration: float, dt: float) -> int:
    """Number of steps in ``duration`` [s]; it must be a whole multiple of ``dt`` [s]."""
    if not (duration > 0 and math.isfinite(duration)):
        raise SimulationError(f"duration must be finite and > 0, got {duration!r}")
    if not math.isfinite(duration / dt):
        raise SimulationError(f"duration {duration!r} s / dt {dt!r} s is not a finite number "
                              "of steps")
    n = round(duration / dt)
    if n < 1 or abs(n * dt - duration) > 1e-9 * max(1.0, duration):
        raise SimulationError(f"duration {duration!r} s is not a whole multiple of dt {dt!r} s")
    return n


def simulate(
    loop: ClosedLoop,
    duration: float,
    *,
    controller: ExternalController | None = None,
    progress: Callable[[float], None] | None = None,
    meta: dict[str, Any] | None = None,
    compiled: bool = True,
    params: np.ndarray | None = None,
    expected_steps: int | None = None,
) -> SimulationResult:
    """Run ``loop`` for ``duration`` [s] from its initial state; never raises on divergence.

    A run whose state becomes non-finite, or whose speed or controller state exceeds
    ``DIVERGENCE_LIMIT`` (``ClosedLoop.divergence_limits``), stops there; the result
    keeps the rows before it and its status says when and why. ``compiled`` lets repeated chunks
    run as C (see ``compiled.py``; bit-identical); ``meta["engine"]`` says what ran.
    ``params`` replaces the loop's parameter vector (``loop.parameters``: every number of the
    design, e.g. one sampled robot of a sweep) without rebuilding the loop. ``expected_steps``:
    the steps this loop will run over all its runs (default this run's), which decides whether
    compiling a chunk pays (``COMPILE_MIN_STEPS``).
    """
    n_steps = steps_for(duration, loop.dt)
    if (controller is None) != (loop.external is None):
        raise SimulationError("an external controller is needed exactly when the loop takes "
                              "external commands")
    step = loop.function
    chunk = controller.period_steps if controller is not None else min(n_steps, DEFAULT_CHUNK)
    if chunk < 1:
        raise SimulationError(f"controller period must be >= 1 step, got {chunk}")
    runners = loop.runners
    engines: set[str] = set()
    z = loop.initial_state()
    limits = loop.divergence_limits
    n_log = step.size1_out(1)
    if (n_steps + 1) * n_log > MAX_LOG_VALUES:
        raise SimulationError(f"a run of {n_steps:,} steps logs {(n_steps + 1) * n_log:,} "
                              f"values; at most {MAX_LOG_VALUES:,} fit (at most "
                              f"{MAX_LOG_VALUES // n_log - 1:,} steps of {n_log} signals)")
    try:
        logs = np.full((n_steps + 1, n_log), np.nan)
    except MemoryError:
        raise SimulationError(f"the log of {n_steps:,} steps x {n_log} signals does not fit "
                              "in this machine's memory; shorten the duration") from None
    names = loop.log_names
    logs[0, :] = _initial_row(loop, names, z)
    ext = np.zeros(loop.n_external)
    params = loop.parameters if params is None else np.asarray(params, dtype=float)
    c_state = controller.initial_state() if controller is not None else None
    infos: list[dict[str, Any]] = []
    done = 0
    status = RunStatus("completed", f"completed {duration:g} s", n_steps * loop.dt, n_steps)
    while done < n_steps:
        m = min(chunk, n_steps - done)
        if controller is not None:
            observation = dict(zip(loop.state_names, z.tolist(), strict=True))
            ext, c_state, info = controller.command(c_state, done * loop.dt, observation)
            ext = np.asarray(ext, dtype=float).reshape(-1)
            infos.append({"t": done * loop.dt, **info})
        runner = runners.get(m)
        if runner is None:
            # the chunk length the run repeats runs compiled where cached, and is compiled
            # where that pays (COMPILE_MIN_STEPS); a one-off remainder stays interpreted
            repeats = m == chunk and n_steps >= 2 * chunk
            runner = runners[m] = ChunkRunner(step, m, compile=repeats and compiled,
                                              build=(expected_steps or n_steps)
                                              >= COMPILE_MIN_STEPS)
        engines.add(runner.engine)
        z_all, log = runner(z, ext, params)
        bad = _first_bad(z_all, limits)
        if bad is not None:
            logs[done + 1: done + 1 + bad] = log[:bad]
            k = done + bad + 1
            row = z_all[:, bad]
            finite = bool(np.all(np.isfinite(row)))
            reason = "diverged" if finite else "non_finite"
            culprit = loop.state_names[int(np.argmax(~np.isfinite(row) | (np.abs(row) > limits)))]
            what = (f"{culprit} exceeded {DIVERGENCE_LIMIT:g} in magnitude" if finite
                    else f"{culprit} became NaN or infinite")
            status = RunStatus(reason, f"stopped at t = {k * loop.dt:g} s (step {k}): {what}",
                               k * loop.dt, k)
            logs = logs[: done + 1 + bad]
            break
        logs[done + 1: done + 1 + m] = log
        z = z_all[:, -1]
        done += m
        if progress is not None:
            progress(done / n_steps)
    units = {name: UNITS.get(name, "") for name in names}
    info_meta = dict(meta or {})
    info_meta["engine"] = "; ".join(sorted(engines))
    if controller is not None:
        info_meta["controller_log"] = infos
    return SimulationResult(names, units, logs, status, info_meta)


def _first_bad(z_all: np.ndarray, limits: np.ndarray) -> int | None:
    """First step (column) whose state is non-finite or beyond its divergence limit."""
    with np.errstate(invalid="ignore"):
        ok = np.all(np.isfinite(z_all), axis=0) & np.all(np.abs(z_all) <= limits[:, None],
                                                          axis=0)
    if ok.all():
        return None
    return int(np.argmin(ok))


def _initial_row(loop: ClosedLoop, names: tuple[str, ...], z0: np.ndarray) -> np.ndarray:
    """Row 0: the initial state where a signal is a state; NaN for commands and references."""
    state = dict(zip(loop.state_names, z0.tolist(), strict=True))
    plant = {n: state[n] for n in ("x", "y", "theta", "v", "omega") if n in state}
    row = np.full(len(names), np.nan)
    for i, name in enumerate(names):
        if name == "t":
            row[i] = 0.0
        elif name in plant:
            row[i] = plant[name]
        elif name in state:
            row[i] = state[name]
        elif name in ("v_odo", "omega_odo", "v_left_true", "v_right_true"):
            row[i] = 0.0
    return row
