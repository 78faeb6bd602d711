"""``mocaprec replay`` and ``mocaprec demo``."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import re
import signal
import sys
from pathlib import Path

from mocaprec.cli.board import board_options
from mocaprec.cli.demo import main_demo
from mocaprec.cli.options import Number, as_captured, broker_address, count, mqtt_options, seconds
from mocaprec.engine.errors import TransportError
from mocaprec.engine.library import clip_id
from mocaprec.engine.samples import resolve
from mocaprec.engine.session import MAX_FPS, metres_per_unit
from mocaprec.replay.player import (
    FORMS,
    OSC_ONLY,
    ReplaySettings,
    Track,
    load_clips,
    replay,
)
from mocaprec.stream import wire
from mocaprec.stream.client import MqttSender, OscSender
from mocaprec.stream.mqtt import quiet_closed_sockets
from mocaprec.stream.osc import parse_address


def performer_name(path: str) -> str:
    """A wire-safe performer name from a file name."""
    name = re.sub(r"[^A-Za-z0-9_.\-]", "-", clip_id(path))[:64]
    return name or "performer"


def _report(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


async def _replay(args: argparse.Namespace) -> int:
    quiet_closed_sockets(asyncio.get_running_loop())
    if args.mqtt and args.form in OSC_ONLY:
        _report(
            f"mocaprec: error: --form {args.form} is an OSC form; "
            "over MQTT send positions or channels"
        )
        return 2
    units = metres_per_unit(args.units) if args.units else None
    settings = ReplaySettings(
        speed=args.speed,
        loop=args.loop,
        fps=args.fps,
        form=args.form,
        start=args.start,
        end=args.end,
        units=units,
        as_captured=args.as_captured,
    )
    paths = [str(resolve(p)) for p in args.files]
    clips = load_clips(paths, settings, _report)
    if not clips:
        _report("mocaprec: error: none of the files could be played")
        return 1
    tracks = _tracks(args.performer, clips, settings)
    sink, where = _sink(args)
    try:
        await sink.open()
    except TransportError as exc:
        _report(f"mocaprec: error: {exc}")
        return 1
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    who = ", ".join(f"{t.performer} ({t.frames_per_pass} frames at {t.fps:g} fps)" for t in tracks)
    _report(f"mocaprec replay: {settings.form} to {where}: {who}")
    try:
        progresses = await replay(tracks, sink, show_progress=not args.quiet, stop=stop)
    finally:
        await sink.close()
    frames = sum(p.frames for p in progresses)
    late = sum(p.late for p in progresses)
    _report(f"mocaprec replay: sent {frames} frames, {late} late")
    return 0


def _tracks(performer: str | None, clips: list, settings: ReplaySettings) -> list[Track]:
    """One performer's playlist when ``performer`` is named; else a performer a file, named
    for it (``-2``, ``-3`` for a name that comes again)."""
    if performer:
        return [Track(performer, clips, settings)]
    names: dict[str, int] = {}
    tracks = []
    for clip in clips:
        name = performer_name(Path(clip.path).name)
        names[name] = names.get(name, 0) + 1
        if names[name] > 1:
            name = f"{name}-{names[name]}"
        tracks.append(Track(name, [clip], settings))
    return tracks


def _sink(args: argparse.Namespace) -> tuple[MqttSender | OscSender, str]:
    """The sender the options ask for, and where it sends (never the password)."""
    if args.mqtt:
        address = broker_address(args)
        binary = args.payload == "binary"
        sink = MqttSender(address, _report, binary=binary, retries=args.retries,
                          prefix=args.prefix)  # fmt: skip
        return sink, str(address)
    host, port = parse_address(args.osc, 9000)
    return OscSender(host, port, _report, prefix=args.prefix), f"{host}:{port}"


def _cmd_replay(args: argparse.Namespace) -> int:
    return asyncio.run(_replay(args))


def _cmd_demo(args: argparse.Namespace) -> int:
    return main_demo(args.speed, args if args.board else None)


def add_commands(sub) -> None:
    p = sub.add_parser("replay", help="play BVH files as live streams (OSC or MQTT)")
    p.add_argument(
        "files", nargs="+", metavar="FILES", help="BVH files (.bvh, .bvh.gz) or sample:NAME"
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--osc", default="127.0.0.1:9000", metavar="HOST:PORT", help="send OSC here (default)"
    )
    g.add_argument("--mqtt", metavar="URL", help="publish to this MQTT broker instead")
    mqtt_options(p)
    p.add_argument("--performer", metavar="NAME",
                   help="one performer playing the files in sequence (default: one per file)")  # fmt: skip
    p.add_argument(
        "--speed", type=Number(0, 1000), default=1.0, help="1 = real time; 0 = as fast as possible"
    )
    p.add_argument("--loop", action="store_true", help="start again at the end (Ctrl-C stops)")
    as_captured(p)
    p.add_argument(
        "--fps", type=Number(1, MAX_FPS), metavar="N", help="resample to N frames per second"
    )
    p.add_argument(
        "--form",
        choices=FORMS,
        default="positions",
        help="a frame as one message of its 16 joints, a message per joint (OSC only), "
        "one message in a bundle whose time tag is the capture time (OSC only), "
        "a BVH channel row, or a camera app's MediaPipe landmarks about the hips (keypoints)",
    )
    p.add_argument("--start", type=seconds(), metavar="S", help="play each file from S seconds")
    p.add_argument("--end", type=seconds(), metavar="S", help="play each file up to S seconds")
    p.add_argument(
        "--units",
        metavar="U",
        help="file units: m, cm, mm, in or metres per unit (default: guessed)",
    )
    p.add_argument(
        "--payload", choices=("json", "binary"), default="json", help="MQTT frame payload"
    )
    p.add_argument("--retries", type=count(1, 1000), default=5, help="MQTT connection attempts")
    p.add_argument(
        "--prefix",
        default=wire.MQTT_IN,
        help=f"prefix of frames: MQTT topics {wire.MQTT_IN}/..., OSC addresses /{wire.MQTT_IN}/...",
    )
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=_cmd_replay)

    p = sub.add_parser(
        "demo", help="replay shipped clips into an in-process service and print live labels"
    )
    p.add_argument(
        "--speed", type=Number(0.01, 1000), default=1.0, help="playback rate (2 = twice as fast)"
    )
    board_options(p)
    p.set_defaults(func=_cmd_demo)
