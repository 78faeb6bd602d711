"""The ``mocaprec`` command line.

Thin by design: ``main(argv)`` parses, calls library functions and prints; each
command group is a module with its ``add_commands`` (:mod:`~mocaprec.cli.clips`,
:mod:`~mocaprec.cli.library`, :mod:`~mocaprec.cli.query`,
:mod:`~mocaprec.cli.evaluate`, :mod:`~mocaprec.cli.live`,
:mod:`~mocaprec.cli.play`), whose ``format_*`` functions build the text and the
``--json`` documents, so tests call ``main([...])`` and read its JSON.
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys
from collections.abc import Sequence

from mocaprec import __version__
from mocaprec.cli import board, clips, evaluate, library, live, play, query
from mocaprec.cli.options import ranges_in_help
from mocaprec.engine.errors import MocapError
from mocaprec.engine.printable import printable

#: characters of an error line at most (paths can be long; a name of 20 KB is cut)
ERROR_TEXT = 2000


class CommandParser(argparse.ArgumentParser):
    """A subcommand's parser: an argument it does not know is its own usage error, with the
    nearest option it has ("did you mean --top?"), where argparse leaves it to the top
    level, whose usage says nothing of the subcommand's options."""

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            flag = next((x for x in extras if x.startswith("-")), None)
            near = flag and difflib.get_close_matches(
                flag.split("=", 1)[0], list(self._option_string_actions), n=1, cutoff=0.7
            )
            hint = f" (did you mean {near[0]}?)" if near else ""
            self.error(f"unrecognized arguments: {' '.join(extras)}{hint}")
        return namespace, extras


def build_parser() -> argparse.ArgumentParser:
    """The whole command line's parser (the docs' CLI reference is made from it)."""
    parser = argparse.ArgumentParser(
        prog="mocaprec",
        description="Streaming motion recognition with temporal-spatial keyspaces.",
        fromfile_prefix_chars="@",  # mocaprec @ARGS reads arguments from a file, one per line
    )
    parser.add_argument("--version", action="version", version=f"mocaprec {__version__}")
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="COMMAND", parser_class=CommandParser
    )
    for group in (clips, library, query, evaluate, live, board, play):
        group.add_commands(sub)
    ranges_in_help(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 1 bad input, 2 bad usage)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
        sys.stdout.flush()  # a reader that went away shows here, not in the exit's flush
        return status
    except BrokenPipeError:
        # `mocaprec query ... --json | head -1`: the reader has what it wanted; stop quietly,
        # with stdout on devnull so that Python's own flush at exit does not raise again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (MocapError, OSError, ValueError, ImportError) as exc:
        # one line, whatever a file's name or a sender's text holds (escaped, not cut short)
        print(f"mocaprec: error: {printable(exc, ERROR_TEXT)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # Ctrl-C: one line, the shell's status for SIGINT
        print("mocaprec: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
