"""Hostile and careless senders (issue 26): a session or the service fed what breaks it,
with a good performer streaming beside the attacker whose labels must keep coming.

Each test was checked to fail (or hang, bounded by its timeout) without its fix.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime
import getpass
import gzip
import ipaddress
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

import aiomqtt
import numpy as np
import pytest
from test_cli_stream import MOCAPREC, ready_line, start
from test_service import TIMEOUT, Inbox, frames_in, inbox, processed

from mocaprec.engine.clip import load_clip
from mocaprec.engine.library import load_library
from mocaprec.engine.samples import sample_path
from mocaprec.engine.session import (
    MAX_FPS,
    REANCHOR,
    LabelChange,
    Session,
    SessionSettings,
    WindowQuery,
)
from mocaprec.stream import wire
from mocaprec.stream.clock import SteppedClock
from mocaprec.stream.service import Service, ServiceSettings

from conftest import _wait_for_port as wait_for_port
from conftest import find_mosquitto, free_port, until, until_sync

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def walk() -> np.ndarray:
    """The sample walk's model positions in metres (273 frames at 30 fps)."""
    return load_clip(sample_path("walk")).model_positions * 0.01


def looped(frames: np.ndarray, n: int) -> np.ndarray:
    """``n`` frames of a clip played again and again, each time on from where it ended."""
    step = frames[-1, 0] - frames[0, 0]
    step[1] = 0.0  # along the floor
    i = np.arange(n)
    return frames[i % len(frames)] + (i // len(frames))[:, None, None] * step


def kinds(out: list) -> tuple[list[LabelChange], list[WindowQuery]]:
    return (
        [o for o in out if isinstance(o, LabelChange)],
        [o for o in out if isinstance(o, WindowQuery)],
    )


# --- 1. a clock in nanoseconds ----------------------------------------------------------------


@pytest.mark.timeout(20)
def test_a_clock_in_nanoseconds_does_not_hang_a_session(walk):
    """``float(time.time_ns())``: the hop is below the float spacing of such a time, and the
    window queries were stepped to in a loop that then never ended."""
    s = Session("ns")
    t0 = float(time.time_ns())
    out = []
    for i, frame in enumerate(walk[:120]):
        out.extend(s.push(t0 + i * 1e9 / 30, i, frame))  # nanoseconds, 30 fps
    assert s.counts["frames"] + s.counts["glitch"] <= 120
    # the same frames with the clock in seconds from a Unix time: recognized as ever
    s = Session("unix")
    t0 = time.time()
    out = [o for i, f in enumerate(walk) for o in s.push(t0 + i / 30, i, f)]
    labels, windows = kinds(out)
    assert labels[-1].label == "walk" and len(windows) >= 10


def test_window_queries_come_every_hop_however_large_the_capture_time(walk):
    """The queries are due every hop from the first, computed: the same windows whether the
    clock starts at 0 or at 10^9 s (a Unix time)."""
    frames = looped(walk, 600)

    def windows(t0: float) -> list[int]:
        s = Session("w")
        return [
            w.first_frame for i, f in enumerate(frames) for w in kinds(s.push(t0 + i / 30, i, f))[1]
        ]

    at_zero = windows(0.0)
    assert len(at_zero) == pytest.approx((600 - 60) / 15, abs=1)
    assert windows(1.7e9) == at_zero


def test_a_rate_faster_than_the_cap_is_refused_not_allocated(walk):
    """Frames a nanosecond apart would size the window rings at 2e9 frames."""
    s = Session("fast")
    for i, frame in enumerate(walk[:40]):
        s.push(i * 1e-9, i, frame)
    assert s.body is None and s.counts["rate"] >= 2
    assert MAX_FPS > 30  # the sample walk at 30 fps is well inside the cap


# --- 5. one glitched time stamp ---------------------------------------------------------------


def test_one_glitched_time_stamp_is_dropped_and_the_performer_goes_on(walk):
    """Frame 300 sent with t = 1005 s: before, every later frame was out of order."""
    frames = looped(walk, 450)
    s = Session("glitch")
    reference = Session("clean")
    out, ref = [], []
    for i, frame in enumerate(frames):
        ref.extend(reference.push(i / 30, i, frame))
        out.extend(s.push(1005.0 if i == 300 else i / 30, i, frame))
    assert s.counts["glitch"] == 1 and s.counts["resets"] == 0
    assert s.counts["frames"] == len(frames) - 1
    labels, windows = kinds(out)
    ref_labels, ref_windows = kinds(ref)
    assert [w.last_frame for w in windows if w.last_frame > 300]  # windows after the glitch
    assert len(windows) == len(ref_windows)
    assert labels[-1].t == pytest.approx(ref_labels[-1].t, abs=0.1)  # a frame fewer
    assert labels[-1].label == ref_labels[-1].label == "walk"


@pytest.mark.parametrize("jump", [+100.0, -100.0])
def test_a_clock_that_moves_for_good_is_followed_after_a_few_frames(walk, jump):
    """A pause of the sender (or its clock restarted, going back): once REANCHOR frames go on
    from each other on the new time, the session starts afresh there."""
    frames = looped(walk, 450)
    s = Session("moved")
    out = []
    for i, frame in enumerate(frames):
        t = i / 30 + (jump + 200 if i >= 200 else 200)  # times stay positive either way
        out.extend(s.push(t, i, frame))
    assert s.counts["resets"] == 1
    assert s.counts["glitch"] + s.counts["out_of_order"] == 0
    assert s.counts["frames"] == len(frames)  # the frames held apart were taken after all
    labels, windows = kinds(out)
    after = [w for w in windows if w.first_frame >= 200]
    assert after and after[0].first_frame == 200 and after[0].session_frame == 0
    assert labels[-1].label == "walk" and labels[-1].t > 200 / 30 + jump + 200
    assert REANCHOR >= 2  # one frame never moves a session


# --- 6. an uncalibrated suit's zeros ---------------------------------------------------------


@pytest.mark.parametrize("zeros", [1, 7, 30])
def test_all_zero_first_frames_are_refused_and_the_good_frames_calibrate(walk, zeros):
    """Before: 7 or more all-zero frames first broke the performer for good (IndexError on
    every later frame)."""
    s = Session("suit")
    out = []
    for i in range(zeros):
        out.extend(s.push(i / 30, i, np.zeros((16, 3))))
    for i, frame in enumerate(walk, start=zeros):
        out.extend(s.push(i / 30, i, frame))
    assert s.counts["degenerate"] == zeros
    assert s.counts["frames"] == len(walk)
    clean = Session("clean")
    for i, frame in enumerate(walk):
        clean.push(i / 30, i, frame)
    assert s.body.scale == pytest.approx(clean.body.scale)
    assert s.body.fps == pytest.approx(30.0)
    labels, windows = kinds(out)
    assert labels[-1].label == "walk" and windows


def test_degenerate_frames_among_good_ones_are_counted(walk):
    s = Session("suit")
    out = []
    for i, frame in enumerate(walk):
        if i in (100, 150):
            frame = np.full((16, 3), 0.5)  # every joint in one place
        elif i == 200:
            frame = frame * 0.1  # a body a tenth of the size, for one frame
        out.extend(s.push(i / 30, i, frame))
    assert s.counts["degenerate"] == 3
    assert s.counts["frames"] == len(walk) - 3
    assert kinds(out)[0][-1].label == "walk"


# --- the service on real sockets, a good performer beside the attacker -----------------------

GOOD = "good"
GOOD_FRAMES = 300  # 10 s of capture at 30 fps
SPEED = 4.0  # times capture time: 2.5 s of the service's clock


def expected(frames: np.ndarray, **settings) -> tuple[int, int]:
    """The labels and window queries a clean session makes of the good performer's frames."""
    s = Session(GOOD, SessionSettings(**settings))
    out = [o for i, f in enumerate(frames) for o in s.push(i / 30, i, f)]
    labels, windows = kinds(out)
    return len(labels), len(windows)


async def send_good(
    port: int, frames: np.ndarray, clock: SteppedClock | None, glitch: int | None = None
) -> None:
    """The good performer over OSC at SPEED times its 30 fps (frame ``glitch`` sent with the
    time 1005 s, if given): on the service's stepped clock, which it steps a frame's time on
    after each frame (the attacker runs in the loop turns of each step); or, with no clock,
    paced on the wall clock."""
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(
        asyncio.DatagramProtocol, remote_addr=("127.0.0.1", port)
    )
    start = loop.time()
    try:
        for i, joints in enumerate(frames):
            t = 1005.0 if i == glitch else i / 30
            transport.sendto(wire.encode_frame(GOOD, t, i, joints))
            if clock is not None:
                await clock.step(1 / (30 * SPEED))
            else:
                await asyncio.sleep(max(0.0, start + (i + 1) / (30 * SPEED) - loop.time()))
    finally:
        transport.close()


@dataclass
class Run:
    box: Inbox
    snap: dict

    def good(self, kind: str) -> list:
        return self.box.of(GOOD, kind)


async def beside(
    attack: Callable[[Service, SteppedClock | None], Awaitable[None]] | None,
    frames: np.ndarray,
    *,
    library=None,
    mqtt: str | None = None,
    glitch: int | None = None,
    session: SessionSettings | None = None,
    real_time: bool = False,
    **recognizer,
) -> Run:
    """The good performer streaming into a Service while ``attack(service, clock)`` runs: on
    a stepped clock that the good performer moves (the service's timeouts, back-offs and
    housekeeping keep it), or with ``real_time`` on the wall clock (a test marked slow)."""
    transport, box, port = await inbox()
    settings = ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port), mqtt=mqtt)
    clock = None if real_time else SteppedClock()
    if clock is not None:
        recognizer["clock"] = clock
    try:
        async with Service(library, settings, session, **recognizer) as svc:
            if mqtt is not None:
                await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
            good = asyncio.create_task(send_good(svc.osc_port, frames, clock, glitch))
            if attack is not None:
                await attack(svc, clock)
            await good
            snap = await processed(svc, frames_in(GOOD, len(frames)))
    finally:
        transport.close()
    return Run(box, snap)


def assert_cadence(run: Run, frames: np.ndarray, *, matches: bool = False, **settings) -> None:
    """The good performer's every frame taken, its labels (and matches) at their cadence: at
    least 90 % of a clean session's."""
    p = run.snap["performers"][GOOD]
    labels, windows = expected(frames, **settings)
    assert len(run.good("label")) >= 0.9 * labels, (len(run.good("label")), labels)
    if matches:
        assert len(run.good("knn")) >= 0.9 * windows, (len(run.good("knn")), windows, p)
    assert run.good("label")[-1][0] == "walk"


async def test_nested_bundles_are_counted_and_the_good_performer_goes_on(walk):
    """Bundles nested 1,000 deep (20 kB datagrams): before, a RecursionError out of the
    socket's callback each, nothing counted, the good performer starved."""
    frames = looped(walk, GOOD_FRAMES)
    deep = wire.encode_frame("deep", 0.0, 0, walk[0])
    for _ in range(1000):
        deep = wire.osc_bundle([deep])
    assert len(deep) > 20_000
    sent = 0

    async def attack(svc: Service, clock) -> None:
        nonlocal sent
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for _ in range(400):  # one a loop turn, among the good performer's frames
                tx.sendto(deep, ("127.0.0.1", svc.osc_port))
                sent += 1
                await asyncio.sleep(0)

    run = await beside(attack, frames)
    assert run.snap["malformed"] == {"depth": sent}
    assert "deep" not in run.snap["performers"]
    assert run.snap["performers"][GOOD]["frames"] == GOOD_FRAMES
    assert_cadence(run, frames)


async def test_a_good_performer_s_glitched_time_stamp_over_a_socket(walk):
    frames = looped(walk, GOOD_FRAMES)
    run = await beside(None, frames, glitch=150)
    p = run.snap["performers"][GOOD]
    assert p["glitch"] == 1 and p["frames"] == GOOD_FRAMES - 1 and p["resets"] == 0
    assert_cadence(run, frames)
    assert run.box.of(GOOD, "label")[-1][0] == "walk"


async def test_an_uncalibrated_suit_beside_the_good_performer(walk):
    """Ten all-zero frames first, then the suit's real frames: it calibrates from those."""
    frames = looped(walk, GOOD_FRAMES)

    async def attack(svc: Service, clock) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for i in range(GOOD_FRAMES):
                joints = np.zeros((16, 3)) if i < 10 else frames[i]
                tx.sendto(wire.encode_frame("suit", i / 30, i, joints), ("127.0.0.1", svc.osc_port))
                await asyncio.sleep(0)

    run = await beside(attack, frames)
    suit = run.snap["performers"]["suit"]
    assert suit["degenerate"] == 10 and suit["frames"] == GOOD_FRAMES - 10
    assert "internal" not in run.snap["malformed"]
    assert run.box.of("suit", "label")[-1][0] == "walk"
    assert_cadence(run, frames)


async def test_a_flood_of_names_is_capped_and_freed(walk):
    """10,000 names × 3 frames: before, each left a session (RSS 204 → 581 MB). Past
    max_performers the frames of new names are refused and counted; a lost performer's
    session goes."""
    frames = looped(walk, GOOD_FRAMES)
    names = 10_000

    async def attack(svc: Service, clock) -> None:
        await until(lambda: GOOD in svc.recognizer.sessions)  # the good performer live first
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for k in range(names):
                for i in range(3):
                    tx.sendto(
                        wire.encode_frame(f"n{k}", i / 30, i, walk[i]), ("127.0.0.1", svc.osc_port)
                    )
                if k % 50 == 0:
                    await asyncio.sleep(0)
                    assert len(svc.recognizer.sessions) <= 64

    run = await beside(attack, frames, session=SessionSettings(timeout=0.5), max_performers=64)
    live = [p for p, v in run.snap["performers"].items() if v["state"] == "active"]
    assert len(live) <= 64
    assert run.snap["refused"] > 0
    kept = run.snap["performers"]
    assert len(kept) <= 64 + 1000  # the lost ones' totals: MAX_LOST at most
    assert (
        sum(v["frames_in"] for v in kept.values() if v is not kept[GOOD]) + run.snap["refused"]
        <= 3 * names
    )
    assert_cadence(run, frames)


# --- a real `mocaprec serve`: the clock in nanoseconds, SIGTERM, SIGKILL ------------------------


def serve(*args: str) -> tuple[subprocess.Popen, int]:
    """``mocaprec serve`` with the demo library on a free OSC port; (process, port)."""
    from mocaprec.cli.demo import demo_library_path

    proc = start("serve", "--library", str(demo_library_path()), "--osc-in", "127.0.0.1:0",
                 "--quiet", *args)  # fmt: skip
    line = ready_line(proc)
    return proc, int(line.split("OSC on 127.0.0.1:")[1].split()[0].rstrip(",;"))


def descendants(pid: int) -> set[int]:
    """Every process under ``pid`` (Linux /proc)."""
    out: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            with contextlib.suppress(OSError):
                children = {int(c) for c in (task / "children").read_text().split()}
                todo.extend(children - out)
                out |= children
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.timeout(90)
def test_serve_lives_through_a_clock_in_nanoseconds_and_answers_sigterm(walk):
    """Two frames with the capture time float(time.time_ns()) hung `serve` at 100 % CPU, deaf
    to SIGINT and SIGTERM; the good performer beside them must keep its labels."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(0.01)
        proc, port = serve("--osc-out", f"127.0.0.1:{rx.getsockname()[1]}")
        labels = []
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                frames = looped(walk, GOOD_FRAMES)
                for i, joints in enumerate(frames):
                    tx.sendto(wire.encode_frame(GOOD, i / 30, i, joints), ("127.0.0.1", port))
                    if i in (30, 31):
                        t = float(time.time_ns())
                        tx.sendto(wire.encode_frame("ns", t, i, joints), ("127.0.0.1", port))
                    deadline = time.monotonic() + 1 / (30 * SPEED)
                    while time.monotonic() < deadline:
                        with contextlib.suppress(TimeoutError):
                            for performer, kind, args in wire.decode_output(rx.recv(65536)):
                                if performer == GOOD and kind == "label":
                                    labels.append(args[0])
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=20)  # a hung service never answers
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert len(labels) >= 0.9 * expected(frames)[0] and labels[-1] == "walk"


@pytest.mark.timeout(90)
def test_a_killed_serve_leaves_no_worker_behind():
    """SIGKILL of `serve` left its forkserver and query worker (about 200 MB each) running."""
    proc, _ = serve("--osc-out", "none")
    try:
        children = descendants(proc.pid)
        assert children  # the forkserver and the worker
        proc.kill()
        proc.communicate(timeout=10)
        until_sync(lambda: not any(alive(c) for c in children), 30, "the workers gone")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)


# --- 7. the query worker killed ---------------------------------------------------------------


@pytest.mark.slow  # end to end: a real process killed and started again
async def test_a_killed_query_worker_is_started_again(walk, monkeypatch):
    """Before: one log line, every later query skipped for good. Now the worker is started
    again and answers again, however long a busy machine takes to load its kernels (the
    attack waits for the answers, up to the stream's end, instead of counting them)."""
    from mocaprec.cli.demo import demo_library_path
    from mocaprec.stream import recognizer

    monkeypatch.setattr(recognizer, "RESTART_BACKOFF", (0.2, 1.0))
    frames = looped(walk, 4 * GOOD_FRAMES)  # 10 s of wall clock: time for a slow restart
    seen: dict = {}

    async def attack(svc: Service, clock) -> None:
        rec = svc.recognizer

        def answered() -> int:
            return rec.stats[GOOD].queries if GOOD in rec.stats else 0

        async def until(count: int) -> None:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(30):
                    while answered() < count:
                        await asyncio.sleep(0.05)

        await until(2)  # a few matches first
        seen["pid"], seen["before"] = rec.worker_pid, answered()
        os.kill(seen["pid"], signal.SIGKILL)
        await until(seen["before"] + 3)
        seen["after"], seen["new_pid"] = answered(), rec.worker_pid

    run = await beside(
        attack,
        frames,
        library=load_library(demo_library_path()),
        workers="process",
        real_time=True,  # a process started again, its kernels loaded: real seconds
    )
    assert run.snap["worker"] == {"kind": "process", "up": True, "restarts": 1}
    assert seen["new_pid"] not in (None, seen["pid"])  # another process
    assert seen["after"] >= seen["before"] + 3  # and it answers again
    assert run.snap["performers"][GOOD]["queries_skipped"] >= 1  # while it was down: counted
    assert_cadence(run, frames)


# --- MQTT: oversized payloads, names gone, state after a kill or a broker restart --------------


async def test_oversized_mqtt_payloads_are_refused_unread(walk, mqtt_broker):
    """1 MB frames as fast as a client can publish them: before, each was parsed in full
    (a 10 MB one blocked the loop for 735 ms) and the service fell 30 s behind."""
    frames = looped(walk, GOOD_FRAMES)
    big = b'{"t": 0.0, "frame": 0, "joints": [' + b"0.0, " * 200_000 + b"0.0]}"
    assert len(big) > 1_000_000

    async def attack(svc: Service, clock) -> None:
        async with aiomqtt.Client(mqtt_broker.host, mqtt_broker.port) as c:
            for _ in range(300):
                await c.publish("mocap/v1/big/frame", big, qos=0)
                await asyncio.sleep(0)

    run = await beside(attack, frames, mqtt=mqtt_broker.url)
    assert set(run.snap["malformed"]) == {"size"} and run.snap["malformed"]["size"] >= 1
    assert run.snap["mqtt"]["connected"] and run.snap["mqtt"]["connects"] == 1
    assert "big" not in run.snap["performers"]
    assert_cadence(run, frames)


async def retained(broker, topic: str = "recog/v1/#", seconds: float = 1.0) -> dict[str, bytes]:
    """The retained messages a new subscriber is given."""
    got: dict[str, bytes] = {}
    async with aiomqtt.Client(broker.host, broker.port) as c:
        await c.subscribe(topic, qos=1)
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(seconds):
                async for m in c.messages:
                    if m.retain:
                        got[str(m.topic)] = bytes(m.payload)
    return got


async def test_the_retained_topics_of_performers_gone_are_cleared(walk, mqtt_broker, monkeypatch):
    """Every name left a retained state for ever (1,824 after a soak), and a QoS-1 subscriber
    to recog/v1/# then missed the real performer's retained label."""
    from mocaprec.stream import mqtt

    monkeypatch.setattr(mqtt, "FORGET_AFTER", 0.5)
    monkeypatch.setattr(mqtt, "STATS_PERIOD", 0.2)
    frames = looped(walk, GOOD_FRAMES)

    async def attack(svc: Service, clock) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for k in range(50):
                for i in range(40):
                    tx.sendto(
                        wire.encode_frame(f"gone{k}", i / 30, i, walk[i]),
                        ("127.0.0.1", svc.osc_port),
                    )
        # lost after 0.5 s of the service's clock, forgotten 0.5 s later
        await until(
            lambda: clock.now() >= 2.0 and not svc.mqtt.waiting,
            what="2 s of the good performer's stream, every clearing published",
        )
        left = await retained(mqtt_broker)
        assert not [t for t in left if "/gone" in t], sorted(left)[:5]
        assert left[f"recog/v1/{GOOD}/state"] == b"active"
        assert json.loads(left[f"recog/v1/{GOOD}/label"])["label"] == "walk"
        stats = json.loads(left["recog/v1/$stats"])
        assert stats["performers"] == 1 and stats["worker"]["restarts"] == 0

    run = await beside(attack, frames, mqtt=mqtt_broker.url, session=SessionSettings(timeout=0.5))
    assert_cadence(run, frames)


@pytest.mark.timeout(120)
def test_a_killed_serve_s_performers_are_said_lost_by_the_next(walk, mqtt_broker):
    """After a SIGKILL of `serve`, recog/v1/<performer>/state stayed retained `active` (the
    last will covers only $state); the next service on the prefix says them lost."""
    proc, port = serve("--osc-out", "none", "--mqtt", mqtt_broker.url)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for i in range(20):
                tx.sendto(wire.encode_frame("ghost", i / 30, i, walk[i]), ("127.0.0.1", port))
        for _ in range(100):
            if asyncio.run(retained(mqtt_broker, "recog/v1/ghost/state", 0.2)):
                break
        assert asyncio.run(retained(mqtt_broker, "recog/v1/ghost/state", 0.5)) == {
            "recog/v1/ghost/state": b"active"
        }
        proc.kill()
        proc.communicate(timeout=10)
        left = asyncio.run(retained(mqtt_broker, "recog/v1/#", 2.0))  # the will: offline
        assert left["recog/v1/$state"] == b"offline" and left["recog/v1/ghost/state"] == b"active"
        proc, _ = serve("--osc-out", "none", "--mqtt", mqtt_broker.url)
        for _ in range(50):
            left = asyncio.run(retained(mqtt_broker, "recog/v1/ghost/state", 0.2))
            if left.get("recog/v1/ghost/state") == b"lost":
                break
        assert left == {"recog/v1/ghost/state": b"lost"}
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=20)


async def test_performer_states_are_published_again_after_a_broker_restart(
    walk, restartable_broker
):
    """The broker forgot every retained message (no persistence): the live performer's state
    and label are retained again once the service is back."""
    broker = restartable_broker.broker
    frames = looped(walk, GOOD_FRAMES)

    async def attack(svc: Service, clock) -> None:
        await until(lambda: clock.now() >= 1.0, what="1 s of the good performer's stream")
        restartable_broker.stop()
        restartable_broker.start()
        await until(lambda: svc.mqtt.connects == 2 and svc.mqtt.connected.is_set(), TIMEOUT)
        left = await retained(broker)
        assert left[f"recog/v1/{GOOD}/state"] == b"active"
        assert left["recog/v1/$state"] == b"online"

    run = await beside(attack, frames, mqtt=broker.url)
    assert run.snap["mqtt"]["connects"] == 2


# --- 9. --stats that tells the truth -----------------------------------------------------------


async def test_a_lost_performer_keeps_its_totals_and_old_ones_share_a_line(walk):
    from mocaprec.cli.live import LOST_ROWS, format_stats
    from mocaprec.stream.recognizer import Recognizer

    clock = SteppedClock()
    async with Recognizer(None, SessionSettings(timeout=0.3), clock=clock) as rec:
        for i in [*range(40), 39, 20, *range(40, 60)]:  # one duplicate, one out of order
            rec.feed(wire.Frame("gone", i / 30, i, walk[i]))
        for k in range(30):
            rec.feed(wire.Frame(f"p{k}", 0.0, 0, walk[0]))
        await clock.step(0)  # the frames taken
        await clock.step(1.0)  # every one silent past the timeout
        assert not rec.sessions
        snap = rec.snapshot()
    gone = snap["performers"]["gone"]
    assert gone["state"] == "lost" and gone["label"] == "lost"
    assert gone["frames"] == 60 and gone["duplicate"] == 1 and gone["out_of_order"] == 1
    assert gone["labels"] >= 1
    table = format_stats(snap).splitlines()
    assert len(table) <= 1 + LOST_ROWS + 2
    assert table[1 + LOST_ROWS].startswith(f"... and {31 - LOST_ROWS} performers lost earlier")
    assert all(line.split()[-1] == "lost" for line in table[1 : 1 + LOST_ROWS])


# --- 11. a broker with passwords and TLS ------------------------------------------------------

USER, PASSWORD = "studio", "s3cret-Pa55"


def make_certificates(folder: Path) -> tuple[Path, Path, Path]:
    """A throwaway CA and a server certificate for 127.0.0.1 signed by it: (ca, cert, key)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "mocaprec test CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "127.0.0.1")]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
        # Python 3.13 verifies strictly (VERIFY_X509_STRICT): the key identifiers must be there
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    paths = folder / "ca.pem", folder / "server.pem", folder / "server.key"
    paths[0].write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    paths[1].write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    paths[2].write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return paths


@dataclass(frozen=True)
class SecureBroker:
    plain: int  # a listener asking for a password
    tls: int  # TLS and a password
    ca: Path


@pytest.fixture(scope="module")
def secure_broker(tmp_path_factory):
    """mosquitto with a password file, on a plain and a TLS listener (skipped without it,
    except under CI, which installs it)."""
    exe, passwd = find_mosquitto(), shutil.which("mosquitto_passwd")
    if exe is None or passwd is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("CI=true but mosquitto (and mosquitto_passwd) is not installed")
        pytest.skip("needs mosquitto and mosquitto_passwd")
    folder = tmp_path_factory.mktemp("secure-broker")
    ca, cert, key = make_certificates(folder)
    subprocess.run([passwd, "-b", "-c", str(folder / "passwords"), USER, PASSWORD], check=True)
    (folder / "passwords").chmod(0o600)
    plain, tls = free_port(), free_port()
    conf = folder / "mosquitto.conf"
    conf.write_text(
        # as root, mosquitto would become the user mosquitto, who cannot read pytest's folders
        f"user {getpass.getuser()}\n"
        "per_listener_settings false\n"
        "allow_anonymous false\n"
        f"password_file {folder / 'passwords'}\n"
        "persistence false\n"
        f"listener {plain} 127.0.0.1\n"
        f"listener {tls} 127.0.0.1\n"
        f"cafile {ca}\ncertfile {cert}\nkeyfile {key}\n"
        f"log_dest file {folder / 'mosquitto.log'}\n"
    )
    proc = subprocess.Popen([exe, "-c", str(conf)], stderr=subprocess.PIPE)
    try:
        wait_for_port(plain)
        wait_for_port(tls)
        yield SecureBroker(plain, tls, ca)
    finally:
        proc.terminate()
        proc.communicate(timeout=10)


def run_cli(
    *args: str, env: dict | None = None, timeout: float = 60
) -> subprocess.CompletedProcess:
    import os

    return subprocess.run(
        [sys.executable, "-m", "mocaprec", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


@pytest.mark.timeout(180)
def test_logins_and_tls_against_a_real_broker(secure_broker, walk):
    """Before: mqtts:// refused as not an MQTT URL, user:pass@ silently dropped (Not
    authorized), and replay/listen printed the password in their error line."""
    b = secure_broker
    good_url = f"mqtt://{USER}:{PASSWORD}@127.0.0.1:{b.plain}"
    wrong = f"mqtt://{USER}:not-the-{PASSWORD}@127.0.0.1:{b.plain}"
    tls_url = f"mqtts://{USER}@127.0.0.1:{b.tls}"
    env = {"MOCAPREC_MQTT_PASSWORD": PASSWORD}
    outputs = []

    # wrong credentials: one clear line each, never the password
    for cmd in (
        ["serve", "--mqtt", wrong, "--osc-in", "none", "--duration", "1"],
        ["replay", "sample:walk", "--mqtt", wrong, "--speed", "0", "--retries", "1", "--quiet"],
        ["listen", "--mqtt", wrong, "--seconds", "1"],
    ):
        r = run_cli(*cmd)
        outputs.append(r.stdout + r.stderr)
        assert r.returncode == 1, (cmd, r.stderr)
        errors = [line for line in r.stderr.splitlines() if "error" in line]
        assert len(errors) == 1 and "authoriz" in errors[0].lower(), r.stderr
        assert "Traceback" not in r.stderr
    # TLS without our CA: the system's CAs do not know it
    r = run_cli("listen", "--mqtt", tls_url, "--seconds", "1", env=env)
    outputs.append(r.stdout + r.stderr)
    assert r.returncode == 1 and "certificate" in r.stderr.lower() and "Traceback" not in r.stderr

    # the right ones: serve over TLS (password from the environment), replay with the password
    # in the URL over the plain listener, listen over TLS with a password file
    pw_file = b.ca.parent / "pw.txt"
    pw_file.write_text(PASSWORD + "\n")
    listen = subprocess.Popen(
        [*MOCAPREC, "listen", "--mqtt", tls_url, "--mqtt-ca", str(b.ca),
         "--mqtt-password-file", str(pw_file), "--json", "--count", "3", "--performer", "walk",
         "--seconds", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    serve_proc = subprocess.Popen(
        [*MOCAPREC, "serve", "--mqtt", tls_url, "--mqtt-ca", str(b.ca), "--osc-in", "none",
         "--osc-out", "none", "--quiet", "--stats", "0.5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, **env},
    )  # fmt: skip
    try:
        ready = ready_line(serve_proc)
        assert "mocaprec serve: listening" in ready
        assert "subscribed" in ready_line(listen, "stderr")
        r = run_cli("replay", "sample:walk", "--mqtt", good_url, "--speed", "4", "--quiet")
        outputs.append(r.stdout + r.stderr)
        assert r.returncode == 0, r.stderr
        out, err = listen.communicate(timeout=60)
        outputs.append(out + err)
        docs = [json.loads(line) for line in out.splitlines()]
        assert len(docs) == 3 and {d["performer"] for d in docs} == {"walk"}
    finally:
        serve_proc.send_signal(signal.SIGTERM)
        out, err = serve_proc.communicate(timeout=20)
        outputs.append(out + err)
        if listen.poll() is None:
            listen.kill()
            listen.communicate(timeout=10)
    assert serve_proc.returncode == 0, err
    assert f"mqtts://{USER}@127.0.0.1:{b.tls}" in ready  # said where, without the password
    outputs.append(ready)
    assert not [o for o in outputs if PASSWORD in o]


def test_broker_addresses_read_logins_and_never_show_the_password(tmp_path):
    from mocaprec.stream.mqtt import BrokerAddress

    a = BrokerAddress.parse("mqtts://ann:p%40ss@broker.example:9999")
    assert (a.host, a.port, a.tls, a.username, a.password) == (
        "broker.example", 9999, True, "ann", "p@ss")  # fmt: skip
    assert "p@ss" not in repr(a) and str(a) == "mqtts://ann@broker.example:9999"
    assert BrokerAddress.parse("mqtts://h").port == 8883 and BrokerAddress.parse("h").port == 1883
    env = {"MOCAPREC_MQTT_USERNAME": "bo", "MOCAPREC_MQTT_PASSWORD": "from-env"}
    b = BrokerAddress.parse("mqtt://h", environ=env)
    assert (b.username, b.password) == ("bo", "from-env")
    (tmp_path / "pw").write_text("from-file\nignored\n")
    c = BrokerAddress.parse("mqtt://cy@h", password_file=str(tmp_path / "pw"), environ={})
    assert (c.username, c.password) == ("cy", "from-file")
    for bad, match in (
        ("http://ann:hunter2@h", "ann:\\*\\*\\*@h"),
        ("mqtt://ann:hunter2@h:99999", "bad port"),
    ):
        with pytest.raises(ValueError, match=match) as exc:
            BrokerAddress.parse(bad)
        assert "hunter2" not in str(exc.value)
    with pytest.raises(ValueError, match="needs mqtts"):
        BrokerAddress.parse("mqtt://h", ca=str(tmp_path / "pw"))
    with pytest.raises(ValueError, match="no CA file"):
        BrokerAddress.parse("mqtts://h", ca=str(tmp_path / "nowhere.pem"))


# --- 10. files: one clear line naming the file and line, never a traceback ----------------------


def sample_text() -> str:
    return gzip.decompress(sample_path("walk").read_bytes()).decode()


def deep_bvh(levels: int) -> str:
    """A hierarchy ``levels`` joints deep, each with one rotation channel."""
    head = "HIERARCHY\nROOT r0\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    body = "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 1 Zrotation\n" for i in range(levels))
    tail = "End Site\n{\nOFFSET 0 1 0\n}\n" + "}\n" * (levels + 1)
    row = " ".join(["0"] * (6 + levels))
    return head + body + tail + f"MOTION\nFrames: 2\nFrame Time: 0.0333333\n{row}\n{row}\n"


def one_error_line(r: subprocess.CompletedProcess, *needles: str) -> str:
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    errors = [line for line in r.stderr.splitlines() if line.startswith("mocaprec: error:")]
    assert len(errors) == 1, r.stderr[-2000:]
    for needle in needles:
        assert needle in errors[0], errors[0]
    return errors[0]


@pytest.mark.timeout(300)
def test_bad_files_are_one_line_errors_and_the_others_go_on(tmp_path):
    """Before: a 1,000-level hierarchy raised RecursionError in inspect and label and ended a
    whole `library build DIR` and `replay deep.bvh ok.bvh`; Frame Time 1e-9 tried to allocate
    29.8 GiB, 1e-20 gave a numba TypingError."""
    folder = tmp_path / "clips"
    folder.mkdir()
    deep = folder / "deep.bvh"
    deep.write_text(deep_bvh(1000))
    (folder / "walk-ok.bvh").write_text(sample_text())
    for cmd in (["inspect", str(deep)], ["label", str(deep)]):
        one_error_line(run_cli(*cmd), str(deep), "nested more than")
    r = run_cli("library", "build", str(folder), "-o", str(tmp_path / "x.lib"), "--no-train")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "deep.bvh" in r.stdout + r.stderr
    assert load_library(tmp_path / "x.lib").clips[0].source.endswith("walk-ok.bvh")
    r = run_cli("replay", str(deep), str(folder / "walk-ok.bvh"), "--osc", "127.0.0.1:9",
                "--speed", "0", "--quiet")  # fmt: skip
    assert r.returncode == 0 and "sent 273 frames" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    for frame_time in ("1e-9", "1e-20", "1e-300", "1e300"):
        bad = tmp_path / f"ft{frame_time}.bvh"
        bad.write_text(re.sub(r"Frame Time:.*", f"Frame Time: {frame_time}", sample_text()))
        one_error_line(run_cli("label", str(bad)), f"{bad}:", "frame time")


@pytest.mark.timeout(300)
def test_a_huge_row_or_line_is_refused_without_reading_it_whole(tmp_path):
    """A 50 MB motion row (or a one-line 50 MB file) peaked at 1-2.2 GB of memory."""
    text = sample_text()
    head, rows = text.split("Frame Time:")
    first, rest = rows.split("\n", 1)
    row = tmp_path / "row.bvh"
    row.write_text(head + "Frame Time:" + first + "\n" + "0.5 " * 12_500_000 + "\n" + rest)
    line = tmp_path / "line.bvh"
    line.write_text("HIERARCHY ROOT " + "x " * 25_000_000)
    for path, what in ((row, "a motion row of"), (line, "a line of")):
        script = (
            "import resource, sys; from mocaprec.cli import main; code = main(['label', sys.argv[1]]);"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr);"
            "sys.exit(code)"
        )
        r = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True,
                           text=True, timeout=120)  # fmt: skip
        peak_mb = int(r.stderr.strip().splitlines()[-1]) / 1024
        one_error_line(r, f"{path}:", what)
        assert peak_mb < 600, peak_mb  # the interpreter and numba take about 150


def test_a_library_nested_too_deeply_is_one_line(tmp_path):
    """A header of 100k nested `[`: RecursionError in library info, query and serve."""
    lib = tmp_path / "deep.lib"
    header = np.frombuffer(b"[" * 100_000 + b"]" * 100_000, dtype=np.uint8)
    with open(lib, "wb") as fh:  # np.savez would add .npz to a name
        np.savez(fh, header=header, offsets=np.zeros((16, 1), dtype=np.int64))
    for cmd in (
        ["library", "info", str(lib)],
        ["query", str(lib), str(sample_path("walk"))],
        ["serve", "--library", str(lib), "--osc-in", "none", "--duration", "1"],
    ):
        one_error_line(run_cli(*cmd), str(lib), "nested too deeply")


def test_a_library_build_over_a_folder_is_refused_before_building(tmp_path):
    (tmp_path / "out").mkdir()
    r = run_cli("library", "build", str(sample_path("walk").parent), "-o", str(tmp_path / "out"))
    one_error_line(r, "a folder of that name")
    assert "clips" not in r.stderr  # no progress: refused before reading a clip


@pytest.mark.timeout(180)
def test_ctrl_c_during_a_build_is_one_line_and_leaves_no_file(tmp_path, data_dir):
    out = tmp_path / "big.lib"
    proc = subprocess.Popen(
        [*MOCAPREC, "library", "build", str(data_dir), "-o", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        # Ctrl-C as a terminal sends it, even where this suite runs in the background (a
        # shell's `&` ignores SIGINT, and a child that starts so never sees it)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    reading = os.path.realpath(data_dir)  # what /proc names: the links resolved

    def reads_a_clip() -> bool:  # a clip file open in the build or one of its workers
        for pid in {proc.pid} | descendants(proc.pid):
            with contextlib.suppress(OSError):
                for fd in Path(f"/proc/{pid}/fd").iterdir():
                    with contextlib.suppress(OSError):
                        if os.readlink(fd).startswith(reading):
                            return True
        return False

    until_sync(reads_a_clip, 60, "the build reading the clips")  # into the 2,247 clips
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    # the last line the message (after what the progress bar drew on it)
    assert "Traceback" not in err and err.strip().splitlines()[-1].endswith("mocaprec: interrupted")
    assert list(tmp_path.iterdir()) == []


async def test_mqtt_5_end_to_end(mqtt_broker, walk):
    """The service, a sender and a subscriber all on MQTT 5 (mosquitto speaks it)."""
    from mocaprec.replay.player import ReplaySettings, Track, load_clips, replay
    from mocaprec.stream.client import MqttSender
    from mocaprec.stream.mqtt import BrokerAddress

    address = BrokerAddress.parse(mqtt_broker.url, version=5)
    settings = ServiceSettings(osc_in=None, osc_out=None, mqtt=address)
    async with Service(None, settings) as svc:
        await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
        sink = await MqttSender(address, pytest.fail).open()
        clips = load_clips([sample_path("walk")], ReplaySettings(speed=0), pytest.fail)
        await replay([Track("v5", clips, ReplaySettings(speed=0))], sink, show_progress=False)
        await sink.close()
        snap = await processed(svc, frames_in("v5", 273))
        left = await retained(mqtt_broker, "recog/v1/v5/label")
    assert snap["performers"]["v5"]["frames"] == 273
    assert json.loads(left["recog/v1/v5/label"])["label"] == "walk"
