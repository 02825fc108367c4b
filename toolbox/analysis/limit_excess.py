"""How far a run broke the limits its design declares: ``requirements.scenario.
limit_excess_max_pct`` and the warning of ``toolbox check``.

The declared limits are those that bind the controller that runs: for the MPC its
``control.mpc.limits`` (which default to ``[control.limits]``), for polar+PID and the PID
speed loops ``[control.limits]`` (the rule's one home: ``design/bindings.py``); a design
without either declares none. Each limit is judged on the signal the plant logs at every
simulation step (rows 1..N of the run; ``analysis.run_metrics`` judges the named violations of
``toolbox compare`` by the same functions, ``run_excess``):

- ``torque`` [N m]: abs(tau) - torque, on ``tau`` (car) or each of ``tau_left``,
  ``tau_right``;
- ``speed_max`` / ``speed_min`` [m/s]: v - speed_max / speed_min - v;
- ``omega`` [rad/s] (differential drive): abs(omega) - omega;
- ``steering`` [rad] (car): abs(steering) - steering, on the command;
- ``steering_rate`` [rad/s] (car): abs(change from the previous step) / dt - steering_rate,
  on ``steering_actual`` (the plant's wheel angle) where the plant has a steering actuator.

Without a steering actuator the rate is that of the command over the controller's own period
(the MPC holds its command over T; polar+PID updates every dt). The run's excess of a limit is
the largest over the steps, at least 0; in % of the limit it is 100 excess / abs(limit)
(a limit of 0, e.g. ``speed_min = 0``, gives 0 % when held and inf when broken). The worst
excess is the largest of these percentages over the declared limits.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from toolbox.design.bindings import DeclaredLimit, declared_limits
from toolbox.formatting import finite_or_none

if TYPE_CHECKING:
    from toolbox.design.schema import Design

WARN_EXCESS_PCT = 2.0  # % of a limit beyond which `toolbox check` warns (issue 11: "within 2 %")


@dataclass(frozen=True)
class WorstExcess:
    """The worst excess of one run: in % of its limit, which limit, its signal, the excess in
    the limit's unit, the value reached and when [s]."""

    pct: float
    limit: DeclaredLimit
    signal: str
    excess: float
    reached: float
    time: float

    def describe(self) -> str:
        """One phrase, e.g. ``speed_max 0.22 m/s: v reached 0.2415 m/s at t = 3.2 s
        (+0.0215 m/s, 9.77 %)``."""
        lim = self.limit
        what = f"abs(d{self.signal}/dt)" if lim.rule == "rate" else (
            f"abs({self.signal})" if lim.rule == "abs" else self.signal)
        if self.excess <= 0:
            return f"{lim.name} {lim.value:.4g} {lim.unit}: held ({what} peak " \
                   f"{self.reached:.4g} {lim.unit})"
        return (f"{lim.name} {lim.value:.4g} {lim.unit}: {what} reached {self.reached:.4g} "
                f"{lim.unit} at t = {self.time:.4g} s (+{self.excess:.4g} {lim.unit}, "
                f"{self.pct:.3g} %)")

    def to_json(self) -> dict:
        return {"limit": self.limit.name, "limit_value": self.limit.value,
                "signal": self.signal, "unit": self.limit.unit,
                "excess": float(self.excess), "excess_pct": finite_or_none(self.pct),
                "reached": float(self.reached), "time_s": float(self.time)}


def signals_needed(limits: tuple[DeclaredLimit, ...], available: tuple[str, ...]
                   ) -> tuple[str, ...]:
    """The logged signals the limits are judged on (``steering_actual`` where logged)."""
    names: list[str] = []
    for lim in limits:
        for s in lim.signals:
            names.append(_rate_signal(available) if lim.rule == "rate" else s)
    return tuple(dict.fromkeys(names))


def _rate_signal(available: tuple[str, ...]) -> str:
    return "steering_actual" if "steering_actual" in available else "steering"


def excess_pct(limits: tuple[DeclaredLimit, ...], series: Mapping[str, np.ndarray],
               dt: float) -> tuple[np.ndarray, np.ndarray]:
    """For many runs at once: ``series[name]`` (runs, steps) holds rows 1..N of each run.
    Returns (the worst excess in % of its limit (runs,), the index into ``limits`` of the
    limit that gave it (runs,)); 0 % and index -1 where nothing is declared."""
    pct, _, _, _ = _all(limits, series, dt)
    if not pct:
        n = next(iter(series.values())).shape[0] if series else 0
        return np.zeros(n), np.full(n, -1)
    stack = np.vstack(pct)  # (limits, runs)
    worst = np.argmax(stack, axis=0)
    return stack[worst, np.arange(stack.shape[1])], worst


def _all(limits, series, dt):
    """Per limit: % (runs,), excess (runs,), signal name, and the (runs, steps) excess."""
    available = tuple(series)
    pcts, excesses, names, steps = [], [], [], []
    for lim in limits:
        if lim.rule == "rate":
            name = _rate_signal(available)
            x = np.asarray(series[name], dtype=float)
            prev = np.concatenate([np.zeros((*x.shape[:-1], 1)), x[..., :-1]], axis=-1)
            per = dt if name == "steering_actual" or lim.period <= 0 else lim.period
            over = np.abs(x - prev) / per - lim.value
            over = over[None]
            names.append(name)
        else:
            rows = []
            for name in lim.signals:
                x = np.asarray(series[name], dtype=float)
                if lim.rule == "abs":
                    rows.append(np.abs(x) - lim.value)
                elif lim.rule == "upper":
                    rows.append(x - lim.value)
                else:
                    rows.append(lim.value - x)
            over = np.stack(rows)  # (signals, runs, steps)
            names.append(lim.signals)
        steps.append(over)
        with np.errstate(invalid="ignore"):
            peak = np.nanmax(np.where(np.isnan(over), -np.inf, over), axis=(0, -1)) \
                if over.shape[-1] else np.full(over.shape[1], -np.inf)
        ex = np.maximum(peak, 0.0)
        if lim.value == 0:
            with np.errstate(invalid="ignore"):
                p = np.where(ex > 0, np.inf, 0.0)
        else:
            p = 100 * ex / abs(lim.value)
        pcts.append(p)
        excesses.append(ex)
    return pcts, excesses, names, steps


def worst_excess(design: Design, result) -> WorstExcess | None:
    """The worst excess of one run (a ``SimulationResult``) over the limits ``design``
    declares for its controller; None when it declares none or the run has no step."""
    limits = declared_limits(design)
    if not limits or len(result.t) < 2:
        return None
    names = signals_needed(limits, tuple(result.names))
    series = {n: result[n][1:][None, :] for n in names}
    dt = design.simulation.dt
    pcts, excesses, signals, steps = _all(limits, series, dt)
    k = int(np.argmax([p[0] for p in pcts]))
    lim, over = limits[k], steps[k][:, 0, :]  # (signals, steps)
    flat = np.where(np.isnan(over), -np.inf, over)
    row, step = np.unravel_index(int(np.argmax(flat)), flat.shape)
    signal = signals[k] if isinstance(signals[k], str) else signals[k][row]
    reached = float(flat[row, step]) + lim.value
    if lim.rule == "lower":
        reached = lim.value - float(flat[row, step])
    return WorstExcess(float(pcts[k][0]), lim, signal, float(excesses[k][0]), reached,
                       float(result.t[1 + step]))


def run_excess(limits: tuple[DeclaredLimit, ...], result, dt: float
               ) -> tuple[dict[str, tuple[float, float]], dict[str, np.ndarray]]:
    """One run (a ``SimulationResult``) against ``limits``: per limit name (its excess in the
    limit's unit, at least 0; that excess in % of the limit), and per limit name the excess at
    every step (rows 1..N; the largest over the limit's signals; NaN as -inf)."""
    if not limits:
        return {}, {}
    names = signals_needed(limits, tuple(result.names))
    series = {n: result[n][1:][None, :] for n in names}
    pcts, excesses, _, steps = _all(limits, series, dt)
    worst = {lim.name: (float(ex[0]), float(p[0]))
             for lim, ex, p in zip(limits, excesses, pcts, strict=True)}
    per_step = {}
    for lim, over in zip(limits, steps, strict=True):
        flat = np.where(np.isnan(over[:, 0, :]), -np.inf, over[:, 0, :])
        per_step[lim.name] = flat.max(axis=0) if flat.shape[1] else np.zeros(0)
    return worst, per_step
