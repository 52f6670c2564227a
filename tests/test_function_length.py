"""No function (nested ones included) over MAX_LINES lines in the project's packages.

A function's length is `end_lineno - lineno + 1` of its ast node: from the `def` line to its last line,
decorators excluded. Long functions are split along their responsibilities (one helper per stage).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("edge", "firmware_bridge", "sim", "training", "quantize")
MAX_LINES = 80


def long_functions(source: str, where: str = "<source>", max_lines: int = MAX_LINES) -> list[str]:
    """'where:line name (n lines)' for every function or method of `source` longer than max_lines."""
    found = []
    for node in ast.walk(ast.parse(source, filename=where)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            n = node.end_lineno - node.lineno + 1
            if n > max_lines:
                found.append(f"{where}:{node.lineno} {node.name} ({n} lines)")
    return found


def test_no_function_is_over_80_lines():
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found += long_functions(path.read_text(encoding="utf-8"), str(path.relative_to(ROOT)))
    assert not found, f"{len(found)} function(s) over {MAX_LINES} lines; split them:\n" + "\n".join(found)


def _function(name: str, n_lines: int, indent: str = "") -> str:
    """A function of exactly n_lines lines (def line included), with a decorator that does not count."""
    body = [f"{indent}    x{i} = {i}" for i in range(n_lines - 2)] + [f"{indent}    return 0"]
    return "\n".join([f"{indent}@staticmethod", f"{indent}def {name}():", *body]) + "\n"


def test_the_checker_counts_def_to_last_line():
    source = _function("ok", 80) + "\n" + _function("too_long", 81) + "\n"
    assert [s.split()[1] for s in long_functions(source)] == ["too_long"]
    assert long_functions(source)[0].endswith("(81 lines)")
    # methods and nested functions are functions too
    nested = "class C:\n" + _function("method", 81, "    ") + "\ndef outer():\n" + _function("inner", 81, "    ")
    assert sorted(s.split()[1] for s in long_functions(nested)) == ["inner", "method", "outer"]
    assert long_functions(_function("ok", 80)) == []
