"""The numeric core is pure: no sockets, threads, clocks or MAVLink (docs/contracts.md §2).

Checked statically on the source of every module of the core packages, so that a new module that
imports ``socket`` or ``time`` fails here; and sitl_sim shares no code with gcs_loc but the RSS model.
Also: the repository stands alone (nothing shipped cites a file outside it) and every
``docs/contracts.md`` citation names a section that file has.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ["gcs_loc/rss", "gcs_loc/estimation", "gcs_loc/prediction", "gcs_loc/planning",
        "gcs_loc/numerics"]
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
    # training times itself (train_seconds in the weights file; the command is gcs_loc/cli/train.py)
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


# --- the repository stands alone (issue 13) -------------------------------------------------
# Nothing shipped may send a reader to a file outside the repository: the contracts live in
# docs/contracts.md. tests/ is left out of the first check because tests read data from
# ../shared/data (which CI has).
STANDALONE = [
    "gcs_loc", "sitl_sim", "docs", "benchmarks", "README.md", "Makefile", "pyproject.toml",
]
OUTSIDE_REFERENCE = re.compile(r"DESIGN\.md|\.\./shared|shared/notes/")
CONTRACTS = ROOT / "docs" / "contracts.md"
CITATION = re.compile(r"contracts\.md\S*\s*§\s*(\d+(?:\.\d+)*)")
SECTION = re.compile(r"^#{2,4}\s+(\d+(?:\.\d+)*)\.?\s", re.MULTILINE)


def _text_files(names: list[str]) -> list[Path]:
    """Every text file (no NUL byte) of ``names`` (files or folders under ROOT), caches left out."""
    out: list[Path] = []
    for name in names:
        top = ROOT / name
        paths = [top] if top.is_file() else sorted(p for p in top.rglob("*") if p.is_file())
        for p in paths:
            if "__pycache__" in p.parts or b"\0" in p.read_bytes()[:8192]:
                continue
            out.append(p)
    return out


def _lines_matching(pattern: re.Pattern[str], paths: list[Path]) -> list[tuple[Path, int, str]]:
    hits = []
    for p in paths:
        for no, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if pattern.search(line):
                hits.append((p, no, line.strip()))
    return hits


def test_nothing_shipped_cites_a_file_outside_the_repository():
    files = _text_files(STANDALONE)
    assert any(p.suffix == ".py" for p in files) and (ROOT / "README.md") in files
    hits = _lines_matching(OUTSIDE_REFERENCE, files)
    assert not hits, "cite docs/contracts.md §N, not a file outside the repository:\n" + "\n".join(
        f"{p.relative_to(ROOT)}:{no}: {line}" for p, no, line in hits
    )


def test_contract_citations_name_existing_sections():
    sections = set(SECTION.findall(CONTRACTS.read_text(encoding="utf-8")))
    assert {"1", "3", "4", "5", "6", "7"} <= sections, sorted(sections)
    files = _text_files([*STANDALONE, "tests"])
    cited = [
        (p, no, n)
        for p, no, line in _lines_matching(CITATION, files)
        for n in CITATION.findall(line)
    ]
    assert cited, "nothing cites docs/contracts.md"
    bad = [f"{p.relative_to(ROOT)}:{no}: §{n}" for p, no, n in cited if n not in sections]
    assert not bad, "citations of sections docs/contracts.md does not have:\n" + "\n".join(bad)
