"""Fuzzing the toolbox with mutated design files: the mutations, the checks, the long run.

The promise checked (issue 9): every rejected file is refused with one line naming the file and
the key; every accepted file runs through ``simulate``, ``check`` and ``compare`` or gets a
clear one-line error; no traceback, no hang, no partial output, no raw warning.

The mutations start from the shipped designs (``designs/``): deleted and unknown keys, swapped
types, NaN / inf / huge / tiny values, values scaled by powers of ten, tables moved between
designs and robot kinds, deep nesting, long strings and control characters, radians in degree
keys; then, on the text, syntax errors, truncation, duplicated and deleted lines, invalid UTF-8.

``tests/test_fuzz.py`` runs a fast subset in the suite. The long run is one command:

    nice -n 10 python tests/fuzzing.py --files 10000 --pipeline 300

It loads every mutated file (in worker processes with a per-file timeout), then runs the
accepted ones through the three commands with their durations bounded (at most
``PIPELINE_STEPS`` steps: the pipeline is about crashes, not about long runs), and prints the
counts. Exit status 0 when there is no crash, traceback, hang or partial output.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import re
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = {p.relative_to(ROOT / "designs").as_posix(): p.read_text(encoding="utf-8")
           for p in sorted((ROOT / "designs").rglob("*.toml"))}
DOCS = {name: tomllib.loads(text) for name, text in SHIPPED.items()}
PIPELINE_STEPS = 1000       # steps of a pipeline run (the duration is cut to fit)
LOAD_TIMEOUT_S = 20.0
COMMAND_TIMEOUT_S = 180.0   # per command, on a loaded 2-core machine


# ---- a TOML writer that can write what tomlkit cannot (NaN keys, deep nesting) -------------
@dataclass(frozen=True)
class Deep:
    """A value nested ``depth`` times: ``[[[...1...]]]`` or ``{a = {a = ...}}``."""

    depth: int
    table: bool = False


_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _string(text: str) -> str:
    out = ['"']
    for c in text:
        if c == '"':
            out.append('\\"')
        elif c == "\\":
            out.append("\\\\")
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    out.append('"')
    return "".join(out)


def _key(name: str) -> str:
    return name if _BARE.match(name) else _string(name)


def _value(v: Any) -> str:
    if isinstance(v, Deep):
        if v.table:
            return "{a = " * v.depth + "1" + "}" * v.depth
        return "[" * v.depth + "1" + "]" * v.depth
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    if hasattr(v, "isoformat"):
        return v.isoformat()
    raise TypeError(f"cannot write {type(v).__name__}")


def dumps(doc: dict) -> str:
    """TOML text of ``doc``: scalars first, then each sub-table under its header."""
    lines: list[str] = []

    def table(prefix: str, data: dict) -> None:
        scalars = [(k, v) for k, v in data.items() if not isinstance(v, dict)]
        tables = [(k, v) for k, v in data.items() if isinstance(v, dict)]
        if prefix and (scalars or not tables):
            lines.append(f"\n[{prefix}]")
        lines.extend(f"{_key(k)} = {_value(v)}" for k, v in scalars)
        for k, v in tables:
            table(f"{prefix}.{_key(k)}" if prefix else _key(k), v)

    table("", doc)
    return "\n".join(lines) + "\n"


# ---- mutations of a parsed design ---------------------------------------------------------------
SPECIAL_NUMBERS = [math.nan, math.inf, -math.inf, 0, 0.0, -0.0, 1e308, -1e308, 1e-308, 5e-324,
                   10**30, -(10**30), 2**63, 10**400, -1, -1.0, 1e-12, 1e12, 1e13, 1e-9, 1e9,
                   0.5, 2, 1e6, 1e-6]
OTHER_KEYS = ["traction_radius", "body_radius", "w_max", "steering_max_deg", "encoder_ticks",
              "steering_limit_deg", "inertia", "torque_arm", "wheelbase", "omega",
              "steering_deg", "kp", "ki", "kdd", "massa", "dt", "active", "horizon",
              "encoder", "substeps", "ramp_time", "threshold", "a\x1b[2Jb", "k\ney",
              "x" * 300, "\u202ename", "", " "]
STRINGS = ["", "ackermann", "diffdrive", "seed", "accurate", "rk4", "point", "line", "path",
           "speed", "wheel_speed", "hpipm", "daqp", "qrqp", "ipopt", "sqp", "ideal", "both",
           "x" * 200_000, "bell\x07", "esc\x1b[31mred", "line\nbreak", "\u202ertl", "é"]


def paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path to a value in ``doc`` (keys and list indices), tables included."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out.append((*prefix, k))
            out.extend(paths(v, (*prefix, k)))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out.append((*prefix, i))
            out.extend(paths(v, (*prefix, i)))
    return out


def _get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def _set(doc: Any, path: tuple, value: Any) -> None:
    _get(doc, path[:-1])[path[-1]] = value


def _delete(doc: Any, path: tuple) -> None:
    parent = _get(doc, path[:-1])
    del parent[path[-1]]


values = st.one_of(
    st.sampled_from(SPECIAL_NUMBERS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**40), max_value=10**40),
    st.sampled_from(STRINGS),
    st.text(max_size=20),
    st.booleans(),
    st.lists(st.floats(-10, 10), max_size=4),
    st.builds(list), st.builds(dict), st.builds(lambda: {"x": 1.0}),
    st.builds(lambda: [[1.0, 2.0], "a"]),
    st.builds(Deep, st.integers(2, 3000), st.booleans()),
    st.dates(),
)


@st.composite
def mutated_doc(draw, benign: bool | None = None) -> tuple[dict, list[str]]:
    """(a mutated parsed design, what was done). ``benign``: only mutations that keep the
    file plausible (scaled numbers, deleted keys), which the loader often accepts."""
    name = draw(st.sampled_from(sorted(DOCS)))
    doc = copy.deepcopy(DOCS[name])
    done = [name]
    if benign is None:
        benign = draw(st.integers(0, 9)) < 3
    for _ in range(draw(st.integers(1, 4))):
        all_paths = paths(doc)
        if not all_paths:
            break
        path = draw(st.sampled_from(all_paths))
        target = _get(doc, path)
        ops = ["scale", "delete", "tweak"] if benign else [
            "scale", "delete", "value", "value", "add", "move", "flip", "radians", "tweak"]
        op = draw(st.sampled_from(ops))
        if op == "scale" and isinstance(target, (int, float)) and not isinstance(target, bool):
            k = draw(st.integers(-6, 6) if benign else st.integers(-30, 30))
            new = target * 10.0**k
            if isinstance(target, int) and abs(new) < 1e15:
                new = round(new) if benign else new
            _set(doc, path, new)
            done.append(f"scale {path} by 1e{k}")
        elif op == "tweak" and isinstance(target, (int, float)) and not isinstance(target, bool):
            factor = draw(st.floats(0.1, 10.0))
            new = type(target)(target * factor) if isinstance(target, float) else \
                max(1, int(target * factor))
            _set(doc, path, new)
            done.append(f"tweak {path} x{factor:.3g}")
        elif op == "delete":
            _delete(doc, path)
            done.append(f"delete {path}")
        elif op == "value":
            v = draw(values)
            _set(doc, path, v)
            done.append(f"set {path}")
        elif op == "add":
            table_paths = [()] + [p for p in all_paths if isinstance(_get(doc, p), dict)]
            where = draw(st.sampled_from(table_paths))
            key = draw(st.sampled_from(OTHER_KEYS) | st.text(min_size=1, max_size=8))
            _get(doc, where)[key] = draw(values)
            done.append(f"add {where}.{key!r}")
        elif op == "move":
            source = DOCS[draw(st.sampled_from(sorted(DOCS)))]
            tables = [p for p in paths(source) if isinstance(_get(source, p), dict)]
            take = draw(st.sampled_from(tables))
            parents = [()] + [p for p in all_paths if isinstance(_get(doc, p), dict)]
            into = draw(st.sampled_from([take[:-1]] * 3 + parents))
            try:
                _get(doc, into)[take[-1]] = copy.deepcopy(_get(source, take))
                done.append(f"move table {take} into {into}")
            except (KeyError, TypeError, IndexError):
                pass
        elif op == "flip":
            robot = doc.get("robot")
            if isinstance(robot, dict):
                robot["kind"] = "ackermann" if robot.get("kind") == "diffdrive" else "diffdrive"
                done.append("flip robot.kind")
        elif op == "radians":
            degs = [p for p in all_paths if isinstance(p[-1], str) and "_deg" in p[-1]
                    and isinstance(_get(doc, p), (int, float))]
            if degs:
                p = draw(st.sampled_from(degs))
                _set(doc, p, math.radians(_get(doc, p)))
                done.append(f"radians {p}")
    return doc, done


@st.composite
def mutated_text(draw, benign: bool | None = None) -> tuple[bytes, list[str]]:
    """(the bytes of a mutated design file, what was done): a mutated document, written,
    then perhaps broken as text."""
    doc, done = draw(mutated_doc(benign))
    text = dumps(doc)
    if benign or draw(st.integers(0, 9)) < 7:
        return text.encode("utf-8", "surrogatepass"), done
    op = draw(st.sampled_from(["truncate", "delete_line", "dup_line", "garbage", "bytes"]))
    lines = text.split("\n")
    if op == "truncate":
        text = text[: draw(st.integers(0, len(text)))]
    elif op == "delete_line":
        del lines[draw(st.integers(0, len(lines) - 1))]
        text = "\n".join(lines)
    elif op == "dup_line":
        i = draw(st.integers(0, len(lines) - 1))
        lines.insert(i, lines[i])
        text = "\n".join(lines)
    elif op == "garbage":
        i = draw(st.integers(0, len(text)))
        junk = draw(st.text(alphabet="[]={}\"'.,#\n\x00\x1b\\ abc1é\u202e", min_size=1,
                            max_size=6))
        text = text[:i] + junk + text[i:]
    done.append(f"text: {op}")
    data = text.encode("utf-8", "surrogatepass")
    if op == "bytes":
        i = draw(st.integers(0, len(data)))
        data = data[:i] + b"\xff\xfe\x80" + data[i:]
    return data, done


# ---- the checks ----------------------------------------------------------------------------
@dataclass
class Outcome:
    """What one file did; ``problems`` empty when the promise held."""

    accepted: bool = False
    message: str = ""
    problems: list[str] = field(default_factory=list)
    seconds: float = 0.0


def check_load(path: Path) -> Outcome:
    """Load ``path``: accepted, or refused with one line naming the file (and the key, when
    the file is valid TOML). Anything else is a problem."""
    from toolbox.design import load_design
    from toolbox.errors import DesignError

    out = Outcome()
    t0 = time.perf_counter()
    try:
        load_design(path)
        out.accepted = True
    except DesignError as exc:
        text = str(exc)
        out.message = text
        if "\n" in text or "\r" in text:
            out.problems.append(f"message of several lines: {text[:300]!r}")
        if not text.startswith(f"{path}: "):
            out.problems.append(f"message does not start with the file: {text[:300]!r}")
        if len(text) > 1200:
            out.problems.append(f"message of {len(text)} characters")
        if not text.isprintable():
            out.problems.append(f"message with control characters: {text[:300]!r}")
        file_level = any(s in text for s in ("is not valid TOML", "cannot be read",
                                              "nested too deeply", "bytes; a design file"))
        if not file_level and not exc.key:
            out.problems.append(f"message names no key: {text[:300]!r}")
    except Exception as exc:  # a crash of the loader
        import traceback

        out.problems.append("loader crash: " + "".join(
            traceback.format_exception(exc))[-1500:])
    out.seconds = time.perf_counter() - t0
    return out


def bounded(doc: dict) -> dict:
    """``doc`` with its duration cut to at most ``PIPELINE_STEPS`` steps (a whole multiple of
    dt and, with an MPC, of its period where possible)."""
    doc = copy.deepcopy(doc)
    sim = doc["simulation"]
    dt, duration = float(sim["dt"]), float(sim["duration"])
    steps = round(duration / dt)
    if steps > PIPELINE_STEPS:
        sim["duration"] = PIPELINE_STEPS * dt
    return doc


@contextlib.contextmanager
def captured_fds():
    """Capture what is written to file descriptors 1 and 2 (C libraries included)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    files = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    os.dup2(files[0].fileno(), 1)
    os.dup2(files[1].fileno(), 2)
    box: dict[str, str] = {}
    old = sys.stdout, sys.stderr
    sys.stdout = io.TextIOWrapper(os.fdopen(os.dup(1), "wb"), write_through=True)
    sys.stderr = io.TextIOWrapper(os.fdopen(os.dup(2), "wb"), write_through=True)
    try:
        yield box
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        sys.stdout.close()
        sys.stderr.close()
        sys.stdout, sys.stderr = old
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        for name, f in zip(("out", "err"), files, strict=True):
            f.seek(0)
            box[name] = f.read().decode("utf-8", "replace")
            f.close()


def commands_for(design: Path, out: Path, plot: bool) -> list[tuple[str, list[str], list[Path]]]:
    """(name, argv, outputs) of the pipeline."""
    sim = [out / "run.csv"] + ([out / "run.png"] if plot else [])
    argv = ["simulate", str(design), "--csv", str(sim[0])]
    if plot:
        argv += ["--plot", str(sim[1])]
    return [
        ("simulate", argv, sim),
        ("check", ["check", str(design), "--json", str(out / "check.json"), "--junit",
                   str(out / "check.xml")], [out / "check.json", out / "check.xml"]),
        ("compare", ["compare", str(design), "--json", str(out / "compare.json")],
         [out / "compare.json"]),
    ]


LINE = re.compile(r"^toolbox (simulate|check|compare|design|report): "
                  r"(error|warning|note|internal error): ")
FOREIGN = re.compile(r"CasADi|casadi|Ipopt|IPOPT|EXIT:|WARNING|Warning:|Traceback|"
                     r"RuntimeWarning|hpipm|HPIPM|daqp|DAQP|^Function \w+ \(0x")
# simulate exits 1 for a run that diverged or went non-finite: its summary must say so
EXPECTED_CODES = {"simulate": (0, 1, 2), "check": (0, 1, 2), "compare": (0, 1, 2)}
STOPPED = re.compile(r"^\s*status\s+(diverged|non_finite)\s*$", re.M)


def run_command(name: str, argv: list[str], outputs: list[Path], folder: Path) -> dict:
    """Run one command in this process; what it did and the problems seen."""
    from toolbox.cli import main

    problems: list[str] = []
    t0 = time.perf_counter()
    with captured_fds() as box:
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 2
        except BaseException as exc:  # main must not raise
            code = -1
            problems.append(f"{name}: main raised {type(exc).__name__}: {exc}")
    seconds = time.perf_counter() - t0
    err = box["err"]
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if "Traceback" in err or "Traceback" in box["out"]:
        problems.append(f"{name}: traceback: {err[-800:]}")
    raw = [ln for ln in lines if not LINE.match(ln)]
    if raw:
        problems.append(f"{name}: raw stderr lines: {raw[:3]}")
    foreign = [ln for ln in box["out"].splitlines() if FOREIGN.search(ln)]
    if foreign:  # a solver or library printing on stdout, between the toolbox's lines
        problems.append(f"{name}: raw library output on stdout: {foreign[:3]}")
    if code == 3:
        problems.append(f"{name}: internal error: {err[-500:]}")
    elif code not in EXPECTED_CODES[name]:
        problems.append(f"{name}: exit status {code}")
    elif name == "simulate" and code == 1 and not STOPPED.search(box["out"]):
        problems.append(f"{name}: exit 1 but the summary does not say the run stopped")
    errors = [ln for ln in lines if ": error: " in ln]
    if code == 2 and len(errors) != 1:
        problems.append(f"{name}: exit 2 with {len(errors)} error lines: {lines[:3]}")
    if code in (0, 1):
        for path in outputs:
            problem = _complete(path)
            if problem:
                problems.append(f"{name}: {path.name}: {problem}")
    elif any(p.exists() for p in outputs):
        problems.append(f"{name}: exit {code} left {[p.name for p in outputs if p.exists()]}")
    hidden = [p.name for p in folder.iterdir() if p.name.startswith(".")]
    if hidden:
        problems.append(f"{name}: temporary files left: {hidden}")
    notes = sum(": note: " in ln for ln in lines)
    for path in outputs:
        path.unlink(missing_ok=True)
    return {"name": name, "code": code, "seconds": seconds, "problems": problems,
            "notes": notes, "error": errors[0] if errors else ""}


def _complete(path: Path) -> str:
    """'' when ``path`` is a whole output file of its kind, else what is wrong."""
    if not path.is_file():
        return "missing"
    data = path.read_bytes()
    try:
        if path.suffix == ".csv":
            rows = data.decode().splitlines()
            width = len(rows[0].split(","))
            if len(rows) < 2 or any(len(r.split(",")) != width for r in rows):
                return "ragged or empty CSV"
        elif path.suffix == ".json":
            json.loads(data)
        elif path.suffix == ".xml":
            from xml.etree import ElementTree as ET

            ET.fromstring(data)
        elif path.suffix == ".png" and data[:8] != b"\x89PNG\r\n\x1a\n":
            return "not a PNG"
    except Exception as exc:
        return f"unreadable ({type(exc).__name__}: {exc})"
    return ""


def run_pipeline(text: bytes, folder: Path, plot: bool = False) -> dict:
    """The accepted file ``text``, its duration bounded, through simulate, check and compare."""
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.iterdir():
        if old.is_file():
            old.unlink()
    doc = bounded(tomllib.loads(text.decode("utf-8")))
    design = folder / "design.toml"
    design.write_text(dumps(doc), encoding="utf-8")
    out = folder / "out"
    out.mkdir(exist_ok=True)
    for old in out.iterdir():
        old.unlink()
    load = check_load(design)
    if not load.accepted:  # the bounded copy may break a cross-key rule: still a clean error
        return {"accepted": False, "problems": load.problems, "results": []}
    results = [run_command(name, argv, outputs, out)
               for name, argv, outputs in commands_for(design, out, plot)]
    return {"accepted": True, "problems": [p for r in results for p in r["problems"]],
            "results": results}


# ---- the long run -------------------------------------------------------------------------
def generate(n: int, seed: int) -> list[tuple[bytes, list[str]]]:
    """``n`` mutated files drawn by Hypothesis (generation only: nothing to shrink)."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as fixed_seed

    drawn: dict[bytes, list[str]] = {}
    for attempt in range(100):  # Hypothesis repeats small examples: draw until n distinct
        @fixed_seed(seed + attempt)
        @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate],
                  suppress_health_check=list(HealthCheck))
        @given(mutated_text())
        def draw(example):
            if len(drawn) < n:
                drawn.setdefault(*example)

        draw()
        if len(drawn) >= n:
            break
    return list(drawn.items())


def _worker(conn) -> None:
    """A worker process: loads files or runs pipelines sent by the parent, one at a time."""
    os.environ.setdefault("WMR_TOOLBOX_COMPILE", "0")
    import matplotlib

    matplotlib.use("Agg")
    base = Path(tempfile.mkdtemp(prefix="fuzz-"))
    while True:
        task = conn.recv()
        if task is None:
            break
        kind, index, data, plot = task
        folder = base / str(index % 4)
        folder.mkdir(exist_ok=True)
        if kind == "load":
            path = folder / "design.toml"
            path.write_bytes(data)
            out = check_load(path)
            conn.send((index, {"accepted": out.accepted, "problems": out.problems,
                               "message": out.message, "seconds": out.seconds}))
        else:
            conn.send((index, run_pipeline(data, folder / "pipe", plot)))


class Pool:
    """Worker processes with a timeout per task: a task past its timeout is a hang, its worker
    is killed and replaced."""

    def __init__(self, n: int) -> None:
        import multiprocessing

        self.ctx = multiprocessing.get_context("spawn")
        self.workers = [self._start() for _ in range(n)]

    def _start(self):
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(target=_worker, args=(child,), daemon=True)
        proc.start()
        return [proc, parent, None, 0.0]  # process, pipe, task, start time

    def run(self, tasks: list[tuple], timeout: float, progress=None) -> dict[int, dict]:
        todo = list(reversed(tasks))
        results: dict[int, dict] = {}
        while todo or any(w[2] is not None for w in self.workers):
            for w in self.workers:
                if w[2] is None and todo:
                    w[2] = todo.pop()
                    w[3] = time.monotonic()
                    w[1].send(w[2])
            for i, w in enumerate(self.workers):
                if w[2] is None:
                    continue
                if w[1].poll(0.01):
                    try:
                        index, result = w[1].recv()
                    except EOFError:  # the worker died
                        index = w[2][1]
                        result = {"problems": [f"worker died on task {index}"], "died": True}
                        self.workers[i] = self._start()
                    results[index] = result
                    w[2] = None
                    if progress:
                        progress(len(results))
                elif time.monotonic() - w[3] > timeout:
                    index = w[2][1]
                    w[0].kill()
                    w[0].join()
                    results[index] = {"problems": [f"hang: task {index} over {timeout:g} s"],
                                      "hang": True}
                    self.workers[i] = self._start()
                    if progress:
                        progress(len(results))
        return results

    def close(self) -> None:
        for w in self.workers:
            with contextlib.suppress(OSError, BrokenPipeError):
                w[1].send(None)
            w[0].join(timeout=10)
            if w[0].is_alive():
                w[0].kill()


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--files", type=int, default=10_000, help="mutated files to load")
    parser.add_argument("--pipeline", type=int, default=300,
                        help="accepted files to run through simulate, check and compare")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    parser.add_argument("--seed", type=int, default=9, help="Hypothesis seed")
    parser.add_argument("--report", metavar="FILE", help="write every problem as JSON")
    args = parser.parse_args(argv)

    t0 = time.monotonic()
    drawn = generate(args.files, args.seed)
    print(f"generated {len(drawn)} distinct mutated files in "
          f"{time.monotonic() - t0:.0f} s", flush=True)
    pool = Pool(args.jobs)
    try:
        def tick(n: int) -> None:
            if n % 1000 == 0:
                print(f"  loaded {n}/{len(drawn)}", flush=True)

        loads = pool.run([("load", i, d, False) for i, (d, _) in enumerate(drawn)],
                         LOAD_TIMEOUT_S, tick)
        accepted = [i for i in range(len(drawn)) if loads[i].get("accepted")]
        rejected = [i for i in range(len(drawn)) if loads[i].get("accepted") is False]
        load_problems = {i: r["problems"] for i, r in loads.items() if r.get("problems")}
        print(f"loader: {len(drawn)} files, {len(accepted)} accepted, {len(rejected)} "
              f"rejected with one line naming the file and the key, "
              f"{len(load_problems)} with problems "
              f"({sum(1 for r in loads.values() if r.get('hang'))} hangs)", flush=True)
        chosen = accepted[: args.pipeline]

        def tick2(n: int) -> None:
            if n % 25 == 0:
                print(f"  pipeline {n}/{len(chosen)} ({time.monotonic() - t0:.0f} s)",
                      flush=True)

        pipes = pool.run([("pipe", i, drawn[i][0], k % 10 == 0) for k, i in enumerate(chosen)],
                         3 * COMMAND_TIMEOUT_S, tick2)
    finally:
        pool.close()
    ran = [r for r in pipes.values() if r.get("accepted")]
    codes: dict[str, dict[int, int]] = {}
    slowest = 0.0
    notes = 0
    for r in ran:
        for c in r["results"]:
            codes.setdefault(c["name"], {}).setdefault(c["code"], 0)
            codes[c["name"]][c["code"]] += 1
            slowest = max(slowest, c["seconds"])
            notes += c["notes"]
    pipe_problems = {i: r["problems"] for i, r in pipes.items() if r.get("problems")}
    problems = {**{f"load {i}": p for i, p in load_problems.items()},
                **{f"pipeline {i}": p for i, p in pipe_problems.items()}}
    everything = [p for ps in problems.values() for p in ps]
    crashes = sum(("crash" in p or "internal error" in p or "main raised" in p
                   or "died" in p) for p in everything)
    tracebacks = sum("traceback" in p for p in everything)
    hangs = sum(p.startswith("hang") for p in everything)
    partial = sum(("left" in p or "missing" in p or "ragged" in p or "unreadable" in p
                   or "not a PNG" in p) for p in everything)
    print(f"pipeline: {len(ran)} accepted files through simulate, check and compare "
          f"(duration at most {PIPELINE_STEPS} steps); exit codes {json.dumps(codes)}; "
          f"slowest command {slowest:.1f} s; {notes} note(s) of hidden numerical warnings",
          flush=True)
    print(f"result: {len(drawn)} files, {len(accepted)} accepted, {len(ran)} through the "
          f"pipeline: {crashes} crashes, {tracebacks} tracebacks, {hangs} hangs, {partial} "
          f"partial outputs, {len(everything)} problems in all "
          f"({time.monotonic() - t0:.0f} s)", flush=True)
    if args.report:
        Path(args.report).write_text(json.dumps(
            {k: {"problems": v, "mutations": drawn[int(k.split()[1])][1]}
             for k, v in problems.items()}, indent=1, default=str))
    for key, ps in list(problems.items())[:20]:
        print(f"  {key} ({'; '.join(drawn[int(key.split()[1])][1])}): {ps[0][:400]}")
    return 0 if not everything else 1


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
