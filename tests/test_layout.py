"""The code map holds: ruff is clean, import-linter's contracts (pyproject.toml) are kept and do catch an upward
import, no two rmdata modules import each other even indirectly, and no file grows past the size a reader can hold."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
MAX_LINES = 600


def _run(tool: str, *args: str, cwd: Path = ROOT, env: dict | None = None) -> subprocess.CompletedProcess:
    exe = BIN / tool
    if not exe.exists():
        pytest.fail(f"{tool} is not installed beside {sys.executable}: install rmdata[dev]")
    return subprocess.run([str(exe), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_ruff_is_clean():
    p = _run("ruff", "check", "--no-cache", ".")
    assert p.returncode == 0, p.stdout + p.stderr


def test_the_import_contracts_are_kept():
    p = _run("lint-imports", "--no-cache")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "0 broken" in p.stdout


@pytest.mark.parametrize("importer, line, contract", [
    ("sim/simulator.py", "from rmdata.collect import collector", "cli over train/segment"),  # a layer looks up
    ("records.py", "from rmdata.format import store", "cli over train/segment"),  # the core reaches into format
    ("sim/maniskill/adapter.py", "from rmdata.sim.metaworld import spec", "never import each other"),
    ("collect/executor.py", "from rmdata.collect import collector", "the loop over its executors"),
])
def test_an_upward_import_breaks_a_contract(tmp_path, importer, line, contract):
    # A scratch copy with one forbidden import added: the same contracts must report it, by name.
    shutil.copytree(ROOT / "rmdata", tmp_path / "rmdata", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / "rmdata" / importer
    target.write_text(target.read_text() + f"\n{line}  # noqa\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}  # the copy shadows the installed rmdata
    p = _run("lint-imports", "--no-cache", cwd=tmp_path, env=env)
    out = p.stdout + p.stderr
    assert p.returncode != 0, out
    importer_module = "rmdata." + importer.removesuffix(".py").replace("/", ".")
    broken = [ln for ln in out.splitlines() if "BROKEN" in ln]
    assert any(contract in ln for ln in broken), out
    assert importer_module in out, out


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    component.append(m)
                    if m == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_between_rmdata_modules():
    import grimp

    g = grimp.build_graph("rmdata", cache_dir=None)
    graph = {m: set(g.find_modules_directly_imported_by(m)) for m in g.modules}
    assert _cycles(graph) == []


def test_no_file_in_rmdata_is_too_long():
    long = {str(p.relative_to(ROOT)): n for p in (ROOT / "rmdata").rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not long, f"split these along what they hold (at most {MAX_LINES} lines): {long}"
