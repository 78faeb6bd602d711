"""Options and output shared by the command groups: ``--top``, ``--as-captured``, MQTT logins and
TLS, and one line of standard JSON."""

from __future__ import annotations

import argparse
import json
import math

from engine.retrieval import INDEXED_FROM, MODES
from stream.mqtt import BrokerAddress

FILE_HELP = "a .bvh or .bvh.gz file, or sample:NAME for a clip shipped with mocaprec"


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
    """The :class:`stream.mqtt.BrokerAddress` of ``--mqtt`` and :func:`mqtt_options`."""
    return BrokerAddress.parse(
        args.mqtt,
        ca=args.mqtt_ca,
        cert=args.mqtt_cert,
        key=args.mqtt_key,
        password_file=args.mqtt_password_file,
        version=args.mqtt_version,
    )


def mode_option(p: argparse.ArgumentParser) -> None:
    """``--mode``, the search: its default is the library's (:func:`engine.retrieval.default_mode`)."""
    p.add_argument("--mode", choices=MODES,
                   help=f"default: indexed for a library of {INDEXED_FROM:,} clips or more with its "
                        "index (library index), else cascade, or exact for a library without a tree")  # fmt: skip


def top_option(p: argparse.ArgumentParser) -> None:
    """``--top K``, the nearest clips per query: checked as it is read (a whole number >= 1)."""
    p.add_argument("--top", type=_at_least_one, default=5, metavar="K",
                   help="nearest clips per query (default 5)")  # fmt: skip


def _at_least_one(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {value}")
    return value
