"""The reference over the MPC horizon, from the same generators the closed loop runs.

For a point target every stage gets (x_t, y_t, 0). For the straight-line trapezoid and the
multi-segment path the generator's state is read from the loop's observation and the compiled
generator (``toolbox.controllers.trajectory``) is run forward over the horizon: stage j gets
the reference the loop itself will produce at sample j (its position and path speed). The
path's corner switch depends on the robot's pose; over the horizon the measured pose is held,
so the prediction never switches earlier than the loop can. (Feeding the predicted reference
as the pose instead lets the MPC cut the corner by more than the switching threshold, and the
loop's reference then waits at the corner for ever.)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from toolbox.controllers.trajectory import Path, StraightLine
from toolbox.mpc.ocp import NREF
from toolbox.references import LineReference, PathReference, PointReference, Reference


@dataclass(frozen=True)
class HorizonReference:
    """(N+1) stages of (x_ref, y_ref, v_ref), ``period_steps`` loop steps apart."""

    reference: Reference
    start: tuple[float, float, float]
    dt: float
    horizon: int
    period_steps: int

    @cached_property
    def generator(self) -> StraightLine | Path | None:
        ref = self.reference
        if isinstance(ref, LineReference):
            return StraightLine(self.start[:2], ref.target, ref.profile, self.dt)
        if isinstance(ref, PathReference):
            return Path(self.start[:2], ref.points, ref.profile, ref.threshold, self.dt)
        return None

    @property
    def state_names(self) -> tuple[str, ...]:
        gen = self.generator
        return () if gen is None else gen.state_names

    @cached_property
    def _point(self) -> np.ndarray:
        assert isinstance(self.reference, PointReference)
        tx, ty = self.reference.target
        return np.tile([tx, ty, 0.0], self.horizon + 1)

    @cached_property
    def _rollout(self) -> ca.Function:
        """(generator state, pose) -> (N+1)*3 references, one compiled function."""
        gen = self.generator
        assert gen is not None
        ns = len(gen.state_names)
        s = ca.SX.sym("s", ns)
        pose = ca.SX.sym("pose", 3)
        target, s_next, v = gen.step(s, pose)
        one = ca.Function("gen", [s, pose], [s_next, ca.vertcat(target, v)])
        steps = self.horizon * self.period_steps + 1
        run = one.mapaccum("gen_run", steps)
        sm = ca.MX.sym("s", ns)
        pm = ca.MX.sym("pose", 3)
        _, outs = run(sm, ca.repmat(pm, 1, steps))
        # stage 0: the reference of the coming step; stage j: that of step j * period_steps
        cols = [0] + [j * self.period_steps for j in range(1, self.horizon + 1)]
        picked = ca.horzcat(*[outs[:, c] for c in cols])
        return ca.Function("horizon_reference", [sm, pm], [ca.vec(picked)])

    def evaluate(self, observation: dict[str, float], pose: np.ndarray) -> np.ndarray:
        """Flat (N+1)*3 reference for the loop's current state."""
        if self.generator is None:
            return self._point
        state = np.array([observation[n] for n in self.state_names])
        out = np.asarray(self._rollout(state, pose)).ravel()
        assert out.size == NREF * (self.horizon + 1)
        return out
