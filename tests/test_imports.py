"""Import hygiene of `toolkit` (issue 15 item 5/6): no import cycles, no imports of the CLI or
the reports, the simulator depends on odometry and not the reverse, and importing any part of
the toolkit leaves global state alone (matplotlib's backend).

The graph is read from the source with `ast`, function-level imports included (a cycle hidden
inside a function is still a cycle); imports under ``if TYPE_CHECKING:`` are not executed and
are left out. ``from toolkit.a import b`` is an edge to ``toolkit.a.b`` when that is a module,
else to ``toolkit.a``; the implicit import of parent packages is not an edge (a package
``__init__`` importing its own submodules is how packages are built).
"""

from __future__ import annotations

import ast
import functools
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted((ROOT / "toolkit").rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


@functools.cache
def _imports(module: str, path: Path) -> list[tuple[str, int, bool]]:
    """(imported top-level name, line, inside a function) for every executed import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[str, int, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _type_checking(child):
                continue
            if isinstance(child, ast.Import):
                found.extend((a.name, child.lineno, in_function) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = package.split(".")
                    base = ".".join(parts[: len(parts) - child.level + 1] + ([base] if base else []))
                found.extend((f"{base}.{a.name}", child.lineno, in_function) for a in child.names)
            fn = isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            visit(child, in_function or fn)

    visit(tree, False)
    return found


@functools.cache
def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for mod, path in MODULES.items():
        deps = set()
        for name, _, _ in _imports(mod, path):
            if name.split(".")[0] != "toolkit":
                continue
            target = _resolve(name)  # the module itself, or the module a name is taken from
            if target and target != mod:
                deps.add(target)
        graph[mod] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def _path(graph: dict[str, set[str]], start: str, goal: str) -> list[str] | None:
    """One import path start -> ... -> goal (breadth first), for the failure message."""
    prev: dict[str, str | None] = {start: None}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph[v]):
            if w not in prev:
                prev[w] = v
                if w == goal:
                    out = [w]
                    while prev[out[-1]] is not None:
                        out.append(prev[out[-1]])  # type: ignore[arg-type]
                    return out[::-1]
                queue.append(w)
    return None


def test_the_cycle_finder_finds_a_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c"]]
    assert _path(g, "a", "c") == ["a", "b", "c"]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_toolkit_has_no_import_cycle():
    graph = _graph()
    assert len(graph) > 50  # the walk found the package
    cycles = _cycles(graph)
    shown = [" -> ".join(_path(graph, c[0], c[1]) + (_path(graph, c[1], c[0]) or [])[1:]) for c in cycles]
    assert not cycles, "import cycles in toolkit:\n" + "\n".join(shown)


def test_toolkit_never_imports_cli_or_reports():
    bad = [f"{p.relative_to(ROOT)}:{line}: {name}" for mod, p in MODULES.items()
           for name, line, _ in _imports(mod, p) if name.split(".")[0] in ("cli", "reports")]  # fmt: skip
    assert not bad, "\n".join(bad)


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = {start}, [start]
    while todo:
        for w in graph[todo.pop()] - seen:
            seen.add(w)
            todo.append(w)
    return seen


def test_the_simulator_imports_odometry_not_the_reverse():
    graph = _graph()
    for mod in (m for m in MODULES if m.startswith("toolkit.odometry")):
        reach = {m for m in _reachable(graph, mod) if m.startswith("toolkit.sim")}
        assert not reach, f"{mod} reaches the simulator: {sorted(reach)}"
    assert "toolkit.odometry.ekf" in _reachable(graph, "toolkit.sim.robot")
    # the mapping stage takes its EKF from toolkit.odometry, not from the simulator
    assert not {m for m in _reachable(graph, "toolkit.stages.map") if m.startswith("toolkit.sim")}


@pytest.mark.slow
def test_importing_the_toolkit_leaves_matplotlib_backend_alone():
    # start from a backend nobody would pick, so a matplotlib.use("Agg") anywhere shows
    code = (
        "import importlib, json, sys, matplotlib\n"
        "matplotlib.use('svg')\n"
        "before = matplotlib.get_backend()\n"
        "import toolkit\n"
        "failed = {}\n"
        f"for name in {sorted(MODULES)!r}:\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except ImportError as exc:  # an optional dependency that is not installed\n"
        "        failed[name] = str(exc)\n"
        "print(json.dumps([before, matplotlib.get_backend(), failed]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    before, after, failed = json.loads(out.stdout.strip().splitlines()[-1])
    assert before == "svg" and after == "svg"
    first_party = {k: v for k, v in failed.items() if "toolkit" in v or "cli" in v or "reports" in v}
    assert not first_party, first_party
