"""The numeric core is pure: no sockets, threads, clocks or MAVLink (DESIGN.md §2).

Checked statically on the source of every module of the core packages, so that a new module that
imports ``socket`` or ``time`` fails here; and sitl_sim shares no code with gcs_loc but the RSS model.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ["gcs_loc/rss", "gcs_loc/estimation", "gcs_loc/prediction", "gcs_loc/planning"]
FORBIDDEN = {
    "socket", "selectors", "asyncio", "threading", "multiprocessing", "subprocess", "time",
    "pymavlink", "mavsdk", "gcs_loc.link", "gcs_loc.service", "sitl_sim", "random",
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _modules(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


CORE_FILES = [p for f in CORE for p in _modules(f)]


@pytest.mark.parametrize("path", CORE_FILES, ids=[str(p.relative_to(ROOT)) for p in CORE_FILES])
def test_core_module_is_pure(path):
    bad = {
        name for name in _imports(path)
        if any(name == f or name.startswith(f + ".") for f in FORBIDDEN)
    }
    # training times itself (train_seconds in the weights file; the command is gcs_loc/train.py)
    if path.name == "training.py":
        bad -= {"time"}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_there_is_a_core_to_check():
    assert len(CORE_FILES) >= 3


SITL_FILES = _modules("sitl_sim")


@pytest.mark.parametrize("path", SITL_FILES, ids=[str(p.relative_to(ROOT)) for p in SITL_FILES])
def test_sitl_uses_only_the_rss_model_from_gcs_loc(path):
    bad = {n for n in _imports(path) if n.startswith("gcs_loc") and not n.startswith("gcs_loc.rss")}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"
