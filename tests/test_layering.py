"""Imports run one way: mocaprec -> replay -> stream -> engine."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "engine": {"stream", "replay", "mocaprec"},
    "stream": {"replay", "mocaprec"},
    "replay": {"mocaprec"},
    "mocaprec": set(),
}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_no_upward_imports():
    checked = 0
    for package, banned in FORBIDDEN.items():
        for path in sorted((ROOT / package).rglob("*.py")):
            bad = imported_packages(path) & banned
            assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"
            checked += 1
    assert checked >= 10


def test_engine_has_no_sockets_or_asyncio():
    for path in (ROOT / "engine").rglob("*.py"):
        assert not imported_packages(path) & {"asyncio", "socket", "aiomqtt", "pythonosc"}, path


def test_the_layering_test_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import os\nfrom stream.wire import x\nimport replay.cli as c\n")
    assert imported_packages(bad) >= {"stream", "replay"}
