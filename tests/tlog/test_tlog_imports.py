"""The tlog package has no import cycle (reader.py imports vehicle.py, which reads the log
through tlog/table.py's types, never the reader): docs/tlog.md."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports(package: Path, prefix: str) -> dict[str, set[str]]:
    """Module -> the modules of the same package it imports anywhere (top level, functions,
    TYPE_CHECKING blocks): a cycle through any of them is a cycle in the design. The package's
    ``__init__`` (which re-exports them all) is left out."""
    graph: dict[str, set[str]] = {}
    for f in package.glob("*.py"):
        if f.stem == "__init__":
            continue
        name = f"{prefix}.{f.stem}"
        deps: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(prefix):
                deps.add(node.module)
                deps.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith(prefix))
        graph[name] = deps
    return {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of ``graph`` (its modules in order), or None: depth-first search."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return [*stack[stack.index(d):], d]
            if d not in state and (found := visit(d)):
                return found
        state[m] = 2
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_tlog_modules_import_without_a_cycle() -> None:
    graph = _imports(ROOT / "gcs_ptpf" / "tlog", "gcs_ptpf.tlog")
    assert "gcs_ptpf.tlog.vehicle" in graph["gcs_ptpf.tlog.reader"]
    assert _cycle(graph) is None
    # negative control: the old shape (vehicle.py importing the reader's types) is a cycle
    old = {**graph, "gcs_ptpf.tlog.vehicle": graph["gcs_ptpf.tlog.vehicle"] | {"gcs_ptpf.tlog.reader"}}
    assert _cycle(old) == ["gcs_ptpf.tlog.reader", "gcs_ptpf.tlog.vehicle", "gcs_ptpf.tlog.reader"]


def test_tlog_modules_import_in_either_order_in_a_fresh_interpreter() -> None:
    for first, second in (("reader", "vehicle"), ("vehicle", "reader")):
        code = (f"import gcs_ptpf.tlog.{first}, gcs_ptpf.tlog.{second}; "
                "from gcs_ptpf.tlog.reader import parse_tlog; print('ok')")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=60, cwd=ROOT)
        assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
