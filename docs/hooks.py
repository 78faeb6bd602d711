"""mkdocs hooks: the figures of the result tables are rendered from their benchmark's JSON
(``benchmarks/results/NAME.json``) when the site is built, and the CLI reference from the
command line's own parser, so that neither can drift from what it describes.

``<!-- table: NAME -->`` on a line of its own becomes ``markdown_table`` of
``benchmarks/NAME.py`` applied to that JSON; ``<!-- cli-reference -->`` becomes every
command's ``--help``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TABLE = re.compile(r"^<!-- table: ([a-z_]+) -->$", re.M)
CLI = "<!-- cli-reference -->"
#: the width of the CLI reference's help text (argparse reads it from $COLUMNS)
HELP_COLUMNS = 100


def table(name: str) -> str:
    """The markdown table ``benchmarks/NAME.py`` renders of its committed JSON."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        module = importlib.import_module(name)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    doc = json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())
    command = doc.get("command", f"python benchmarks/{name}.py")
    return f"{module.markdown_table(doc)}\n\n<small>From `{command.strip()}`.</small>"


def _commands(parser: argparse.ArgumentParser, prefix: str):
    """(``mocaprec X Y``, its parser) for every command and subcommand, in the parser's order."""
    yield prefix, parser
    for action in parser._actions:  # argparse keeps subparsers only here
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _commands(sub, f"{prefix} {name}")


def cli_reference() -> str:
    """Every command's ``--help``, a section each."""
    from mocaprec.cli import build_parser

    before = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(HELP_COLUMNS)
    try:
        parts = []
        for name, parser in _commands(build_parser(), "mocaprec"):
            if name == "mocaprec":
                continue
            level = "#" * (name.count(" ") + 1)
            parts.append(f"{level} `{name}`\n\n```text\n{parser.format_help().rstrip()}\n```")
        return "\n\n".join(parts)
    finally:
        if before is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = before


def render(markdown: str) -> str:
    """A page's markdown with its markers replaced."""
    markdown = TABLE.sub(lambda m: table(m.group(1)), markdown)
    if CLI in markdown:
        markdown = markdown.replace(CLI, cli_reference())
    return markdown


def on_page_markdown(markdown: str, page, config, files) -> str:  # mkdocs' hook
    return render(markdown)
