"""mkdocs hooks: the figures of the result tables are rendered from their benchmark's JSON
(``benchmarks/results/NAME.json``) when the site is built, and the CLI reference from the
command line's own parser, so that neither can drift from what it describes.

``<!-- table: NAME -->`` on a line of its own becomes ``markdown_table`` of
``benchmarks/NAME.py`` applied to that JSON (``<!-- table: NAME.PART -->``: its
``PART_table``, for a benchmark whose JSON fills more than one table); ``{{NAME:figure}}`` in a sentence becomes
the figure of that name of ``figures(load)`` of ``benchmarks/NAME.py`` (``load(json name)``
gives a committed JSON: a module's figures may quote another benchmark's run beside its
own); ``<!-- cli-reference -->`` becomes every command's ``--help``.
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
TABLE = re.compile(r"^<!-- table: ([a-z_]+)(?:\.([a-z_]+))? -->$", re.M)
FIGURE = re.compile(r"\{\{([a-z_]+):([a-z_0-9]+)\}\}")
#: a Sphinx role before a code span, as the API reference renders a docstring's
#: :func:`name`: the docstrings keep the roles (they say what a name is), the page the name
ROLE = re.compile(r":(?:func|class|mod|meth|attr|data|exc|obj|const):(?=<code>)")
CLI = "<!-- cli-reference -->"
#: the width of the CLI reference's help text (argparse reads it from $COLUMNS)
HELP_COLUMNS = 100


def benchmark(name: str):
    """The module ``benchmarks/NAME.py``."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def committed(name: str) -> dict:
    """The committed ``benchmarks/results/NAME.json``."""
    return json.loads((ROOT / "benchmarks" / "results" / f"{name}.json").read_text())


def figure(name: str, key: str, load=committed) -> str:
    """The figure ``key`` of ``benchmarks/NAME.py``'s ``figures``, as the docs quote it."""
    figures = benchmark(name).figures(load)
    if key not in figures:
        raise KeyError(f"benchmarks/{name}.py has no figure {key!r}")
    return figures[key]


def table(name: str, part: str | None = None) -> str:
    """The markdown table ``benchmarks/NAME.py`` renders of its committed JSON (its
    ``PART_table`` where a part is named)."""
    module = benchmark(name)
    doc = committed(name)
    command = doc.get("command", f"python benchmarks/{name}.py")
    render_table = getattr(module, f"{part}_table") if part else module.markdown_table
    return f"{render_table(doc)}\n\n<small>From `{command.strip()}`.</small>"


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
    markdown = TABLE.sub(lambda m: table(m.group(1), m.group(2)), markdown)
    markdown = FIGURE.sub(lambda m: figure(m.group(1), m.group(2)), markdown)
    if CLI in markdown:
        markdown = markdown.replace(CLI, cli_reference())
    return markdown


def on_page_markdown(markdown: str, page, config, files) -> str:  # mkdocs' hook
    return render(markdown)


def on_page_content(html: str, page, config, files) -> str:  # mkdocs' hook
    """The API reference's docstrings without their Sphinx roles' prefixes."""
    return ROLE.sub("", html)
