"""Output of ``toolbox check``: the text table, JUnit XML and JSON, from ``DesignCheck``s."""

from __future__ import annotations

import cmath
import json
import math
from pathlib import Path
from xml.etree import ElementTree as ET

from toolbox.analysis.loop_analysis import common_summary, margin_summary
from toolbox.errors import ToolboxError
from toolbox.formatting import format_pair
from toolbox.workflows.check import DesignCheck


def collect_design_files(paths: list[str]) -> list[Path]:
    """Files as given, folders searched recursively for ``*.toml`` (sorted); none is an error."""
    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            out.extend(sorted(p.rglob("*.toml")))
        elif p.is_file():
            out.append(p)
        else:
            raise ToolboxError(f"{p}: no such file or folder")
    if not out:
        raise ToolboxError(f"no design files (*.toml) in {', '.join(paths)}")
    return out


def format_table(results: list[DesignCheck], quiet: bool = False) -> str:
    """The check's text table; ``quiet``: only failing designs, with only their failing rows
    (no margin lines), then the summary line."""
    lines = []
    width = max([40] + [len(r.name) for c in results for r in c.requirements])
    for check in results:
        if quiet and check.passed:
            continue
        lines.append(f"{check.name} ({check.path}): {'PASS' if check.passed else 'FAIL'}")
        if not quiet:
            for name, la in check.loops.items():
                for basis in ("implemented", "continuous"):
                    text = margin_summary(la.margin_set(basis))
                    if getattr(la, "common", None) is not None:
                        text = ("loop-at-a-time (worst wheel, other loop closed): "
                                + text.replace(", disk ", ", multivariable disk "))
                    lines.append(f"  loop {name:11s} {basis:11s} {text}")
                    if getattr(la, "common", None) is not None:
                        common = (common_summary(la.common_set(basis))
                                  if la.margin_set(basis).stable else
                                  "common (both wheels together): UNSTABLE, no margins")
                        lines.append(f"  loop {name:11s} {basis:11s} {common}")
            outer = getattr(check, "outer", None)
            for mode in (outer.modes if outer is not None else ()):
                unit = f"(z, dt {mode.dt:g} s)" if mode.dt > 0 else "1/s"
                lines.append(f"  outer loop about its {mode.reference}: poles "
                             + ", ".join(_pole_text(p, mode.dt) for p in mode.poles)
                             + f" {unit}")
            if outer is not None and outer.undefined:
                lines.append(f"  outer loop: {outer.undefined}")
        lines.append(f"  {'requirement':{width}s} {'value':>12s} {'limit':>12s}  unit     pass")
        for r in check.requirements:
            if quiet and r.passed:
                continue
            rel = ">=" if r.sense == "min" else "<="
            value, limit = format_pair(r.value, r.limit)
            value = "unstable" if getattr(r, "unstable", False) else value
            lines.append(f"  {r.name:{width}s} {value:>12s} {rel}{limit:>10s}  "
                         f"{r.unit:8s} {'yes' if r.passed else 'NO'}")
            if r.detail and (not r.passed or getattr(r, "info", None)):
                lines.append(f"      {r.detail}")
    n_fail = sum(len(c.failures()) for c in results)
    n_all = sum(len(c.requirements) for c in results)
    lines.append(f"{len(results)} design(s), {n_all} requirement(s), {n_fail} failed")
    return "\n".join(lines)


def _pole_text(p: complex, dt: float = 0.0) -> str:
    """A pole (s [1/s], or z for dt > 0) with its damping ratio when complex."""
    if abs(p.imag) <= 1e-12:
        return f"{p.real:.4g}"
    s = cmath.log(p) / dt if dt > 0 else p
    return f"{p.real:.4g}{p.imag:+.4g}j (damping {-s.real / abs(s):.3g})"


def junit_xml(results: list[DesignCheck]) -> str:
    suites = ET.Element("testsuites", name="toolbox check")
    for check in results:
        fails = check.failures()
        suite = ET.SubElement(suites, "testsuite", name=check.name,
                              tests=str(len(check.requirements)), failures=str(len(fails)),
                              errors="0", file=check.path)
        for r in check.requirements:
            case = ET.SubElement(suite, "testcase", classname=check.name, name=r.name)
            if not r.passed:
                fail = ET.SubElement(case, "failure", message=r.message, type="requirement")
                fail.text = r.message
            elif getattr(r, "info", None):  # e.g. which limit came nearest to breaking
                ET.SubElement(case, "system-out").text = r.message
    ET.indent(suites)
    return ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n"


def json_text(results: list[DesignCheck]) -> str:
    doc = {"passed": all(c.passed for c in results), "designs": [c.to_json() for c in results]}
    return json.dumps(doc, indent=2, allow_nan=False, default=_json_default) + "\n"


def _json_default(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    raise TypeError(f"not JSON serialisable: {x!r}")
