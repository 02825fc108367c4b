"""The batched closed loop: generated C against CasADi's virtual machine, bit for bit; speed
metrics and divergence as ``toolbox check`` sees them on one robot."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from toolbox.design import load_design
from toolbox.robust.batchc import generate
from toolbox.robust.evaluate import Evaluator
from toolbox.robust.sampling import draw, sample_robot
from toolbox.robust.scenario import BatchRunner
from toolbox.workflows.check import check_design

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("path", [
    "designs/seed/diffdrive_wheel_speed.toml",      # seed Euler, seed encoders, PI loops
    "designs/robust/diffdrive_line_robust.toml",    # RK4, counter encoders, polar, trajectory
    "designs/robust/ackermann_point_robust.toml",   # RK4 car, polar with steering output
])
def test_generated_c_is_bit_identical_to_the_casadi_virtual_machine(path):
    design = load_design(ROOT / path)
    loop = design.closed_loop()
    batch, steps = 10, 150  # 10: not a multiple of the vector width, so padding is exercised
    native = BatchRunner(loop, ("v", "theta"), steps, batch, compile=True)
    if native.engine.startswith("interpreted"):
        pytest.skip("no C compiler: only the CasADi path exists here")
    vm = BatchRunner(loop, ("v", "theta"), steps, batch, compile=False)
    rng = np.random.default_rng(1)
    p = np.repeat(loop.parameters[:, None], batch, axis=1)
    for name in ("true.mass", "true.lin_friction"):
        p[loop.parameter_names.index(name)] *= rng.uniform(0.5, 1.5, batch)
    z = np.repeat(loop.initial_state()[:, None], batch, axis=1)
    ext = np.zeros((loop.n_external, batch))
    a, b = native(z, ext, p), vm(z, ext, p)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x, y)


def test_generator_refuses_what_it_does_not_know():
    import casadi as ca

    x = ca.SX.sym("x", 1)
    f = ca.Function("f", [x, ca.SX.sym("e", 0), ca.SX.sym("p", 1)],
                    [ca.erfinv(x), ca.SX(0, 1)])
    assert generate(f, np.full(1, 1e6)) is None  # the caller falls back to CasADi's map


SPEED = """
[uncertainty]
samples = 64
seed = 3
[uncertainty.robot]
mass = { low = 0.2, high = 3.0 }
encoder_ticks = { low = 256, high = 4096 }
"""


def test_speed_metrics_and_divergence_match_check_on_each_robot(tmp_path):
    """Overshoot, settling time and final error of each sampled robot equal check's own
    ``step_metrics`` on that robot alone (same run, same rule); a robot light enough for the
    loop to go unstable diverges, and both call it failed."""
    text = (ROOT / "designs" / "seed" / "diffdrive_wheel_speed.toml").read_text()
    path = tmp_path / "speed.toml"
    path.write_text(text + SPEED)
    design = load_design(path)
    values = draw(design.uncertainty, 3, 0, 6)
    values[0, 0] = 0.01  # kg: the fixed gains make this robot's wheel loops unstable
    res = Evaluator(design).evaluate(values)
    for i in range(values.shape[0]):
        alone = check_design(dataclasses.replace(design, robot=sample_robot(
            design.robot, "diffdrive", design.uncertainty, values[i])))
        ref = {r.name: r for r in alone.requirements}
        for name in ("scenario.max_overshoot_pct", "scenario.settling_time_s",
                     "scenario.steady_state_error"):
            assert bool(res[name + ":ok"][i]) == ref[name].passed, (i, name)
            if ref[name].passed:
                assert res[name][i] == ref[name].value, (i, name)
    assert not res["scenario.steady_state_error:valid"][0]  # diverged: the run did not end
    assert res["scenario.steady_state_error:valid"][1:].all()


MPC = """
[uncertainty]
samples = 4
seed = 1
[uncertainty.robot]
mass = { rel = 0.2 }
traction_radius = { rel = 0.03 }
"""


def test_mpc_designs_run_their_mpc_and_each_sample_as_alone(tmp_path):
    """A design whose controller is its MPC is swept with the MPC (robot by robot, the solver
    reused): each sample's metric equals check on that robot alone, and does not depend on
    which other samples share its chunk (the MPC keeps no state between runs)."""
    text = (ROOT / "designs" / "compare" / "ackermann_polar.toml").read_text()
    text = text.replace('solver = "rti"', 'solver = "rti"\nactive = true')
    text = text.replace("duration = 10.0", "duration = 3.0")
    path = tmp_path / "mpc.toml"
    path.write_text(text + MPC)
    design = load_design(path)
    values = draw(design.uncertainty, 1, 0, 3)
    ev = Evaluator(design)
    res = ev.evaluate(values)
    assert ev.engine.startswith("MPC")
    alone_chunk = Evaluator(design).evaluate(values[2:3])
    name = "scenario.final_position_error_m"
    assert alone_chunk[name][0] == res[name][2]
    for i in range(3):
        alone = check_design(dataclasses.replace(design, robot=sample_robot(
            design.robot, "ackermann", design.uncertainty, values[i])))
        assert res[name][i] == {r.name: r for r in alone.requirements}[name].value


def test_a_sampled_inertia_reaches_the_loop_and_the_margins(tmp_path):
    """A design that derives Iz from mass and radius, with the inertia itself uncertain: the
    batched loop gets Iz as an input, and each sample's margin and metric equal check's on
    that robot alone."""
    text = (ROOT / "designs" / "robust" / "diffdrive_line_robust.toml").read_text()
    text = text.replace("duration = 5.0", "duration = 1.0")
    text = text[:text.index("[uncertainty]")] + (
        "[uncertainty]\nsamples = 8\n[uncertainty.robot]\ninertia = { rel = 0.5 }\n")
    path = tmp_path / "iz.toml"
    path.write_text(text)
    design = load_design(path)
    assert design.robot.true.inertia is None
    values = draw(design.uncertainty, 0, 0, 3)
    res = Evaluator(design).evaluate(values)
    for i in range(3):
        alone = check_design(dataclasses.replace(design, robot=sample_robot(
            design.robot, "diffdrive", design.uncertainty, values[i])))
        ref = {r.name: r for r in alone.requirements}
        for name in ("scenario.odometry_error_m", "wheels.implemented.phase_margin_deg"):
            assert res[name][i] == pytest.approx(ref[name].value, rel=1e-9)


def test_a_run_that_is_not_a_whole_number_of_calls_gives_the_same_metrics():
    """210 steps: one call of 200 and a remainder of 10 (the generated C takes any count;
    CasADi's map needs a second, fixed-length function): both paths, same numbers."""
    from toolbox.robust.scenario import BatchScenario, scenario_spec

    design = load_design(ROOT / "designs" / "robust" / "diffdrive_line_robust.toml")
    loop = design.closed_loop()
    spec = scenario_spec(design, odometry=True)
    p = np.repeat(loop.parameters[:, None], 5, axis=1)
    p[loop.parameter_names.index("true.mass")] *= np.linspace(0.8, 1.2, 5)
    native = BatchScenario(loop, 1.05, spec, batch=8, compile=True)
    vm = BatchScenario(loop, 1.05, spec, batch=8, compile=False)
    assert len(native.calls) == len(vm.calls) == 2
    a, b = native.metrics(p), vm.metrics(p)
    assert a.keys() == b.keys()
    for key in a:
        assert np.array_equal(a[key], b[key]), key
