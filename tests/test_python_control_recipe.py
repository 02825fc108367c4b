"""The README's python-control recipe gives ``toolbox check``'s numbers (issue 21).

``control.stability_margins(frd_of(loop))``: python-control's own FRD margins (its spline
interpolation and Brent search, none of the toolbox's crossing code) on the loop's response
sampled on the toolbox's grid. Compared with ``margins()`` (what ``toolbox check`` reports) on
every single loop of every preset in designs/robots/ as implemented, and on random robots
(tests/random_robots.py: masses 0.1-5000 kg, frictions 1e-3-1e2, wheel radii 0.01-0.6 m,
periods 1e-4-0.05 s, both kinds, three encoders), both bases.

Tolerances: gain margin 1e-6 dB, phase margin 1e-5 deg, both frequencies 1e-6 relative. The FRD
is a cubic spline through 200 points a decade (h = 0.0115 in ln omega, interpolation error
about h^4 ~ 2e-8 relative); measured on the presets: 3e-9 dB, 6e-8 deg, 5e-10.
"""

from __future__ import annotations

import glob
import math
import os
import warnings

import numpy as np
import pytest
from random_robots import N_UNITS, robot_from

from toolbox.analysis.loops import design_loops
from toolbox.analysis.margins import margins
from toolbox.analysis.python_control import frd_of, grid_of

PER_DECADE = 200
GM_DB, PM_DEG, W_RTOL = 1e-6, 1e-5, 1e-6


def _python_control(loop, basis):
    import control as ct

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, wpc, wgc, _ = ct.stability_margins(frd_of(loop, basis, PER_DECADE))
    return float(gm), float(pm), float(wpc), float(wgc)


def _agree(loop, basis, what):
    m = margins(loop.implemented_ss if basis == "implemented" else loop.continuous_ss)
    if not m.stable:
        return False
    gm, pm, wpc, wgc = _python_control(loop, basis)
    if math.isinf(m.gain_margin):
        assert math.isinf(gm), what
    else:
        assert 20 * math.log10(gm) == pytest.approx(m.gain_margin_db, abs=GM_DB), what
        assert wpc == pytest.approx(m.phase_crossover_rad_s, rel=W_RTOL), what
    if math.isinf(m.phase_margin_deg):
        assert math.isinf(pm), what
    else:
        assert pm == pytest.approx(m.phase_margin_deg, abs=PM_DEG), what
        assert wgc == pytest.approx(m.gain_crossover_rad_s, rel=W_RTOL), what
    return True


def _preset_loops():
    from toolbox.design import load_design

    for path in sorted(glob.glob("designs/robots/*.toml")):
        for name, loop in design_loops(load_design(path)).items():
            if loop.channels == 1 and loop.mirror_of is None:
                yield f"{os.path.basename(path)}:{name}", loop


@pytest.mark.parametrize("what, loop", list(_preset_loops()), ids=lambda x: x
                         if isinstance(x, str) else "")
def test_the_recipe_gives_check_s_margins_on_every_preset(what, loop):
    assert _agree(loop, "implemented", what)


def test_the_recipe_gives_check_s_margins_on_random_robots():
    """2 robots by default (~6 s), WMR_RECIPE_SAMPLES for more."""
    rng = np.random.default_rng(1721)
    samples = int(os.environ.get("WMR_RECIPE_SAMPLES", "2"))
    compared = 0
    for _ in range(samples):
        robot = robot_from(list(rng.random(N_UNITS)))
        for name, loop in robot.loops().items():
            if loop.channels != 1 or loop.mirror_of is not None:
                continue
            for basis in ("implemented", "continuous"):
                compared += _agree(loop, basis, f"{robot.describe()} {name} {basis}")
    assert compared >= samples


def test_the_grid_ends_at_nyquist_and_a_gain_margin_there_is_found():
    """The seed's wheel loop as implemented has its phase crossover at z = -1 (628.3 rad/s at
    5 ms): python-control's FRD search needs the point one step past Nyquist to see it."""
    from toolbox.design import load_design

    loop = design_loops(load_design("designs/seed/diffdrive_wheel_speed.toml"))["wheel_left"]
    w = grid_of(loop, "implemented", PER_DECADE)
    assert w[-1] == math.pi / loop.dt
    m = margins(loop.implemented_ss)
    assert m.phase_crossover_rad_s == math.pi / loop.dt
    gm, _, wpc, _ = _python_control(loop, "implemented")
    assert 20 * math.log10(gm) == pytest.approx(m.gain_margin_db, abs=GM_DB)
    assert wpc == pytest.approx(math.pi / loop.dt, rel=W_RTOL)


def test_frd_of_refuses_the_2x2_loop_and_a_bad_basis():
    from toolbox.design import load_design

    loops = design_loops(load_design("designs/robots/clearpath_jackal.toml"))
    with pytest.raises(ValueError, match="single loops"):
        frd_of(loops["wheels"])
    with pytest.raises(ValueError, match="basis must be"):
        frd_of(loops["v"], "discrete")


def test_the_readme_s_table_of_python_control_s_default_holds():
    """The README's numbers for ``control.margin(loop.implemented)`` (python-control's default
    method) beside the toolbox's and the recipe's: a stale table fails here."""
    import control as ct

    from toolbox.design import load_design

    readme = open("README.md").read()
    assert "control.stability_margins(frd_of(loop))" in readme
    husky = design_loops(load_design("designs/robots/clearpath_husky.toml"))["v"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, pm_default, _, _, wgc_default, _ = ct.stability_margins(husky.implemented)
    m = margins(husky.implemented_ss)
    assert round(m.phase_margin_deg, 2) == 60.79 and "PM 60.79 deg" in readme
    assert round(float(pm_default), 2) == 32.91 and "PM 32.91 deg" in readme
    assert abs(float(wgc_default) - m.gain_crossover_rad_s) > 1  # a different crossover
    # (the recipe on this loop: test_the_recipe_gives_check_s_margins_on_every_preset)
