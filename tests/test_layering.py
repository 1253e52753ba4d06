"""The floors of the two packages (docs/architecture.md): no module imports upward, no import cycle.

Read from the source (``ast``), not by importing: a module-level ``import`` /
``from ... import`` of flowkit or flowkit_motion is an edge from the importing module to the
module it names. Floors, bottom first::

    flowkit <- data (and errors) <- vqvae <- method <- eval <- pretrained <- render
            <- ablation <- demo <- cli <- the package itself (flowkit_motion/__init__, __main__)

A module may import its own floor and the floors below it. ``from pkg import sub`` with
``sub`` a module is an edge to ``pkg.sub`` only: a package is always initialised before its
submodules, so that is no cycle. Imports inside functions are not edges (they run late,
which is how a cycle hides); they are counted, and the count may only go down.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path
from typing import Iterator, Optional

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("flowkit", "flowkit_motion")

# bottom first; a module's floor is that of the longest prefix naming it
FLOORS = (
    "flowkit",
    "flowkit_motion.errors",
    "flowkit_motion.data",
    "flowkit_motion.vqvae",
    "flowkit_motion.method",
    "flowkit_motion.eval",
    "flowkit_motion.pretrained",
    "flowkit_motion.render",
    "flowkit_motion.ablation",
    "flowkit_motion.demo",
    "flowkit_motion.cli",
    "flowkit_motion",
)
SAME_FLOOR = {"flowkit_motion.errors": "flowkit_motion.data"}  # the errors every floor raises

# imports inside functions, by count: only optional dependencies should remain (see
# docs/architecture.md); lower this when you remove some, never raise it
FUNCTION_LEVEL_BUDGET = 19


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


MODULES = _modules()


def _owner(name: str) -> Optional[str]:
    """The module of ours that a dotted name lies in (``a.b.func`` -> ``a.b``), or None."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imported(module: str, node: ast.AST) -> Iterator[str]:
    """The modules of ours that an import statement names."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        assert isinstance(node, ast.ImportFrom)
        if node.level:
            base = module.split(".") if MODULES[module].name == "__init__.py" else module.split(".")[:-1]
            base = base[: len(base) - node.level + 1]
            source = ".".join(base + ([node.module] if node.module else []))
        else:
            source = node.module or ""
        # ``from pkg import sub``: the submodule; ``from mod import name``: the module
        names = [f"{source}.{a.name}" if f"{source}.{a.name}" in MODULES else source for a in node.names]
    for name in names:
        if name.split(".")[0] in PACKAGES:
            owner = _owner(name)
            if owner is not None and owner != module:
                yield owner


def _scan() -> tuple[dict[str, set[str]], list[tuple[str, int]]]:
    """(module -> modules it imports at module level, [(module, line) of each function-level import])."""
    edges: dict[str, set[str]] = {}
    late: list[tuple[str, int]] = []
    for module, path in MODULES.items():
        out: set[str] = set()

        def visit(node: ast.AST, in_function: bool, module: str = module, out: set[str] = out) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    if in_function:
                        late.append((module, child.lineno))
                    else:
                        out.update(_imported(module, child))
                visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

        visit(ast.parse(path.read_text(), str(path)), False)
        edges[module] = out
    return edges, late


EDGES, FUNCTION_LEVEL = _scan()


def floor(module: str) -> int:
    """Index in :data:`FLOORS` of the floor holding ``module``."""
    best = max((f for f in FLOORS if module == f or module.startswith(f + ".")), key=len)
    return FLOORS.index(SAME_FLOOR.get(best, best))


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(edges)))
    try:
        for v in sorted(edges):
            if v not in index:
                connect(v)
    finally:
        sys.setrecursionlimit(limit)
    return found


def test_the_scan_sees_the_imports_it_should():
    # a known downward edge of each kind, so a broken scanner cannot pass the tests below
    assert "flowkit_motion.method.schema" in EDGES["flowkit_motion.method.validate"]  # from x import names
    assert "flowkit_motion.data.bandai" in EDGES["flowkit_motion.data.datasets"]  # from pkg import submodule
    assert "flowkit.registry" in EDGES["flowkit_motion.data.datasets"]
    assert floor("flowkit.train.trainer") < floor("flowkit_motion.data.bvh.parse") < floor("flowkit_motion.cli.sample")


def test_no_module_imports_a_floor_above_its_own():
    upward = sorted(f"{a} -> {b}" for a, targets in EDGES.items() for b in targets if floor(b) > floor(a))
    assert not upward, "upward imports: " + "; ".join(upward)


def test_flowkit_never_imports_flowkit_motion():
    assert not [(a, b) for a, targets in EDGES.items() if a.startswith("flowkit.") for b in targets if "motion" in b]


def test_no_import_cycle_between_modules():
    assert not _cycles(EDGES)


def test_cycles_are_found_when_there_are_some():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.parametrize("module", ["flowkit_motion.method.validate", "flowkit_motion.eval.registry"])
def test_each_floor_module_is_in_a_named_floor(module):
    assert FLOORS[floor(module)] in module


def test_function_level_imports_only_go_down():
    count = len(FUNCTION_LEVEL)
    assert count <= FUNCTION_LEVEL_BUDGET, (
        f"{count} imports inside functions (budget {FUNCTION_LEVEL_BUDGET}); import at module level "
        "unless the dependency is optional"
    )
