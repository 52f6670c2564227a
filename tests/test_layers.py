"""The layer order, on every import of every module: firmware_bridge <- edge <- sim <- training <- quantize.

A module may import its own layer and the layers to its left, never one to its right, whether the
import sits at module level or inside a function; and no two files import each other, directly or
round a longer circle. The checker reads the source (ast), so an import that only runs on some path
is caught as surely as one that runs at load.

An import inside a function stays there only for a reason (an optional or heavy dependency, start-up
order), and says so in a comment on its line (the first line of a wrapped `from x import (...)`).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS: tuple[str, ...] = ("firmware_bridge", "edge", "sim", "training", "quantize")
RANK = {name: i for i, name in enumerate(LAYERS)}


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def sources(root: Path, extra: dict[str, str] | None = None) -> dict[str, str]:
    """{module: source} for every module of the five layers under root, plus `extra` ({relative path: source})."""
    out = {module_name(p, root): p.read_text() for layer in LAYERS for p in (root / layer).rglob("*.py")}
    for rel, text in (extra or {}).items():
        out[module_name(root / rel, root)] = text
    return out


def imports(modules: dict[str, str]) -> dict[str, set[str]]:
    """{module: the project modules it imports}, module-level and function-level alike."""
    graph: dict[str, set[str]] = {}
    for name, text in modules.items():
        targets: set[str] = set()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.Import):
                wanted = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                wanted = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for target in wanted:
                if target.split(".")[0] not in RANK:
                    continue
                while target and target not in modules:  # `from pkg.mod import name`: the module is pkg.mod
                    target = target.rpartition(".")[0]
                if target and target != name:
                    targets.add(target)
        graph[name] = targets
    return graph


def uncommented_function_imports(modules: dict[str, str]) -> list[str]:
    """`module:line` of every import inside a function whose (first) line has no comment saying why."""
    found: set[tuple[str, int]] = set()
    for name, text in modules.items():
        lines = text.splitlines()
        for func in ast.walk(ast.parse(text)):
            if not isinstance(func, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node in ast.walk(func):
                if isinstance(node, ast.Import | ast.ImportFrom) and "#" not in lines[node.lineno - 1]:
                    found.add((name, node.lineno))
    return [f"{name}:{line}" for name, line in sorted(found)]


def against_the_order(graph: dict[str, set[str]]) -> list[str]:
    return sorted(
        f"{a} -> {b}"
        for a, targets in graph.items()
        for b in targets
        if RANK[b.split(".")[0]] > RANK[a.split(".")[0]]
    )


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected groups of two or more files (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_every_import_keeps_the_layer_order_and_no_files_import_each_other():
    graph = imports(sources(ROOT))
    assert len(graph) > 120  # the whole tree was read (144 modules when this was written)
    assert against_the_order(graph) == []
    assert circles(graph) == []


def test_a_wrong_import_and_a_circle_are_caught():
    """Temporary modules beside the real tree: an edge module that imports sim inside a function, and two
    training modules that import each other."""
    extra = {
        "edge/_layer_probe.py": (
            "def f():\n    from sim.crowd.scenario import load_scenario\n    return load_scenario\n"
        ),
        "training/_probe_a.py": "import training._probe_b\n",
        "training/_probe_b.py": "from training._probe_a import something\n",
    }
    graph = imports(sources(ROOT, extra))
    assert against_the_order(graph) == ["edge._layer_probe -> sim.crowd.scenario"]
    assert circles(graph) == [["training._probe_a", "training._probe_b"]]


def test_every_import_inside_a_function_says_why():
    assert uncommented_function_imports(sources(ROOT)) == []


def test_an_uncommented_import_inside_a_function_is_caught():
    """A temporary edge module: module-level imports need no comment; inside a function, the plain import and
    the wrapped one whose comment is not on its first line are caught, the commented ones pass."""
    extra = {
        "edge/_comment_probe.py": (
            "import os\n"
            "\n\n"
            "def f():\n"
            "    import json\n"
            "    import math  # deferred: a reason\n"
            "    from os import (  # deferred: a reason\n"
            "        path,\n"
            "    )\n"
            "    from os import (\n"
            "        sep,  # not on the first line\n"
            "    )\n"
            "    return os, json, math, path, sep\n"
        ),
    }
    assert uncommented_function_imports(sources(ROOT, extra)) == ["edge._comment_probe:5", "edge._comment_probe:10"]
