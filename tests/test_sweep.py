"""``toolbox sweep``: yields against an exact yield, worst samples recomputed alone, the same
JSON on every executor, the check gate on min_yield, the command line."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import re
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from scipy.optimize import brentq

from toolbox.cli import main
from toolbox.design import load_design
from toolbox.robust import sweep_design
from toolbox.robust.sampling import sample_robot
from toolbox.workflows.check import check_design

ROOT = Path(__file__).resolve().parent.parent
LOW, HIGH = 6.0, 16.0  # kg: the one uncertain parameter of the monotone design
PM_LIMIT = 83.0


def monotone_design(tmp_path: Path, kp: float = 2.0, robust: str = "", samples: int = 2000
                    ) -> Path:
    """The seed's Ackermann speed loop with one uncertain parameter, the true mass: its
    implemented phase margin falls monotonically with the mass (more mass, slower plant,
    lower crossover, more phase lost to the PI's zero ... checked below, not assumed)."""
    text = f"""
name = "monotone"
mode = "accurate"
[robot]
kind = "ackermann"
mass = 10.0
lin_friction = 0.8
traction_radius = 0.02
wheelbase = 0.15
[simulation]
dt = 0.001
duration = 1.0
[control.speed]
kp = {kp}
ki = 2.0
torque_limit = 5.0
[scenario]
kind = "speed"
v = 1.0
[requirements.loops.speed]
phase_margin_deg = {PM_LIMIT}
[uncertainty]
samples = {samples}
seed = 99
[uncertainty.robot]
mass = {{ low = {LOW}, high = {HIGH} }}
{robust}
"""
    path = tmp_path / "monotone.toml"
    path.write_text(text)
    return path


def _with_mass(design, mass: float):
    true = dataclasses.replace(design.robot.true, mass=mass)
    return dataclasses.replace(design, robot=dataclasses.replace(design.robot, true=true))


def _pm_alone(design, mass: float) -> float:
    """The phase margin of one robot, by ``toolbox check``'s own path."""
    res = {r.name: r for r in check_design(_with_mass(design, mass)).requirements}
    return res["speed.implemented.phase_margin_deg"].value


def exact_yield(design) -> float:
    """Bisection on the mass for PM(m) = limit: the yield of a uniform mass is the share of
    [LOW, HIGH] below the crossing (PM decreasing, checked on a grid first)."""
    grid = np.linspace(LOW, HIGH, 9)
    pms = [_pm_alone(design, m) for m in grid]
    assert all(a > b for a, b in itertools.pairwise(pms)), pms
    m_star = brentq(lambda m: _pm_alone(design, m) - PM_LIMIT, LOW, HIGH, xtol=1e-12)
    return (m_star - LOW) / (HIGH - LOW)


def test_yield_agrees_with_the_exact_yield_and_the_worst_is_recomputed_alone(tmp_path):
    design = load_design(monotone_design(tmp_path))
    y = exact_yield(design)
    assert 0.2 < y < 0.8  # a yield that 2000 samples can resolve
    sw = sweep_design(design, workers=1, search_iterations=8)
    r = sw.requirement("speed.implemented.phase_margin_deg")
    n = sw.samples
    assert n == 2000
    sigma = math.sqrt(y * (1 - y) / n)
    assert abs(r.fraction - y) <= 4 * sigma, (r.fraction, y, sigma)
    # the worst sample is the heaviest robot, and its margin alone is the reported worst
    masses = sw.values[:, 0]
    assert r.worst_index == int(np.argmax(masses))
    alone = check_design(dataclasses.replace(design, robot=sample_robot(
        design.robot, "ackermann", design.uncertainty, sw.values[r.worst_index])))
    value = {x.name: x for x in alone.requirements}["speed.implemented.phase_margin_deg"].value
    assert r.worst == pytest.approx(value, rel=1e-10)
    # worst found: at least as bad as the worst sample, inside the box, and here (monotone)
    # at its heaviest corner
    wf = r.worst_found
    assert wf.value <= r.worst
    assert LOW <= wf.params[0] <= HIGH
    assert wf.value == pytest.approx(_pm_alone(design, HIGH), abs=1e-3)


SMALL = """
[uncertainty]
samples = 300
seed = 5
[uncertainty.robot]
mass = { rel = 0.3 }
encoder_radius_left = { rel = 0.002 }
encoder_ticks = { low = 1024, high = 4096 }
com_offset_y = { mean = 0.0, std = 0.01 }
"""


def small_sweep_design(tmp_path: Path) -> Path:
    """The shipped differential-drive example, 2 s of its line, 300 samples (2 chunks)."""
    text = (ROOT / "designs" / "robust" / "diffdrive_line_robust.toml").read_text()
    text = text.replace("duration = 5.0", "duration = 2.0")
    text = text[:text.index("[uncertainty]")] + SMALL
    path = tmp_path / "small.toml"
    path.write_text(text)
    return path


def test_the_same_json_on_one_worker_two_workers_and_a_dask_cluster(tmp_path):
    from distributed import LocalCluster

    from toolbox.robust.executors import DaskExecutor

    design = load_design(small_sweep_design(tmp_path))
    one = sweep_design(design, workers=1, search_iterations=1).to_json()
    two = sweep_design(design, workers=2, search_iterations=1).to_json()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        ex = DaskExecutor(cluster.scheduler_address)
        try:
            dask = sweep_design(design, executor=ex, search_iterations=1).to_json()
        finally:
            ex.close()
    text = json.dumps(one, sort_keys=True)
    assert text == json.dumps(two, sort_keys=True)
    assert text == json.dumps(dask, sort_keys=True)
    assert one["samples"] == 300
    assert any(0 < r["yield"] < 1 for r in one["requirements"])  # not a trivial sweep


def test_scenario_metrics_equal_a_simulation_of_the_sample_alone(tmp_path):
    """The batched compiled loop runs each robot's arithmetic as ``toolbox simulate`` does:
    the metric of a sample recomputed alone (check on that robot) is the same number."""
    from toolbox.robust.evaluate import Evaluator
    from toolbox.robust.sampling import draw

    design = load_design(small_sweep_design(tmp_path))
    values = draw(design.uncertainty, 5, 0, 3)
    res = Evaluator(design).evaluate(values)
    for i in range(3):
        alone = check_design(dataclasses.replace(design, robot=sample_robot(
            design.robot, "diffdrive", design.uncertainty, values[i])))
        ref = {r.name: r for r in alone.requirements}
        for name in ("scenario.final_position_error_m", "scenario.odometry_error_m"):
            assert res[name][i] == pytest.approx(ref[name].value, rel=1e-12, abs=1e-15)
            assert bool(res[name + ":ok"][i]) == ref[name].passed
        margin = "wheels.implemented.disk_margin"
        assert res[margin][i] == pytest.approx(ref[margin].value, rel=1e-9)


@pytest.mark.parametrize(("min_yield", "code"), [(0.05, 0), (0.95, 1)])
def test_check_gates_on_min_yield_and_junit_names_requirement_and_yield(tmp_path, min_yield,
                                                                        code):
    robust = f"""
[requirements.robust]
min_yield = {min_yield}
[requirements.robust.requirements]
"speed.implemented.phase_margin_deg" = {min_yield}
"""
    path = monotone_design(tmp_path, robust=robust, samples=400)
    junit = tmp_path / "check.xml"
    assert main(["check", str(path), "--junit", str(junit), "--quiet"]) == code
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}
    for name in ("robust.yield", "robust.speed.implemented.phase_margin_deg.yield"):
        assert name in cases
        failure = cases[name].find("failure")
        assert (failure is None) == (code == 0)
        if failure is not None:
            assert re.search(r"= 0\.\d+ 1, required >= 0\.95", failure.get("message"))


def test_sweep_command_json_and_exit_codes(tmp_path, capsys):
    robust = "[requirements.robust]\nmin_yield = 0.99\n"
    path = monotone_design(tmp_path, robust=robust, samples=300)
    out = tmp_path / "s.json"
    plot = tmp_path / "s.png"
    code = main(["sweep", str(path), "--json", str(out), "--plot", str(plot), "--workers", "1",
                 "--search", "3"])
    assert code == 1  # the yield is about one half: below 0.99
    captured = capsys.readouterr()
    assert "overall yield" in captured.out and "robots/s" in captured.err
    assert "sampling: 300/300 robots" in captured.err and "worst-case search:" in captured.err
    doc = json.loads(out.read_text())
    req = doc["requirements"][1]
    assert req["name"] == "speed.implemented.phase_margin_deg"
    assert set(req) >= {"yield", "worst", "worst_sample", "quantiles", "sensitivity",
                        "worst_found"}
    assert set(req["worst_sample"]) == {"mass"}
    assert doc["samples"] == 300 and doc["seed"] == 99 and doc["passed"] is False
    assert plot.exists() and plot.with_name("s_sensitivity.png").exists()
    # bad input: exit 2 and one line
    plain = ROOT / "designs" / "seed" / "ackermann_speed.toml"
    assert main(["sweep", str(plain)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no [uncertainty] section" in err[0]
    assert main(["sweep", str(path), "--workers", "0"]) == 2



@pytest.mark.parametrize("case", range(40))
def test_ranks_equal_scipy_rankdata(case):
    """The sensitivity's own average ranks against scipy.stats.rankdata (the oracle), on draws
    with many ties, infinities and the empty and one-element edge cases: exactly equal (the
    ranks are integers or halves, exact in binary)."""
    from scipy.stats import rankdata

    from toolbox.robust.sensitivity import _ranks

    rng = np.random.default_rng(case)
    n = [0, 1, 2][case] if case < 3 else int(rng.integers(3, 400))
    x = rng.integers(0, max(1, n // 4 + 1), n).astype(float)  # ties in plenty
    x[rng.random(n) < 0.1] = np.inf
    if case % 2:
        x = x + rng.standard_normal(n)  # mostly distinct values
    assert np.array_equal(_ranks(x), rankdata(x, method="average"))


def test_a_parameter_that_only_breaks_ties_does_not_rank():
    """A delay in whole periods sets the metric; a second parameter moves it by 1e-12 of its
    spread. On exact ranks that second parameter orders every tie group (rho about 0.3 here);
    with differences below TIE_SPREAD of the spread tied, it scores what it explains: nothing.
    A real effect (1e-3 of the spread) still ranks."""
    from toolbox.robust.sensitivity import _ranks, first_order_indices, rank_correlations

    rng = np.random.default_rng(3)
    n = 600
    delay = rng.integers(0, 3, n).astype(float)
    x = rng.uniform(0, 1, n)
    values = np.stack([delay, x], axis=1)
    metric = 10.0 - 3.0 * delay + 1e-12 * x
    exact = np.corrcoef(_ranks(metric), _ranks(x))[0, 1]
    assert exact > 0.2  # the artefact the tie rule removes
    rho = rank_correlations(values, metric)
    s1 = first_order_indices(values, metric)
    assert rho[0] < -0.99 and s1[0] > 0.9
    assert abs(rho[1]) < 0.1 and s1[1] < 0.05  # sampling noise of n = 600: |rho| ~ 0.04
    real = 10.0 - 3.0 * delay + 6e-3 * x  # 1e-3 of the spread 6
    assert rank_correlations(values, real)[1] > 0.2


def test_the_worst_case_search_stays_within_its_budget(tmp_path):
    """The search evaluates at most ``search_budget`` x the samples robots (start points
    included), says how far it got, and with no bound runs the rounds asked for; a budget too
    small for its start points runs no search. The oracle is the count of evaluations."""
    import math

    from toolbox.robust.worstcase import SEARCH_BUDGET

    design = load_design(small_sweep_design(tmp_path))
    bounded = sweep_design(design, workers=1, search_iterations=10)
    acc = bounded.search
    assert acc.budget == SEARCH_BUDGET * bounded.samples
    assert 0 < acc.evaluations <= acc.budget
    assert acc.stopped in ("budget", "converged", "rounds")
    assert all(r.worst_found is None or r.worst_found.evaluations <= acc.budget
               for r in bounded.requirements)
    free = sweep_design(design, workers=1, search_iterations=3, search_budget=math.inf)
    assert free.search.rounds == 3 or free.search.stopped == "converged"
    assert free.search.evaluations > acc.evaluations
    none = sweep_design(design, workers=1, search_iterations=10, search_budget=1e-3)
    assert none.search.evaluations == 0 and none.search.stopped == "budget"
    assert all(r.worst_found is None for r in none.requirements)
    assert "worst-case search: 0 of 10 rounds" in none.table()
    assert bounded.to_json()["search"]["evaluations"] == acc.evaluations
