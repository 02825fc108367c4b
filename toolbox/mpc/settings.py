"""Settings of the nonlinear MPC, as read from a design's ``[control.mpc]`` section.

Units: SI, radians inside (the design file gives angles in degrees, ``*_deg`` keys). The stage
cost per MPC sample is
    w.position |p - p_ref|^2 + w.speed (v - v_ref)^2 + w.omega omega^2 (differential drive)
    + w.torque |tau|^2 + w.steering delta^2 + w.steering_rate ((delta - delta_prev) / T)^2
and the terminal cost ``terminal.position |p_N - p_ref|^2 + terminal.speed (v_N - v_ref)^2
+ terminal.omega omega_N^2``. Weights are in 1/(unit of the term)^2, e.g. 1/m^2 for position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from toolbox.controllers.limits import Limits

SolverKind = Literal["rti", "sqp", "ipopt"]
QpSolverKind = Literal["auto", "hpipm", "qrqp", "daqp"]
SOLVERS: tuple[str, ...] = ("rti", "sqp", "ipopt")
# daqp: the QP condensed onto the inputs (toolbox/mpc/condense.py), solved dense by DAQP;
# auto: daqp up to DAQP_MAX_HORIZON stages, hpipm beyond (measured: the dense QP grows as N^2)
QP_SOLVERS: tuple[str, ...] = ("auto", "hpipm", "qrqp", "daqp")
DAQP_MAX_HORIZON = 30
JIT_CHOICES: tuple[str, ...] = ("auto", "true", "false")


@dataclass(frozen=True)
class MpcWeights:
    """Stage-cost weights (all >= 0)."""

    position: float = 100.0       # 1/m^2
    speed: float = 1.0            # s^2/m^2, on v - v_ref
    omega: float = 0.1            # s^2/rad^2 (differential drive only)
    torque: float = 0.001         # 1/(N m)^2, on every torque command
    steering: float = 0.1         # 1/rad^2 (Ackermann only)
    steering_rate: float = 0.01   # s^2/rad^2 (Ackermann only): smooth steering, see docs


@dataclass(frozen=True)
class MpcTerminal:
    """Terminal-cost weights (all >= 0)."""

    position: float = 10000.0     # 1/m^2
    speed: float = 10.0           # s^2/m^2
    omega: float = 1.0            # s^2/rad^2 (differential drive only)


@dataclass(frozen=True)
class MpcSettings:
    """Horizon N (samples), period T [s] (a multiple of the simulation dt), prediction RK4
    substeps per sample, the solver, whether the MPC replaces the polar controller
    (``active``) or is only the alternative that ``toolbox compare`` runs, and whether the QP
    data are compiled to C (``jit``: cached on disk; the first build on a machine compiles,
    about 5 s for qp_solver "daqp" at N = 20, later builds load the file in milliseconds).
    ``qp_solver = "daqp"`` condenses the QP onto the inputs and solves it dense: the fastest
    at short horizons (N = 20), slower than "hpipm" at N = 50 (measured)."""

    horizon: int
    period: float
    limits: Limits
    weights: MpcWeights = MpcWeights()
    terminal: MpcTerminal = MpcTerminal()
    solver: SolverKind = "rti"
    qp_solver: QpSolverKind = "auto"
    substeps: int = 2
    max_iterations: int | None = None   # None: RTI_ITERATIONS for rti, 20 for sqp / ipopt
    active: bool = False
    jit: bool | None = None             # None ("auto"): compile where a C compiler is
    line_search: bool = True            # rti: globalised steps (see rti.py)
    convergence_tol: float = 0.05       # rti: first-input change per iteration, / its range
    budget: float = 0.5                 # rti: iterations stop past this fraction of period,
                                        # where the deadline is "enforced"
    # "measured": the time of every sample is measured and reported (deadline misses), and
    # only the iteration cap and the convergence test stop the iterations, so a run gives the
    # same numbers on a quiet and a loaded machine; "enforced": the wall clock stops them too
    # past ``budget`` of the period, as on the robot
    deadline: Literal["measured", "enforced"] = "measured"
    reachable_reference: bool = True    # point targets: stage k no farther than the speed
                                        # limit carries the robot in k + 1 samples
    compute_delay: bool = False         # each command applied one period after measuring
    allow_unlike_limits: bool = False   # compare although the limits differ (on purpose)

    def period_steps(self, dt: float) -> int:
        """The MPC period in simulation steps."""
        return round(self.period / dt)

    @property
    def iteration_cap(self) -> int:
        """Iterations per sample: RTI_ITERATIONS for rti unless set; 20 for sqp and ipopt."""
        if self.max_iterations is not None:
            return self.max_iterations
        return RTI_ITERATIONS if self.solver == "rti" else 20

    def resolved_qp_solver(self) -> str:
        """``qp_solver`` with "auto" decided by the horizon."""
        if self.qp_solver != "auto":
            return self.qp_solver
        return "daqp" if self.horizon <= DAQP_MAX_HORIZON else "hpipm"

    def resolved_jit(self, samples: float = math.inf) -> bool:
        """``jit`` with "auto" (None) decided by whether a C compiler is present and the run
        is long enough to pay for the compile: at least ``JIT_AUTO_MIN_SAMPLES`` MPC samples
        (``samples``: how many the run will take; inf, the default, for a controller that
        runs on the robot)."""
        if self.jit is not None:
            return self.jit
        from toolbox import compiled

        return compiled.compiler() is not None and samples >= JIT_AUTO_MIN_SAMPLES


RTI_ITERATIONS = 4
# jit = "auto" compiles for runs of at least this many MPC samples: compiling one structure's
# QP data and line search costs 12-20 s of CPU (measured: condensed QP data 7-9 s at -O1, the
# line search 4-6 s) and saves 0.1-0.16 ms a sample (clearpath_jackal 0.28 -> 0.19 ms,
# ackermann_polar 0.18 -> 0.09 ms, turtlebot3_burger 0.53 -> 0.37 ms, median per sample), so
# it pays from about 1e5 samples; a check or a comparison of a design runs a few hundred
JIT_AUTO_MIN_SAMPLES = 100_000
