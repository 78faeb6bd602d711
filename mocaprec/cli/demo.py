"""``mocaprec demo``: the service and a replay of shipped clips, in one process, on loopback OSC.

The library (``engine/samples/demo.lib``) holds 2-second segments of
Bandai Namco clips of *other* performers' sessions than the clips played
(the played clips are the "normal" style; the library has the active,
elderly and exhausted styles), so what the demo shows is recognition of
motion it has not seen. ``engine/samples/README.md`` gives the command that
rebuilt it.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

from mocaprec.engine.bvh import load_bvh
from mocaprec.engine.library import load_library
from mocaprec.engine.samples import library_path, sample_path
from mocaprec.engine.session import SessionSettings
from mocaprec.replay.player import ReplaySettings, Track, prepare, replay
from mocaprec.stream.client import OscSender
from mocaprec.stream.recognizer import LabelEvent, MatchEvent, quick_thread_switches
from mocaprec.stream.service import Service, ServiceSettings

PLAYLIST = ("walk", "run", "run-2", "wave-both-hands")
EXPECTED = {"walk": "walk", "run": "run", "run-2": "run", "wave-both-hands": "wave-both-hands"}
PERFORMER = "demo"
#: the demo's session: the live windows' defaults (mocaprec.engine.windows), top 3 clips
DEMO_SESSION = SessionSettings(top=3)
#: poses a second the demo's service sends its board
POSES = 30.0


def demo_library_path() -> Path:
    return library_path("demo")


@dataclass
class Segment:
    """One played clip and what was recognized while it played (capture seconds)."""

    name: str
    start: float
    end: float
    labels: Counter[str] = field(default_factory=Counter)  # rule label -> seconds (floats)
    knn: Counter = field(default_factory=Counter)  # kNN label -> windows

    @property
    def expected(self) -> str:
        return EXPECTED.get(self.name, self.name)

    def top(self, counter: Counter) -> str:
        return counter.most_common(1)[0][0] if counter else "-"

    def share(self, counter: Counter, label: str) -> float:
        total = sum(counter.values())
        return counter[label] / total if total else 0.0


@dataclass
class DemoResult:
    segments: list[Segment]
    lines: list[str]

    def document(self) -> dict:
        return {
            "segments": [
                {
                    "played": s.name,
                    "start": round(s.start, 3),
                    "end": round(s.end, 3),
                    "rules": dict(s.labels),
                    "knn": dict(s.knn),
                    "rules_top": s.top(s.labels),
                    "knn_top": s.top(s.knn),
                }
                for s in self.segments
            ]
        }


def _attribute(segments: list[Segment], timeline: list[tuple[float, str]], end: float) -> None:
    """Seconds of each rule label inside each segment."""
    for (t0, label), nxt in zip(timeline, [*timeline[1:], (end, "")], strict=True):
        t1 = nxt[0]
        for s in segments:
            overlap = min(t1, s.end) - max(t0, s.start)
            if overlap > 0:
                s.labels[label] += overlap  # type: ignore[assignment]  # seconds


def summary(segments: list[Segment]) -> list[str]:
    lines = [
        "",
        "played             from      to   rules said (share of time)   library said (share of windows)",
    ]
    for s in segments:
        r = s.top(s.labels)
        k = s.top(s.knn)
        lines.append(
            f"{s.name:<16} {s.start:6.2f} {s.end:7.2f}   {r:<18} {s.share(s.labels, r):4.0%}      "
            f"{k:<18} {s.share(s.knn, k):4.0%} of {sum(s.knn.values())}"
        )
    return lines


async def run_demo(speed: float = 1.0, out=None, board=None) -> DemoResult:
    """Play :data:`PLAYLIST` into an in-process service; print events as they change; summarise.
    ``board``: the options of ``--board`` (the board served beside it, until Ctrl-C)."""
    write = out or (lambda line: print(line, flush=True))
    library = load_library(demo_library_path())
    settings = ReplaySettings(speed=speed)
    clips = [prepare(load_bvh(sample_path(n)), settings) for n in PLAYLIST]
    track = Track(PERFORMER, clips, settings)
    starts = []
    t = 0.0
    for name, clip in zip(PLAYLIST, clips, strict=True):
        starts.append(Segment(name, t, t + clip.duration))
        t += clip.duration
    segments = starts
    lines: list[str] = []

    def say(line: str) -> None:
        lines.append(line)
        write(line)

    say(
        f"mocaprec demo: {len(library)} library segments; playing {', then '.join(PLAYLIST)} ({t:.1f} s)"
    )
    timeline: list[tuple[float, str]] = []
    session = replace(DEMO_SESSION, poses=POSES) if board else DEMO_SESSION
    service = Service(library, ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=None), session)
    async with service as svc, await _board(svc, board, library, say):
        events = svc.recognizer.events()
        say(
            f"  service listening on 127.0.0.1:{svc.osc_port} (OSC); replaying as performer '{PERFORMER}'"
        )
        printer = asyncio.create_task(_show(events, segments, timeline, say))
        assert svc.osc_port is not None  # the demo opens an OSC input
        sink = await OscSender("127.0.0.1", svc.osc_port, lambda m: say(m)).open()
        try:
            await replay([track], sink, show_progress=False)
            await svc.recognizer.settled()  # the last window's query answered
            if board:
                await _until_interrupted(say)
        finally:
            await sink.close()
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(printer, 2)
    _attribute(segments, sorted(timeline), t)
    for line in summary(segments):
        say(line)
    return DemoResult(segments, lines)


async def _show(events, segments: list[Segment], timeline: list, say) -> None:
    """Say each rule label that changed and each library label or nearest clip that changed;
    count the library's labels by the clip played at each window's middle."""
    last_knn = None
    async for e in events:
        if isinstance(e, LabelEvent) and not e.repeat:
            timeline.append((e.t, e.label))
            say(f"  {e.t:6.2f} s  rules   {e.label:<18} ({e.confidence:.2f})")
        elif isinstance(e, MatchEvent):
            knn = e.label
            mid = e.t - DEMO_SESSION.window / 2  # the window's middle
            for s in segments:
                if s.start <= mid < s.end:
                    s.knn[knn] += 1
            nearest = e.nearest[0] if e.nearest else None
            key = (knn, nearest.clip if nearest else None)
            if key != last_knn:
                last_knn = key
                near = f"nearest {nearest.clip} ({nearest.distance:.2f})" if nearest else ""
                say(f"  {e.t:6.2f} s  library {knn:<18} ({e.confidence:.2f})  {near}")


async def _board(svc: Service, board, library, say):
    """The board of ``demo --board``, fed by the demo's service (an empty context without)."""
    if not board:
        return contextlib.nullcontext()
    from mocaprec.board import board_document
    from mocaprec.cli.board import open_board

    docs = (board_document(e) async for e in svc.recognizer.events())
    return await open_board(board, docs, library, demo_library_path(), lambda: "in the demo", say)


async def _until_interrupted(say) -> None:
    """The board stays up after the playlist (its nearest clips still play) until Ctrl-C."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    say("  played; the board stays up until Ctrl-C")
    await stop.wait()


def main_demo(speed: float = 1.0, board=None) -> int:
    try:
        with quick_thread_switches():  # as `mocaprec serve` does
            asyncio.run(run_demo(speed, board=board))
    except KeyboardInterrupt:  # pragma: no cover
        print("", file=sys.stderr)
        return 130
    return 0
