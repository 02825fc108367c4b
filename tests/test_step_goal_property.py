"""One definition of the step characteristics (issue 21): a design written by
``toolbox design --overshoot X --settling Y`` passes ``max_overshoot_pct = X`` and
``settling_time_s = Y`` in ``toolbox check``, and the overshoot the designer reports is the one
the judge finds.

Oracles: ``toolbox check`` itself on the written file (the judge), and, independent of
``step_metrics``, the run's true-speed signals read by hand (the peak over the final reference,
the first sample after the last one outside the band). Sample sizes: ``WMR_STEP_GOAL_SAMPLES``
random designs (default 3, 5 to 15 s; 30 took 170 s on a loaded machine), seed
``WMR_STEP_GOAL_SEED``.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from step_goal_robots import random_case
from tests_helpers import ROOT

from toolbox.analysis.design_io import write_gains
from toolbox.analysis.tuning import GoalError, design_step_goals, step_goals_met
from toolbox.cli import main
from toolbox.design import load_design
from toolbox.workflows.check import check_design
from toolbox.workflows.run import run_design

SAMPLES = int(os.environ.get("WMR_STEP_GOAL_SAMPLES", "3"))
SEED = int(os.environ.get("WMR_STEP_GOAL_SEED", "21"))
MIN_WRITTEN = 0.6  # share of the random goals the designer must meet (the rest: refused)
# the judged signals, named as docs/requirements.md says (not read from step_metrics)
TRUE_SPEEDS = {"WheelSpeedReference": (("v_left_true", "v_left_ref"), ("v_right_true",
                                                                       "v_right_ref")),
               "BodySpeedReference": (("v", "v_ref"), ("omega", "omega_ref")),
               "CarSpeedReference": (("v", "v_ref"),)}


def by_hand(run, reference, band_pct: float) -> tuple[float, float]:
    """(overshoot [%], settling [s]) of the run's true speeds, worst channel: the peak over
    the final reference in % of it, and the time of the first sample after the last one
    outside +-band_pct of it (inf: outside at the end)."""
    t = np.asarray(run.t)
    overshoot, settling = 0.0, 0.0
    for sig, ref in TRUE_SPEEDS[type(reference).__name__]:
        y, target = np.asarray(run[sig]), float(run[ref][-1])
        if target == 0:
            continue
        peak = float(np.max(y / target))  # the step's own direction, in units of the target
        overshoot = max(overshoot, 100 * (peak - 1))
        out = [k for k in range(len(y)) if abs(y[k] - target) > band_pct / 100 * abs(target)]
        if out and out[-1] == len(y) - 1:
            settling = math.inf
        elif out:
            settling = max(settling, float(t[out[-1] + 1]))
    return overshoot, settling


def _rows(check) -> dict:
    return {r.name: r for r in check.requirements}


def judged(path):
    """The scenario rows of ``toolbox check`` for the design file ``path`` (the functions
    ``check_design`` calls for them: the design's own run, then ``scenario_results``), and
    the run."""
    from toolbox.analysis.verdicts import scenario_results

    design = load_design(path)
    run = run_design(design)
    return {r.name: r for r in scenario_results(design, run)}, run


def test_designed_step_goals_pass_check_on_random_robots(tmp_path):
    rng = np.random.default_rng(SEED)
    written, refused, boundary_done = 0, [], False
    for i in range(SAMPLES):
        case = random_case(rng, i)
        src = tmp_path / f"case_{i}.toml"
        src.write_text(case.text)
        design = load_design(src)
        try:
            res = design_step_goals(design, case.loop, case.overshoot_pct, case.settling_s,
                                    case.basis)
        except GoalError as exc:
            refused.append(str(exc))
            continue
        if not step_goals_met(res):  # `toolbox design` refuses these: nothing is written
            refused.append(f"best found {res.achieved}")
            continue
        out = write_gains(src, design, res, "toolbox design (test)",
                          output=tmp_path / f"designed_{i}.toml")
        rows, run = judged(out)
        os_row, ts_row = rows["scenario.max_overshoot_pct"], rows["scenario.settling_time_s"]
        assert os_row.passed and ts_row.passed, f"{os_row.message}; {ts_row.message}\n" \
                                                f"{case.describe()}"
        # the designer's number is the judge's: the same function on the same run of the
        # same (written, 6-digit) gains, so equal to the last bit
        assert res.achieved["scenario_overshoot_pct"] == os_row.value, case.describe()
        assert res.achieved["scenario_settling_s"] == ts_row.value, case.describe()
        # the signal is the true speed: the run read by hand (1e-9 relative: the by-hand peak
        # is y / target, the judge's (y - target) / target; a few ulp apart)
        os_hand, ts_hand = by_hand(run, design.reference, 2.0)
        assert os_row.value == pytest.approx(max(os_hand, 0.0), rel=1e-9, abs=1e-9)
        assert ts_row.value == ts_hand
        if not boundary_done and os_row.value > 0:  # the verdict just inside / just outside
            boundary_done = True
            text = out.read_text()
            value = float(os_row.value)
            for limit, passes in ((value * (1 + 1e-9), True),
                                  (value * (1 - 1e-6), False)):
                edge = tmp_path / f"edge_{i}_{passes}.toml"
                edge.write_text(text.replace(f"max_overshoot_pct = {case.overshoot_pct!r}",
                                             f"max_overshoot_pct = {limit!r}"))
                row = judged(edge)[0]["scenario.max_overshoot_pct"]
                assert row.limit == limit and bool(row.passed) is passes, row.message
        written += 1
    assert written >= math.ceil(MIN_WRITTEN * SAMPLES), (written, refused)
    assert boundary_done


@pytest.mark.parametrize(("design", "args"), [
    # the case: 5 % designed on the measured speed gave 5.063 % judged on the true one
    ("designs/designed/diffdrive_wheel_speed_rootlocus.toml",
     ["--loop", "omega", "--overshoot", "5", "--settling", "0.1", "--basis", "implemented"]),
])
def test_the_written_design_passes_check_with_the_goals_as_requirements(tmp_path, capsys,
                                                                        design, args):
    out = tmp_path / "designed.toml"
    assert main(["design", str(ROOT / design), "--method", "rootlocus", *args,
                 "--output", str(out)]) == 0
    printed = capsys.readouterr().out
    line = next(ln for ln in printed.splitlines() if ln.startswith("  scenario run"))
    overshoot = float(args[args.index("--overshoot") + 1])
    settling = float(args[args.index("--settling") + 1])
    text = out.read_text()
    start = text.index("[requirements.scenario]")
    body = text[start:].split("\n[", 1)[0]
    kept = [ln for ln in body.splitlines()[1:]
            if not ln.startswith(("max_overshoot_pct", "settling_time_s"))]
    out.write_text(text.replace(body, "\n".join(["[requirements.scenario]",
                                                 f"max_overshoot_pct = {overshoot}",
                                                 f"settling_time_s = {settling}", *kept])))
    rows = _rows(check_design(load_design(out)))
    os_row = rows["scenario.max_overshoot_pct"]
    assert os_row.passed and rows["scenario.settling_time_s"].passed, os_row.message
    assert f"overshoot {os_row.value:.6g} %" in line  # what the command printed is judged


class _Run:
    """A run's signals by name, as ``SimulationResult`` gives them."""

    def __init__(self, t: np.ndarray, signals: dict) -> None:
        self.t, self._signals = t, signals

    def __getitem__(self, name: str) -> np.ndarray:
        return self._signals[name]


def test_the_judge_and_the_figures_share_the_step_definitions():
    # step_metrics (the judge, and the designer through it) and step_info (the figures and the
    # linear loop step) are one definition: on random second-order steps with noise, of either
    # sign, the overshoot agrees to 1e-12 and the settling time exactly (the same sample)
    from types import SimpleNamespace

    from toolbox.analysis.step_metrics import step_info, step_metrics
    from toolbox.sim.references import CarSpeedReference

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 10.0, 2001)
    for _ in range(50):
        zeta, wn = rng.uniform(0.1, 1.5), 10 ** rng.uniform(-0.5, 1)
        target = float(rng.choice([-1.0, 1.0]) * 10 ** rng.uniform(-2, 2))
        wd = wn * math.sqrt(abs(1 - zeta * zeta)) + 1e-9
        y = target * (1 - np.exp(-zeta * wn * t) * np.cos(wd * t))
        y += target * 1e-3 * rng.standard_normal(t.size)
        run = _Run(t, {"v": y, "v_ref": np.full(t.size, target)})
        design = SimpleNamespace(reference=CarSpeedReference(target))
        judged = step_metrics(run, design, 2.0)
        info = step_info(t, y, target)
        assert judged["overshoot_pct"] == pytest.approx(info.overshoot_pct, rel=1e-12,
                                                        abs=1e-12)
        assert judged["settling_time_s"] == info.settling_time_s
