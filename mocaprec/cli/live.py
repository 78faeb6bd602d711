"""``mocaprec serve`` and ``mocaprec listen``: the service and a client that prints what it says.

``listen --json`` prints one object per line::

    {"performer": str, "kind": "label", "label": str, "confidence": float, "t": float | null}
    {"performer": str, "kind": "match", "knn": {...}, "matches": [{"clip", "label", "distance"}], ...}
    {"performer": str, "kind": "state", "state": "active" | "lost"}
    {"performer": str, "kind": "keyspace", "joint": str, "code": int, "t": float, "frame": int}

(over OSC, ``match`` gathers the knn, match and stats messages of one query;
``t`` of a label is known over MQTT only).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import sys
import time
from pathlib import Path

import aiomqtt

from mocaprec.board import board_document
from mocaprec.cli.board import board_options, open_board
from mocaprec.cli.options import (
    Number,
    broker_address,
    count,
    json_line,
    mode_option,
    mqtt_options,
    seconds,
    top_option,
)
from mocaprec.engine.errors import TransportError
from mocaprec.engine.features import code_letters
from mocaprec.engine.index import open_library
from mocaprec.engine.library import Library, heading_hint, motion_hint, window_hint
from mocaprec.engine.printable import printable
from mocaprec.engine.retrieval import default_mode
from mocaprec.engine.samples import resolve
from mocaprec.engine.session import (
    MAX_FPS,
    MAX_POSES,
    KeyspaceChange,
    SessionSettings,
    metres_per_unit,
)
from mocaprec.engine.windows import WINDOW_HOP, WINDOW_SECONDS
from mocaprec.stream import wire
from mocaprec.stream.client import MqttEvents, OscEvents
from mocaprec.stream.documents import event_document
from mocaprec.stream.mqtt import BrokerAddress, check_broker, quiet_closed_sockets
from mocaprec.stream.osc import parse_address
from mocaprec.stream.recognizer import MAX_PERFORMERS, LabelEvent, MatchEvent, quick_thread_switches
from mocaprec.stream.service import Service, ServiceSettings

#: poses a second a service with a board publishes unless ``--poses`` says
POSES = 30.0


def session_settings(args: argparse.Namespace) -> SessionSettings:
    units = metres_per_unit(args.units)
    return SessionSettings(
        window=args.window,
        hop=args.hop,
        top=args.top,
        mode=args.mode,
        fps=args.fps,
        units=units,
        up=args.up,
        timeout=args.timeout,
        queue=args.queue,
        keyspaces=args.keyspaces,
        hold=args.hold,
        as_sent=args.as_sent,
        poses=args.poses if args.poses is not None else (POSES if args.board else 0.0),
    )


def _keyspace_line(performer: str, joint: str, code: int, t: float | None) -> str:
    at = f"{t:8.2f} s" if t is not None else " " * 10
    return f"{at}  {performer:<12} space  {joint:<10} {code:>2} {code_letters(code)}"


def format_event(event) -> str:
    """One line of ``serve``'s live output."""
    if isinstance(event, KeyspaceChange):
        return _keyspace_line(event.performer, event.joint, event.code, event.start)
    if isinstance(event, LabelEvent):
        return f"{event.t:8.2f} s  {event.performer:<12} label  {printable(event.label):<18} {event.confidence:.2f}"
    if isinstance(event, MatchEvent):
        near = ", ".join(f"{printable(m.clip)} ({m.distance:.2f})" for m in event.nearest[:3])
        return (
            f"{event.t:8.2f} s  {event.performer:<12} knn    {printable(event.label):<18} "
            f"{event.confidence:.2f}  nearest: {near}"
        )
    return f"{'':>10}  {event.performer:<12} {event.state}"


#: lost performers shown a row each in ``--stats`` (the latest); older ones share one line
LOST_ROWS = 10


def format_stats(snapshot: dict) -> str:
    """``serve --stats``: a row per live performer and per recently lost one (``lost``), the
    older lost ones summed in one line, then the transports and what was refused."""
    lines = [
        "performer     frames  dropped  order   held  resets  labels  queries  skipped  "
        "query ms p50/p99  state"
    ]
    rows = snapshot["performers"]
    lost = [p for p, s in rows.items() if s.get("state") == "lost"]
    older = set(lost[:-LOST_ROWS]) if len(lost) > LOST_ROWS else set()
    for p, s in rows.items():
        if p in older:
            continue
        q = s.get("query_ms") or {}
        dropped = s["dropped_queue"] + s.get("lost_joint", 0) + s.get("degenerate", 0)
        order = s.get("duplicate", 0) + s.get("out_of_order", 0) + s.get("glitch", 0)
        lines.append(
            f"{p:<12} {s['frames_in']:>7} {dropped:>8} {order:>6} {s.get('held', 0):>6} "
            f"{s.get('resets', 0):>7} "
            f"{s.get('labels', 0):>7} {s['queries']:>8} {s['queries_skipped']:>8}  "
            f"{q.get('p50', float('nan')):.2f}/{q.get('p99', float('nan')):.2f}"
            f"{'':>8}{s.get('state', 'active')}"
        )
    if older:
        frames = sum(rows[p]["frames_in"] for p in older)
        lines.append(f"... and {len(older)} performers lost earlier ({frames} frames)")
    service = []
    if snapshot.get("refused"):
        service.append(
            f"{snapshot['refused']} frames of new performers refused "
            f"(--max-performers {snapshot['max_performers']})"
        )
    if snapshot.get("evicted"):
        service.append(f"{snapshot['evicted']} evicted (silent longest) for new performers")
    worker = snapshot.get("worker") or {}
    if worker.get("kind"):
        service.append(
            f"query worker ({worker['kind']}) {'up' if worker['up'] else 'DOWN'}, "
            f"{worker['restarts']} restarts"
        )
    if service:
        lines.append("; ".join(service))
    transports = []
    if "osc" in snapshot:
        o = snapshot["osc"]
        transports.append(f"OSC {o['datagrams']} datagrams, kernel drops {o['kernel_drops']}")
    if "mqtt" in snapshot:
        m = snapshot["mqtt"]
        transports.append(
            f"MQTT {'connected' if m['connected'] else 'AWAY'} ({m['connects']} connects), "
            f"{m['received']} in, {m['published']} out, {m['publish_dropped']} dropped"
            + (f", {m['inbox_dropped']} not read" if m.get("inbox_dropped") else "")
        )
    if transports:
        lines.append("; ".join(transports))
    if snapshot["malformed"]:
        lines.append(
            "malformed: " + ", ".join(f"{k} {v}" for k, v in sorted(snapshot["malformed"].items()))
        )
    return "\n".join(lines)


def _library_hints(library: Library, args: argparse.Namespace) -> None:
    """Say on stderr what a user of this library should know before serving with it."""
    if args.mode is None and default_mode(library) != "cascade":
        print(
            f"mocaprec: {args.library} has no learned tree: {default_mode(library)} search",
            file=sys.stderr,
        )
    if hint := window_hint(library, args.window):
        print(f"mocaprec: {args.library}: {hint}", file=sys.stderr)
    if hint := heading_hint(library.scheme):
        print(f"mocaprec: {args.library}: {hint}", file=sys.stderr)
    if hint := motion_hint(library):
        print(f"mocaprec: {args.library}: {hint}", file=sys.stderr)


def _listening(
    svc: Service, settings: ServiceSettings, args: argparse.Namespace, library: Library | None
) -> str:
    """The line ``serve`` prints once it listens: where, where events go, which library."""
    where = []
    if svc.osc_port is not None and settings.osc_in is not None:
        where.append(f"OSC on {settings.osc_in[0]}:{svc.osc_port}")
    if settings.mqtt:
        where.append(f"MQTT {settings.mqtt} ({settings.mqtt_in}/+/frame)")  # no password
    out = f", events to {settings.osc_out[0]}:{settings.osc_out[1]}" if settings.osc_out else ""
    lib = f"library {args.library} ({len(library)} clips)" if library else "rules only (no library)"
    return f"mocaprec serve: listening for {' and '.join(where) or 'nothing'}{out}; {lib}"


def _printing(svc: Service, args: argparse.Namespace) -> tuple[asyncio.Task | None, ...]:
    """The tasks printing events (None with ``--quiet``) and stats every ``--stats`` seconds
    (None without)."""
    printer = ticker = None
    if not args.quiet:
        events = svc.recognizer.events()

        async def show() -> None:
            async for e in events:
                if isinstance(e, LabelEvent) and e.repeat:
                    continue
                print(json_line(event_document(e)) if args.json else format_event(e), flush=True)

        printer = asyncio.create_task(show())
    if args.stats:

        async def tick() -> None:
            while True:
                await asyncio.sleep(args.stats)
                print(format_stats(svc.snapshot()), flush=True)

        ticker = asyncio.create_task(tick())
    return printer, ticker


#: a library file this large (bytes) gets a line on stderr before and after ``serve`` reads it
LARGE_LIBRARY = 64 << 20


def read_for_serving(path: Path, large: int = LARGE_LIBRARY) -> Library:
    """The library at ``path`` with its index; a large one is said on stderr as it is read
    (a million segments take a second or two, and the query worker's start as long)."""
    size = path.stat().st_size if path.exists() else 0
    if size >= large:
        print(f"mocaprec serve: reading {path} ({size / 1e6:,.0f} MB)", file=sys.stderr, flush=True)
    started = time.perf_counter()
    library = open_library(path)
    if size >= large:
        index = " and its index" if "index" in library.cache else " (no index beside it)"
        print(f"mocaprec serve: read {len(library):,} clips{index} in "
              f"{time.perf_counter() - started:.1f} s; starting the query worker",
              file=sys.stderr, flush=True)  # fmt: skip
    return library


async def _serve(args: argparse.Namespace) -> int:
    quiet_closed_sockets(asyncio.get_running_loop())
    library = read_for_serving(resolve(args.library, "library")) if args.library else None
    settings = ServiceSettings(
        osc_in=None if args.osc_in == "none" else parse_address(args.osc_in, 9000),
        osc_out=None if args.osc_out == "none" else parse_address(args.osc_out, 9001),
        mqtt=broker_address(args) if args.mqtt else None,
        mqtt_in=args.mqtt_in,
        mqtt_out=args.mqtt_out,
        osc_in_prefix=args.osc_in_prefix,
        osc_out_prefix=args.osc_out_prefix,
        vmc_performer=args.vmc_performer,
    )
    if isinstance(settings.mqtt, BrokerAddress):
        await check_broker(settings.mqtt)
    if library is not None:
        _library_hints(library, args)
    service = Service(
        library,
        settings,
        session_settings(args),
        workers=args.workers,
        max_performers=args.max_performers,
    )
    async with service as svc:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, svc.stop)
        print(_listening(svc, settings, args, library), flush=True)
        printer, ticker = _printing(svc, args)
        async with await _board_of(svc, args, library):
            try:
                if args.duration:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(svc.stopped.wait(), args.duration)
                else:
                    await svc.stopped.wait()
            finally:
                if ticker:
                    ticker.cancel()
    if printer:
        with contextlib.suppress(asyncio.CancelledError, TimeoutError):
            await asyncio.wait_for(printer, 2)
    snap = svc.snapshot()
    if args.stats:
        print(format_stats(snap), flush=True)
    print(
        f"mocaprec serve: stopped ({sum(p['frames_in'] for p in snap['performers'].values())} frames)"
    )
    return 0


async def _board_of(svc: Service, args: argparse.Namespace, library: Library | None):
    """``--board``'s board fed by the service's own events (an empty context without it)."""
    if not args.board:
        return contextlib.nullcontext()
    events = (board_document(e) async for e in svc.recognizer.events())

    def link() -> str:
        if svc.mqtt is not None:
            return "in serve; broker " + ("connected" if svc.mqtt.connected.is_set() else "down")
        return "in serve"

    def say(line: str) -> None:
        print(f"mocaprec serve: {line}", flush=True)

    return await open_board(args, events, library, args.library, link, say)


# --- listen ----------------------------------------------------------------------------------


def format_document(doc: dict) -> str:
    """One line of ``listen``'s output; every name and label escaped (:func:`printable`)."""
    who = f"{printable(doc['performer']):<12}"
    if doc["kind"] == "keyspace":
        return _keyspace_line(who, printable(doc["joint"]), doc["code"], doc.get("t"))
    if doc["kind"] == "label":
        t = f"{doc['t']:8.2f} s" if doc.get("t") is not None else " " * 10
        return f"{t}  {who} label  {printable(doc['label']):<18} {doc['confidence']:.2f}"
    if doc["kind"] == "match":
        near = ", ".join(
            f"{printable(m['clip'])} ({m['distance']:.2f})" for m in doc["matches"][:3]
        )
        return (
            f"{'':>10}  {who} knn    {printable(doc['knn']['label']):<18} "
            f"{doc['knn']['confidence']:.2f}  nearest: {near}"
        )
    return f"{'':>10}  {who} {printable(doc['state'])}"


class _Printer:
    def __init__(self, args: argparse.Namespace, report) -> None:
        self.args = args
        self.report = report
        self.count = 0
        self.bad = 0
        self.done = asyncio.Event()

    def show(self, doc: dict) -> None:
        if self.done.is_set():
            return
        if self.args.performer and doc["performer"] != self.args.performer:
            return
        try:
            line = json_line(doc) if self.args.json else format_document(doc)
        except Exception as exc:  # a shape the checks let through: this one lost, counted
            self.bad += 1
            self.report(f"ignored an event of {printable(doc.get('performer'))}: {exc!r:.200}")
            return
        print(line, flush=True)
        self.count += 1
        if self.args.count and self.count >= self.args.count:
            self.done.set()


async def _listen(args: argparse.Namespace) -> int:
    wire.check_prefix(args.prefix)

    def report(line: str) -> None:
        print(f"mocaprec listen: {line}", file=sys.stderr, flush=True)

    printer = _Printer(args, report)
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, printer.done.set)

    async def show_until_done(events: OscEvents | MqttEvents) -> None:
        """Print until done (``--count``, ``--seconds``, a signal); a reader that dies
        raises what killed it, so the process ends with an error, never hangs silent."""

        async def read() -> None:
            async for doc in events:
                printer.show(doc)

        reader = asyncio.create_task(read())
        waiter = asyncio.create_task(printer.done.wait())
        try:
            await asyncio.wait(
                {reader, waiter}, timeout=args.seconds, return_when=asyncio.FIRST_COMPLETED
            )
        finally:
            waiter.cancel()
            if not reader.done():
                reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await waiter
            with contextlib.suppress(asyncio.CancelledError):
                await reader  # what killed the reader, raised here

    if args.mqtt:
        address = broker_address(args)
        who = args.performer or "+"
        try:
            async with MqttEvents(address, args.prefix, who, report) as events:
                print(
                    f"mocaprec listen: subscribed to {args.prefix}/{who}/# on {address}",
                    file=sys.stderr,
                    flush=True,
                )
                await show_until_done(events)
        except (aiomqtt.MqttError, OSError) as exc:
            print(f"mocaprec: error: the MQTT broker at {address}: {exc}", file=sys.stderr)
            return 1
        return 0
    host, port = parse_address(args.osc, 9001)
    try:
        async with OscEvents(host, port, args.prefix, report) as osc:
            bound = osc.address
            print(f"mocaprec listen: OSC on {bound[0]}:{bound[1]}", file=sys.stderr, flush=True)
            await show_until_done(osc)
    except TransportError as exc:
        print(f"mocaprec: error: {exc}", file=sys.stderr)
        return 1
    return 0


async def _listen_or_fail(args: argparse.Namespace) -> int:
    """``listen``, and a reader that died of a bug as one error line and exit status 1."""
    quiet_closed_sockets(asyncio.get_running_loop())
    try:
        return await _listen(args)
    except Exception as exc:
        print(f"mocaprec: error: listen stopped: {exc!r:.300}", file=sys.stderr)
        return 1


def _cmd_serve(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="mocaprec: %(message)s"
    )
    with quick_thread_switches():  # a frame waits less behind the query thread's kernels
        return asyncio.run(_serve(args))


def _cmd_listen(args: argparse.Namespace) -> int:
    return asyncio.run(_listen_or_fail(args))


def add_commands(sub) -> None:
    p = sub.add_parser(
        "serve", help="recognize OSC/MQTT streams live and publish labels and nearest clips"
    )
    _transport_options(p.add_argument_group("transports: where frames come in and events go out"))
    mqtt_options(p)
    _session_options(p.add_argument_group("sessions: each performer's windows and frames"))
    _service_options(p.add_argument_group("the service"))
    p.set_defaults(func=_cmd_serve)

    p = sub.add_parser("listen", help="print the labels and nearest clips a service publishes")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--osc", default="127.0.0.1:9001", metavar="HOST:PORT", help="receive OSC events here"
    )
    g.add_argument("--mqtt", metavar="URL", help="subscribe at this MQTT broker instead")
    mqtt_options(p)
    p.add_argument(
        "--prefix",
        default=wire.MQTT_OUT,
        help=f"prefix of events: MQTT topics {wire.MQTT_OUT}/..., OSC addresses /{wire.MQTT_OUT}/...",
    )
    p.add_argument("--performer", metavar="NAME", help="only this performer")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--count", type=count(), metavar="N", help="stop after N events")
    p.add_argument("--seconds", type=seconds(0.01), metavar="S", help="stop after S seconds")
    p.set_defaults(func=_cmd_listen)


def _transport_options(g) -> None:
    g.add_argument(
        "--osc-in",
        default="127.0.0.1:9000",
        metavar="HOST:PORT",
        help="OSC frames in ('none': off; port 0: any)",
    )
    g.add_argument(
        "--osc-out",
        default="127.0.0.1:9001",
        metavar="HOST:PORT",
        help="OSC events out ('none': off)",
    )
    g.add_argument("--mqtt", metavar="URL", help="MQTT broker, e.g. mqtt://127.0.0.1:1883")
    for flag, default, what in (
        ("--mqtt-in", wire.MQTT_IN, f"topic prefix of frames ({wire.MQTT_IN}/<performer>/frame)"),
        ("--mqtt-out", wire.MQTT_OUT, f"topic prefix of events ({wire.MQTT_OUT}/<performer>/label ...)"),
        ("--osc-in-prefix", wire.MQTT_IN, f"OSC address prefix of frames (/{wire.MQTT_IN}/<performer>/frame)"),
        ("--osc-out-prefix", wire.MQTT_OUT, f"OSC address prefix of events (/{wire.MQTT_OUT}/...)"),
    ):  # fmt: skip
        g.add_argument(flag, default=default, metavar="PREFIX", help=what)


def _session_options(g) -> None:
    g.add_argument(
        "--window",
        type=seconds(0.25, 60),
        default=WINDOW_SECONDS,
        metavar="S",
        help=f"seconds per nearest-clip query (default {WINDOW_SECONDS:g})",
    )
    g.add_argument("--hop", type=seconds(0.01, 60), default=WINDOW_HOP, metavar="S",
                   help=f"seconds between a performer's queries (default {WINDOW_HOP:g}; performers "
                   "in turn: each its own phase within the hop)")  # fmt: skip
    top_option(g)
    mode_option(g)
    g.add_argument(
        "--fps",
        type=Number(1, MAX_FPS),
        metavar="N",
        help="senders' frame rate (default: measured)",
    )
    g.add_argument(
        "--units", default="m", help="units of incoming positions: m, cm, mm or metres per unit"
    )
    g.add_argument("--as-sent", action="store_true",
                   help="take frames as sent: no side exchange for knees bending backwards, no root motion for a capture in place")  # fmt: skip
    g.add_argument("--up", default=None, metavar="AXIS",
                   help="up axis of incoming positions (default: found from the first frames; the wire format's is +y)")  # fmt: skip
    g.add_argument(
        "--timeout",
        type=seconds(0.1, 3600),
        default=SessionSettings.timeout,
        metavar="S",
        help=f"silence before a performer is lost (default {SessionSettings.timeout:g})",
    )
    g.add_argument(
        "--hold",
        type=seconds(0, 60),
        default=SessionSettings.hold,
        metavar="S",
        help=f"seconds a joint the sender lost (NaN) keeps its last position (default "
        f"{SessionSettings.hold:g})",
    )
    g.add_argument(
        "--queue",
        type=count(1, 1_000_000),
        default=SessionSettings.queue,
        metavar="N",
        help=f"frames queued per performer (default {SessionSettings.queue:,}; past it the "
        "oldest are dropped, counted)",
    )


def _service_options(g) -> None:
    g.add_argument(
        "--library",
        metavar="LIB",
        help="clip library for nearest clips (without: rule labels only)",
    )
    g.add_argument("--max-performers", type=count(1, 100_000), default=MAX_PERFORMERS, metavar="N",
                   help=f"performers live at once; frames of more names are refused, counted (default {MAX_PERFORMERS})")  # fmt: skip
    g.add_argument(
        "--vmc-performer", default="vmc", metavar="NAME", help="performer name of VMC frames"
    )
    g.add_argument(
        "--workers",
        choices=("process", "thread"),
        default="process",
        help="where window queries run (a process keeps them off the frame path)",
    )
    g.add_argument(
        "--stats",
        type=seconds(0.1, 3600),
        nargs="?",
        const=5.0,
        metavar="S",
        help="print statistics every S seconds (5)",
    )
    g.add_argument(
        "--keyspaces",
        action="store_true",
        help="also publish each joint's keyspace changes (many messages)",
    )
    g.add_argument("--poses", type=Number(0, MAX_POSES), metavar="FPS",
                   help=f"also publish each performer's pose this many times a second, and its "
                   f"health once a second, for a board elsewhere (default 0; {POSES:g} with --board)")  # fmt: skip
    board_options(g)
    g.add_argument("--duration", type=seconds(0.01), metavar="S", help="stop after S seconds")
    g.add_argument("--json", action="store_true", help="print events as JSON lines")
    g.add_argument("--quiet", action="store_true", help="do not print events")
    g.add_argument(
        "-v", "--verbose", action="store_true", help="log connections and malformed packets"
    )
