"""The live windows' length and hop are one setting each (mocaprec.engine.windows): every
default that depends on them reads it."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: changed once, before anything else is imported; then read back from every place
CHANGED = """
import mocaprec.engine.windows as w
w.WINDOW_SECONDS, w.WINDOW_HOP = 3.25, 0.75
from mocaprec.cli import build_parser
from mocaprec.engine import evaluation
from mocaprec.cli.demo import DEMO_SESSION
from mocaprec.engine.session import SessionSettings
import inspect
parser = build_parser()
def default(argv, name):
    return getattr(parser.parse_args(argv), name)
serve = default(["serve"], "window"), default(["serve"], "hop")
query = default(["query", "LIB", "F", "--windows"], "windows")
evaluate = default(["eval", "LIB", "F", "--windows"], "windows")
label = default(["label", "F"], "window")
hop = inspect.signature(evaluation.evaluate).parameters["hop"].default
session = SessionSettings().window, SessionSettings().hop
print(serve, query, evaluate, label, hop, session, (DEMO_SESSION.window, DEMO_SESSION.hop))
"""


def test_changing_the_window_once_changes_every_default():
    out = subprocess.run([sys.executable, "-c", CHANGED], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout.split(" (")  # fmt: skip
    assert out == (["(3.25, 0.75) 3.25 3.25 3.25 0.75", "3.25, 0.75)", "3.25, 0.75)\n"]), out


def test_no_window_default_is_typed_as_a_literal():
    """The CLI, the demo and the session name the windows' defaults, never a number."""
    checked = 0
    for path in [*sorted((ROOT / "mocaprec" / "cli").glob("*.py")),
                 ROOT / "engine" / "session.py"]:  # fmt: skip
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            name = getattr(node.func, "attr", getattr(node.func, "id", ""))
            first = (
                node.args[0].value if node.args and isinstance(node.args[0], ast.Constant) else ""
            )
            if name == "add_argument" and first in ("--window", "--hop", "--windows"):
                checked += 1
                for k in node.keywords:
                    if k.arg in ("default", "const"):
                        assert not isinstance(k.value, ast.Constant), (
                            f"{path.name}:{k.value.lineno}"
                        )
            if name == "SessionSettings":
                for k in node.keywords:
                    if k.arg in ("window", "hop"):
                        assert not isinstance(k.value, ast.Constant), (
                            f"{path.name}:{k.value.lineno}"
                        )
    assert checked >= 5
