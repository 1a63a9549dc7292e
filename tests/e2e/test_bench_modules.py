"""Every benchmark tool with a ``main(argv)`` also runs as ``python -m bench.<tool>``.

Without the ``__main__`` guard ``python -m bench.track ...`` imports the module and exits 0
having run nothing, which a background benchmark script would only notice by its empty log.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _defines_main(tree: ast.Module) -> bool:
    return any(isinstance(node, ast.FunctionDef) and node.name == "main" for node in tree.body)


BENCH_TOOLS = sorted(p for p in (REPO / "bench").rglob("*.py")
                     if p.name != "__init__.py" and _defines_main(ast.parse(p.read_text())))


def _has_main_guard(tree: ast.Module) -> bool:
    for node in tree.body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Compare):
            names = [n.id for n in ast.walk(node.test) if isinstance(n, ast.Name)]
            consts = [n.value for n in ast.walk(node.test) if isinstance(n, ast.Constant)]
            calls = [n.func.id for stmt in node.body for n in ast.walk(stmt)
                     if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)]
            if "__name__" in names and "__main__" in consts and "main" in calls:
                return True   # the guard runs main(), not just anything
    return False


def test_the_bench_tools_are_found():
    assert {"track.py", "hotloop.py", "coasting.py", "eval.py"} <= {p.name for p in BENCH_TOOLS}


@pytest.mark.parametrize("path", BENCH_TOOLS, ids=lambda p: str(p.relative_to(REPO)))
def test_a_bench_tool_with_main_runs_as_a_module(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    assert _has_main_guard(tree), f"{path.relative_to(REPO)} defines main() but has no __main__ guard"


def test_python_m_bench_track_runs_its_main():
    out = subprocess.run([sys.executable, "-m", "bench.track", "--list-maps"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    maps = out.stdout.split()
    assert "parking_lot" in maps and "occlusion_corridor" in maps
