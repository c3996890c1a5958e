"""The modules of sitl_sim import one another without a cycle.

Every import statement counts: top-level, inside functions, and under ``if TYPE_CHECKING:`` (a
typing-only cycle is still a design cycle, and the one between the endpoint and the runner was
one). Parsed with :mod:`ast`, nothing is imported.
"""

from __future__ import annotations

import ast
from pathlib import Path

import sitl_sim


def _modules(pkg_dir: Path, package: str) -> dict[str, Path]:
    out = {}
    for path in sorted(pkg_dir.rglob("*.py")):
        parts = list(path.relative_to(pkg_dir).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join([package, *parts])] = path
    return out


def import_graph(pkg_dir: Path, package: str) -> dict[str, set[str]]:
    """module -> the modules of the same package it imports (``from p import m``: ``p.m`` when
    that is a module, else ``p``)."""
    mods = _modules(pkg_dir, package)
    graph: dict[str, set[str]] = {name: set() for name in mods}
    for name, path in mods.items():
        is_pkg = path.name == "__init__.py"
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base_parts = here[: len(here) - node.level + 1] if node.level else []
                base = ".".join(base_parts + ([node.module] if node.module else []))
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    targets.append(sub if sub in mods else base)
            graph[name].update(t for t in targets if t in mods and t != name)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as ``[a, b, ..., a]``, or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for root in sorted(graph):
        if state.get(root):
            continue
        path = [root]
        stack = [iter(sorted(graph[root]))]
        state[root] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
            elif state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            elif not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph[nxt])))
    return None


def test_sitl_sim_imports_have_no_cycle():
    pkg = Path(sitl_sim.__file__).parent
    graph = import_graph(pkg, "sitl_sim")
    # the parse sees the real edges (a broken resolver would find no cycle in an empty graph)
    assert "sitl_sim.endpoint" in graph["sitl_sim.runner"]
    assert "sitl_sim.services.base" in graph["sitl_sim.services.telemetry"]
    assert "sitl_sim.autopilot" in graph["sitl_sim.endpoint"]
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def _write(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root / "pkg"


def test_the_check_finds_a_typing_only_cycle_and_relative_imports(tmp_path):
    pkg = _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.sub.b import B\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/b.py": "def f():\n    from .. import a\n",
    })
    assert find_cycle(import_graph(pkg, "pkg")) == ["pkg.a", "pkg.sub.b", "pkg.a"]


def test_the_check_passes_a_dag(tmp_path):
    pkg = _write(tmp_path, {
        "pkg/__init__.py": "from pkg.a import A\n",
        "pkg/a.py": "import pkg.b\nfrom pkg import c\nA = 1\n",
        "pkg/b.py": "from .c import C\n",
        "pkg/c.py": "import os\nC = 2\n",
    })
    graph = import_graph(pkg, "pkg")
    assert graph == {"pkg": {"pkg.a"}, "pkg.a": {"pkg.b", "pkg.c"}, "pkg.b": {"pkg.c"},
                     "pkg.c": set()}
    assert find_cycle(graph) is None
