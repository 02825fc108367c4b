"""Simulation results: immutable, named signals with units, that plot, summarise and export.

The conventions follow python-control's ``TimeResponseData``: ``time``; ``states``, ``inputs``
and ``outputs`` (arrays indexed by signal and time, with ``state_labels`` etc.); ``to_pandas()``
with a ``time`` column; ``plot()`` returning the handles it drew. Here each group is also a
mapping by name, with units:

- ``states``: the plant's state (pose, body speeds, wheel angles);
- ``inputs``: the plant's inputs, the commands applied (torques, steering);
- ``references``: what the controllers were asked to follow;
- ``outputs``: everything else the loop measured or computed (encoder speeds, odometry, true
  wheel speeds, tracking errors, saturation flags).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

PLANT_STATES = ("x", "y", "theta", "v", "omega", "phi_left", "phi_right")
PLANT_INPUTS = ("tau_left", "tau_right", "tau", "steering")

StopReason = Literal["completed", "diverged", "non_finite"]


@dataclass(frozen=True)
class RunStatus:
    """Why a run stopped: ``completed``, or where and why it was cut short."""

    reason: StopReason
    message: str
    time: float
    step: int

    @property
    def ok(self) -> bool:
        return self.reason == "completed"


@dataclass(frozen=True)
class SignalGroup(Mapping):
    """Signals of one kind by name (``group["v"]``, a time series), with ``units``; as an array
    (``np.asarray(group)``) indexed by signal and time, python-control's layout."""

    labels: tuple[str, ...]
    units: dict[str, str]
    data: np.ndarray = field(repr=False)  # (signals, time), read-only

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[self.labels.index(name)]
        except ValueError:
            raise KeyError(f"no signal {name!r} here; these are {', '.join(self.labels)}"
                           ) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self.labels)

    def __len__(self) -> int:
        return len(self.labels)

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return self.data if dtype is None else self.data.astype(dtype)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.data.shape

    def __repr__(self) -> str:
        items = ", ".join(f"{n} [{self.units.get(n, '')}]" for n in self.labels)
        return f"SignalGroup({items})"


class Meta(dict):
    """The run's metadata; its repr stays short (an MPC run logs one entry per sample)."""

    def __repr__(self) -> str:
        parts = []
        for key, value in self.items():
            if isinstance(value, (list, tuple)) and len(value) > 3:
                first = value[0]
                fields = f" of {{{', '.join(first)}}}" if isinstance(first, dict) else ""
                parts.append(f"{key!r}: <{len(value)} entries{fields}>")
            else:
                text = repr(value)
                parts.append(f"{key!r}: {text if len(text) <= 80 else text[:77] + '...'}")
        return "{" + ", ".join(parts) + "}"


@dataclass(frozen=True, repr=False)
class SimulationResult:
    """Rows are time samples: row 0 the initial state, row k the state after step k.

    Commands and references in row k are those applied during step k (row 0 holds NaN there).
    """

    names: tuple[str, ...]
    units: dict[str, str]
    data: np.ndarray
    status: RunStatus
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.data.setflags(write=False)
        if not isinstance(self.meta, Meta):
            object.__setattr__(self, "meta", Meta(self.meta))

    def __repr__(self) -> str:
        t = self.data[:, self.names.index("t")] if "t" in self.names else np.zeros(0)
        span = f"{len(t)} samples over {float(t[-1]):.6g} s" if len(t) else "no samples"
        shown = ", ".join(self.names[1:9]) + (", ..." if len(self.names) > 9 else "")
        return (f"<SimulationResult {self.meta.get('design', 'simulation')!r}: {span}, "
                f"{self.status.reason}; {len(self.names) - 1} signals: {shown}>")

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"no signal {name!r}; signals are {', '.join(self.names)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.names

    @property
    def t(self) -> np.ndarray:
        return self["t"]

    @property
    def time(self) -> np.ndarray:
        """Sample times [s] (python-control's name for ``t``)."""
        return self["t"]

    def _group(self, labels: list[str]) -> SignalGroup:
        idx = [self.names.index(n) for n in labels]
        data = self.data[:, idx].T
        return SignalGroup(tuple(labels), {n: self.units.get(n, "") for n in labels}, data)

    @property
    def states(self) -> SignalGroup:
        """The plant's state: pose [m, m, rad], body speeds [m/s, rad/s], wheel angles [rad]."""
        return self._group([n for n in PLANT_STATES if n in self.names])

    @property
    def inputs(self) -> SignalGroup:
        """The plant's inputs: the commands applied during each step (row 0: NaN)."""
        return self._group([n for n in PLANT_INPUTS if n in self.names])

    @property
    def references(self) -> SignalGroup:
        """The references the controllers followed (``*_ref``)."""
        return self._group([n for n in self.names if n.endswith("_ref")])

    @property
    def outputs(self) -> SignalGroup:
        """Everything else the loop measured or computed: encoder speeds, odometry, true wheel
        speeds, tracking errors, saturation flags."""
        taken = {"t", *PLANT_STATES, *PLANT_INPUTS}
        return self._group([n for n in self.names
                            if n not in taken and not n.endswith("_ref")])

    @property
    def state_labels(self) -> tuple[str, ...]:
        return self.states.labels

    @property
    def input_labels(self) -> tuple[str, ...]:
        return self.inputs.labels

    @property
    def output_labels(self) -> tuple[str, ...]:
        return self.outputs.labels

    def final(self, name: str) -> float:
        return float(self[name][-1])

    # ---- export ----------------------------------------------------------------------
    def to_csv(self, path: str | Path | None = None, columns: tuple[str, ...] | None = None) -> str:
        """CSV with a header row; floats as ``repr`` so that they read back exactly."""
        cols = columns or self.names
        idx = [self.names.index(c) for c in cols]
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(cols)
        for row in self.data[:, idx].tolist():
            writer.writerow([repr(v) for v in row])
        text = buf.getvalue()
        if path is not None:
            Path(path).write_text(text)
        return text

    @classmethod
    def from_csv(cls, path: str | Path) -> tuple[tuple[str, ...], np.ndarray]:
        """Read back a CSV written by ``to_csv``: (names, data), bit for bit."""
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        return tuple(rows[0]), np.array([[float(v) for v in r] for r in rows[1:]])

    def to_dict(self) -> dict[str, list[float]]:
        return {n: self.data[:, i].tolist() for i, n in enumerate(self.names)}

    def to_pandas(self):
        """A ``pandas.DataFrame``: a ``time`` column, then every signal (units in
        ``df.attrs["units"]``). pandas is optional: ``pip install pandas``."""
        try:
            import pandas as pd
        except ImportError:
            raise ModuleNotFoundError(
                "SimulationResult.to_pandas() needs pandas, which is not installed: "
                "pip install pandas (or pip install 'wmr-toolbox[pandas]'); "
                "result.to_dict() and result.to_csv() need nothing more", name="pandas"
            ) from None
        columns = {"time": self.data[:, self.names.index("t")]}
        columns.update({n: self.data[:, i] for i, n in enumerate(self.names) if n != "t"})
        df = pd.DataFrame(columns)
        df.attrs["units"] = {"time": "s", **{n: u for n, u in self.units.items() if n != "t"}}
        return df

    # ---- summary ---------------------------------------------------------------------
    def summary(self) -> dict[str, float | str]:
        """Key numbers of the run: final pose, odometry error, peak commands, saturation time."""
        out: dict[str, float | str] = {
            "status": self.status.reason,
            "duration_s": float(self.t[-1]),
            "final_x_m": self.final("x"),
            "final_y_m": self.final("y"),
            "final_theta_rad": self.final("theta"),
            "final_v_m_s": self.final("v"),
        }
        if "x_odo" in self:
            err = np.hypot(self["x"] - self["x_odo"], self["y"] - self["y_odo"])
            out["odometry_error_final_m"] = float(err[-1])
            out["odometry_error_max_m"] = float(np.nanmax(err))
        if "x_ref" in self:
            out["final_distance_to_ref_m"] = float(
                math.hypot(self.final("x") - self.final("x_ref"),
                           self.final("y") - self.final("y_ref")))
        dt = float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0
        for name in ("tau_left", "tau_right", "tau", "steering"):
            if name in self:
                out[f"peak_abs_{name}"] = float(np.nanmax(np.abs(self[name])))
        for name in ("sat_left", "sat_right", "sat"):
            if name in self:
                out[f"time_in_{name}_s"] = float(np.nansum(self[name]) * dt)
        return out

    def summary_text(self) -> str:
        lines = [f"{self.meta.get('design', 'simulation')}: {self.status.message}"]
        if "controller" in self.meta:  # which controller ran (polar + PID, PID, MPC)
            label = self.meta.get("controller_label", self.meta["controller"])
            lines.append(f"  {'controller':28s} {label}")
        for name, poles in self.meta.get("unstable_loops", ()):  # run.unstable_loops
            lines.append(f"  {'closed loop':28s} UNSTABLE as implemented: loop {name}, poles "
                         + ", ".join(f"{p:.6g}" for p in poles)
                         + ("; this run is bounded by the limits, not by the design"
                            if self.status.ok else ""))
        for key, value in self.summary().items():
            text = f"{value:.6g}" if isinstance(value, float) else str(value)
            lines.append(f"  {key:28s} {text}")
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """A notebook's view: the run's key numbers and its overview figure."""
        from toolbox.sim.notebook import html_summary

        rows = [(k, v) for k, v in self.summary().items()]
        handles = self.plot()
        return html_summary(f"{self.meta.get('design', 'simulation')}: {self.status.message}",
                            rows, handles.figure)

    # ---- plots -----------------------------------------------------------------------
    def plot(self, signals: list[str] | tuple[str, ...] | None = None, *, ax=None):
        """Plot the run; returns ``PlotHandles`` (figure, axes, lines per signal).

        Without ``signals``: the overview (path, heading, speeds, commands, odometry error), on
        ``ax`` (six axes) or a new figure. With ``signals`` (names): those signals over time, one
        axes per unit (angles in degrees), on ``ax`` (one axes per unit) or a new figure.
        """
        from toolbox.sim.plotting import plot_result, plot_signals

        if signals is None:
            return plot_result(self, ax=ax)
        if isinstance(signals, str):
            signals = (signals,)
        return plot_signals(self, list(signals), ax=ax)
