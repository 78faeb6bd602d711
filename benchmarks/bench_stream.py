"""Sustained streaming into one service, against the bare transports, in one run.

Run from the project root (needs mosquitto for the MQTT rows)::

    python benchmarks/bench_stream.py          # table, and benchmarks/results/bench_stream.json

For OSC over loopback and MQTT through a local mosquitto, with 1, 8 and 32
performers each sending a real walk at 120 fps from a separate process
(paced, so the offered load is the same in every row):

* mocaprec: ``Service`` with the shipped demo library (rule labels, and a
  cascade query of the last 2 s every 0.5 s per performer, each at its own
  phase within the 0.5 s): frames in,
  dropped (our queues, the kernel's, or never delivered), p50/p99 latency from
  a frame's arrival to the label event it triggers (every label event,
  repeats included) and from a window's last frame to its match event, CPU
  seconds per frame of the whole process and of our per-frame work (decode
  excluded: the recognizer's own time turning queued frames into labels and
  queries).
* baseline: a bare python-osc ``AsyncIOOSCUDPServer`` with a dispatcher that
  only counts, and a bare aiomqtt subscriber that only counts, fed by the same
  sender: their CPU seconds per frame is the cost of the transport alone.

The ratio ``work / bare`` is what mocaprec's per-frame work costs relative to
receiving the frame at all. Each row runs ``--trials`` times (3), ours and the
bare receiver in turn; the row shown is the trial of the median ratio, and the
JSON lists every trial's ratio.

``--form keypoints`` sends the walk as a camera app would send MediaPipe's 33
world landmarks (the wire's keypoints form, ``mocaprec.replay.player.landmarks``),
which the service decodes into the 16 joints (decode is in "whole", not in
"work"); its JSON goes to ``results/bench_stream_keypoints.json``.

``--boards N`` turns poses on (30 a second a performer, as ``serve --board``) and opens
a board fed by the service with N pages reading it (WebSocket clients that read every
update): the rows then say what the board costs the service (``cpu_us_per_frame`` against a
run without) and whether a frame is dropped; into ``results/bench_stream_boards.json``.

``--library LIB`` serves another library instead of the demo's (opened as ``serve`` opens
it, with its index where it has one, so that a large one is searched ``indexed``), with
``--workers thread`` to keep a large library out of a worker process's copy; only the rows
are run then (the decode and in-process figures are the demo's), into
``results/bench_stream_<LIB's stem>.json``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _live import Mosquitto, start_sender  # noqa: E402

from mocaprec.cli.demo import demo_library_path  # noqa: E402
from mocaprec.engine.index import open_library  # noqa: E402
from mocaprec.engine.library import load_library  # noqa: E402
from mocaprec.engine.retrieval import default_mode  # noqa: E402
from mocaprec.engine.session import SessionSettings  # noqa: E402
from mocaprec.stream.recognizer import LabelEvent, MatchEvent, quick_thread_switches  # noqa: E402
from mocaprec.stream.service import Service, ServiceSettings  # noqa: E402

#: what the sender sends (``--form``): "frame" or "keypoints"
FORM = "frame"
#: poses a second a performer with ``--boards`` (as ``serve --board`` publishes them)
BOARD_POSES = 30.0


def cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)) * 1e3, 3) if values else None


async def wait_sender(proc) -> dict:
    while proc.poll() is None:
        await asyncio.sleep(0.05)
    return json.loads(proc.stdout.read())


async def pages(url: str, n: int, counts: list[int]) -> None:
    """``n`` board pages as WebSocket clients that read every update (counted in ``counts``)."""
    import aiohttp

    async with aiohttp.ClientSession() as http:

        async def page(k: int) -> None:
            async with http.ws_connect(url + "ws", max_msg_size=0) as ws:
                async for _ in ws:
                    counts[k] += 1

        await asyncio.gather(*(page(k) for k in range(n)))


async def run_mocaprec(
    transport: str, performers: int, fps: float, seconds: float, broker, lib, workers: str,
    boards: int = 0,
) -> dict:  # fmt: skip
    settings = ServiceSettings(
        osc_in=("127.0.0.1", 0) if transport == "osc" else None,
        osc_out=None,
        mqtt=broker.url if transport == "mqtt" else None,
    )
    label_lat: list[float] = []
    steady_lat: list[float] = []  # after each performer's first second (sessions starting up)
    match_lat: list[float] = []
    session = SessionSettings(poses=BOARD_POSES) if boards else None
    async with Service(lib, settings, session, workers=workers) as svc, _board(svc, boards) as seen:
        if svc.mqtt is not None:
            await asyncio.wait_for(svc.mqtt.connected.wait(), 10)
        events = svc.recognizer.events(maxsize=100000)

        async def collect() -> None:
            async for e in events:
                now = time.perf_counter()
                if isinstance(e, LabelEvent):
                    label_lat.append(now - e.arrived)
                    if e.t >= 1.0:
                        steady_lat.append(now - e.arrived)
                elif isinstance(e, MatchEvent):
                    match_lat.append(now - e.arrived)

        collector = asyncio.create_task(collect())
        target = ("127.0.0.1", svc.osc_port) if transport == "osc" else ("127.0.0.1", broker.port)
        c0, w0 = cpu(), svc.recognizer.work_seconds
        sender = start_sender(transport, target, performers, fps, seconds, FORM)
        sent = await wait_sender(sender)
        await asyncio.sleep(1.0)  # drain
        c1, w1 = cpu(), svc.recognizer.work_seconds
        snap = svc.snapshot()
    collector.cancel()
    perf = snap["performers"].values()
    frames_in = sum(p["frames_in"] for p in perf)
    processed = sum(p.get("frames", 0) for p in perf)
    kernel = (snap.get("osc") or {}).get("kernel_drops") or 0
    queries = sum(p["queries"] for p in perf)
    skipped = sum(p["queries_skipped"] for p in perf)
    return {
        "sent": sent["sent"],
        "sender_late_ticks": sent["late_ticks"],
        "frames_in": frames_in,
        "processed": processed,
        "dropped_queue": sum(p["dropped_queue"] for p in perf),
        "dropped_kernel": kernel,
        "lost": sent["sent"] - frames_in,
        "malformed": snap["malformed"],
        "frames_per_second": round(processed / seconds, 1),
        "label_ms": {"p50": pct(label_lat, 50), "p99": pct(label_lat, 99), "n": len(label_lat)},
        "label_ms_steady": {
            "p50": pct(steady_lat, 50),
            "p99": pct(steady_lat, 99),
            "n": len(steady_lat),
        },
        "match_ms": {"p50": pct(match_lat, 50), "p99": pct(match_lat, 99), "n": len(match_lat)},
        "queries": queries,
        "queries_skipped": skipped,
        "cpu_us_per_frame": round((c1 - c0) / max(processed, 1) * 1e6, 2),
        "work_us_per_frame": round((w1 - w0) / max(processed, 1) * 1e6, 2),
        **({"boards": boards, "board_updates_read": seen} if boards else {}),
        "events_dropped": snap["events_dropped"],
    }


@contextlib.asynccontextmanager
async def _board(svc, boards: int):
    """With ``boards``: a board fed by the service as ``serve --board`` feeds it, and that
    many pages reading it (yields the updates each page read); else nothing."""
    if not boards:
        yield None
        return
    from mocaprec.board import board_document, feed
    from mocaprec.board.server import Board
    from mocaprec.board.state import BoardState

    state = BoardState()
    docs = (board_document(e) async for e in svc.recognizer.events(maxsize=100000))
    counts = [0] * boards
    async with Board(state, port=0) as board:
        feeder = asyncio.create_task(feed(state, docs))
        readers = asyncio.create_task(pages(board.url, boards, counts))
        try:
            yield counts
        finally:
            readers.cancel()
            feeder.cancel()
            await asyncio.gather(readers, feeder, return_exceptions=True)


async def run_bare(transport: str, performers: int, fps: float, seconds: float, broker) -> dict:
    count = 0
    if transport == "osc":
        from pythonosc.dispatcher import Dispatcher
        from pythonosc.osc_server import AsyncIOOSCUDPServer

        def handler(address, *args) -> None:
            nonlocal count
            count += 1

        d = Dispatcher()
        d.map("/mocap/v1/*", handler)
        server = AsyncIOOSCUDPServer(("127.0.0.1", 0), d, asyncio.get_running_loop())
        transport_, _ = await server.create_serve_endpoint()
        target = transport_.get_extra_info("sockname")
        c0 = cpu()
        sender = start_sender("osc", target, performers, fps, seconds, FORM)
        sent = await wait_sender(sender)
        await asyncio.sleep(1.0)
        c1 = cpu()
        transport_.close()
    else:
        import aiomqtt

        from mocaprec.stream.mqtt import BrokerAddress, client

        async with client(BrokerAddress.parse(broker.url)) as c:
            kind = "keypoints/+" if FORM == "keypoints" else "frame"
            await c.subscribe(f"mocap/v1/+/{kind}", qos=0)

            async def read() -> None:
                nonlocal count
                async for _ in c.messages:
                    count += 1

            reader = asyncio.create_task(read())
            c0 = cpu()
            sender = start_sender(
                "mqtt", ("127.0.0.1", broker.port), performers, fps, seconds, FORM
            )
            sent = await wait_sender(sender)
            await asyncio.sleep(1.0)
            c1 = cpu()
            reader.cancel()
            _ = aiomqtt
    return {
        "sent": sent["sent"],
        "received": count,
        "lost": sent["sent"] - count,
        "cpu_us_per_frame": round((c1 - c0) / max(count, 1) * 1e6, 2),
    }


def decode_costs(n: int = 20000) -> dict:
    """µs to decode one frame message: our fast path vs python-osc's parser, same datagram;
    and our bundle-timed frame (split from its bundle, then decoded)."""
    from pythonosc.osc_message import OscMessage

    from mocaprec.engine.bvh import load_bvh
    from mocaprec.engine.samples import sample_path
    from mocaprec.replay.player import ReplaySettings, prepare
    from mocaprec.stream import wire

    frame = prepare(load_bvh(sample_path("walk")), ReplaySettings()).frames[10]
    data = wire.encode_frame("p00", 1.0, 10, frame)
    timed = wire.encode_timed_frame("p00", 1.797e9, 10, frame)

    def decode_timed():
        (message, timetag), *_ = wire.split_timed(timed)[0]
        return wire.decode_osc_message(message, timetag=timetag)

    out = {}
    for name, fn in (
        ("mocaprec", lambda: wire.decode_osc_message(data)),
        ("python-osc", lambda: OscMessage(data).params),
        ("mocaprec, bundle-timed", decode_timed),
    ):
        best = 1e9
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best = min(best, time.perf_counter() - t0)
        out[name] = round(best / n * 1e6, 2)
    out["ratio"] = round(out["python-osc"] / out["mocaprec"], 1)
    return out


async def in_process_work(performers: int = 32, frames: int = 600) -> dict:
    """Our per-frame work with no sockets and no other process: frames fed straight in,
    a frame of every performer per processing call, or (as datagrams arrive live) one;
    and the first again at the stream's pace, a tick of frames every 1/120 s with the
    process idle in between, as it is live."""
    from mocaprec.engine.bvh import load_bvh
    from mocaprec.engine.samples import sample_path
    from mocaprec.replay.player import ReplaySettings, prepare
    from mocaprec.stream.recognizer import Recognizer
    from mocaprec.stream.wire import Frame

    walk = prepare(load_bvh(sample_path("walk")), ReplaySettings(fps=120)).frames
    out = {}
    for name, lib, each, paced in (
        ("rules only", None, False, False),
        ("with the demo library", load_library(demo_library_path()), False, False),
        ("rules only, one frame per call", None, True, False),
        ("rules only, paced at 120 ticks a second", None, False, True),
    ):
        async with Recognizer(lib) as rec:
            for i in range(frames):
                if i == 20:
                    w0 = rec.work_seconds
                for k in range(performers):
                    rec.feed(Frame(f"p{k}", i / 120, i, walk[i % len(walk)]))
                    if each:
                        rec._process_all()
                rec._process_all()
                if paced:
                    time.sleep(1 / 120)  # the loop idles between ticks, as live
            out[name] = round((rec.work_seconds - w0) / ((frames - 20) * performers) * 1e6, 2)
    return out


async def main_async(args) -> dict:
    rows = []
    lib = open_library(args.library) if args.library else load_library(demo_library_path())
    with Mosquitto() as broker:
        for transport in args.transports.split(","):
            for n in [int(x) for x in args.performers.split(",")]:
                # the two take turns, `trials` times: this host's speed wanders by a third
                # within minutes, and one pair of runs can land on either side of a goal
                trials = []
                for _ in range(args.trials):
                    ours = await run_mocaprec(
                        transport, n, args.fps, args.seconds, broker, lib, args.workers,
                        args.boards,
                    )  # fmt: skip
                    bare = await run_bare(transport, n, args.fps, args.seconds, broker)
                    plain = None
                    if args.boards:  # the same service without poses nor a board, in turn
                        plain = await run_mocaprec(
                            transport, n, args.fps, args.seconds, broker, lib, args.workers
                        )
                    ratio = round(ours["work_us_per_frame"] / bare["cpu_us_per_frame"], 3)
                    trials.append((ratio, ours, bare, plain))
                ratio, ours, bare, plain = sorted(trials, key=lambda x: x[0])[len(trials) // 2]
                row = {"transport": transport, "performers": n, "fps": args.fps, "mocaprec": ours, "bare": bare,
                       "work_over_bare": ratio, "work_over_bare_trials": [t[0] for t in trials]}  # fmt: skip
                if plain is not None:
                    row["without_boards"] = plain
                    extra = ours["cpu_us_per_frame"] - plain["cpu_us_per_frame"]
                    # the boards' share of a core: their CPU a frame times the frames a second
                    row["boards_core_share"] = round(extra * 1e-6 * ours["frames_per_second"], 4)
                rows.append(row)
                print(format_row(row), flush=True)
    served = {"clips": len(lib), "mode": default_mode(lib), "workers": args.workers}
    if args.library:
        return {"rows": rows, "library": {"path": args.library} | served}
    decode = decode_costs()
    print(
        f"decode one frame message: mocaprec {decode['mocaprec']} us, "
        f"python-osc {decode['python-osc']} us ({decode['ratio']}x); "
        f"mocaprec's bundle-timed frame, bundle and message, {decode['mocaprec, bundle-timed']} us"
    )
    alone = await in_process_work()
    print(f"per-frame work without sockets (32 performers, us): {alone}")
    return {"rows": rows, "library": {"path": "demo"} | served, "decode_us": decode,
            "work_us_without_sockets": alone}  # fmt: skip


HEADER = (
    "transport performers  offered/s  processed/s  dropped  label p50/p99 ms (steady p99)  "
    "match p50/p99 ms  work us/frame  bare us/frame  work/bare (median of the trials)"
)


def format_row(r: dict) -> str:
    m, b = r["mocaprec"], r["bare"]
    dropped = _dropped(m)
    # a percentile of no events (a run too short for a match, or for a steady label) is None
    label, steady, match = ({k: "-" if v is None else v for k, v in m[key].items()}
                            for key in ("label_ms", "label_ms_steady", "match_ms"))  # fmt: skip
    return (
        f"{r['transport']:<9} {r['performers']:>10} {r['performers'] * r['fps']:>10.0f} "
        f"{m['frames_per_second']:>12.1f} {dropped:>8}  "
        f"{label['p50']:>6}/{label['p99']:<7} ({steady['p99']:>6})     "
        f"{match['p50']:>6}/{match['p99']:<8}  "
        f"{m['work_us_per_frame']:>13} {b['cpu_us_per_frame']:>14} {r['work_over_bare']:>10}"
        f"  (trials {', '.join(f'{x:.3f}' for x in r['work_over_bare_trials'])})"
    )


def _dropped(m: dict) -> int:
    return m["dropped_queue"] + m["dropped_kernel"] + max(m["lost"] - m["dropped_kernel"], 0)


def markdown_table(doc: dict) -> str:
    """The docs' table of a run (``<!-- table: bench_stream -->``), a row per transport and
    performer count."""
    lines = [
        "| transport | performers × 120 fps | frames/s processed | dropped | frame → label p50 / "
        "p99 ms (p99 after each performer's first second) | window → match p50 / p99 ms | "
        "work / whole / bare µs per frame | work / bare (each trial) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in doc["rows"]:
        m, label = r["mocaprec"], r["mocaprec"]["label_ms"]
        trials = ", ".join(f"{x:.0%}" for x in r["work_over_bare_trials"])
        lines.append(
            f"| {r['transport'].upper()} | {r['performers']} | {m['frames_per_second']:,.0f} | "
            f"{_dropped(m)} | {label['p50']:.2f} / {label['p99']:.2f} "
            f"({m['label_ms_steady']['p99']:.2f}) | {m['match_ms']['p50']:.1f} / "
            f"{m['match_ms']['p99']:.1f} | {m['work_us_per_frame']:.1f} / "
            f"{m['cpu_us_per_frame']:.0f} / {r['bare']['cpu_us_per_frame']:.0f} | "
            f"{r['work_over_bare']:.1%} ({trials}) |"
        )
    return "\n".join(lines)


def _share_verdict(share: float, goal: float = 0.25) -> str:
    if share < goal:
        return f"goal {goal:.0%}: met"
    return f"goal {goal:.0%}: missed by {(share - goal) * 100:.1f} points"


def frame_figures(report: dict) -> dict[str, str]:
    """The figures the docs quote of the frame form's run (``bench_stream.json``)."""
    rows = {r["transport"]: r for r in report["rows"] if r["performers"] == 32}
    osc = rows["osc"]
    spans = [max(r["work_over_bare_trials"]) - min(r["work_over_bare_trials"])
             for r in report["rows"]]  # fmt: skip
    fed = report["work_us_without_sockets"]
    out = {
        "drops": f"{sum(_dropped(r['mocaprec']) for r in rows.values())}",
        "trials_span": f"{max(spans) * 100:.0f}",
        "osc_trials": ", ".join(f"{x * 100:.0f}" for x in osc["work_over_bare_trials"]),
        "decode_us": f"{report['decode_us']['mocaprec']:.2f}",
        "decode_python_osc_us": f"{report['decode_us']['python-osc']:.2f}",
        "decode_bundle_us": f"{report['decode_us']['mocaprec, bundle-timed']:.2f}",
        "fed_us": f"{fed['rules only']:.2f}",
        "fed_library_us": f"{fed['with the demo library']:.2f}",
        "fed_single_us": f"{fed['rules only, one frame per call']:.2f}",
        "fed_paced_us": f"{fed['rules only, paced at 120 ticks a second']:.2f}",
        "skipped": f"{sum(r['mocaprec']['queries_skipped'] for r in report['rows'])}",
    }
    for name, r in rows.items():
        m = r["mocaprec"]
        out |= {
            f"{name}_label_p99": f"{m['label_ms']['p99']:.1f}",
            f"{name}_match_p50": f"{m['match_ms']['p50']:.1f}",
            f"{name}_match_p99": f"{m['match_ms']['p99']:.1f}",
            f"{name}_work_share": f"{r['work_over_bare']:.1%}".replace("%", " %"),
            f"{name}_work_verdict": _share_verdict(r["work_over_bare"]),
            f"{name}_work_us": f"{m['work_us_per_frame']:.1f}",
        }
    return out


def library_figures(report: dict) -> dict[str, str]:
    """The figures the docs quote of a run with another library (``big_``), at 32 performers:
    against the live targets for a large library (no drops, no query skipped, window → match
    p99 ≤ 100 ms)."""
    out = {"big_clips": f"{report['library']['clips']:,}"}
    for r in report["rows"]:
        if r["performers"] != 32:
            continue
        m, name = r["mocaprec"], f"big_{r['transport']}"
        out |= {
            f"{name}_drops": f"{_dropped(m)}",
            f"{name}_skipped": f"{m['queries_skipped']}",
            f"{name}_queries": f"{m['queries'] + m['queries_skipped']}",
            f"{name}_match_p50": f"{m['match_ms']['p50']:.0f}",
            f"{name}_match_p99": f"{m['match_ms']['p99']:.0f}",
            f"{name}_label_p99": f"{m['label_ms']['p99']:.1f}",
            f"{name}_cpu_us": f"{m['cpu_us_per_frame']:.0f}",
            f"{name}_bare_us": f"{r['bare']['cpu_us_per_frame']:.0f}",
            f"{name}_cores": f"{m['cpu_us_per_frame'] * m['frames_per_second'] / 1e6:.2f}",
        }
    return out


def board_figures(one: dict, three: dict) -> dict[str, str]:
    """The board's cost (``board_``): one board at 32 performers, three at 100."""
    r1, r3 = one["rows"][0], three["rows"][0]
    return {
        "board_core_share": f"{r1['boards_core_share']:.1%}".replace("%", " %"),
        "board_dropped": str(_dropped(r1["mocaprec"])),
        "board_frames": f"{r1['mocaprec']['processed']:,.0f}",
        "board_cpu_us": f"{r1['mocaprec']['cpu_us_per_frame']:.0f}",
        "board_cpu_us_without": f"{r1['without_boards']['cpu_us_per_frame']:.0f}",
        "board_work_us": f"{r1['mocaprec']['work_us_per_frame'] - r1['without_boards']['work_us_per_frame']:.0f}",
        "boards3_frames": f"{r3['mocaprec']['processed']:,.0f}",
        "boards3_dropped": str(_dropped(r3["mocaprec"])),
        "boards3_core_share": f"{r3['boards_core_share']:.1%}".replace("%", " %"),
    }


def figures(load) -> dict[str, str]:
    """The figures the docs quote of the frame form's run (``bench_stream.json``) and of the
    keypoints form's (``bench_stream_keypoints.json``, ``kp_``): ``{{bench_stream:NAME}}``."""
    report, frame_form = load("bench_stream_keypoints"), load("bench_stream")
    rows = {r["transport"]: r for r in report["rows"] if r["performers"] == 32}
    osc, mqtt = rows["osc"], rows["mqtt"]
    m_osc, m_mqtt = osc["mocaprec"], mqtt["mocaprec"]
    big = library_figures(load("bench_stream_scale_1m"))
    return (
        frame_figures(frame_form)
        | big
        | board_figures(load("bench_stream_board1"), load("bench_stream_boards"))
        | {
            "kp_decode_us": f"{report['decode_us']['mocaprec']:.1f}",
            "frame_decode_us": f"{frame_form['decode_us']['mocaprec']:.1f}",
            "kp_label_p99_osc": f"{m_osc['label_ms']['p99']:.2f}",
            "kp_label_p99_mqtt": f"{m_mqtt['label_ms']['p99']:.2f}",
            "kp_match_p50_osc": f"{m_osc['match_ms']['p50']:.1f}",
            "kp_match_p50_mqtt": f"{m_mqtt['match_ms']['p50']:.1f}",
            "kp_cpu_osc": f"{m_osc['cpu_us_per_frame']:.0f}",
            "kp_cpu_bare_osc": f"{osc['bare']['cpu_us_per_frame']:.0f}",
            "kp_cpu_mqtt": f"{m_mqtt['cpu_us_per_frame']:.0f}",
            "kp_cpu_bare_mqtt": f"{mqtt['bare']['cpu_us_per_frame']:.0f}",
            "kp_work_osc": f"{m_osc['work_us_per_frame']:.1f}",
            "kp_work_mqtt": f"{m_mqtt['work_us_per_frame']:.1f}",
            "kp_work_share_osc": f"{osc['work_over_bare']:.0%}".replace("%", " %"),
            "kp_work_share_mqtt": f"{mqtt['work_over_bare']:.0%}".replace("%", " %"),
            "kp_drops": f"{sum(r['mocaprec']['dropped_queue'] + r['mocaprec']['dropped_kernel'] for r in rows.values())}",
        }
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--fps", type=float, default=120.0)
    ap.add_argument("--performers", default="1,8,32")
    ap.add_argument("--transports", default="osc,mqtt")
    ap.add_argument(
        "--trials",
        type=int,
        default=3,
        help="runs of each row, ours and bare in turn (median kept)",
    )
    ap.add_argument(
        "--form",
        choices=("frame", "keypoints"),
        default="frame",
        help="what the sender sends: frames of the 16 joints, or the walk as MediaPipe's 33 "
        "landmarks a message (the keypoints form, decoded into joints by the service)",
    )
    ap.add_argument("--library", help="serve this library instead of the demo's (rows only)")
    ap.add_argument("--workers", choices=("process", "thread"), default="process")
    ap.add_argument("--boards", type=int, default=0,
                    help="board pages open (poses on): the board's cost; into "
                    "results/bench_stream_boards.json")  # fmt: skip
    ap.add_argument("--out", default=None, help="default: results/bench_stream[_keypoints].json")
    args = ap.parse_args()
    global FORM
    FORM = args.form
    if args.out is None and args.library:
        args.out = str(
            ROOT / "benchmarks" / "results" / f"bench_stream_{Path(args.library).stem}.json"
        )
    elif args.out is None and args.boards:
        args.out = str(ROOT / "benchmarks" / "results" / "bench_stream_boards.json")
    elif args.out is None:
        name = "bench_stream.json" if args.form == "frame" else "bench_stream_keypoints.json"
        args.out = str(ROOT / "benchmarks" / "results" / name)
    print(HEADER)
    with quick_thread_switches():  # as `mocaprec serve` does
        doc = asyncio.run(main_async(args))
    doc["machine"] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpus": __import__("os").cpu_count(),
    }
    doc["command"] = "python benchmarks/bench_stream.py " + " ".join(sys.argv[1:])
    doc["targets"] = targets(doc["rows"])
    for t in doc["targets"]:
        print(f"target {t['target']}: {'met' if t['met'] else 'MISSED'} ({t['value']})")
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"written to {args.out}")


def targets(rows: list[dict]) -> list[dict]:
    out = []
    for r in rows:
        if r["performers"] != 32:
            continue
        m = r["mocaprec"]
        dropped = m["dropped_queue"] + max(m["lost"], 0)
        out.append(
            {
                "target": f"{r['transport']}: 32 performers at 120 fps with no drops",
                "met": dropped == 0,
                "value": f"{dropped} dropped of {m['sent']}",
            }
        )
        out.append(
            {
                "target": f"{r['transport']}: p99 frame-to-label under 10 ms",
                "met": (m["label_ms"]["p99"] or 1e9) < 10,
                "value": f"{m['label_ms']['p99']} ms over all label events, {m['label_ms_steady']['p99']} ms after each performer's first second",
            }
        )
        out.append(
            {
                "target": f"{r['transport']}: per-frame work under 25% of the bare transport's",
                "met": r["work_over_bare"] < 0.25,
                "value": f"{r['work_over_bare']:.0%} (median of {len(r['work_over_bare_trials'])} trials: "
                + ", ".join(f"{x:.0%}" for x in r["work_over_bare_trials"])
                + ")",
            }
        )
    return out


if __name__ == "__main__":
    main()
