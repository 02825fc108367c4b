"""python-control on the toolbox's loops, the way it gives the toolbox's numbers.

``control.margin(loop.implemented)`` converts the state-space loop to a transfer function and,
for a discrete one, takes the roots of polynomials in z. On the 8-state differential-drive
loops (two PI integrators at z = 1, the other wheel's loop closed, nearly cancelling
pole/zero pairs) those roots are far off: the Pioneer's v loop reads PM 30.4 deg for 60, the
MiR's GM -4.7 dB for +20.7 dB, a wheel loop PM inf (no crossover found). ``method='frd'``
interpolates a frequency response instead, on python-control's own default range, which stops
short of the Nyquist frequency (a gain margin there is missed) and can miss corners far from
its range.

``frd_of`` hands python-control the loop's response on the toolbox's own grid
(``margins.frequency_grid``: every pole, zero and crossover, three decades beyond, and for a
discrete loop exactly the Nyquist point, and one step past it): python-control's FRD
margins then agree with
``toolbox check`` (tests/test_python_control_recipe.py: every preset and random robots).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from toolbox.analysis.freqresp import FrequencyResponse
from toolbox.analysis.loops import Loop, StateSpaceData
from toolbox.analysis.margins import frequency_grid

if TYPE_CHECKING:
    import control as ct

__all__ = ["frd_of", "grid_of"]


def grid_of(loop: Loop | StateSpaceData, basis: str = "implemented",
            per_decade: int = 2000) -> np.ndarray:
    """The toolbox's frequency grid [rad/s] of a single loop (``per_decade`` points a decade),
    ending exactly at pi/dt for the implemented loop."""
    return frequency_grid(_ss(loop, basis), per_decade=per_decade)


def frd_of(loop: Loop | StateSpaceData, basis: str = "implemented",
           per_decade: int = 2000) -> ct.FrequencyResponseData:
    """The single loop's frequency response on ``grid_of`` as a python-control FRD system:
    ``control.stability_margins(frd_of(loop))`` gives the toolbox's margins."""
    import control as ct

    ss = _ss(loop, basis)
    if ss.n_channels != 1:
        raise ValueError("frd_of is for single loops (wheel_left, v, omega, speed); the 2x2 "
                         "loop's margins are multivariable")
    w = frequency_grid(ss, per_decade=per_decade)
    if ss.is_discrete:
        # one step past Nyquist: L there is the mirror image (conjugate) of the point one step
        # below, so a phase crossover at z = -1 (L real and negative exactly at the grid's
        # end) becomes a sign change of Im L that python-control's search sees; otherwise
        # its gain margin at Nyquist (the seed's wheel loops: 13.2 dB) reads inf
        w = np.append(w, w[-1] * (w[-1] / w[-2]))
    resp = FrequencyResponse(ss).matrix(w, exact=True)[:, 0, 0]
    return ct.frd(resp, w)


def _ss(loop: Loop | StateSpaceData, basis: str) -> StateSpaceData:
    if isinstance(loop, StateSpaceData):
        return loop
    if basis not in ("implemented", "continuous"):
        raise ValueError(f"basis must be 'implemented' or 'continuous', got {basis!r}")
    return loop.implemented_ss if basis == "implemented" else loop.continuous_ss
