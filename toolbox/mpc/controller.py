"""The MPC as an external controller of the simulator, and its closed loop from a design.

Per sample (every ``settings.period`` s): read what the polar controller reads (odometry pose
and measured wheel speeds for the differential drive; true pose and speed for the Ackermann
car, which has no encoders), evaluate the reference over the horizon, solve (RTI by default)
from the shifted previous solution, apply the first input. If the solve fails or is not
finite, the previous plan is used (its next input, shifted), and once that plan is used up the
polar controller over the speed PID takes over; every sample logs its solve time, iterations,
status, whether the iterations converged, and which of the three acted.

Where the turn ahead is large (a path corner, a target to the side or behind) or the
iteration did not converge, the sample is also solved from two more starts (the mirrored turn,
the polar rollout; ``restart.py``) and the plan of lowest merit is kept; with the line search
on and no enforced deadline, a sample still not converged gets up to ``STALL_ROUNDS`` more
solves and then IPOPT (``FULL_SOLVE_ITERATIONS`` at most) from its best plan and from rest.
"converged" is the solver's KKT and merit test (``rti.RtiSolver._converged``).

With ``settings.compute_delay`` the command computed from the measurement at sample j is
applied from sample j + 1 on (a real controller needs its period to compute); the MPC then
solves from the state predicted one period ahead under the command already on its way, and
over the reference one period ahead.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from toolbox.mpc.fallback import PolarFallback
from toolbox.mpc.horizon import HorizonReference
from toolbox.mpc.ocp import Ocp
from toolbox.mpc.restart import MERIT_MARGIN, SecondStart
from toolbox.mpc.rti import NlpSolver, RtiSolver, SolveOutcome, make_solver
from toolbox.mpc.settings import MpcSettings
from toolbox.sim.closedloop import ClosedLoop, ExternalCommand

PRIME_ITERATIONS = 30  # RTI iterations at the start state before the loop runs
# the reachable point reference advances at this fraction of the speed limit: at the limit
# itself the plan rides the speed bound, a degenerate active constraint whose linearisation
# flipped from sample to sample (measured on the Clearpath Husky preset: torques reversing
# 1.08 times a second at 1.0, 0.25 at 0.9, the same reach time)
REACH_FRACTION = 0.9
TWO_PI = 2 * math.pi
STALL_ROUNDS = 4  # more solves of a sample whose iteration did not converge from any start
FULL_SOLVE_ITERATIONS = 30  # IPOPT's cap where the real-time iteration stalls even so


@dataclass(frozen=True)
class MpcState:
    """Between samples: the warm start, the last good plan and its age, the last command,
    the fallback's state, and the running counts of fallbacks."""

    w: np.ndarray
    plan: np.ndarray | None
    plan_age: int
    last_u: np.ndarray
    fallback_state: np.ndarray
    shift_count: int = 0
    polar_count: int = 0
    pending: np.ndarray | None = None  # compute delay: the command applied next period
    applied: np.ndarray | None = None  # the command applied during the period just ended


class MpcController:
    """Nonlinear MPC for ``loop`` (a ``ClosedLoop`` with external commands).

    ``solver`` defaults to the one the settings ask for; tests may pass another object with
    the same ``solve(w, x0, ref) -> SolveOutcome``. ``samples``: how many samples the
    controller will run (``jit = "auto"`` compiles only where that pays; inf: on the robot).
    """

    def __init__(self, loop: ClosedLoop, settings: MpcSettings, fallback: PolarFallback,
                 solver: RtiSolver | NlpSolver | Any = None, samples: float = math.inf
                 ) -> None:
        self.loop = loop
        self.settings = settings
        self.ocp = Ocp(loop.robot.nominal, tightened(settings, loop))
        self.solver = make_solver(self.ocp, samples) if solver is None else solver
        self.fallback = fallback
        self.period_steps = settings.period_steps(loop.dt)
        self.horizon = HorizonReference(loop.reference, loop.start, loop.dt, settings.horizon,
                                        self.period_steps,
                                        compiled=settings.resolved_jit(samples),
                                        reach=self._reach(settings))
        self.kind = loop.kind
        self._u0 = self.ocp.u_index(0)
        self._nx = self.ocp.nx  # a property that tests the settings: read once
        lim = settings.limits.torque
        self._limits = np.array([lim, self.ocp.steering_limit if self.kind == "ackermann"
                                 else lim])
        self._limit_pair = (float(self._limits[0]), float(self._limits[1]))
        self._fallback0 = fallback.initial_state()
        self._cost = self.ocp.cost()
        if self.kind == "diffdrive":
            self._wheelbase = loop.robot.nominal.encoder_wheelbase
            x, u = ca.SX.sym("x", 5), ca.SX.sym("u", 2)
            half = self.ocp.model_step(x, u, self.ocp.param_vector(), loop.dt / 2)
            self._half_step = _Buffered(ca.Function("half_step", [x, u], [half]))
        rate = settings.limits.steering_rate
        self._rate_step = rate * settings.period if self.ocp.ng else None
        self._predict = _Buffered(self.ocp.step) if settings.compute_delay else None
        # the second start (restart.py): for the toolbox's own solvers (a test's stand-in
        # solver answers the calls it expects, no more)
        size = loop.robot.nominal.encoder_wheelbase if self.kind == "diffdrive" \
            else loop.robot.nominal.wheelbase
        self.second_start = SecondStart(self.ocp, fallback, self._limits, size) \
            if isinstance(self.solver, RtiSolver | NlpSolver) else None
        self._start_iterations = 0  # the last sample's RTI iterations over all its starts
        self._full: NlpSolver | None = None  # built by initial_state, outside the loop

    @staticmethod
    def _reach(settings: MpcSettings) -> float:
        """Metres per sample the reachable point reference may advance (inf: off)."""
        lim = settings.limits
        speed = max(abs(lim.speed_max), abs(lim.speed_min))
        if not settings.reachable_reference or not math.isfinite(speed):
            return math.inf
        return REACH_FRACTION * speed * settings.period

    # ---- measurements ---------------------------------------------------------------------
    def measure(self, obs: dict[str, float], last_u: np.ndarray, heading_near: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x0 for the prediction, pose, measured speeds as the fallback wants them).

        The heading is unwrapped to within pi of ``heading_near`` (odometry wraps it to
        [-pi, pi); the plan's heading is continuous)."""
        if self.kind == "ackermann":
            theta, v = obs["theta"], obs["v"]
            theta += TWO_PI * round((heading_near - theta) / TWO_PI)
            delta = obs.get("steering_actual", last_u[1])
            values = (obs["x"], obs["y"], theta, v, delta)[: self._nx]
            x0 = np.array(values)
            return x0, x0[:3], np.array((v, 0.0))
        theta = obs["theta_odo"]
        theta += TWO_PI * round((heading_near - theta) / TWO_PI)
        vl, vr = obs["v_left_meas"], obs["v_right_meas"]
        x0 = np.array((obs["x_odo"], obs["y_odo"], theta, (vl + vr) / 2,
                       (vr - vl) / self._wheelbase))
        # the encoder speeds are the mean over the last step, the speeds of half a step ago:
        # advanced by dt/2 under the command held (at a torque step the yaw rate changes by
        # over 2 rad/s in 2.5 ms on the seed robot: the lag let the plant break its bound)
        x0[3:5] = self._half_step(x0, last_u)[3:5]
        return x0, x0[:3], np.array((vl, vr))

    def rollout_guess(self, x0: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """A first guess: the polar fallback driving the nominal model over the horizon.

        From rest the all-zero guess can be a stationary point of the problem (a target
        straight to the side: moving forward or back changes the distance only to second
        order, and steering acts only once the robot moves); the polar plan breaks that tie.
        It is a candidate only: ``prime`` keeps whichever start ends cheaper."""
        ocp = self.ocp
        w = ocp.initial_guess(x0)
        x, fb = x0.copy(), self.fallback.initial_state()
        for k in range(ocp.horizon):
            v = x[3]
            if self.kind == "ackermann":
                measured = np.array((v, 0.0))
            else:
                half = x[4] * self._wheelbase / 2
                measured = np.array((v - half, v + half))
            u, fb = self.fallback.step(fb, x[:3], measured, ref[3 * k: 3 * k + 2])
            u = np.clip(u, -self._limits, self._limits)
            w[ocp.u_index(k)] = u
            x = np.asarray(ocp.step(x, u)).ravel()
            w[ocp.x_index(k + 1)] = x
        return w

    def initial_state(self) -> MpcState:
        """Warm start from the start state: the polar rollout, then a few solves before the
        loop starts, so that neither a cold start nor the solver's first-call transient
        happens inside it."""
        obs = dict(zip(self.loop.state_names, self.loop.initial_state().tolist(), strict=True))
        u0 = np.zeros(self.ocp.nu)
        x0, pose, _ = self.measure(obs, u0)
        ref = self.horizon.evaluate(obs, pose)
        w = self.prime(x0, ref)
        if isinstance(self.solver, RtiSolver) and self._full is None:
            self._full = NlpSolver(self.ocp, "ipopt", FULL_SOLVE_ITERATIONS)
        return MpcState(w=w, plan=None, plan_age=0, last_u=u0,
                        fallback_state=self.fallback.initial_state(),
                        pending=u0.copy() if self._predict is not None else None)

    def prime(self, x0: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """The better (lower cost) of two warm starts, each refined by a few solves: every
        stage at x0 with zero inputs, and the polar rollout (see ``rollout_guess``)."""
        rounds = 1 if isinstance(self.solver, NlpSolver) else PRIME_ITERATIONS
        best, best_cost = None, math.inf
        for w in (self.ocp.initial_guess(x0), self.rollout_guess(x0, ref)):
            for _ in range(rounds):
                out = self.solver.solve(w, x0, ref)
                if out.ok:
                    w = out.w
            cost = float(self._cost(w, ref))
            if cost < best_cost:
                best, best_cost = w, cost
        return best if best is not None else self.ocp.initial_guess(x0)

    # ---- one sample -----------------------------------------------------------------------
    def command(self, state: MpcState, t: float, obs: dict[str, float]
                ) -> tuple[np.ndarray, MpcState, dict[str, Any]]:
        start = time.perf_counter()
        guess = state.w
        # the measurement's corrections use the command that acted during the last period
        acted = state.applied if state.applied is not None else state.last_u
        x0, pose, measured = self.measure(obs, acted, float(guess[2]))
        if state.pending is not None:
            # compute delay: solve for the state one period ahead, where this command acts
            x0 = self._predict(x0, state.pending)
            pose = x0[:3]
            ref = self.horizon.evaluate(obs, pose)
            ref = np.concatenate([ref[3:], ref[-3:]])
        else:
            ref = self.horizon.evaluate(obs, pose)
        out, second = self.plan(guess, x0, ref)
        info: dict[str, Any] = {"solve_time_s": out.solve_time, "iterations": out.iterations,
                                "status": out.status, "converged": out.converged,
                                "first_input_change": out.first_input_change,
                                "alpha": out.alpha, "kkt": out.kkt,
                                "second_start": second,
                                "all_starts_iterations": self._start_iterations}
        fb_state = state.fallback_state
        shifts, polars = state.shift_count, state.polar_count
        if out.ok:
            u = out.w[self._u0]
            w, plan, age, fb_state = self.ocp.shift(out.w), out.w, 0, self._fallback0
            info["source"] = "mpc"
        elif state.plan is not None and state.plan_age + 1 < self.settings.horizon:
            age = state.plan_age + 1
            plan = state.plan
            u = plan[self.ocp.u_index(age)]
            w, shifts = self.ocp.shift(state.w), shifts + 1
            info["source"] = "shifted_plan"
        else:
            u, fb_state = self.fallback.step(state.fallback_state, pose, measured, ref[0:2])
            w, plan, age, polars = self.ocp.initial_guess(x0), None, 0, polars + 1
            info["source"] = "polar"
        u = self._clip(u, state.last_u)
        applied = u
        if state.pending is not None:
            applied = state.pending
        new = MpcState(w, plan, age, u, fb_state, shifts, polars,
                       u if state.pending is not None else None, applied)
        info["step_time_s"] = time.perf_counter() - start
        return applied, new, info

    def plan(self, guess: np.ndarray, x0: np.ndarray, ref: np.ndarray
             ) -> tuple[SolveOutcome, str | None]:
        """One sample's solve from the warm start ``guess``, and, where the turn ahead is
        large or the iteration did not converge, from the second starts (``restart.py``):
        the outcome of lowest merit and which start won (None: no second start tried)."""
        out: SolveOutcome = self.solver.solve(guess, x0, ref)
        self._start_iterations = out.iterations
        if self.second_start is None or (out.converged
                                         and not self.second_start.turn_ahead(x0, ref)):
            return out, None
        out, won = self._better_start(out, guess, x0, ref)
        # the iteration stalls (a large-residual problem, short line-search steps): more
        # rounds on the best plan, up to STALL_ROUNDS more solves (measured on the presets'
        # random states: the first input off the optimum by up to its whole range otherwise)
        if self.settings.deadline == "enforced" or not self.settings.line_search:
            # on the robot the period's budget has gone to the starts; without the line
            # search the plain RTI asked for runs as it is (its cycling is then reported)
            return out, won
        rounds = 0
        while not out.converged and out.ok and rounds < STALL_ROUNDS:
            more = self.solver.solve(out.w, x0, ref)
            rounds += 1
            self._start_iterations += more.iterations
            if not more.ok:
                break
            out = dataclasses.replace(more, solve_time=out.solve_time + more.solve_time)
        if not out.converged and out.ok and self._full is not None:
            # still stalled: converged solves (IPOPT, iterations capped) from the best plan
            # and from rest, the lowest merit kept
            ss = self.second_start
            best = ss.merit(out.w, ref)[0]
            elapsed = out.solve_time
            # (the second starts' own IPOPT solves found no better plan on the presets'
            # random states and doubled the time of these samples: measured)
            for w in (out.w, self.ocp.initial_guess(x0)):  # and at rest, inputs zero
                full = self._full.solve(w, x0, ref)
                elapsed += full.solve_time
                merit = ss.merit(full.w, ref)[0] if full.ok else math.inf
                if merit <= best:
                    out, best, won = full, merit, "full_solve"
            out = dataclasses.replace(out, solve_time=elapsed)
        return out, won

    def _better_start(self, out: SolveOutcome, guess: np.ndarray, x0: np.ndarray,
                      ref: np.ndarray) -> tuple[SolveOutcome, str]:
        """The plan of lowest merit of the warm start's solve ``out`` and the solves from
        the second starts (``restart.py``), with the time of all of them (its iterations are
        its own); which won ("kept": the warm start's, "mirrored", "polar") and every start's
        iterations together."""
        ss = self.second_start
        assert ss is not None
        best, won = out, "kept"
        best_merit = float(ss.merit(out.w, ref)[0]) if out.ok else math.inf
        elapsed, iterations = out.solve_time, out.iterations
        for name, w in ss.candidates(guess, x0, ref):
            cand = self.solver.solve(w, x0, ref)
            elapsed += cand.solve_time
            iterations += cand.iterations  # all starts' RTI iterations
            if not cand.ok:
                continue
            merit = float(ss.merit(cand.w, ref)[0])
            if merit < best_merit - MERIT_MARGIN * abs(best_merit):
                best, best_merit, won = cand, merit, name
        self._start_iterations = iterations
        return dataclasses.replace(best, solve_time=elapsed), won

    def _clip(self, u: np.ndarray, last: np.ndarray) -> np.ndarray:
        """Every command within its limits, whoever computed it (the fallbacks too)."""
        # plain floats: two numpy ufuncs on a 2-vector cost more than the whole clip
        a, b = float(u[0]), float(u[1])
        la, lb = self._limit_pair
        a = min(max(a, -la), la)
        b = min(max(b, -lb), lb)
        if self._rate_step is not None:
            prev = float(last[1])
            b = min(max(b, prev - self._rate_step), prev + self._rate_step)
        return np.array((a, b))

    @property
    def external(self) -> ExternalCommand:
        return external_command(self.kind, self.settings, self.ocp.steering_limit)


def external_command(kind: str, settings: MpcSettings, steering_limit: float
                     ) -> ExternalCommand:
    """The loop's external inputs for the MPC, saturated at the MPC's limits."""
    lim = settings.limits.torque
    if kind == "ackermann":
        return ExternalCommand(("tau", "steering"), (lim, steering_limit))
    return ExternalCommand(("tau_left", "tau_right"), (lim, lim))


def tightened(settings: MpcSettings, loop: ClosedLoop) -> MpcSettings:
    """The settings with the state bounds of the differential drive tightened by what its
    measurement cannot resolve: one encoder tick per step in each wheel's speed, i.e.
    dv = eps r / dt on v and 2 dv / B on omega (the MPC bounds what it believes; the plant may
    differ by that much). The Ackermann car measures its true speed: nothing to tighten."""
    lim = settings.limits
    if loop.kind != "diffdrive" or loop.encoder_mode == "ideal":
        return settings
    p = loop.robot.nominal
    dv = p.encoder_resolution * max(p.encoder_radius_left, p.encoder_radius_right) / loop.dt
    dw = 2 * dv / p.encoder_wheelbase
    new = dataclasses.replace(
        lim,
        speed_max=lim.speed_max - min(dv, 0.5 * lim.speed_max) if lim.speed_max > 0
        else lim.speed_max,
        speed_min=lim.speed_min + min(dv, -0.5 * lim.speed_min) if lim.speed_min < 0
        else lim.speed_min,
        omega=lim.omega - min(dw, 0.5 * lim.omega))
    return dataclasses.replace(settings, limits=new)


class _Buffered:
    """A two-input CasADi function called on arrays bound once (``Function.buffer``): a call
    with numpy arguments costs more than a small function itself."""

    def __init__(self, fn) -> None:
        self._a = np.zeros(fn.size1_in(0))
        self._b = np.zeros(fn.size1_in(1))
        self._out = np.zeros(fn.size1_out(0))
        self._buffer, self._run = fn.buffer()
        self._buffer.set_arg(0, memoryview(self._a))
        self._buffer.set_arg(1, memoryview(self._b))
        self._buffer.set_res(0, memoryview(self._out))

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        self._a[:] = a
        self._b[:] = b
        self._run()
        return self._out.copy()
