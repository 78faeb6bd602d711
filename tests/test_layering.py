"""Imports run one way: the facade (mocaprec) -> cli -> board -> replay -> stream -> engine, all
under the one import name ``mocaprec``."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: each layer's folder in the repository and the layers it must not import
FORBIDDEN = {
    "engine": {"stream", "replay", "board", "cli", "mocaprec"},
    "stream": {"replay", "board", "cli", "mocaprec"},
    "replay": {"board", "cli", "mocaprec"},
    "mocaprec/board": {"cli", "mocaprec"},
    "mocaprec/cli": {"mocaprec"},
}
LAYERS = ("engine", "stream", "replay", "board", "cli")


def imported_packages(path: Path) -> set[str]:
    """The layers a file imports: ``mocaprec.engine…`` is "engine", the facade ``mocaprec``
    itself "mocaprec"; any other top-level name as it is (an old ``engine`` import too)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.extend(
                [f"{node.module}.{a.name}" for a in node.names]
                if node.module == "mocaprec"
                else [node.module]
            )
    out = set()
    for name in names:
        parts = name.split(".")
        if name == "mocaprec.__version__":
            continue  # the CLI's --version: a constant, not the facade's names
        if parts[0] == "mocaprec":
            out.add(parts[1] if len(parts) > 1 and parts[1] in LAYERS else "mocaprec")
        else:
            out.add(parts[0])
    return out


def test_no_upward_imports():
    checked = 0
    for folder, banned in FORBIDDEN.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            bad = imported_packages(path) & banned
            assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"
            checked += 1
    assert checked >= 10


def test_no_module_is_imported_by_its_old_top_level_name():
    """Everything is ``mocaprec.*``: no file imports ``engine``, ``stream`` or ``replay`` as
    top-level names (no aliases are kept), and importing every layer loads none of them."""
    for path in sorted(ROOT.glob("*/**/*.py")):
        if ".venv" in path.parts or path.is_relative_to(ROOT / "mocaprec" / "engine"):
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module]
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
                else []
            )
            for name in names:
                assert name.split(".")[0] not in {"engine", "stream", "replay"}, (path, name)
    import mocaprec
    import mocaprec.cli
    import mocaprec.replay.player
    import mocaprec.stream.service  # noqa: F401

    assert not {"engine", "stream", "replay"} & set(sys.modules)


def test_engine_has_no_sockets_or_asyncio():
    for path in (ROOT / "engine").rglob("*.py"):
        assert not imported_packages(path) & {"asyncio", "socket", "aiomqtt", "pythonosc"}, path


def test_the_layering_test_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import os\nfrom mocaprec.stream.wire import x\nimport mocaprec.replay.player\n"
                   "from mocaprec import query\nimport engine\n")  # fmt: skip
    assert imported_packages(bad) == {"os", "stream", "replay", "mocaprec", "engine"}
