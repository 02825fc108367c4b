"""The package's layers: every module imports only from its own layer or the layers below, and
the import graph has no circle.

The order is written once, here (``LAYERS``, ground floor first); the README's layer list is
drawn from it. Every import counts for the layers: at the top of a module, inside a function,
and under ``TYPE_CHECKING`` (a type named from a higher layer is a dependency on it too); for
circles, every import that runs.
"""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

from tests_helpers import ROOT

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("ground", ("toolbox", "toolbox.errors", "toolbox.formatting", "toolbox.outputs",
                "toolbox.figures", "toolbox.compiled", "toolbox.parallel")),
    ("model", ("toolbox.model",)),
    ("controllers", ("toolbox.controllers",)),
    ("sim", ("toolbox.sim",)),
    ("mpc", ("toolbox.mpc",)),
    ("design", ("toolbox.design",)),
    ("analysis", ("toolbox.analysis",)),
    ("robust", ("toolbox.robust",)),
    ("workflows", ("toolbox.workflows",)),
    ("report", ("toolbox.report",)),
    ("interface", ("toolbox.commands", "toolbox.cli", "toolbox.__main__")),
)
MAX_LINES = 600  # a module longer than this holds more than one job


def modules(root: Path) -> dict[str, Path]:
    """Dotted name -> file of every module of the package under ``root``."""
    out = {}
    for path in sorted((root / "toolbox").rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def type_only(tree: ast.Module) -> set[ast.AST]:
    """The import statements under ``if TYPE_CHECKING:``."""
    out: set[ast.AST] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) \
                and node.test.id == "TYPE_CHECKING":
            out.update(n for stmt in node.body for n in ast.walk(stmt))
    return out


def imports(name: str, path: Path, known: dict[str, Path], runtime: bool = False) -> set[str]:
    """The toolbox modules ``name`` imports, wherever the import statement stands (``runtime``:
    not those under ``TYPE_CHECKING``, which never run). ``from P import m`` where m is a
    module counts as importing P.m (not P)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    tree = ast.parse(path.read_text(), str(path))
    skip = type_only(tree) if runtime else set()
    for node in ast.walk(tree):
        if node in skip:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            targets = []
            for a in node.names:
                sub = f"{base}.{a.name}"
                targets.append(sub if sub in known else base)
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target.startswith("toolbox") and target != name:
                found.add(target)
    return found


def layer_of(name: str) -> int:
    best, index = -1, -1
    for i, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (name == p or name.startswith(p + ".")) and len(p) > best:
                best, index = len(p), i
    return index


def graph(root: Path, runtime: bool = False) -> dict[str, set[str]]:
    known = modules(root)
    return {name: imports(name, path, known, runtime) for name, path in known.items()}


def upward(edges: dict[str, set[str]]) -> list[str]:
    """Every import from a lower layer to a higher one, and every module in no layer."""
    out = []
    for name, targets in sorted(edges.items()):
        if layer_of(name) < 0:
            out.append(f"{name}: in no layer of LAYERS")
            continue
        for t in sorted(targets):
            if layer_of(t) > layer_of(name):
                out.append(f"{name} ({LAYERS[layer_of(name)][0]}) imports {t} "
                           f"({LAYERS[layer_of(t)][0]})")
    return out


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_no_module_imports_from_a_higher_layer():
    assert upward(graph(ROOT)) == []


def test_the_import_graph_has_no_circle():
    """No circle among the imports that run. A type named under TYPE_CHECKING may point back
    within a layer (a result type and the functions that plot it), never up a layer."""
    assert circles(graph(ROOT, runtime=True)) == []


def test_no_module_is_over_600_lines():
    long = {name: len(path.read_text().splitlines()) for name, path in modules(ROOT).items()}
    assert {n: k for n, k in long.items() if k > MAX_LINES} == {}


def test_the_checks_fail_on_a_planted_upward_import_and_circle(tmp_path):
    """The oracle is a planted violation: the same tree with one upward import inside a
    function of the model, and one circle between two analysis modules."""
    shutil.copytree(ROOT / "toolbox", tmp_path / "toolbox")
    params = tmp_path / "toolbox" / "model" / "params.py"
    params.write_text(params.read_text() + "\n\ndef _planted():\n"
                      "    from toolbox.workflows.check import check_design\n\n"
                      "    return check_design\n")
    brent = tmp_path / "toolbox" / "analysis" / "brent.py"
    brent.write_text(brent.read_text() + "\n\nif False:\n"
                     "    import toolbox.analysis.margins  # noqa: F401\n")
    edges = graph(tmp_path)
    assert upward(edges) == ["toolbox.model.params (model) imports toolbox.workflows.check "
                             "(workflows)"]
    found = circles(graph(tmp_path, runtime=True))
    assert any("toolbox.analysis.brent" in c and "toolbox.analysis.margins" in c for c in found)


def test_every_layer_is_in_the_readme():
    """The README's layer list names the layers in this order."""
    text = (ROOT / "README.md").read_text()
    start = text.index("## Layout")
    order = [text.index(f"  {prefixes[0].removeprefix('toolbox.')}", start)
             for _, prefixes in LAYERS[1:-1]]
    assert order == sorted(order)
