"""The code map holds: ruff is clean, import-linter's contracts (pyproject.toml) are kept and do catch an upward
import, no two rmdata modules import each other even indirectly, and no file grows past the size a reader can hold."""

from __future__ import annotations

import os
import re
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


@pytest.mark.proc
def test_ruff_is_clean():
    p = _run("ruff", "check", "--no-cache", ".")
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.fixture(scope="module")
def contracts() -> subprocess.CompletedProcess:
    """``lint-imports`` over the tree as it is, run once for the module."""
    return _run("lint-imports", "--no-cache")


@pytest.mark.proc
def test_the_import_contracts_are_kept(contracts):
    assert contracts.returncode == 0, contracts.stdout + contracts.stderr
    assert "0 broken" in contracts.stdout


# (importer, the forbidden import added to it, the contract that must report it)
UPWARD = [
    ("sim/simulator.py", "from rmdata.collect import collector", "cli over train/segment"),  # a layer looks up
    ("records.py", "from rmdata.format import store", "cli over train/segment"),  # the core reaches into format
    ("sim/maniskill/adapter.py", "from rmdata.sim.metaworld import spec", "never import each other"),
    ("collect/executor.py", "from rmdata.collect import collector", "the loop over its executors"),
]


@pytest.fixture(scope="module")
def broken_contracts(tmp_path_factory) -> tuple[int, str, dict[str, str]]:
    """One scratch copy with every import of UPWARD added, checked by one ``lint-imports`` run: (exit code, output,
    each broken contract's section of the report by its title). Each test below then finds its own import in its
    own contract's section, so no import's report can stand in for another's."""
    root = tmp_path_factory.mktemp("upward")
    shutil.copytree(ROOT / "rmdata", root / "rmdata", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    for importer, line, _ in UPWARD:
        target = root / "rmdata" / importer
        target.write_text(target.read_text() + f"\n{line}  # noqa\n")
    env = {**os.environ, "PYTHONPATH": str(root)}  # the copy shadows the installed rmdata
    p = _run("lint-imports", "--no-cache", cwd=root, env=env)
    out = p.stdout + p.stderr
    report = out.split("Broken contracts", 1)[-1]
    # A section: its title, a line of dashes as long as the title, then the imports that break it.
    parts = re.split(r"^(.+)\n-+\n", report, flags=re.M)
    sections = {title.strip(): body for title, body in zip(parts[1::2], parts[2::2], strict=True)}
    return p.returncode, out, sections


@pytest.mark.parametrize("importer, line, contract", UPWARD)
@pytest.mark.proc
def test_an_upward_import_breaks_a_contract(broken_contracts, importer, line, contract):
    # The same contracts must report the forbidden import, by name, under the contract it breaks.
    code, out, sections = broken_contracts
    assert code != 0, out
    broken = [ln for ln in out.splitlines() if "BROKEN" in ln]
    assert any(contract in ln for ln in broken), out
    importer_module = "rmdata." + importer.removesuffix(".py").replace("/", ".")
    package, name = line.removeprefix("from ").split(" import ")
    section = next((body for title, body in sections.items() if contract in title), "")
    assert f"- {importer_module} -> {package}.{name} " in section, out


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
