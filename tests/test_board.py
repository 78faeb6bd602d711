"""The capture-session board: its state, its wire documents, its server, and its page in
Debian's chromium driven by playwright (a real ``serve --board`` fed a replay)."""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys

import aiohttp
import numpy as np
import pytest

from mocaprec.board.server import Board, ClipMotions, is_loopback
from mocaprec.board.state import TIMELINE_SECONDS, BoardState
from mocaprec.cli.demo import demo_library_path
from mocaprec.engine.clip import load_clip
from mocaprec.engine.pose import BONES, pose_view
from mocaprec.engine.samples import sample_path
from mocaprec.engine.session import PoseChange, Session, SessionSettings
from mocaprec.engine.skeleton import MODEL_INDEX
from mocaprec.stream import wire
from mocaprec.stream.documents import checked_document, event_document, mqtt_document, osc_documents
from mocaprec.stream.recognizer import HealthEvent

from conftest import until

CHROMIUM = shutil.which("chromium") or (
    "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None
)
#: as the machine's notes start it: no background connections a closed network refuses
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync"]  # fmt: skip


# --- the figure, the documents --------------------------------------------------------------


def test_a_pose_is_about_the_root_upright_facing_the_viewer_in_leg_lengths():
    clip = load_clip(sample_path("walk"))
    view = pose_view(clip.model_positions, clip.body.up, clip.body.scale)
    assert view.shape == (clip.motion.n_frames, 16, 3) and view.dtype == np.float32
    assert np.abs(view[:, MODEL_INDEX["root"]]).max() < 1e-6
    feet = view[:, [MODEL_INDEX["l_foot"], MODEL_INDEX["r_foot"]], 1]
    assert -1.1 < feet.mean() < -0.8 and view[:, MODEL_INDEX["head"], 1].mean() > 0.4
    hips = view[:, MODEL_INDEX["l_hip"]] - view[:, MODEL_INDEX["r_hip"]]
    assert (hips[:, 0] > 0).all() and np.abs(hips[:, 2]).max() < 1e-5  # left hip on +x
    knees = view[:, [MODEL_INDEX["l_knee"], MODEL_INDEX["r_knee"]], 2]
    assert knees.mean() > 0  # knees bend forward: the body faces +z, the viewer
    one = np.stack([pose_view(f, clip.body.up, clip.body.scale) for f in clip.model_positions])
    np.testing.assert_allclose(one, view, atol=1e-6)  # a live frame's own path, the same figure
    upright = np.zeros((16, 3))
    upright[:, 1] = np.arange(16)  # hips one above the other: still drawn, the same both ways
    np.testing.assert_array_equal(
        pose_view(upright, (0, 1, 0), 1.0), pose_view(upright[None], (0, 1, 0), 1.0)[0]
    )
    turned = clip.model_positions @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]]).T  # 90° about y
    np.testing.assert_allclose(pose_view(turned, clip.body.up, clip.body.scale), view, atol=1e-5)
    assert len(BONES) == 15 and {j for b in BONES for j in b} == set(range(16))


def test_a_session_sends_poses_at_most_as_often_as_asked():
    clip = load_clip(sample_path("walk"))
    s = Session("p", SessionSettings(poses=10))  # a 30 fps stream: a pose every third frame
    poses = [o for i, f in enumerate(clip.model_positions) for o in s.push(i / 30, i, f)
             if isinstance(o, PoseChange)]  # fmt: skip
    seconds = (clip.motion.n_frames - 2) / 30
    assert abs(len(poses) - 10 * seconds) <= 2
    assert all(b.t - a.t >= 0.1 - 1e-6 for a, b in itertools.pairwise(poses))
    assert not [
        o for o in Session("q").push(0.0, 0, clip.model_positions[0]) if isinstance(o, PoseChange)
    ]
    with pytest.raises(ValueError, match="poses"):
        SessionSettings(poses=1000)


def test_poses_and_health_go_over_osc_and_mqtt_as_documents():
    joints = pose_view(load_clip(sample_path("run")).model_positions[5], (0, 1, 0), 90.0)
    pose = PoseChange("cam", 1.5, 45, joints)
    health = HealthEvent("cam", 29.5, 300, 290, 10, 0, 2, "up")
    for event in (pose, health):
        doc = event_document(event)
        assert checked_document(json.loads(json.dumps(doc))) == doc
    osc = osc_documents(wire.osc_pose("cam", 1.5, 45, joints))[0]
    assert osc["frame"] == 45 and np.allclose(osc["joints"], joints, atol=1e-6)
    assert osc_documents(wire.osc_health("cam", health))[0] == event_document(health)
    mqtt = mqtt_document("recog/v1/cam/pose", wire.json_pose(1.5, 45, joints))
    assert np.allclose(mqtt["joints"], joints, atol=5e-4)
    assert mqtt_document("recog/v1/cam/health", wire.json_health(health)) == event_document(health)
    bad = {**event_document(pose), "joints": [[0.0, 0.0]] * 16}
    with pytest.raises(wire.WireError, match="joint"):
        checked_document(bad)
    with pytest.raises(wire.WireError, match="nan"):
        checked_document({**event_document(pose), "joints": [[float("nan")] * 3] * 16})


# --- the board's state ---------------------------------------------------------------------


def test_the_board_keeps_each_performer_s_latest_state_and_a_minute_of_labels():
    now = [0.0]
    state = BoardState(clock=lambda: now[0])
    for k, label in enumerate(["walk", "walk", "run", "idle"]):
        now[0] = 10.0 * k
        state.take({"performer": "a", "kind": "label", "label": label, "confidence": 0.9})
    state.take({"performer": "a", "kind": "match", "knn": {"label": "run", "confidence": 0.8},
                "matches": [{"clip": f"c{k}", "label": "run", "distance": k} for k in range(9)]})  # fmt: skip
    card = state.card("a")
    assert (card["rule"], card["library"]) == ("idle", "run") and len(card["nearest"]) == 5
    assert [m[2] for m in card["timeline"]] == ["walk", "run", "idle", "run"]  # changes only
    now[0] = 30.0 + TIMELINE_SECONDS + 1
    assert [m[2] for m in state.card("a")["timeline"]] == ["run"]  # the last minute's
    version = state.cards["a"].version
    state.take({"performer": "a", "kind": "pose", "t": 1.0, "frame": 3, "joints": [[0.0] * 3] * 16})
    assert state.cards["a"].version == version and state.pose("a") is not None  # poses apart


# --- the server -----------------------------------------------------------------------------


async def test_the_board_serves_its_page_clips_and_sources_and_guards_them(tmp_path):
    from mocaprec.engine.library import load_library

    lib = load_library(demo_library_path())
    clip_id = lib.clips.id(0)
    state = BoardState()
    async with (
        Board(state, ClipMotions(lib, demo_library_path()), port=0) as board,
        aiohttp.ClientSession() as http,
    ):
        async with http.get(board.url) as r:
            assert r.status == 200 and "mocaprec" in await r.text()
        async with http.get(board.url + "static/board.js") as r:
            assert r.status == 200 and "textContent" in await r.text()
        async with http.get(board.url + "static/..%2fserver.py") as r:
            assert r.status == 404
        async with http.get(board.url + "clip", params={"id": clip_id}) as r:
            doc = await r.json()
        info = lib.clips[0]
        first, last = doc["window"]
        assert doc["label"] == info.label and last - first == pytest.approx(
            info.frames * doc["fps"] / info.fps, abs=1
        )
        assert len(doc["frames"][0]) == 16 and doc["fps"] <= 30
        async with http.get(board.url + "source", params={"id": clip_id}) as r:
            assert r.status == 200 and (await r.read())[:2] == b"\x1f\x8b"  # the gzip source
        for route in ("clip", "source"):
            async with http.get(board.url + route, params={"id": "/etc/passwd"}) as r:
                assert r.status == 404
        with pytest.raises(aiohttp.WSServerHandshakeError):  # a page of another origin
            await http.ws_connect(board.url + "ws", headers={"Origin": "http://evil.example"})
        rebound = {
            "Host": f"evil.example:{board.port}",
            "Origin": f"http://evil.example:{board.port}",
        }
        async with http.get(board.url, headers=rebound) as r:  # a name made to point here
            assert r.status == 403
        with pytest.raises(aiohttp.WSServerHandshakeError):
            await http.ws_connect(board.url + "ws", headers=rebound)
        async with http.ws_connect(board.url + "ws") as ws:
            hello = json.loads((await ws.receive(timeout=10)).data)
            assert hello["type"] == "hello" and len(hello["joints"]) == 16
    assert not is_loopback("0.0.0.0") and is_loopback("127.0.0.1") and is_loopback("::1")
    assert Board(BoardState(), host="0.0.0.0").token  # off loopback: a token made
    async with (
        Board(BoardState(), port=0, token="s3cret") as board,
        aiohttp.ClientSession() as http,
    ):
        async with http.get(board.url.split("?")[0]) as r:
            assert r.status == 403
        async with http.get(board.url) as r:  # the printed URL holds it
            assert r.status == 200


async def test_a_page_that_stops_reading_is_closed_and_nothing_queues_for_it(monkeypatch):
    """A WebSocket whose reader stalls (a socket that takes the handshake, then never reads,
    its receive buffer small): the board's sends block, it closes that page after
    SEND_TIMEOUT, and the next page is served."""
    import base64
    import socket

    from mocaprec.board import server

    monkeypatch.setattr(server, "SEND_TIMEOUT", 0.5)
    state = BoardState()
    pose = np.random.default_rng(0).normal(size=(16, 3)).round(3).tolist()
    async with Board(state, port=0) as board:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", board.port))
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall(f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{board.port}\r\nUpgrade: websocket\r\n"
                     f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                     "Sec-WebSocket-Version: 13\r\n\r\n".encode())  # fmt: skip
        await until(lambda: board.pages == 1)

        async def poses() -> None:  # 200 performers' poses, changing every turn
            k = 0
            while True:
                for p in range(200):
                    state.take({"performer": f"p{p}", "kind": "pose", "t": k, "frame": k,
                                "joints": pose})  # fmt: skip
                k += 1
                await asyncio.sleep(0)

        feeder = asyncio.create_task(poses())
        try:
            await until(lambda: board.closed_slow == 1, 60, "the stalled page closed")
            await until(lambda: board.pages == 0, 30, "the stalled page's handler done")
        finally:
            feeder.cancel()
            sock.close()
        async with aiohttp.ClientSession() as http, http.ws_connect(board.url + "ws") as fresh:
            assert json.loads((await fresh.receive(timeout=10)).data)["type"] == "hello"


# --- the page in a real browser ---------------------------------------------------------------


def serve_with_board() -> tuple[subprocess.Popen, int, str]:
    """``mocaprec serve --board`` with the demo library: (process, OSC port, board URL)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "mocaprec", "serve", "--library", str(demo_library_path()),
         "--osc-in", "127.0.0.1:0", "--osc-out", "none", "--board", "127.0.0.1:0", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    listening = proc.stdout.readline()
    board = proc.stdout.readline()
    assert "OSC on 127.0.0.1:" in listening and "the board: http://" in board, (listening, board)
    port = int(listening.split("OSC on 127.0.0.1:")[1].split()[0].rstrip(",;"))
    return proc, port, board.split("the board: ")[1].strip()


@pytest.fixture
async def browser():
    if CHROMIUM is None:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(
                "CI=true but Debian's chromium is not installed (apt-get install -y chromium)"
            )
        pytest.skip("Debian's chromium is not installed")
    from playwright.async_api import async_playwright

    async with async_playwright() as pw:
        b = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        await b.close()


async def test_the_board_shows_a_replay_live_in_chromium(browser):
    from mocaprec.replay.player import ReplaySettings, Track, load_clips, replay
    from mocaprec.stream.client import OscSender

    proc, port, url = serve_with_board()
    try:
        page = await browser.new_page()
        await page.goto(url)
        settings = ReplaySettings(speed=2)
        clips = load_clips([sample_path("walk"), sample_path("run-2")], settings, pytest.fail)
        sink = await OscSender("127.0.0.1", port, pytest.fail).open()
        playing = asyncio.create_task(
            replay([Track("alice", clips, settings)], sink, show_progress=False)
        )
        card = page.locator('[data-performer="alice"]')
        await card.locator(".rule-label", has_text="walk").wait_for(timeout=30_000)
        await card.locator(".library-label", has_text="walk").wait_for(timeout=30_000)
        assert await card.locator(".nearest li").count() == 5
        drawn = (
            "c => c.getContext('2d').getImageData(0, 0, c.width, c.height).data.some(v => v > 0)"
        )
        await page.wait_for_function(
            f"() => ({drawn})(document.querySelector('[data-performer=alice] .pose'))"
        )
        await card.locator(".nearest li button").first.click()
        clip = card.locator(".clip")
        await page.wait_for_function(
            "() => document.querySelector('[data-performer=alice] .clip').dataset.frame !== undefined"
        )
        first = await clip.get_attribute("data-frame")
        await page.wait_for_function(
            f"() => document.querySelector('[data-performer=alice] .clip').dataset.frame !== '{first}'"
        )
        assert await clip.get_attribute("data-playing")
        await card.locator(".rule-label", has_text="run").wait_for(timeout=30_000)  # in order
        changes = int(await card.locator(".timeline").get_attribute("data-changes"))
        assert changes >= 3  # walk, then run, and the library's
        assert "fps in" in await card.locator(".health").inner_text()
        if shot := os.environ.get("MOCAPREC_BOARD_SCREENSHOT"):  # the docs' picture, this run's
            await page.set_viewport_size({"width": 1100, "height": 760})
            await page.wait_for_timeout(500)  # a frame or two drawn at the new size
            await page.screenshot(path=shot)
        second = await browser.new_page()  # a second page sees the same
        await second.goto(url)
        await second.locator('[data-performer="alice"] .rule-label', has_text="run").wait_for(
            timeout=30_000
        )
        await page.close()
        await second.close()
        await playing
        await sink.close()
        assert proc.poll() is None  # pages closed: the service goes on
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "stopped (" in out


async def test_hostile_text_on_the_wire_is_shown_as_text(browser):
    state = BoardState()
    evil = '<img src=x onerror="window.pwned=1">'
    async with Board(state, port=0) as board:
        state.take({"performer": "evil", "kind": "label", "label": evil, "confidence": 1.0})
        state.take({"performer": "evil", "kind": "match", "knn": {"label": "<script>window.pwned=2</script>", "confidence": 1.0},
                    "matches": [{"clip": evil, "label": evil, "distance": 0.1}]})  # fmt: skip
        page = await browser.new_page()
        await page.goto(board.url)
        card = page.locator('[data-performer="evil"]')
        await card.locator(".rule-label", has_text="<img").wait_for(timeout=10_000)
        assert await card.locator(".rule-label").inner_text() == evil
        assert (
            await card.locator(".library-label").inner_text() == "<script>window.pwned=2</script>"
        )
        assert await page.evaluate("() => window.pwned") is None
        assert await page.locator("img").count() == 0 and await card.locator("script").count() == 0
        await page.close()


async def test_a_board_beside_a_service_hears_it_over_mqtt(mqtt_broker):
    """``mocaprec board --mqtt`` as a client of the wire: a service elsewhere publishes its
    events with poses and health (``--poses``), the board's page is sent them."""
    import uuid

    from mocaprec.engine.library import load_library
    from mocaprec.replay.player import ReplaySettings, Track, load_clips, replay
    from mocaprec.stream.client import OscSender
    from mocaprec.stream.service import Service, ServiceSettings

    prefix = f"board{uuid.uuid4().hex[:8]}/recog/v1"
    settings = ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=None, mqtt=mqtt_broker.url,
                               mqtt_out=prefix)  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "mocaprec", "board", "--mqtt", mqtt_broker.url, "--prefix", prefix,
         "--library", str(demo_library_path()), "--board", "127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        lines = [proc.stderr.readline() for _ in range(2)]
        assert "hearing the service's events: MQTT" in lines[0] and "the board: " in lines[1], lines
        url = lines[1].split("the board: ")[1].strip()
        lib = load_library(demo_library_path())
        async with (
            Service(lib, settings, SessionSettings(poses=30)) as svc,
            aiohttp.ClientSession() as http,
        ):
            await asyncio.wait_for(svc.mqtt.connected.wait(), 30)
            async with http.ws_connect(url + "ws") as ws:
                replay_settings = ReplaySettings(speed=4)
                clips = load_clips([sample_path("walk")], replay_settings, pytest.fail)
                sink = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
                await replay([Track("bob", clips, replay_settings)], sink, show_progress=False)
                await sink.close()
                seen: dict = {"rule": None, "pose": False, "health": None, "nearest": 0}
                while not (
                    seen["rule"] == "walk" and seen["pose"] and seen["health"] and seen["nearest"]
                ):
                    update = json.loads((await ws.receive(timeout=30)).data)
                    for card in update.get("cards", []):
                        seen.update(
                            rule=card["rule"], health=card["health"], nearest=len(card["nearest"])
                        )
                    seen["pose"] |= "bob" in update.get("poses", {})
                assert update.get("link", "").startswith("MQTT") or "link" not in update
                assert seen["health"]["worker"] == "up" and seen["nearest"] == 5
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err


def test_the_demo_with_its_board_stays_up_until_ctrl_c():
    proc = subprocess.Popen(
        [sys.executable, "-m", "mocaprec", "demo", "--speed", "8", "--board", "127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        lines = []
        while not (lines and "stays up until Ctrl-C" in lines[-1]):
            line = proc.stdout.readline()
            assert line, (lines, proc.stderr.read())
            lines.append(line)
        url = next(x for x in lines if "the board: " in x).split("the board: ")[1].strip()

        async def page() -> str:
            async with aiohttp.ClientSession() as http, http.get(url) as r:
                return await r.text()

        assert "<title>mocaprec board</title>" in asyncio.run(page())
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "library said" in out  # the demo's table after the board closed
