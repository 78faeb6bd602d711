"""The service end to end over real sockets on 127.0.0.1 and a real broker.

Real clips are sent frame by frame (the replayer's sinks, i.e. the wire
encoder); what comes out is read as an independent client would.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import threading
import time

import aiomqtt
import numpy as np
import pytest
from pythonosc import osc_bundle_builder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.udp_client import SimpleUDPClient

from mocaprec.cli import main
from mocaprec.cli.demo import demo_library_path
from mocaprec.engine.clip import load_clip
from mocaprec.engine.keyspaces import keyspaces
from mocaprec.engine.library import load_library
from mocaprec.engine.samples import sample_path
from mocaprec.engine.session import SessionSettings
from mocaprec.engine.skeleton import MODEL_JOINTS
from mocaprec.engine.windows import window_ranges
from mocaprec.replay.player import ReplaySettings, Track, load_clips, replay
from mocaprec.stream import wire
from mocaprec.stream.client import MqttSender, OscSender
from mocaprec.stream.service import Service, ServiceSettings

from conftest import until

TIMEOUT = 30  # seconds any single test may wait on the network


async def processed(svc, arrived=None) -> dict:
    """The snapshot once ``arrived(snapshot)`` holds (every frame sent has been read, say)
    and the recognizer has taken every frame that arrived and answered every window due: it
    takes one a loop turn after the datagram, and the test may look first."""
    if arrived is not None:
        await until(lambda: arrived(svc.snapshot()), TIMEOUT, "the frames' arrival")
    await svc.recognizer.settled()
    return svc.snapshot()


def frames_in(performer: str, n: int):
    """``processed``'s test that ``n`` frames of ``performer`` were read off the wire."""
    return lambda snap: snap["performers"].get(performer, {}).get("frames_in", 0) >= n


@pytest.fixture(scope="module")
def demo_lib():
    return load_library(demo_library_path())


class Inbox(asyncio.DatagramProtocol):
    """A bare UDP receiver of the service's OSC output."""

    def __init__(self, prefix: str = wire.MQTT_OUT) -> None:
        self.prefix = prefix
        self.items: list[tuple[str, str, list]] = []
        self.changed = asyncio.Event()

    def datagram_received(self, data, addr) -> None:
        self.items.extend(wire.decode_output(data, self.prefix))
        self.changed.set()

    def of(self, performer: str, kind: str) -> list[list]:
        return [a for p, k, a in self.items if p == performer and k == kind]

    async def wait_for(self, predicate, timeout: float = TIMEOUT) -> None:
        async def loop():
            while not predicate():
                self.changed.clear()
                await self.changed.wait()

        await asyncio.wait_for(loop(), timeout)


async def inbox(prefix: str = wire.MQTT_OUT) -> tuple[asyncio.DatagramTransport, Inbox, int]:
    loop = asyncio.get_running_loop()
    transport, box = await loop.create_datagram_endpoint(
        lambda: Inbox(prefix), local_addr=("127.0.0.1", 0)
    )
    return transport, box, transport.get_extra_info("sockname")[1]


def tracks(names: dict[str, str], settings: ReplaySettings) -> list[Track]:
    out = []
    for performer, sample in names.items():
        clips = load_clips([sample_path(sample)], settings, pytest.fail)
        out.append(Track(performer, clips, settings))
    return out


def rule_labels(box: Inbox, performer: str) -> list[str]:
    labels = [a[0] for a in box.of(performer, "label")]
    return [lab for i, lab in enumerate(labels) if i == 0 or lab != labels[i - 1]]


async def test_osc_in_labels_and_matches_out_over_osc(demo_lib):
    transport, box, port = await inbox()
    settings = ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port))
    async with Service(demo_lib, settings) as svc:
        sink = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
        await replay(
            tracks({"walker": "walk", "runner": "run-2"}, ReplaySettings(speed=4)),
            sink,
            show_progress=False,
        )
        await sink.close()
        await box.wait_for(lambda: box.of("walker", "knn") and box.of("runner", "knn"))
        snap = await processed(svc)
    await box.wait_for(lambda: ["lost"] in box.of("walker", "state"))
    transport.close()
    assert rule_labels(box, "walker")[-1] == "walk"
    assert "walk" in rule_labels(box, "walker") and "run" not in rule_labels(box, "walker")
    assert rule_labels(box, "runner")[-1] == "run"
    knn = [a[0] for a in box.of("walker", "knn")]
    assert knn.count("walk") / len(knn) >= 0.8
    assert box.of("walker", "match") and box.of("walker", "stats")
    assert box.of("walker", "state")[0] == ["active"]
    p = snap["performers"]["walker"]
    assert p["frames_in"] == p["frames"] == load_clip(sample_path("walk")).motion.n_frames
    assert snap["malformed"] == {}


async def mqtt_collect(broker, topics: list[str], out: list, ready: asyncio.Event):
    async with aiomqtt.Client(broker.host, broker.port) as c:
        for t in topics:
            await c.subscribe(t, qos=1)
        ready.set()
        async for m in c.messages:
            out.append((str(m.topic), bytes(m.payload), m.retain))


async def test_mqtt_in_labels_and_matches_out_equal_offline_queries(mqtt_broker, demo_lib, capsys):
    got: list = []
    ready = asyncio.Event()
    collector = asyncio.create_task(mqtt_collect(mqtt_broker, ["recog/v1/#"], got, ready))
    await asyncio.wait_for(ready.wait(), TIMEOUT)
    settings = ServiceSettings(osc_in=None, osc_out=None, mqtt=mqtt_broker.url)
    async with Service(demo_lib, settings, SessionSettings(top=5)) as svc:
        await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
        sink = await MqttSender(mqtt_broker.url, pytest.fail).open()
        await replay(
            tracks({"mq-walker": "walk"}, ReplaySettings(speed=4)), sink, show_progress=False
        )
        await sink.close()
        await until(lambda: sum(t.endswith("/match") for t, _, _ in got) >= 10, TIMEOUT)
    await until(lambda: got[-1][:2] == ("recog/v1/$state", b"offline"), TIMEOUT)
    collector.cancel()
    labels = [json.loads(p)["label"] for t, p, _ in got if t == "recog/v1/mq-walker/label"]
    assert labels and labels[-1] == "walk"
    assert ("recog/v1/$state", b"online", False) in got or (
        "recog/v1/$state",
        b"online",
        True,
    ) in got
    assert got[-1][0] == "recog/v1/$state" and got[-1][1] == b"offline"
    matches = [json.loads(p) for t, p, _ in got if t == "recog/v1/mq-walker/match"]
    assert len(matches) >= 10
    capsys.readouterr()
    for doc in matches:
        w = doc["window"]
        start, end = w["first_frame"] / w["fps"], (w["last_frame"] + 1) / w["fps"]
        assert main(["query", str(demo_library_path()), "sample:walk", "--start", str(start),
                     "--end", str(end), "--top", "5", "--json"]) == 0  # fmt: skip
        offline = json.loads(capsys.readouterr().out)
        assert [m["clip"] for m in doc["matches"]] == [m["clip"] for m in offline["matches"]]
        where = [(m["source"], m["start"]) for m in offline["matches"]]
        assert [(m["source"], m["start"]) for m in doc["matches"]] == where
        for m in doc["matches"]:  # the demo library's segments: <file>@<start seconds>
            assert m["start"] == pytest.approx(float(m["clip"].split("@")[1]), abs=0.006)
            assert m["source"].endswith(m["clip"].split("@")[0] + ".bvh.gz")
        np.testing.assert_allclose(
            [m["distance"] for m in doc["matches"]],
            [m["distance"] for m in offline["matches"]],
            rtol=1e-9,
        )
        assert doc["knn"]["label"] == offline["label"]


async def test_channels_form_over_osc_and_mqtt(mqtt_broker, demo_lib):
    transport, box, port = await inbox()
    settings = ServiceSettings(
        osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port), mqtt=mqtt_broker.url
    )
    form = ReplaySettings(speed=0, form="channels")
    async with Service(demo_lib, settings) as svc:
        await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
        osc = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
        mq = await MqttSender(mqtt_broker.url, pytest.fail, binary=True).open()
        await asyncio.gather(
            replay(tracks({"ch-osc": "run-2"}, form), osc, show_progress=False),
            replay(tracks({"ch-mqtt": "walk"}, form), mq, show_progress=False),
        )
        await osc.close()
        await mq.close()
        await box.wait_for(lambda: rule_labels(box, "ch-mqtt")[-1:] == ["walk"])
        snap = await processed(svc)
    transport.close()
    assert rule_labels(box, "ch-osc")[-1] == "run"
    assert snap["performers"]["ch-osc"]["frames"] == load_clip(sample_path("run-2")).motion.n_frames
    assert snap["malformed"] == {}


async def test_the_per_joint_form_over_osc_is_recognized_as_the_frame_form(demo_lib, caplog):
    """One performer in the per-joint form, one in the frame form, same clip: the same
    labels; a frame with a joint lost on the way is given up, counted, and the rest go on."""
    transport, box, port = await inbox()
    settings = ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port))
    clip = load_clip(sample_path("walk"))
    async with Service(demo_lib, settings) as svc:
        osc = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
        await asyncio.gather(
            replay(tracks({"per-joint": "walk"}, ReplaySettings(speed=0, form="joints")), osc,
                   show_progress=False),
            replay(tracks({"whole": "walk"}, ReplaySettings(speed=0)), osc, show_progress=False),
        )  # fmt: skip
        # then a frame without its left foot, and a later whole one
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        n = clip.motion.n_frames
        joints = clip.model_positions[-1] * 0.01
        messages, _ = wire.split_packet(wire.encode_joints("per-joint", n / 30, n, joints))
        tx.sendto(wire.osc_bundle(messages[:12] + messages[13:]), ("127.0.0.1", svc.osc_port))
        tx.sendto(
            wire.encode_joints("per-joint", (n + 1) / 30, n + 1, joints),
            ("127.0.0.1", svc.osc_port),
        )
        tx.close()
        await osc.close()
        for who in ("per-joint", "whole"):
            await box.wait_for(lambda who=who: rule_labels(box, who)[-1:] == ["walk"])
        snap = await processed(
            svc,
            lambda snap: (
                frames_in("per-joint", n + 1)(snap)
                and frames_in("whole", n)(snap)
                and snap["malformed"].get("incomplete") == 1
            ),
        )
    transport.close()
    assert rule_labels(box, "per-joint") == rule_labels(box, "whole")
    assert snap["performers"]["per-joint"]["frames"] == n + 1
    assert snap["performers"]["whole"]["frames"] == n
    assert snap["malformed"] == {"incomplete": 1}
    logged = [r.getMessage() for r in caplog.records if "given up" in r.getMessage()]
    assert len(logged) == 1 and f"frame {n} given up without l_foot" in logged[0]
    assert "from 127.0.0.1:" in logged[0]


async def test_a_python_osc_sender_of_design_bundles_is_recognized(demo_lib):
    """A sender written from DESIGN alone, with python-osc: one bundle per frame, its time
    tag the capture time (Unix seconds), the message the frame index and 48 floats. Its
    labels are those of the same clip in our form; a frame in an "immediately" bundle is
    taken at its arrival time."""
    transport, box, port = await inbox()
    settings = ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port))
    clip = load_clip(sample_path("walk"))
    start = 1_797_000_000.0
    async with Service(demo_lib, settings) as svc:
        client = SimpleUDPClient("127.0.0.1", svc.osc_port)  # non-blocking: loopback takes it
        for i, joints in enumerate(clip.model_positions * 0.01):
            b = osc_bundle_builder.OscBundleBuilder(start + i / clip.motion.fps)
            m = OscMessageBuilder("/mocap/v1/design/frame")
            m.add_arg(i, "i")
            for x in joints.reshape(-1):
                m.add_arg(float(x), "f")
            b.add_content(m.build())
            client.send(b.build())
        b = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)
        m = OscMessageBuilder("/mocap/v1/arrival/frame")
        m.add_arg(0, "i")
        for x in clip.model_positions[0].reshape(-1) * 0.01:
            m.add_arg(float(x), "f")
        b.add_content(m.build())
        client.send(b.build())
        client.close()
        osc = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
        await replay(tracks({"ours": "walk"}, ReplaySettings(speed=0)), osc, show_progress=False)
        await osc.close()
        for who in ("design", "ours"):
            await box.wait_for(lambda who=who: rule_labels(box, who)[-1:] == ["walk"])
        snap = await processed(svc, frames_in("design", clip.motion.n_frames))
        arrival = svc.recognizer.sessions["arrival"].last_t
    transport.close()
    assert rule_labels(box, "design") == rule_labels(box, "ours")
    assert snap["performers"]["design"]["frames"] == clip.motion.n_frames
    # a window's end goes out as the capture time it was (float64: Unix seconds survive)
    ends = [a[5] for a in box.of("design", "stats")]
    times = start + np.arange(clip.motion.n_frames) / clip.motion.fps
    assert ends and all(np.abs(times - end).min() < 1e-6 for end in ends)
    assert abs(arrival - time.time()) < TIMEOUT
    assert snap["malformed"] == {}


async def test_osc_addresses_take_the_configured_prefixes(demo_lib):
    """Frames under the service's OSC prefix are recognized, events go out under its own;
    a frame under the default prefix is then not ours: counted, as any unknown address."""
    transport, box, port = await inbox("studio-a/recog")
    settings = ServiceSettings(
        osc_in=("127.0.0.1", 0),
        osc_out=("127.0.0.1", port),
        osc_in_prefix="studio-a/mocap",
        osc_out_prefix="studio-a/recog",
    )
    async with Service(demo_lib, settings) as svc:
        sink = await OscSender(
            "127.0.0.1", svc.osc_port, pytest.fail, prefix="studio-a/mocap"
        ).open()
        await replay(tracks({"walker": "walk"}, ReplaySettings(speed=0)), sink, show_progress=False)
        await sink.close()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(
            wire.encode_frame("walker", 99.0, 9999, np.zeros((16, 3))), ("127.0.0.1", svc.osc_port)
        )
        tx.close()
        await box.wait_for(lambda: rule_labels(box, "walker")[-1:] == ["walk"])
        snap = await processed(svc, lambda snap: snap["malformed"].get("address") == 1)
    transport.close()
    assert snap["performers"]["walker"]["frames"] == load_clip(sample_path("walk")).motion.n_frames
    assert snap["malformed"] == {"address": 1}
    with pytest.raises(ValueError, match="prefix"):
        ServiceSettings(osc_out_prefix="/recog/v1/")


async def test_garbage_and_truncated_bundles_do_not_cost_good_frames(demo_lib):
    transport, box, port = await inbox()
    clip = load_clip(sample_path("run-2"))
    frames = [
        wire.encode_frame("mixed", i / 30, i, f * 0.01) for i, f in enumerate(clip.model_positions)
    ]
    async with Service(
        demo_lib, ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port))
    ) as svc:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        to = ("127.0.0.1", svc.osc_port)
        for i, f in enumerate(frames):
            tx.sendto(f, to)
            if i % 10 == 3:
                tx.sendto(b"\x00garbage" * (i % 7 + 1), to)
            if i % 10 == 6:
                tx.sendto(
                    wire.osc_bundle([frames[0], f])[:-17], to
                )  # truncated: frame 0 again (dropped), cut
            if i % 25 == 9:
                tx.sendto(wire.osc_message("/mocap/v1/mixed/frame", "di", 0.0, 1), to)
            await asyncio.sleep(0)  # the service reads the socket between datagrams
        tx.close()
        await box.wait_for(lambda: rule_labels(box, "mixed")[-1:] == ["run"])
        snap = await processed(
            svc, lambda snap: snap["performers"]["mixed"]["frames"] == len(frames)
        )
    transport.close()
    p = snap["performers"]["mixed"]
    assert p["frames"] == len(frames)  # every good frame processed
    n = len(frames)
    assert snap["malformed"]["address"] == sum(1 for i in range(n) if i % 10 == 3)
    assert snap["malformed"]["truncated"] == sum(1 for i in range(n) if i % 10 == 6)
    assert snap["malformed"]["arguments"] == sum(1 for i in range(n) if i % 25 == 9)
    assert p["out_of_order"] + p["duplicate"] == sum(1 for i in range(n) if i % 10 == 6)


async def test_python_osc_s_float_times_are_counted_and_the_performer_goes_on(demo_lib):
    """python-osc's ``send_message`` with ``time.time()`` sends the capture time as a 32-bit
    float: each such frame is a bad packet (``time``), logged, and the same performer's
    frames with the time as a 64-bit float are then recognized."""
    from pythonosc.osc_message_builder import OscMessageBuilder

    def built(t: float, tag: str | None, i: int, joints: np.ndarray) -> bytes:
        """As python-osc builds a message; ``send_message`` passes no tag (a float is 'f')."""
        message = OscMessageBuilder("/mocap/v1/cam/frame")
        message.add_arg(t, tag)
        message.add_arg(i)
        for v in joints.ravel().tolist():
            message.add_arg(v)
        return message.build().dgram

    transport, box, port = await inbox()
    clip = load_clip(sample_path("run-2"))
    start = time.time()
    async with Service(
        demo_lib, ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port))
    ) as svc:
        to = ("127.0.0.1", svc.osc_port)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for i, f in enumerate(clip.model_positions[:20]):
                tx.sendto(built(start + i / 30, None, i, f * 0.01), to)
                await asyncio.sleep(0)  # the service reads the socket between datagrams
            for i, f in enumerate(clip.model_positions):
                tx.sendto(built(start + i / 30, "d", i, f * 0.01), to)
                await asyncio.sleep(0)
        await box.wait_for(lambda: rule_labels(box, "cam")[-1:] == ["run"])
        snap = await processed(svc, frames_in("cam", len(clip.model_positions)))
    transport.close()
    assert snap["malformed"] == {"time": 20}
    assert snap["performers"]["cam"]["frames"] == len(clip.model_positions)


async def test_a_decoder_bug_costs_one_message_not_its_bundle(demo_lib, monkeypatch):
    """Whatever a decoder raises besides WireError loses that message alone: counted as
    internal, the other messages of its bundle and the later datagrams still read."""
    real = wire.decode_osc_message

    def buggy(data, *args, **kwargs):
        if b"/buggy/" in data:
            raise IndexError("a bug")
        return real(data, *args, **kwargs)

    monkeypatch.setattr(wire, "decode_osc_message", buggy)
    async with Service(demo_lib, ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=None)) as svc:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        joints = load_clip(sample_path("walk")).model_positions[:3] * 0.01
        for i, f in enumerate(joints):
            bundle = [
                wire.encode_frame("buggy", i / 30, i, f),
                wire.encode_frame("fine", i / 30, i, f),
            ]
            tx.sendto(wire.osc_bundle(bundle), ("127.0.0.1", svc.osc_port))
        tx.close()
        snap = await processed(svc, frames_in("fine", 3))
    assert snap["performers"]["fine"]["frames"] == 3 and "buggy" not in snap["performers"]
    assert snap["malformed"] == {"internal": 3}


async def test_a_flood_drops_the_oldest_frames_counted_and_the_service_lives(demo_lib):
    transport, box, port = await inbox()
    clip = load_clip(sample_path("walk"))
    positions = clip.model_positions * 0.01
    session = SessionSettings(queue=64, fps=30.0)
    async with Service(
        demo_lib, ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port)), session
    ) as svc:
        to = ("127.0.0.1", svc.osc_port)
        sent = 30000  # as fast as a thread can send: far beyond 10x a 30 fps stream

        def flood() -> None:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
                for i in range(sent):
                    tx.sendto(
                        wire.encode_frame("flood", i / 30, i, positions[i % len(positions)]), to
                    )

        thread = threading.Thread(target=flood)
        thread.start()
        flooded = asyncio.get_running_loop().run_in_executor(None, thread.join)
        peak = 0
        while not flooded.done():  # the queue looked at every millisecond of the flood
            peak = max(peak, svc.recognizer.queued("flood"))
            await asyncio.wait({flooded}, timeout=0.001)
        await svc.recognizer.settled()  # the flood's queue taken: the calm walk comes after
        sink = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
        await replay(tracks({"calm": "walk"}, ReplaySettings(speed=8)), sink, show_progress=False)
        await sink.close()
        await box.wait_for(lambda: rule_labels(box, "calm")[-1:] == ["walk"])
        snap = await processed(svc, frames_in("calm", clip.motion.n_frames))
    transport.close()
    f = snap["performers"]["flood"]
    assert peak <= 64  # memory bounded by the queue
    assert f["dropped_queue"] > 0  # the flood overflowed our queue, not (only) the kernel's
    kernel = snap["osc"]["kernel_drops"] or 0
    assert f["frames_in"] + kernel <= sent
    dropped = ("duplicate", "out_of_order", "glitch", "lost_joint", "degenerate", "rate")
    held = f["queued"] + f["apart"]  # every frame in: taken, queued, held apart or counted
    assert f["frames_in"] == f["dropped_queue"] + f["frames"] + held + sum(f[k] for k in dropped)
    assert snap["performers"]["calm"]["frames"] == clip.motion.n_frames  # the service lived on


async def test_broker_stopped_and_restarted_mid_stream(restartable_broker, demo_lib):
    broker = restartable_broker.broker
    settings = ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=None, mqtt=broker.url)
    async with Service(demo_lib, settings) as svc:
        await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
        restartable_broker.stop()
        await until(lambda: not svc.mqtt.connected.is_set(), TIMEOUT, "the link down")
        assert not svc.mqtt.connected.is_set()
        sink = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
        await replay(tracks({"outage": "walk"}, ReplaySettings(speed=0)), sink, show_progress=False)
        await sink.close()
        n = load_clip(sample_path("walk")).motion.n_frames
        await processed(svc, frames_in("outage", n))
        waiting = svc.snapshot()["mqtt"]["waiting"]
        assert waiting > 0  # events held for the broker, counted, not lost silently
        restartable_broker.start()
        await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
        assert svc.mqtt.connects == 2
        got: list = []
        ready = asyncio.Event()
        collector = asyncio.create_task(mqtt_collect(broker, ["recog/v1/#"], got, ready))
        await asyncio.wait_for(ready.wait(), TIMEOUT)
        await until(lambda: any(t == "recog/v1/outage/label" for t, _, _ in got) and (
            "recog/v1/$state", b"online", True) in got, TIMEOUT)  # fmt: skip
        collector.cancel()
        snap = await processed(svc)
    labels = [json.loads(p)["label"] for t, p, r in got if t == "recog/v1/outage/label" and r]
    assert labels[-1:] == ["walk"]  # republished, retained, after the outage
    assert ("recog/v1/$state", b"online", True) in got
    assert snap["performers"]["outage"]["frames"] == load_clip(sample_path("walk")).motion.n_frames


async def test_vmc_frames_are_recognized(demo_lib):
    from test_wire import vmc_bundle

    transport, box, port = await inbox()
    clip = load_clip(sample_path("walk"))
    rng = np.random.default_rng(5)
    settings = ServiceSettings(
        osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port), vmc_performer="vtuber"
    )
    async with Service(demo_lib, settings) as svc:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i, f in enumerate(clip.model_positions):
            tx.sendto(vmc_bundle(f * 0.01, rng, i / 30), ("127.0.0.1", svc.osc_port))
            if i % 20 == 0:
                await asyncio.sleep(0)  # the service reads the socket
        tx.close()
        await box.wait_for(lambda: rule_labels(box, "vtuber")[-1:] == ["walk"])
    transport.close()


async def test_a_silent_performer_is_lost_and_comes_back_active():
    from mocaprec.stream.clock import SteppedClock
    from mocaprec.stream.recognizer import Recognizer, StateEvent

    clock = SteppedClock()
    clip = load_clip(sample_path("run"))
    frames = clip.model_positions * 0.01
    async with Recognizer(None, SessionSettings(timeout=0.3), clock=clock) as rec:
        events = rec.events()
        for i in range(30):
            rec.feed(wire.Frame("quiet", i / 30, i, frames[i]))
        await clock.step(1.0)  # silent for longer than the timeout
        assert "quiet" not in rec.sessions
        for i in range(30, 40):
            rec.feed(wire.Frame("quiet", i / 30 + 5.0, i, frames[i]))
        await clock.step(0)
        assert "quiet" in rec.sessions
    states = []
    async for e in events:
        if isinstance(e, StateEvent):
            states.append(e.state)
    assert states == ["active", "lost", "active", "lost"]  # the last one at shutdown


async def test_the_timeout_is_kept_on_the_recognizers_clock():
    """With a clock of its own (a test's, a simulation's) a performer is lost when that
    clock says it has been silent for the timeout (3 s here), however little real time
    passed, and not before: the clock drives the watcher's looks too, so the test steps
    it and never sleeps."""
    from mocaprec.stream.clock import SteppedClock
    from mocaprec.stream.recognizer import Recognizer

    clock = SteppedClock(100.0)
    frames = load_clip(sample_path("run")).model_positions * 0.01
    async with Recognizer(None, clock=clock) as rec:
        for i in range(30):
            rec.feed(wire.Frame("quiet", i / 30, i, frames[i]))
        await clock.step(0)  # the frames taken
        await clock.step(rec.settings.timeout - 0.1)  # every look of the watcher on the way
        assert "quiet" in rec.sessions
        await clock.step(0.5)  # past the timeout, and the next look
        assert "quiet" not in rec.sessions
        assert rec.snapshot()["performers"]["quiet"]["label"] == "lost"


async def test_the_longest_lost_performers_past_max_lost_are_forgotten(monkeypatch):
    """A service that sees ever new performer names keeps the counters of the last MAX_LOST
    lost ones only; one forgotten that comes back starts afresh, one kept goes on counting.
    On a stepped clock: the timeouts pass when the test says, never on the wall clock."""
    from mocaprec.stream import recognizer
    from mocaprec.stream.clock import SteppedClock

    monkeypatch.setattr(recognizer, "MAX_LOST", 3)
    clock = SteppedClock()
    frames = load_clip(sample_path("run")).model_positions * 0.01
    async with recognizer.Recognizer(None, SessionSettings(timeout=0.5), clock=clock) as rec:
        for k in range(6):  # lost in this order: p0 first
            for i in range(5):
                rec.feed(wire.Frame(f"p{k}", i / 30, i, frames[i]))
            await clock.step(0.02)
        await clock.step(1.0)  # every one silent past the timeout
        assert not rec.sessions
        snap = rec.snapshot()["performers"]
        assert sorted(snap) == ["p3", "p4", "p5"]
        assert {v["label"] for v in snap.values()} == {"lost"}
        assert not {"p0", "p1", "p2"} & rec.performers
        for name in ("p0", "p5"):
            for i in range(5, 10):
                rec.feed(wire.Frame(name, i / 30 + 5.0, i, frames[i]))
        await clock.step(0)
        snap = rec.snapshot()["performers"]
        assert snap["p0"]["frames_in"] == 5 and snap["p5"]["frames_in"] == 10
        assert sorted(snap) == ["p0", "p3", "p4", "p5"]  # p0 active again, not lost
        for k in (6, 7, 8):  # three more lost while p0 and p5 go on: the active are not forgotten
            rec.feed(wire.Frame(f"p{k}", 0.0, 0, frames[0]))
        await clock.step(0)
        assert {"p6", "p7", "p8"} <= set(rec.sessions)
        i = 10
        for _ in range(20):  # 1 s of the clock: p0 and p5 a frame every 0.05 s
            for name in ("p0", "p5"):
                rec.feed(wire.Frame(name, i / 30 + 5.0, i, frames[i % len(frames)]))
            i += 1
            await clock.step(0.05)  # far within the timeout: p0 and p5 stay active
        assert not {"p6", "p7", "p8"} & set(rec.sessions)
        snap = rec.snapshot()["performers"]
        assert sorted(snap) == ["p0", "p5", "p6", "p7", "p8"]
        assert snap["p0"]["frames_in"] == i - 5 and snap["p5"]["frames_in"] == i
        assert snap["p0"]["label"] != "lost" and snap["p6"]["label"] == "lost"


@pytest.mark.parametrize("form", ["positions", "channels", "keypoints"])
async def test_another_capture_system_at_120_fps_is_recognized(form, tmp_path, demo_lib):
    """CMU names, metres, ZYX rotations, 120 fps: the live path must not notice; nor when
    the replayer sends it as a camera app's MediaPipe landmarks about the hips."""
    from test_other_captures import as_other_capture

    from conftest import DATA

    path = as_other_capture(DATA / "dataset-2/dataset-2_walk_masculine_002.bvh.gz", tmp_path)
    transport, box, port = await inbox()
    settings = ReplaySettings(speed=4, form=form)
    async with Service(
        demo_lib, ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port))
    ) as svc:
        sink = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
        clips = load_clips([path], settings, pytest.fail)
        assert clips[0].fps == pytest.approx(120.0)
        await replay([Track("cmu", clips, settings)], sink, show_progress=False)
        await sink.close()
        await box.wait_for(
            lambda: box.of("cmu", "knn") and rule_labels(box, "cmu")[-1:] == ["walk"]
        )
        snap = await processed(svc)
    transport.close()
    assert snap["malformed"] == {}
    assert snap["performers"]["cmu"]["frames"] == len(clips[0].frames)
    assert snap["performers"]["cmu"]["in_place"] == (form == "keypoints")
    knn = [a[0] for a in box.of("cmu", "knn")]
    assert knn.count("walk") / len(knn) >= 0.7, knn


async def test_channel_rows_that_put_a_joint_out_of_range_are_counted(caplog):
    """Finite channel values can still put a joint a light year away: that row is bad
    ("arguments"), the performer's other rows go on."""
    from mocaprec.stream.recognizer import Recognizer

    clip = load_clip(sample_path("walk"))
    rows = clip.motion.channels[:40]
    async with Recognizer(None) as rec:
        rec.feed(wire.Hierarchy("ch", clip.motion.hierarchy.text))
        for i, row in enumerate(rows):
            rec.feed(wire.Channels("ch", i / 30, i, row))
            if i == 20:
                far = row.copy()
                far[0] = 1e300  # the root's x position
                rec.feed(wire.Channels("ch", i / 30 + 0.01, i, far))
            await asyncio.sleep(0)
        await rec.settled()
        snap = rec.snapshot()
    assert snap["malformed"] == {"arguments": 1}
    assert snap["performers"]["ch"]["frames"] == len(rows)
    logged = [r.getMessage() for r in caplog.records if "beyond" in r.getMessage()]
    assert len(logged) == 1 and "ch: frame 20: these channel values" in logged[0]


async def test_bad_frames_from_the_python_api_are_counted_and_the_session_goes_on():
    from mocaprec.stream.recognizer import LabelEvent, Recognizer

    clip = load_clip(sample_path("run-2"))
    frames = clip.model_positions * 0.01
    async with Recognizer(None) as rec:
        events = rec.events()
        for i, f in enumerate(frames):
            rec.feed(wire.Frame("api", i / 30, i, f))
            if i == 10:
                rec.feed(wire.Frame("api", i / 30 + 0.01, i, f[:15]))  # a joint short
                bad = f.copy()
                bad[3, 1] = np.inf  # (a NaN is a joint lost, held: not malformed)
                rec.feed(wire.Frame("api", i / 30 + 0.02, i, bad))
                rec.feed(wire.Frame("a/b", i / 30, i, f))  # not a wire name
                rec.feed(wire.Channels("api", i / 30, i, np.zeros(4)))  # no hierarchy
                rec.feed(wire.Frame("api", i / 30 + 0.03, 2**40, f))  # an index past int32
                rec.feed(wire.Frame("api", i / 30 + 0.04, 1.5, f))  # not a whole number
                rec.feed(wire.Frame("api", "soon", i, f))  # a time that is not a number
                rec.feed(wire.Frame(7, i / 30, i, f))  # a name that is not a str
                rec.feed(wire.Hierarchy("api", None))  # no text
                rec.feed(wire.Hierarchy("a/b", "HIERARCHY"))  # not a wire name
            await asyncio.sleep(0)
        await rec.settled()
        snap = rec.snapshot()
    assert snap["malformed"] == {
        "arguments": 4, "nan": 1, "performer": 3, "no_hierarchy": 1, "hierarchy": 1
    }  # fmt: skip
    assert snap["performers"]["api"]["frames"] == len(frames)
    labels = [e.label for e in [e async for e in events] if isinstance(e, LabelEvent)]
    assert labels[-1] == "run"


async def test_keyspace_changes_out_over_osc_and_mqtt(mqtt_broker, demo_lib):
    """With keyspaces on, each joint's keyspaces of the replayed clip arrive over both
    transports, and they are the offline keyspaces; listen's OSC reader reads them."""
    from mocaprec.cli.live import format_document
    from mocaprec.stream.documents import osc_documents

    got: list = []
    ready = asyncio.Event()
    collector = asyncio.create_task(mqtt_collect(mqtt_broker, ["recog/v1/ks/keyspace"], got, ready))
    await asyncio.wait_for(ready.wait(), TIMEOUT)
    transport, box, port = await inbox()
    settings = ServiceSettings(
        osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port), mqtt=mqtt_broker.url
    )
    clip = load_clip(sample_path("walk"))
    m = clip.scheme.noise_frames(clip.body.fps)
    offline = keyspaces(clip.codes, clip.body.fps, m, final=False)
    want = sorted(
        (MODEL_JOINTS[j], int(c), int(s)) for j in range(16) for c, s, _ in offline[j].absorbed
    )
    async with Service(demo_lib, settings, SessionSettings(keyspaces=True)) as svc:
        await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
        sink = await OscSender("127.0.0.1", svc.osc_port, pytest.fail).open()
        # paced: a burst of 260 datagrams at once can overflow a UDP receive buffer
        await replay(tracks({"ks": "walk"}, ReplaySettings(speed=4)), sink, show_progress=False)
        await sink.close()
        await box.wait_for(lambda: len(box.of("ks", "keyspace")) >= len(want))
        await until(lambda: len(got) >= len(want), TIMEOUT)
    collector.cancel()
    transport.close()
    osc = box.of("ks", "keyspace")
    assert sorted((j, c, f) for j, c, _, f in osc) == want
    assert all(t == pytest.approx(f / clip.body.fps) for _, _, t, f in osc)
    docs = [json.loads(p) for _, p, _ in got]
    assert sorted((d["joint"], d["code"], d["frame"]) for d in docs) == want
    doc = osc_documents(wire.osc_keyspace("ks", "l_foot", 9, 1.5, 45))[0]
    assert doc == {"performer": "ks", "kind": "keyspace", "joint": "l_foot", "code": 9,
                   "t": 1.5, "frame": 45}  # fmt: skip
    assert format_document(doc).split()[-4:] == ["space", "l_foot", "9", "F..X"]
    bad = wire.osc_message("/recog/v1/ks/keyspace", "sfdi", "l_foot", 9.0, 1.5, 45)
    with pytest.raises(wire.WireError, match="expected ,sidi, got str, float, float, int"):
        osc_documents(bad)  # listen says so in one line and reads on
    from mocaprec.cli.live import format_event
    from mocaprec.engine.session import KeyspaceChange
    from mocaprec.stream.documents import event_document

    change = KeyspaceChange("ks", 1.6, "l_foot", 9, 1.5, 45)
    assert event_document(change) == doc  # serve --json prints what listen --json prints
    assert format_event(change) == format_document(doc)


async def test_two_services_on_one_broker_own_their_topic_prefixes(mqtt_broker):
    """DESIGN's scale-out: workers own a partition of performers by topic prefix. Frames
    published under one prefix reach only the service of that prefix, whose events go out
    under its own."""
    got: list = []
    ready = asyncio.Event()
    collector = asyncio.create_task(mqtt_collect(mqtt_broker, ["#"], got, ready))
    await asyncio.wait_for(ready.wait(), TIMEOUT)
    site = ServiceSettings(osc_in=None, osc_out=None, mqtt=mqtt_broker.url,
                           mqtt_in="site-a/mocap/v1", mqtt_out="site-a/recog/v1")  # fmt: skip
    plain = ServiceSettings(osc_in=None, osc_out=None, mqtt=mqtt_broker.url)
    async with Service(None, site) as a, Service(None, plain) as b:
        await asyncio.wait_for(a.mqtt.connected.wait(), TIMEOUT)
        await asyncio.wait_for(b.mqtt.connected.wait(), TIMEOUT)
        sink = await MqttSender(mqtt_broker.url, pytest.fail, prefix="site-a/mocap/v1").open()
        await replay(tracks({"ann": "walk"}, ReplaySettings(speed=0)), sink, show_progress=False)
        await sink.close()
        await processed(a, frames_in("ann", 273))
        seen_a, seen_b = a.snapshot()["performers"], b.snapshot()["performers"]
        await until(lambda: "site-a/recog/v1/ann/label" in {t for t, _, _ in got}, TIMEOUT)
    collector.cancel()
    assert seen_a["ann"]["frames"] == 273 and "ann" not in seen_b
    topics = {t for t, _, _ in got}
    assert "site-a/recog/v1/ann/label" in topics and "site-a/mocap/v1/ann/frame" in topics
    assert not any(t.startswith("recog/v1/ann") for t in topics)
    with pytest.raises(ValueError, match="topic or address prefix"):
        ServiceSettings(mqtt_in="/mocap/v1")
    with pytest.raises(ValueError, match="different topic prefixes"):
        ServiceSettings(mqtt_in="x", mqtt_out="x")


async def test_a_camera_that_loses_a_hand_is_still_recognized(demo_lib):
    """Over OSC, one performer's right hand is NaN (lost by the camera) on a third of a
    second of every two: its frames are held, not malformed, and its labels are those of
    the same walk sent whole."""
    transport, box, port = await inbox()
    settings = ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port))
    clip = load_clip(sample_path("walk"))
    fps = clip.motion.fps
    hand = MODEL_JOINTS.index("r_hand")
    lost = [i for i in range(clip.motion.n_frames) if i % 60 >= 50]
    async with Service(demo_lib, settings) as svc:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i, joints in enumerate(clip.model_positions * 0.01):
            sock.sendto(wire.encode_frame("whole", i / fps, i, joints), ("127.0.0.1", svc.osc_port))
            if i in lost:
                joints = joints.copy()
                joints[hand] = np.nan
            sock.sendto(
                wire.encode_frame("camera", i / fps, i, joints), ("127.0.0.1", svc.osc_port)
            )
        sock.close()
        for who in ("whole", "camera"):
            await box.wait_for(lambda who=who: rule_labels(box, who)[-1:] == ["walk"])
        n = clip.motion.n_frames
        snap = await processed(
            svc, lambda snap: frames_in("whole", n)(snap) and frames_in("camera", n)(snap)
        )
    transport.close()
    camera = snap["performers"]["camera"]
    assert camera["frames"] == clip.motion.n_frames and camera["held"] == len(lost)
    assert camera["lost_joint"] == 0 and snap["malformed"] == {}
    assert rule_labels(box, "camera") == rule_labels(box, "whole")


async def test_a_joint_lost_too_long_drops_frames_with_one_log_line_and_the_session_goes_on(caplog):
    from mocaprec.stream.recognizer import LabelEvent, Recognizer

    clip = load_clip(sample_path("walk"))
    fps = clip.motion.fps
    hand = MODEL_JOINTS.index("l_hand")
    with caplog.at_level("WARNING", logger="mocaprec.recognizer"):
        async with Recognizer(None) as rec:
            events = rec.events()
            for i, joints in enumerate(clip.model_positions * 0.01):
                lost = 60 <= i < 150  # 3 s without the hand: held 1 s, then dropped
                if lost:
                    joints = joints.copy()
                    joints[hand] = np.nan
                rec.feed(wire.Frame("cam", i / fps, i, joints))  # validated() sees the NaN
                await asyncio.sleep(0)
            await rec.settled()
            snap = rec.snapshot()
    counts = snap["performers"]["cam"]
    assert counts["held"] == 31 and counts["lost_joint"] == 59 and snap["malformed"] == {}
    lines = [r.getMessage() for r in caplog.records if "dropped: a joint lost" in r.getMessage()]
    assert lines and lines[0].startswith("cam: frame 91 dropped") and len(lines) <= 4
    labels = [e for e in [e async for e in events] if isinstance(e, LabelEvent) and e.t > 150 / fps]
    assert labels and labels[-1].label == "walk"  # after the hand is back


async def test_a_z_up_hierarchy_over_the_channels_form_is_read_upright():
    """The channels form's up axis comes from the session's probe as for positions: a
    hierarchy turned Z up (a parent joint rotating the whole body +90° about X) is read +z."""
    from mocaprec.stream.recognizer import Recognizer

    clip = load_clip(sample_path("walk"))
    text = (
        clip.motion.hierarchy.text.replace(
            "HIERARCHY\nROOT joint_Root\n{",
            "HIERARCHY\nROOT ZUp\n{\n\tOFFSET 0 0 0\n\tCHANNELS 1 Xrotation\n\tJOINT joint_Root\n\t{",
            1,
        ).rstrip()
        + "\n}\n"
    )  # the hierarchy text ends with the old root's brace
    rows = np.column_stack([np.full(60, 90.0), clip.motion.channels[:60]])
    async with Recognizer(None) as rec:
        rec.feed(wire.Hierarchy("z", text))
        for i, row in enumerate(rows):
            rec.feed(wire.Channels("z", i / 30, i, row))
            await asyncio.sleep(0)
        await rec.settled()
        session = rec.sessions["z"]
        snap = rec.snapshot()
    assert snap["malformed"] == {} and snap["performers"]["z"]["frames"] == len(rows)
    assert session.body.up == (0.0, 0.0, 1.0)


async def test_a_burst_over_mqtt_reaches_the_recognizer_in_batches(mqtt_broker):
    """aiomqtt's iterator yields to the loop after every message; the link takes what else a
    socket read queued before it yields, so a tick of many performers' frames is processed
    together (before, one frame a wake-up), in order, none lost, a bad one counted."""
    walk = load_clip(sample_path("walk")).model_positions
    performers, ticks = 16, 30
    prefix = "burst/mocap/v1"  # the broker is shared: other tests' retained messages stay out
    settings = ServiceSettings(osc_in=None, osc_out=None, mqtt=mqtt_broker.url,
                               mqtt_in=prefix, mqtt_out="burst/recog/v1")  # fmt: skip
    async with Service(None, settings) as svc:
        await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
        async with aiomqtt.Client(mqtt_broker.host, mqtt_broker.port) as pub:
            for i in range(ticks):
                for k in range(performers):
                    payload = wire.encode_binary(i / 30, i, walk[i])
                    await pub.publish(wire.mqtt_topic("frame", f"b{k}", prefix), payload, qos=0)
                if i == ticks // 2:
                    await pub.publish(wire.mqtt_topic("frame", "b0", prefix), b"\x00garbage")
                await asyncio.sleep(0)  # a tick's frames in one burst
        await until(lambda: svc.mqtt.received == performers * ticks + 1, TIMEOUT)
        snap = await processed(svc)
        batches = svc.recognizer.batches
    frames = {p: s["frames"] for p, s in snap["performers"].items()}
    assert frames == {f"b{k}": ticks for k in range(performers)}
    assert sum(snap["malformed"].values()) == 1
    assert 1 <= batches < performers * ticks  # fewer turns than frames: several a turn


async def test_performers_that_start_together_query_in_turn(demo_lib):
    """Eight performers whose frames come in the same ticks (one capture system's actors)
    get window phases spread over the hop: their queries come due in different ticks, each
    performer's still every hop, each window the one `window_ranges` cuts at its phase."""
    from mocaprec.stream.recognizer import PHASE_STEP, MatchEvent, Recognizer

    walk = load_clip(sample_path("walk"))
    fps, n, hop = walk.body.fps, walk.motion.n_frames, 0.5
    names = [f"actor{k}" for k in range(8)]
    due: dict[str, list[tuple[int, int]]] = {p: [] for p in names}
    async with Recognizer(demo_lib, SessionSettings(hop=hop)) as rec:
        events = rec.events()
        for i, frame in enumerate(walk.model_positions):
            for p in names:
                rec.feed(wire.Frame(p, i / fps, i, frame * 0.01))
            await rec.settled()  # each tick's queries answered: none is skipped as late
        assert not any(s.queries_skipped for s in rec.stats.values())
        expected = sum(len(window_ranges(n, fps, 2.0, hop, (k * PHASE_STEP) % 1.0 * hop))
                       for k in range(len(names)))  # fmt: skip
        got = 0
        while got < expected:
            e = await asyncio.wait_for(events.__anext__(), TIMEOUT)
            if isinstance(e, MatchEvent):
                w = e.doc["window"]
                due[e.performer].append((w["first_frame"], w["last_frame"] + 1))
                got += 1
                # the typed reading of the published document
                assert (e.label, e.confidence) == (
                    e.doc["knn"]["label"],
                    e.doc["knn"]["confidence"],
                )
                assert [(m.clip, m.label, m.distance, m.source) for m in e.nearest] == [
                    (m["clip"], m["label"], m["distance"], m["source"]) for m in e.doc["matches"]
                ]
                assert 0 <= e.confidence <= 1 and len(e.nearest) == 5
    for k, p in enumerate(names):
        phase = (k * PHASE_STEP) % 1.0 * hop
        assert due[p] == window_ranges(n, fps, 2.0, hop, phase), p
    firsts = sorted(ranges[0][1] for ranges in due.values())
    assert len(set(firsts)) == len(names)  # eight different ticks, not one
    assert firsts[-1] - firsts[0] < hop * fps  # all within one hop of the first


async def test_offline_is_published_after_every_event_in_flight(mqtt_broker):
    """``stop`` waits for the batch the writer has taken from the queue, not only for the
    queue: a batch in flight when the service stops used to arrive after its ``offline``."""
    from mocaprec.stream.mqtt import IN_FLIGHT, BrokerAddress, MqttLink
    from mocaprec.stream.recognizer import Recognizer, StateEvent

    out = "flight/recog/v1"  # the broker is shared: other tests' retained messages stay out
    got: list = []
    ready = asyncio.Event()
    collector = asyncio.create_task(mqtt_collect(mqtt_broker, [f"{out}/#"], got, ready))
    await asyncio.wait_for(ready.wait(), TIMEOUT)
    async with Recognizer(None) as rec:
        link = MqttLink(
            rec, BrokerAddress.parse(mqtt_broker.url), in_prefix="flight/mocap/v1", out_prefix=out
        )
        runner = asyncio.create_task(link.run())
        await asyncio.wait_for(link.connected.wait(), TIMEOUT)
        for k in range(IN_FLIGHT):  # one batch: the queue is empty once the writer takes it
            link.publish(StateEvent(f"p{k}", "lost"))
        await asyncio.sleep(0)  # the writer takes the batch; its publishes are under way
        await link.stop()
        runner.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await runner
    await until(lambda: any(t == f"{out}/$state" and p == b"offline" for t, p, _ in got), TIMEOUT)
    collector.cancel()
    # only ours (amqtt's wildcards also hand out other prefixes' retained state)
    ours = [(t, p) for t, p, _ in got if t.startswith(f"{out}/")]
    topics = [t for t, p in ours if t != f"{out}/$state" or p == b"offline"]
    assert sorted(topics[:-1]) == sorted(f"{out}/p{k}/state" for k in range(IN_FLIGHT))
    assert topics[-1] == f"{out}/$state"


async def test_a_pose_estimators_keypoints_over_osc_and_mqtt_are_recognized(mqtt_broker, demo_lib):
    """A camera app sending MediaPipe's 33 landmarks a frame, as it gets them: over OSC as
    ``keypoints/mediapipe33`` messages, over MQTT as JSON; the sample walk as keypoints,
    about the hips' centre (world landmarks), recognized as a walk either way."""
    from mocaprec.engine.keypoints import about_hips, keypoints_of

    clip = load_clip(sample_path("walk"))
    m = clip.model_positions * 0.01
    points = keypoints_of(m, "mediapipe33", np.asarray(clip.body.up), clip.body.scale * 0.01)
    points = about_hips(points, "mediapipe33")
    transport, box, port = await inbox()
    settings = ServiceSettings(
        osc_in=("127.0.0.1", 0), osc_out=("127.0.0.1", port), mqtt=mqtt_broker.url
    )
    async with Service(demo_lib, settings) as svc:
        await asyncio.wait_for(svc.mqtt.connected.wait(), TIMEOUT)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        async with aiomqtt.Client(mqtt_broker.host, mqtt_broker.port) as client:
            for i, frame in enumerate(points):
                t = i / clip.body.fps
                tx.sendto(wire.encode_keypoints("cam-osc", t, i, frame, "mediapipe33"),
                          ("127.0.0.1", svc.osc_port))  # fmt: skip
                await client.publish(
                    wire.mqtt_topic("keypoints/mediapipe33", "cam-mqtt"),
                    wire.encode_json_keypoints(t, i, frame),
                )
                await asyncio.sleep(0)  # let the service read the socket
        tx.close()
        for who in ("cam-osc", "cam-mqtt"):
            await box.wait_for(lambda who=who: rule_labels(box, who)[-1:] == ["walk"])
        snap = await processed(  # the last datagrams and publishes, all in
            svc, lambda snap: all(frames_in(w, len(points))(snap) for w in ("cam-osc", "cam-mqtt"))
        )
    transport.close()
    for who in ("cam-osc", "cam-mqtt"):
        p = snap["performers"][who]
        assert p["frames"] == len(points) and p["in_place"] == 1, p
    assert snap["malformed"] == {}


async def test_a_bad_keypoint_message_is_counted_and_the_camera_goes_on(demo_lib, caplog):
    """An unknown layout and a short message are counted by reason, logged once, and the
    good keypoint frames around them are taken."""
    from mocaprec.engine.keypoints import keypoints_of

    clip = load_clip(sample_path("walk"))
    m = clip.model_positions[:40] * 0.01
    points = keypoints_of(m, "coco17", np.asarray(clip.body.up), clip.body.scale * 0.01)
    async with Service(demo_lib, ServiceSettings(osc_in=("127.0.0.1", 0), osc_out=None)) as svc:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i, frame in enumerate(points):
            tx.sendto(
                wire.encode_keypoints("cam", i / 30, i, frame, "coco17"),
                ("127.0.0.1", svc.osc_port),
            )
            if i == 10:
                tx.sendto(
                    wire.encode_keypoints("cam", i / 30, 99, frame, "coco18"),
                    ("127.0.0.1", svc.osc_port),
                )
                tx.sendto(
                    wire.encode_keypoints("cam", i / 30, 98, frame[:16], "coco17"),
                    ("127.0.0.1", svc.osc_port),
                )
        tx.close()
        snap = await processed(svc, frames_in("cam", len(points)))
    assert snap["performers"]["cam"]["frames"] == len(points)
    assert snap["malformed"] == {"layout": 1, "arguments": 1}
    assert "unknown keypoint layout 'coco18'" in caplog.text


def test_a_recognizer_leaves_the_switch_interval_to_the_program():
    """A library does not make process-wide choices: the thread switch interval is the
    program's (serve and the demo take quick_thread_switches), and restored after it."""
    import sys

    from mocaprec.stream.recognizer import SWITCH_INTERVAL, Recognizer, quick_thread_switches

    before = sys.getswitchinterval()

    async def run() -> float:
        async with Recognizer(None):
            return sys.getswitchinterval()

    assert asyncio.run(run()) == before
    with quick_thread_switches():
        assert sys.getswitchinterval() == min(before, SWITCH_INTERVAL)
        with quick_thread_switches(1.0):  # nested: never slower than the outer choice
            assert sys.getswitchinterval() == min(before, SWITCH_INTERVAL)
        assert sys.getswitchinterval() == min(before, SWITCH_INTERVAL)
    assert sys.getswitchinterval() == before


async def test_osc_events_gives_a_service_s_messages_as_documents_and_counts_garbage():
    """mocaprec.stream.client.OscEvents, what `listen` reads with: each message a document, a
    datagram that is not the wire's counted and reported, the stream going on."""
    import socket

    from mocaprec.stream.client import OscEvents

    reports: list[str] = []
    async with OscEvents("127.0.0.1", 0, report=reports.append) as events:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(b"not osc at all", events.address)
            tx.sendto(wire.osc_label("alice", "walk", 0.75), events.address)
            tx.sendto(wire.osc_state("alice", "lost"), events.address)
        label = await asyncio.wait_for(anext(events), 5)
        state = await asyncio.wait_for(anext(events), 5)
    assert label["performer"] == "alice" and label["kind"] == "label"
    assert label["label"] == "walk" and label["confidence"] == pytest.approx(0.75)
    assert state == {"performer": "alice", "kind": "state", "state": "lost"}
    assert events.bad == 1 and len(reports) == 1 and "ignored a datagram" in reports[0]
