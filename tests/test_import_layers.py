"""Imports run one way: no cycle between the parts of ``gtsam_rsvio`` and none against the layers.

Every import of every module is read from its source with :mod:`ast`, including the imports inside
functions (a deferred import is still a dependency; it only hides the cycle from import time).
A *part* is a subpackage (``estimator``) or a top-level module (``rotations``). The layers, lowest
first; a part may import only parts of its own layer or below:

0. ``errors``, ``keys``, ``timeutil``, ``configs`` (the shipped YAML files), the package root
1. ``rotations``, ``camera``, ``sensors`` (sensor descriptions and data), ``trajectory``, ``compilation``
2. ``factors``
3. ``frontend``  (uses the sensor data types, not the loaders)
4. ``datasets``  (its config loader parses the ``frontend`` section with the front end's config)
5. ``simulation`` (writes ``datasets.Sequence`` objects)
6. ``estimator``
7. ``evaluation``
8. ``diagnose``  (runs the estimator, reports APE through ``evaluation``)
9. ``commands``, ``demo``
10. ``cli``

Inside one layer, imports between parts are allowed but may not form a cycle; inside one part,
modules may not import each other in a cycle either (``evaluation.benchmark`` and
``evaluation.tables`` once did).
"""

from __future__ import annotations

import ast
from pathlib import Path

import gtsam_rsvio

PACKAGE_DIR = Path(gtsam_rsvio.__file__).resolve().parent
ROOT = "gtsam_rsvio"

LAYERS = (
    ("errors", "keys", "timeutil", "configs", ROOT),
    ("rotations", "camera", "sensors", "trajectory", "compilation"),
    ("factors",),
    ("frontend",),
    ("datasets",),
    ("simulation",),
    ("estimator",),
    ("evaluation",),
    ("diagnose",),
    ("commands", "demo"),
    ("cli",),
)
LAYER_OF = {part: i for i, parts in enumerate(LAYERS) for part in parts}


def module_names() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the package."""
    out = {}
    for f in sorted(PACKAGE_DIR.rglob("*.py")):
        parts = (ROOT,) + f.relative_to(PACKAGE_DIR).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def imported_modules(name: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules that module ``name`` imports anywhere in its source.

    ``from a.b import c`` names module ``a.b.c`` when that is a module, else ``a.b``; relative
    imports are resolved against the module's package."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:   # ``import a.b.c`` where c is not a module: its package
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def module_graph() -> dict[str, set[str]]:
    mods = module_names()
    known = set(mods)
    return {m: imported_modules(m, p, known) for m, p in mods.items()}


def part_of(module: str) -> str:
    """``gtsam_rsvio.estimator.window`` -> ``estimator``; the root package -> ``gtsam_rsvio``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ROOT


def part_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for m, targets in graph.items():
        a = part_of(m)
        out.setdefault(a, set()).update(part_of(t) for t in targets if part_of(t) != a)
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted: every
    import cycle lies inside one of them."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def where(graph: dict[str, set[str]], a: str, b: str) -> list[str]:
    """The modules of part ``a`` that import part ``b`` (for the failure message)."""
    return sorted(f"{m} -> {t}" for m, ts in graph.items() if part_of(m) == a for t in ts if part_of(t) == b)


def test_cycle_detection_finds_a_planted_cycle():
    """The detector itself: a -> b -> c -> a is one cycle, d -> a and the self-free e are none."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert cycles(graph) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []
    # two separate cycles are both reported
    assert cycles({"a": {"b"}, "b": {"a"}, "x": {"y"}, "y": {"x"}}) == [["a", "b"], ["x", "y"]]


def test_import_resolution_sees_function_level_and_relative_imports(tmp_path):
    """A deferred import inside a function and a relative import are both dependencies."""
    f = tmp_path / "m.py"
    f.write_text("import numpy\n\ndef g():\n    from gtsam_rsvio.estimator import window\n"
                 "    from . import landmarks\n")
    known = {"gtsam_rsvio.estimator", "gtsam_rsvio.estimator.window", "gtsam_rsvio.estimator.landmarks",
             "gtsam_rsvio.estimator.m"}
    assert imported_modules("gtsam_rsvio.estimator.m", f, known) == {
        "gtsam_rsvio.estimator.window", "gtsam_rsvio.estimator.landmarks"}


def test_every_part_has_a_layer():
    parts = set(part_graph(module_graph()))
    assert parts - set(LAYER_OF) == set(), "add the new part to LAYERS (and the module docstring)"


def test_no_cycle_between_parts():
    graph = module_graph()
    parts = part_graph(graph)
    found = cycles(parts)
    detail = [where(graph, a, b) for comp in found for a in comp for b in comp if b in parts[a]]
    assert found == [], f"import cycles between parts: {found}; edges: {detail}"


def test_no_cycle_between_modules():
    assert cycles(module_graph()) == []


def test_parts_import_only_their_layer_or_below():
    graph = module_graph()
    upward = [e for a, targets in part_graph(graph).items() for b in sorted(targets)
              if LAYER_OF[b] > LAYER_OF[a] for e in where(graph, a, b)]
    assert upward == [], "imports against the layer order (module docstring): " + "; ".join(upward)
