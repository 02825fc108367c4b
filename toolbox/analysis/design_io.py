"""Text and file output of ``toolbox design``: the summary, and the gains written back into a
design file with its comments and layout kept (tomlkit)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

from toolbox.analysis.margins import MarginSet
from toolbox.analysis.tuning import TuningResult

if TYPE_CHECKING:
    from toolbox.design.schema import Design


def margin_text(m: MarginSet) -> str:
    """The margins of one loop in words: ``unstable`` (with the poles) in their place when the
    closed loop is unstable, ``none`` for a crossover that does not exist (no inf, no NaN)."""
    if not m.stable:
        return "unstable (closed-loop poles " + ", ".join(f"{p:.4g}" for p in m.unstable_poles) \
            + "): no margins"
    gm = "inf (no phase crossover)" if math.isinf(m.gain_margin) else \
        f"{m.gain_margin_db:.4g} dB at {m.phase_crossover_rad_s:.4g} rad/s"
    if math.isfinite(m.phase_margin_deg):
        pm = f"{m.phase_margin_deg:.4g} deg at {m.gain_crossover_rad_s:.4g} rad/s"
        if len(m.gain_crossovers) > 1:
            pm += f" (smallest of {len(m.gain_crossovers)} crossovers)"
    else:
        pm = "none (no gain crossover)"
    if math.isinf(m.delay_margin_s):
        dm = "inf (no gain crossover)"
    else:
        dm = f"{m.delay_margin_s:.4g} s"
        if m.discrete:
            dm += f" ({m.delay_margin_samples:.3g} samples)"
    return (f"stable; GM {gm}; PM {pm}; delay {dm}; modulus {m.modulus_margin:.3g}; "
            f"disk {m.disk_margin:.3g}")


def _margin_line(label: str, m: MarginSet) -> str:
    return f"  {label:12s} {margin_text(m)}"


def describe(design: Design, r: TuningResult) -> str:
    goals = ", ".join(f"{k} = {v:.6g}" for k, v in r.goals.items())
    got = ", ".join(f"{k} = {v:.6g}" if math.isfinite(v) else f"{k} = none"
                    for k, v in r.achieved.items()
                    if k not in ("pole", "step_overshoot_pct", "step_settling_s")
                    and not k.startswith("scenario_"))
    lines = [
        f"{design.name}: loop {r.loop}, {r.method} design on the {r.basis} loop",
        f"  goals        {goals}",
        f"  achieved     {got}",
        f"  gains        kp = {r.gains.kp:.6g}, ki = {r.gains.ki:.6g}, kd = {r.gains.kd:.6g}",
        "  margins:",
        _margin_line("continuous", r.continuous),
        _margin_line("implemented", r.implemented),
    ]
    poles = ", ".join(f"{p:.4g}" for p in r.closed_loop_poles)
    lines.append(f"  closed-loop poles ({r.basis}): {poles}")
    if "step_overshoot_pct" in r.achieved:
        a = r.achieved
        settle = f"{a['step_settling_s']:.4g} s" if math.isfinite(a["step_settling_s"]) \
            else "not settled"
        how = ("(the start of the search; the goals are judged on the scenario's run, below)"
               if "scenario_overshoot_pct" in a else
               "(the goal pair was moved from the second-order formulas until the predicted "
               "step met the goals)")
        lines.append(f"  step ({r.basis}, linear): overshoot {a['step_overshoot_pct']:.3g} %, "
                     f"2 % settling {settle} {how}")
    elif r.method == "rootlocus":
        lines.append("  (overshoot/settling follow the second-order formulas only when the pair "
                     "dominates; the PI zero adds overshoot)")
    return "\n".join(lines)


def write_gains(path: Path, design, r: TuningResult, command: str,
                output: Path | None = None) -> Path:
    """Store kp, ki (kd = 0) in the design's PID table, keeping comments and layout; with
    ``output`` a copy is written there instead, named after the file's stem."""
    import tomlkit

    from toolbox.design import load_design
    from toolbox.outputs import atomic_write_text

    text = Path(path).read_text(encoding="utf-8")
    doc = tomlkit.parse(text)
    key = "speed" if design.kind == "ackermann" else "wheels"
    table = doc["control"][key]
    for name, value in (("kp", r.gains.kp), ("ki", r.gains.ki), ("kd", 0.0)):
        if name == "kd" and "kd" not in table:
            continue
        table[name] = float(f"{value:.6g}")
    table["kp"].comment(f"by `{command}`")
    target = Path(output) if output is not None else Path(path)
    if output is not None:
        doc["name"] = target.stem
        doc["description"] = f"{design.description} (gains by toolbox design, {r.method})"
    atomic_write_text(target, tomlkit.dumps(doc))
    load_design(target)  # the written file must load
    return target
