"""Replay: what arrives is what is in the file, on time, in order; bad files and absent receivers."""

from __future__ import annotations

import asyncio
import json
import socket
import time

import aiomqtt
import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle

from mocaprec.cli import main
from mocaprec.engine.bvh import load_bvh
from mocaprec.engine.clip import load_clip
from mocaprec.engine.samples import sample_path
from mocaprec.replay.player import (
    Clock,
    ReplaySettings,
    Track,
    guess_units,
    load_clips,
    play,
    prepare,
    replay,
    rotation_to_y_up,
)
from mocaprec.stream import wire
from mocaprec.stream.client import MqttSender, OscSender

from conftest import free_port, until


class Catch(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.packets: list[tuple[float, object]] = []
        self.frames = 0  # datagrams of a frame (every one but a hierarchy's)

    def datagram_received(self, data, addr) -> None:
        now = time.monotonic()
        messages, _ = wire.split_timed(data)
        for m, timetag in messages:
            self.packets.append((now, wire.decode_osc_message(m, timetag=timetag)))
        self.frames += not isinstance(self.packets[-1][1], wire.Hierarchy)


async def catcher():
    """A receiver with room for a whole unpaced clip (it shares the loop with the sender)."""
    loop = asyncio.get_running_loop()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind(("127.0.0.1", 0))
    transport, proto = await loop.create_datagram_endpoint(Catch, sock=sock)
    return transport, proto, transport.get_extra_info("sockname")[1]


def frames_of(proto: Catch, kind=wire.Frame) -> list:
    return [p for _, p in proto.packets if isinstance(p, kind)]


async def capture(
    samples: list[str], settings: ReplaySettings, performer: str
) -> tuple[Catch, Track]:
    """Replay shipped clips as one performer's playlist into a bare receiver."""
    transport, proto, port = await catcher()
    clips = load_clips([sample_path(s) for s in samples], settings, pytest.fail)
    track = Track(performer, clips, settings)
    sink = await OscSender("127.0.0.1", port, pytest.fail).open()
    await replay([track], sink, show_progress=False)
    await settled(proto, sink)
    await sink.close()
    transport.close()
    return proto, track


async def settled(proto: Catch, sink: OscSender) -> None:
    """Until every frame the sender sent has arrived, however long a loaded host takes."""
    await until(lambda: proto.frames >= sink.sent, 30, "every frame sent arriving")


async def test_positions_arrive_bit_exact_after_encoding():
    clip = load_clip(sample_path("run"))
    proto, _ = await capture(["run"], ReplaySettings(speed=0), "exact")
    got = frames_of(proto)
    assert [f.index for f in got] == list(range(clip.motion.n_frames))  # all, in order
    assert [f.t for f in got] == [i / 30 for i in range(clip.motion.n_frames)]
    sent = (clip.model_positions * 0.01).astype(
        np.float32
    )  # centimetres → metres, float32 on the wire
    np.testing.assert_array_equal(np.stack([f.joints for f in got]), sent)


async def test_the_per_joint_form_sends_the_same_positions_a_message_per_joint():
    clip = load_clip(sample_path("run"))
    proto, _ = await capture(["run"], ReplaySettings(speed=0, form="joints"), "perjoint")
    got = frames_of(proto, wire.JointPosition)
    n = clip.motion.n_frames
    assert len(got) == 16 * n
    assert [(p.index, p.joint) for p in got] == [(i, k) for i in range(n) for k in range(16)]
    sent = (clip.model_positions * 0.01).astype(np.float32).reshape(-1, 3)
    np.testing.assert_array_equal(np.array([p.position for p in got]), sent)


async def test_the_timed_form_carries_capture_times_in_bundle_time_tags():
    """One message a frame without a time, in a bundle whose time tag is the capture time:
    Unix seconds from the start of play, a frame period apart."""
    clip = load_clip(sample_path("run"))
    before = time.time()
    proto, _ = await capture(["run"], ReplaySettings(speed=0, form="timed"), "timed")
    got = frames_of(proto)
    n = clip.motion.n_frames
    assert [f.index for f in got] == list(range(n))
    assert before <= got[0].t <= time.time()
    np.testing.assert_allclose([f.t - got[0].t for f in got], np.arange(n) / 30, atol=1e-6)
    sent = (clip.model_positions * 0.01).astype(np.float32)
    np.testing.assert_array_equal(np.stack([f.joints for f in got]), sent)
    data = wire.encode_timed_frame("timed", 1_797_000_000.5, 3, clip.model_positions[0])
    assert OscBundle(data).timestamp == pytest.approx(1_797_000_000.5, abs=1e-6)  # python-osc


@pytest.mark.parametrize("form", ["joints", "timed"])
async def test_the_osc_forms_need_a_sink_that_sends_them(form):
    settings = ReplaySettings(speed=0, form=form)
    track = Track("p", load_clips([sample_path("run")], settings, pytest.fail), settings)
    sink = MqttSender("mqtt://127.0.0.1:1", pytest.fail)  # never opened: nothing is sent
    with pytest.raises(ValueError, match=f"form {form} is an OSC form; MqttSender sends positions"):
        await play(track, sink)


async def test_channels_announce_the_hierarchy_first_and_send_the_file_rows():
    motion = load_bvh(sample_path("run"))
    proto, _ = await capture(["run"], ReplaySettings(speed=0, form="channels"), "rows")
    first = proto.packets[0][1]
    assert isinstance(first, wire.Hierarchy) and first.text == motion.hierarchy.text
    rows = frames_of(proto, wire.Channels)
    np.testing.assert_array_equal(
        np.stack([r.values for r in rows]), motion.channels.astype(np.float32)
    )


async def test_mqtt_frames_equal_the_file(mqtt_broker):
    got: list = []
    ready = asyncio.Event()

    async def collect():
        async with aiomqtt.Client(mqtt_broker.host, mqtt_broker.port) as c:
            await c.subscribe("mocap/v1/mq/#", qos=0)
            ready.set()
            async for m in c.messages:
                got.append(wire.decode_mqtt(str(m.topic), bytes(m.payload)))

    task = asyncio.create_task(collect())
    await asyncio.wait_for(ready.wait(), 10)
    settings = ReplaySettings(speed=4)
    clip = load_clip(sample_path("run"))
    track = Track("mq", load_clips([sample_path("run")], settings, pytest.fail), settings)
    sink = await MqttSender(mqtt_broker.url, pytest.fail).open()
    await replay([track], sink, show_progress=False)
    await sink.close()
    await until(lambda: len(got) >= clip.motion.n_frames, 30, "every frame published arriving")
    task.cancel()
    assert [f.index for f in got] == list(range(clip.motion.n_frames))
    np.testing.assert_array_equal(
        np.stack([f.joints for f in got]), clip.model_positions * 0.01
    )  # JSON: exact


class SimulatedClock(Clock):
    """Time that passes only when the replay sleeps (or a sink says it took some)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def now(self) -> float:
        return self.t

    async def sleep(self, seconds: float) -> None:
        self.t += seconds
        await asyncio.sleep(0)


class ClockedSink:
    """A sink that notes when each frame was sent on the clock; frame ``slow`` takes ``cost``."""

    def __init__(self, clock: SimulatedClock, stop: asyncio.Event, until: float, slow=-1, cost=0.0):
        self.clock, self.stop, self.until = clock, stop, until
        self.slow, self.cost = slow, cost
        self.sent: list[tuple[float, float]] = []  # (clock time, capture time)

    async def frame(self, performer, t, index, joints) -> None:
        self.sent.append((self.clock.now(), t))
        if len(self.sent) - 1 == self.slow:
            self.clock.t += self.cost
        if t >= self.until:
            self.stop.set()


async def test_pacing_sends_every_frame_at_its_time_and_lateness_does_not_accumulate():
    """Ten looped seconds of a 30-fps clip on a simulated clock: frame k leaves k / 30 s after
    the start, exactly, the capture times going on across the loops. One frame whose sending
    takes four periods makes the next ones late (counted) until the schedule is caught up;
    the frames after keep their own times (no accumulated lag)."""
    settings = ReplaySettings(speed=1.0, loop=True)
    track = Track("clock", load_clips([sample_path("run")], settings, pytest.fail), settings)
    period = 1 / track.fps
    for slow, cost in ((-1, 0.0), (100, 4 * period)):
        clock, stop = SimulatedClock(), asyncio.Event()
        sink = ClockedSink(clock, stop, 10.0, slow, cost)
        (done,) = await replay([track], sink, show_progress=False, stop=stop, clock=clock)
        sent, times = np.array(sink.sent).T
        assert times[-1] >= 10.0 and np.all(np.diff(times) > 0)  # loops keep time going
        due = sent[0] + np.arange(len(sent)) * period
        on_time = np.ones(len(sent), bool)
        if slow >= 0:  # the four frames due while the slow one was sent go at once
            on_time[slow + 1 : slow + 5] = False
            np.testing.assert_allclose(sent[slow + 1 : slow + 5], sent[slow] + cost)
        np.testing.assert_allclose(sent[on_time], due[on_time], atol=1e-9)
        assert done.late == (3 if slow >= 0 else 0)  # more than half a period behind
        # on time, a frame leaves as far after the first as its capture time says
        np.testing.assert_allclose(
            (times - times[0])[on_time], (sent - sent[0])[on_time], atol=1e-9
        )


async def test_a_playlist_has_continuous_times_and_a_stitched_root():
    proto, track = await capture(["walk", "run"], ReplaySettings(speed=0), "list")
    clips = track.clips
    got = frames_of(proto)
    n_walk = len(clips[0].frames)
    assert len(got) == n_walk + len(clips[1].frames)
    dt = np.diff([f.t for f in got])
    np.testing.assert_allclose(dt, 1 / 30, rtol=1e-9)
    assert track.segments == [(0, clips[0].path), (n_walk, clips[1].path)]
    step = np.linalg.norm((got[n_walk].joints[0] - got[n_walk - 1].joints[0])[[0, 2]])
    assert step < 0.01  # the run starts where the walk ended (on the ground)


async def test_the_keypoints_form_sends_each_frames_landmarks_and_decodes_to_its_joints():
    """A stitched playlist in the keypoints form: every frame arrives, each message the
    landmarks of that frame's joints (made a file at a time, as a frame at a time would
    make them; about the hips, so the stitch moves none), decoded by the wire into the
    joints mocaprec.engine.keypoints makes of them."""
    from mocaprec.engine.keypoints import model_positions
    from mocaprec.replay.player import KEYPOINT_LAYOUT, landmarks

    settings = ReplaySettings(speed=0, form="keypoints")
    proto, track = await capture(["walk", "run"], settings, "cam")
    got = frames_of(proto)
    joints = np.concatenate([c.frames for c in track.clips])
    assert [f.index for f in got] == list(range(len(joints)))
    each = np.stack([landmarks(j) for j in joints])  # a frame at a time
    np.testing.assert_allclose(np.concatenate([c.points for c in track.clips]), each, atol=1e-12)
    want = model_positions(each.astype(np.float32), KEYPOINT_LAYOUT)  # float32 on the wire
    np.testing.assert_allclose(np.stack([f.joints for f in got]), want, rtol=1e-6, atol=1e-6)
    assert not any(f.lost for f in got)


def test_units_and_up_axis():
    assert guess_units(85.0) == 0.01 and guess_units(0.9) == 1.0 and guess_units(870.0) == 0.001
    assert guess_units(34.0) == 0.0254
    for up in ([0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0], [0, 1, 0]):
        r = rotation_to_y_up(np.array(up, dtype=float))
        np.testing.assert_allclose(r @ np.array(up, dtype=float), [0, 1, 0], atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    motion = load_bvh(sample_path("walk"))
    clip = prepare(motion, ReplaySettings(start=1.0, end=2.0, fps=60))
    assert len(clip.frames) == 59 and clip.fps == 60  # resampled between frames 30 and 59
    for bad, words in (
        ({"start": -1.0}, "--start must be a time >= 0 s"),
        ({"end": float("inf")}, "--end must be a time >= 0 s"),
        ({"start": 2.0, "end": 1.0}, "--end must come after --start"),
    ):
        with pytest.raises(ValueError, match=words):
            ReplaySettings(**bad)


def test_replay_cli_reports_bad_files_and_plays_the_rest(tmp_path, capsys):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5)
        port = rx.getsockname()[1]
        code = main(
            [
                "replay",
                str(bad),
                "sample:run",
                "--osc",
                f"127.0.0.1:{port}",
                "--speed",
                "0",
                "--quiet",
            ]
        )
        assert code == 0
        first = wire.decode_osc_message(rx.recv(65536))
    err = capsys.readouterr().err
    assert f"skipped {bad}" in err and "broken.bvh:4" in err
    assert first.performer == "run" and first.index == 0
    assert main(["replay", str(bad), "--speed", "0"]) == 1
    assert "none of the files could be played" in capsys.readouterr().err


def test_replay_cli_says_when_nobody_listens_and_when_the_broker_refuses(capsys):
    port = free_port()
    assert (
        main(["replay", "sample:run", "--osc", f"127.0.0.1:{port}", "--speed", "0", "--quiet"]) == 0
    )
    err = capsys.readouterr().err
    assert f"nobody is listening on 127.0.0.1:{port}" in err
    code = main(
        [
            "replay",
            "sample:run",
            "--mqtt",
            f"mqtt://127.0.0.1:{free_port()}",
            "--retries",
            "2",
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert "refused" in err and "retrying" in err and "after 2 attempts" in err


def test_several_files_play_as_several_performers(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5)
        port = rx.getsockname()[1]
        assert (
            main(
                [
                    "replay",
                    "sample:run",
                    "sample:run-2",
                    "--osc",
                    f"127.0.0.1:{port}",
                    "--speed",
                    "0",
                    "--quiet",
                ]
            )
            == 0
        )
        seen = set()
        try:
            while True:
                seen.add(wire.decode_osc_message(rx.recv(65536)).performer)
                rx.settimeout(0.3)
        except TimeoutError:
            pass
    assert seen == {"run", "run-2"}
    assert json.loads(json.dumps(sorted(seen)))  # names are plain wire-safe strings


def test_a_clip_captured_in_place_is_replayed_travelling_unless_as_captured():
    """The positions a replay sends are the file as mocaprec reads it: a walk captured in
    place travels as its feet step; ``as_captured`` sends the frames as they are."""
    import dataclasses

    motion = load_bvh(sample_path("walk"))  # Y up
    hips = load_clip(sample_path("walk")).smap.indices[0]
    flat = motion.positions[:, hips : hips + 1] * np.array([1.0, 0.0, 1.0])
    still = dataclasses.replace(motion, positions=motion.positions - flat)  # the root stays

    def travel(settings: ReplaySettings) -> float:
        frames = prepare(still, settings).frames
        path = frames[:, 0] * np.array([1.0, 0.0, 1.0])
        return float(np.linalg.norm(path[-1] - path[0]))

    assert travel(ReplaySettings()) > 3.0  # metres: a walk of 9 s
    assert travel(ReplaySettings(as_captured=True)) < 0.01


async def test_a_sender_is_an_async_context_manager_and_sends_the_wire_s_frames():
    """``async with OscSender(...)``: opened on entry, closed on exit, each frame one
    datagram the wire decodes back."""
    import socket

    from mocaprec.stream import wire

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(5)
        joints = np.arange(48, dtype=np.float64).reshape(16, 3) / 100
        async with OscSender("127.0.0.1", rx.getsockname()[1], pytest.fail) as sender:
            await sender.frame("alice", 1.5, 7, joints)
            assert sender.sent == 1
        frame = wire.decode_osc_message(rx.recv(65536))
        assert frame.performer == "alice" and frame.index == 7 and frame.t == 1.5
        np.testing.assert_allclose(frame.joints, joints, atol=1e-6)
