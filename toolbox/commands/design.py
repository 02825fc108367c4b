"""``toolbox design DESIGN --loop NAME --method rootlocus|bode [goals] [--plot P] [--write]``.

Root locus goals: ``--zeta`` and ``--wn``, or ``--overshoot`` and ``--settling`` (on a speed
scenario judged on the design's own run, true speed, worst channel, as ``toolbox check`` judges
``max_overshoot_pct`` and ``settling_time_s``; on a position scenario on the loop's linear
step). Bode goals: ``--crossover`` and ``--phase-margin``. ``--basis implemented`` designs on
the loop as the simulator runs it (the discrete margins then meet the goal). Prints the gains
and the achieved margins, continuous and as implemented.
"""

from __future__ import annotations

import argparse

EXAMPLE = """example:
  toolbox design designs/seed/ackermann_speed.toml --loop speed --method rootlocus \\
      --zeta 0.7 --wn 4 --plot locus.png
  toolbox design designs/seed/diffdrive_wheel_speed.toml --loop wheel_left --method bode \\
      --crossover 60 --phase-margin 60 --basis implemented --output tuned.toml
"""
ROOT_LOCUS_GOALS = ("zeta", "wn", "overshoot", "settling")
BODE_GOALS = ("crossover", "phase_margin")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.epilog = EXAMPLE
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("design", help="design file (TOML)")
    parser.add_argument("--loop", required=True,
                        help="loop to design: speed (Ackermann); wheel_left, wheel_right, v or "
                        "omega (differential drive: single-loop views of the 2x2 wheel loop, "
                        "both wheels get the gains)")
    parser.add_argument("--method", required=True, choices=("rootlocus", "bode"),
                        help="rootlocus: place the dominant closed-loop pole pair (goals --zeta "
                        "and --wn, or --overshoot and --settling); bode: set the gain crossover "
                        "and phase margin (goals --crossover and --phase-margin)")
    parser.add_argument("--zeta", type=float, help="root locus: damping ratio of the pole pair")
    parser.add_argument("--wn", type=float, help="root locus: natural frequency [rad/s]")
    parser.add_argument("--overshoot", type=float, help="root locus: step overshoot [%%]")
    parser.add_argument("--settling", type=float, help="root locus: 2 %% settling time [s]")
    parser.add_argument("--crossover", type=float, help="bode: gain crossover [rad/s]")
    parser.add_argument("--phase-margin", type=float, dest="phase_margin",
                        help="bode: phase margin [deg]")
    parser.add_argument("--basis", choices=("continuous", "implemented"), default="continuous",
                        help="design on the continuous loop or on the loop as implemented")
    parser.add_argument("--plot", metavar="PATH", help="write the root-locus or Bode plot "
                        "(PNG or SVG)")
    parser.add_argument("--write", action="store_true", help="store the gains in the design "
                        "file (comments and layout kept, the command recorded beside them)")
    parser.add_argument("--output", metavar="PATH", help="write a copy of the design with the "
                        "new gains (its name becomes the file's stem)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from toolbox.analysis.design_io import describe, write_gains
    from toolbox.analysis.tuning import GoalError
    from toolbox.cli import warn_design
    from toolbox.design import load_design
    from toolbox.outputs import check_outputs

    check_outputs([(args.plot, "--plot", (".png", ".svg")), (args.output, "--output", ())])
    design = load_design(args.design)
    warn_design(args, design)
    if args.write:  # the design file itself is an output: writable, checked before any work
        check_outputs([(design.path, "--write", ())])
    from toolbox.analysis.loops import loop_of

    loop_of(design, args.loop)  # unknown loop: one-line error before any work
    try:
        result = _design(args, design)
    except GoalError as exc:  # the goal is the user's: say which design it was asked of
        raise GoalError(f"{design.path}: {exc}") from None
    print(describe(design, result))
    line = judged_line(result.achieved, _band(design))
    if line is not None:
        print(line)
    if args.plot is not None:
        from toolbox.analysis import plots
        from toolbox.analysis.loops import loop_of as get_loop
        from toolbox.figures import save_figure

        loop = get_loop(design, args.loop, result.gains)
        if args.method == "rootlocus":
            fig = plots.root_locus_figure(loop, goals=result.goals)
        else:
            fig = plots.bode_figure(loop)
        save_figure(fig, args.plot)
        print(f"plot: {args.plot}")
    command = " ".join(_command_words(args))
    if args.write:
        write_gains(design.path, design, result, command)
        print(f"gains written to {design.path}")
    if args.output:
        write_gains(design.path, design, result, command, output=Path(args.output))
        print(f"design written to {args.output}")
    return 0


def _band(design) -> float:
    """The settling band [%] the design's scenario requirements use (default 2)."""
    scen = design.requirements.scenario if design.requirements is not None else None
    return scen.settling_band_pct if scen is not None else 2.0


def _design(args: argparse.Namespace, design):
    """The tuning result the goals of ``args`` ask for (``GoalError`` when they cannot be met)."""
    import math

    from toolbox.analysis.tuning import (
        GoalError,
        design_bode,
        design_root_locus,
        design_step_goals,
        goals_from_time,
        step_goals_met,
    )

    other = BODE_GOALS if args.method == "rootlocus" else ROOT_LOCUS_GOALS
    given = [f"--{g.replace('_', '-')}" for g in other if getattr(args, g) is not None]
    if given:
        raise GoalError(f"{', '.join(given)}: a goal of the other method; --method "
                        f"{args.method} takes "
                        + ("--zeta and --wn, or --overshoot and --settling"
                           if args.method == "rootlocus" else "--crossover and --phase-margin"))
    if args.method == "rootlocus":
        if args.zeta is not None or args.wn is not None:
            if args.zeta is None or args.wn is None or args.overshoot or args.settling:
                raise GoalError("root locus goals: give --zeta and --wn, or --overshoot and "
                                "--settling")
            zeta, wn = args.zeta, args.wn
            result = design_root_locus(design, args.loop, zeta, wn, args.basis)
        elif args.overshoot is not None and args.settling is not None:
            goals_from_time(args.overshoot, args.settling)  # a goal out of range: one line
            result = design_step_goals(design, args.loop, args.overshoot, args.settling,
                                       args.basis)
            if not step_goals_met(result):
                a = result.achieved
                os_, ts = step_judged(a)
                settle = f"{ts:.4g} s" if math.isfinite(ts) else "not settled"
                on = ("the scenario's run (true speed, as `toolbox check` judges it)"
                      if "scenario_overshoot_pct" in a else "the loop's linear step")
                raise GoalError(
                    f"overshoot {args.overshoot:g} % and settling "
                    f"{args.settling:g} s on loop {args.loop!r} ({args.basis}) cannot both be "
                    f"met by pole placement with a PI: the best found (zeta "
                    f"{result.goals['zeta']:.4g}, wn {result.goals['wn']:.4g} rad/s, kp = "
                    f"{result.gains.kp:.4g}, ki = {result.gains.ki:.4g}) gives overshoot "
                    f"{os_:.4g} % and settling {settle} on {on}; nothing written")
        else:
            raise GoalError("root locus goals: give --zeta and --wn, or --overshoot and "
                            "--settling")
    else:
        if args.crossover is None or args.phase_margin is None:
            raise GoalError("bode goals: give --crossover (rad/s) and --phase-margin (deg)")
        result = design_bode(design, args.loop, args.crossover, args.phase_margin, args.basis)
    return result


def step_judged(achieved: dict) -> tuple[float, float]:
    """(overshoot [%], settling [s]) of a step-goal design on the step it was judged on: the
    scenario's run where there is one (``tuning.design_step_goals``), else the linear step."""
    if "scenario_overshoot_pct" in achieved:
        return achieved["scenario_overshoot_pct"], achieved["scenario_settling_s"]
    return achieved["step_overshoot_pct"], achieved["step_settling_s"]


def judged_line(achieved: dict, band_pct: float) -> str | None:
    """The printed line of a step-goal design judged on the scenario's run, or None."""
    if "scenario_overshoot_pct" not in achieved:
        return None
    ts = achieved["scenario_settling_s"]
    settle = f"{ts:.6g} s" if ts == ts and ts != float("inf") else "not settled"
    return (f"  scenario run (true speed, worst channel, as `toolbox check` judges "
            f"max_overshoot_pct and settling_time_s): overshoot "
            f"{achieved['scenario_overshoot_pct']:.6g} %, {band_pct:g} % settling {settle}, "
            f"final error {achieved['scenario_steady_state_error']:.3g}")


def _command_words(args: argparse.Namespace) -> list[str]:
    words = ["toolbox design", f"--loop {args.loop}", f"--method {args.method}"]
    for flag, value in (("--zeta", args.zeta), ("--wn", args.wn),
                        ("--overshoot", args.overshoot), ("--settling", args.settling),
                        ("--crossover", args.crossover), ("--phase-margin", args.phase_margin)):
        if value is not None:
            words.append(f"{flag} {value:g}")
    words.append(f"--basis {args.basis}")
    return words
