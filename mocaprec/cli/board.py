"""``mocaprec board``: the capture-session board beside a service, and the board of
``serve --board`` and ``demo --board``.

The board listens as ``listen`` does (OSC events on a port, or a subscription at the
broker), with the live view's poses and health besides (the service publishes them with
``--poses``), and serves its page on loopback (``--board``); ``--library`` is the library
whose clips the page plays.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from collections.abc import AsyncIterable, Callable
from pathlib import Path

from mocaprec.cli.options import broker_address, mqtt_options, seconds
from mocaprec.engine.errors import MocapError, TransportError
from mocaprec.engine.library import Library
from mocaprec.engine.samples import resolve
from mocaprec.stream import wire
from mocaprec.stream.osc import parse_address

#: where the board is served unless told
BOARD = "127.0.0.1:8765"


def board_options(p, *, always: bool = False) -> None:
    """``--board [HOST:PORT]`` (``always``: the command's own board, the flag its address)
    and ``--board-token``."""
    help = "serve the board here" if always else "also serve the board, here"
    kwargs = {"default": BOARD} if always else {"nargs": "?", "const": BOARD}
    p.add_argument("--board", metavar="HOST:PORT", **kwargs,
                   help=f"{help} (default {BOARD}; another host than loopback asks for a token)")  # fmt: skip
    p.add_argument("--board-token", metavar="TOKEN",
                   help="the token the page asks for off loopback (default: a new one, printed in its URL)")  # fmt: skip


async def open_board(
    args: argparse.Namespace,
    docs: AsyncIterable[dict],
    library: Library | None,
    library_path: str | Path | None,
    link: Callable[[], str],
    say: Callable[[str], None],
):
    """The board of ``--board`` fed by ``docs``: an async context (the page served, the
    feed running) that says the page's URL once it is up."""
    try:
        from mocaprec.board import feed
        from mocaprec.board.server import Board, ClipMotions
        from mocaprec.board.state import BoardState
    except ImportError:
        from mocaprec.board import NEEDS

        raise MocapError(NEEDS) from None
    host, port = parse_address(args.board, 8765)
    state = BoardState()
    board = Board(state, ClipMotions(library, library_path), host, port, args.board_token, link)

    @contextlib.asynccontextmanager
    async def running():
        async with board:
            feeder = asyncio.create_task(feed(state, docs))
            say(f"the board: {board.url}")
            try:
                yield board
            finally:
                feeder.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await feeder

    return running()


async def _board(args: argparse.Namespace) -> int:
    import aiomqtt

    from mocaprec.engine.index import open_library
    from mocaprec.stream.client import MqttEvents, OscEvents
    from mocaprec.stream.documents import KINDS, VIEW_KINDS

    def say(line: str) -> None:
        print(f"mocaprec board: {line}", file=sys.stderr, flush=True)

    library = open_library(resolve(args.library, "library")) if args.library else None
    kinds = KINDS + VIEW_KINDS
    source: OscEvents | MqttEvents
    if args.mqtt:
        address = broker_address(args)
        source = MqttEvents(address, args.prefix, "+", say, kinds)
        where = f"MQTT {address}"
    else:
        host, port = parse_address(args.osc, 9001)
        source = OscEvents(host, port, args.prefix, say, kinds)
        where = f"OSC on {host}:{port}"
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    try:
        async with source as events:
            if isinstance(events, OscEvents):
                where = f"OSC on {events.address[0]}:{events.address[1]}"
            say(f"hearing the service's events: {where}")
            async with await open_board(args, events, library, args.library, lambda: where, say):
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), args.seconds)
    except TransportError as exc:
        print(f"mocaprec: error: {exc}", file=sys.stderr)
        return 1
    except (aiomqtt.MqttError, OSError) as exc:  # the broker's
        print(f"mocaprec: error: {where}: {exc}", file=sys.stderr)
        return 1
    return 0


def _cmd_board(args: argparse.Namespace) -> int:
    return asyncio.run(_board(args))


def add_commands(sub) -> None:
    p = sub.add_parser("board", help="show what a service recognizes, live, in a browser")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--osc", default="127.0.0.1:9001", metavar="HOST:PORT",
                   help="receive the service's OSC events here (default %(default)s)")  # fmt: skip
    g.add_argument("--mqtt", metavar="URL", help="subscribe to its events at this MQTT broker")
    mqtt_options(p)
    p.add_argument("--prefix", default=wire.MQTT_OUT,
                   help="prefix of the service's events (default %(default)s)")  # fmt: skip
    p.add_argument("--library", metavar="LIB",
                   help="the service's library: the page plays its nearest clips from it")  # fmt: skip
    board_options(p, always=True)
    p.add_argument("--seconds", type=seconds(0.01), metavar="S", help="stop after S seconds")
    p.set_defaults(func=_cmd_board)
