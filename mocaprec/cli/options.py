"""Options and output shared by the command groups: ``--top``, ``--as-captured``, MQTT logins and
TLS, and one line of standard JSON."""

from __future__ import annotations

import argparse
import json
import math

from mocaprec.engine.retrieval import INDEXED_FROM, MODES
from mocaprec.stream.mqtt import BrokerAddress

FILE_HELP = "a .bvh or .bvh.gz file, or sample:NAME for a clip shipped with mocaprec"
LIB_HELP = "a library file (made by `mocaprec library build`), or sample:demo"


def json_line(doc) -> str:
    """``doc`` as one line of standard JSON, ∞ and NaN as null: Python's ``Infinity``
    is not JSON, and JavaScript's, Go's and Rust's readers refuse it."""
    return json.dumps(_finite(doc), allow_nan=False)


def _finite(value):
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def as_captured(p: argparse.ArgumentParser) -> None:
    """The ``--as-captured`` option of the commands that read a file."""
    p.add_argument(
        "--as-captured",
        action="store_true",
        help="read the frames as they are: sides not exchanged for knees bending backwards, "
        "no root motion for a capture in place",
    )


def mqtt_options(p: argparse.ArgumentParser) -> None:
    """How to reach a broker that asks for TLS or a login (``--mqtt URL`` is the command's)."""
    g = p.add_argument_group(
        "MQTT login and TLS",
        "mqtts://HOST[:8883] for TLS; a username and password from the URL "
        "(mqtt://USER:PASSWORD@HOST), or from $MOCAPREC_MQTT_USERNAME and "
        "$MOCAPREC_MQTT_PASSWORD, or --mqtt-password-file; never printed",
    )
    g.add_argument(
        "--mqtt-ca", metavar="FILE", help="CA certificates to trust (default: the system's)"
    )
    g.add_argument("--mqtt-cert", metavar="FILE", help="client certificate (PEM)")
    g.add_argument("--mqtt-key", metavar="FILE", help="client certificate's key (PEM)")
    g.add_argument("--mqtt-password-file", metavar="FILE", help="the password, on the first line")
    g.add_argument("--mqtt-version", type=int, choices=(4, 5), default=4,
                   help="MQTT protocol: 4 (3.1.1, the default) or 5")  # fmt: skip


def broker_address(args: argparse.Namespace) -> BrokerAddress:
    """The :class:`mocaprec.stream.mqtt.BrokerAddress` of ``--mqtt`` and :func:`mqtt_options`."""
    return BrokerAddress.parse(
        args.mqtt,
        ca=args.mqtt_ca,
        cert=args.mqtt_cert,
        key=args.mqtt_key,
        password_file=args.mqtt_password_file,
        version=args.mqtt_version,
    )


def mode_option(p: argparse.ArgumentParser) -> None:
    """``--mode``, the search: its default is the library's (:func:`mocaprec.engine.retrieval.default_mode`)."""
    p.add_argument("--mode", choices=MODES,
                   help=f"default: indexed for a library of {INDEXED_FROM:,} clips or more with its "
                        "index (library index), else cascade, or exact for a library without a tree")  # fmt: skip


class Number:
    """An option's type: a finite number (``whole``: a whole one) from ``low`` to ``high``,
    checked as it is read, so that ``--window 1e308``, ``--fps inf`` or ``--seconds -1``
    is one usage line, not a traceback or a process that never ends. Every numeric option
    of the command line takes one; the help of each says its range (:func:`ranges_in_help`).
    """

    def __init__(self, low: float, high: float, *, whole: bool = False) -> None:
        self.low, self.high, self.whole = low, high, whole
        self.__name__ = "whole number" if whole else "number"  # argparse's word for it

    def __call__(self, text: str) -> float | int:
        try:
            value: float | int = int(text) if self.whole else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {self.__name__}, got {text!r}") from None
        if not (math.isfinite(value) and self.low <= value <= self.high):
            raise argparse.ArgumentTypeError(
                f"expected a {self.__name__} from {self.range}, got {text}"
            )
        return value

    @property
    def range(self) -> str:
        def shown(x: float) -> str:
            return f"{int(x):,}" if float(x).is_integer() else f"{x:g}"

        return f"{shown(self.low)} to {shown(self.high)}"


def seconds(low: float = 0.0, high: float = 1e6) -> Number:
    """Seconds, by default from 0 to a million (eleven days)."""
    return Number(low, high)


def count(low: int = 1, high: int = 10**9) -> Number:
    """A whole number, by default from 1 to a thousand million."""
    return Number(low, high, whole=True)


def ranges_in_help(parser: argparse.ArgumentParser) -> None:
    """Say the range of every :class:`Number` option in its help (``--help`` and the docs'
    generated CLI reference), and its default where the help does not, in every
    subcommand."""
    for action in parser._actions:  # argparse keeps no public list of them
        if isinstance(action.type, Number) and action.help and "(from " not in action.help:
            action.help += f" (from {action.type.range})"
        if action.help and shows_no_default(action):
            action.help += " (default %(default)s)"
        for sub in getattr(action, "choices", None) or {}:
            if isinstance(action.choices, dict):
                ranges_in_help(action.choices[sub])


def shows_no_default(action: argparse.Action) -> bool:
    """Whether an option has a default its help does not say."""
    if action.default in (None, False, argparse.SUPPRESS) or not action.option_strings:
        return False
    if isinstance(action, argparse._HelpAction | argparse._VersionAction):
        return False
    return "default" not in (action.help or "")


def top_option(p: argparse.ArgumentParser) -> None:
    """``--top K``, the nearest clips per query: checked as it is read."""
    p.add_argument("--top", type=count(1, 100), default=5, metavar="K",
                   help="nearest clips per query (default 5)")  # fmt: skip
