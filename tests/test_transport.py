"""The transport seam: the service composes whatever transports it is given."""

from __future__ import annotations

import asyncio

import pytest

import mocaprec
from mocaprec.engine.library import load_library
from mocaprec.stream.mqtt import MqttTransport
from mocaprec.stream.osc import OscIn, OscOut
from mocaprec.stream.service import ServiceSettings, transports_of
from mocaprec.stream.transport import FrameSink, Transport

from conftest import until


class Loopback:
    """A transport of this test's own: frames handed in by the test, events kept."""

    name = "loopback"

    def __init__(self) -> None:
        self.recognizer = None
        self.events: list = []
        self.taking = True
        self.closed = False

    async def open(self, recognizer) -> None:
        self.recognizer = recognizer

    def publish(self, event) -> None:
        self.events.append(event)

    def stats(self) -> dict:
        return {"events": len(self.events)}

    def stop_taking(self) -> None:
        self.taking = False

    async def close(self) -> None:
        self.closed = True


def test_the_settings_name_the_default_transports_outputs_first():
    assert [type(t) for t in transports_of(ServiceSettings())] == [OscOut, OscIn]
    both = ServiceSettings(osc_in=None, osc_out=None, mqtt="mqtt://127.0.0.1:1883")
    assert [type(t) for t in transports_of(both)] == [MqttTransport]
    assert all(isinstance(t, Transport) for t in transports_of(ServiceSettings()))


async def test_a_transport_of_ones_own_feeds_frames_and_gets_every_event():
    """One class and the service takes it: its frames are recognized, its events arrive,
    its counters are in the snapshot under its name, and it is closed in order."""
    loop = Loopback()
    assert isinstance(loop, Transport)
    clip = mocaprec.load_clip(mocaprec.sample_path("walk"))
    lib = load_library(mocaprec.library_path("demo"))
    settings = ServiceSettings(osc_in=None, osc_out=None)
    async with mocaprec.Service(lib, settings, transports=[loop]) as svc:
        assert svc.osc_port is None and svc.mqtt is None
        for i, joints in enumerate(clip.model_positions * 0.01):
            loop.recognizer.feed(mocaprec.Frame("alice", i / clip.body.fps, i, joints))
            if i % 8 == 0:
                await asyncio.sleep(0)  # the recognizer takes them as they come
        await until(lambda: any(isinstance(e, mocaprec.MatchEvent) for e in loop.events))
        snap = svc.snapshot()
    assert snap["loopback"]["events"] >= 1 and snap["performers"]["alice"]["frames"] > 0
    labels = [e.label for e in loop.events if isinstance(e, mocaprec.LabelEvent)]
    assert "walk" in labels
    assert not loop.taking and loop.closed
    assert any(isinstance(e, mocaprec.StateEvent) and e.state == "lost" for e in loop.events)


async def test_a_transport_that_cannot_open_leaves_nothing_open():
    class Broken(Loopback):
        async def open(self, recognizer) -> None:
            raise mocaprec.TransportError("no such device")

    first = Loopback()
    with pytest.raises(mocaprec.TransportError, match="no such device"):
        async with mocaprec.Service(None, ServiceSettings(osc_in=None, osc_out=None),
                                    transports=[first, Broken()]):  # fmt: skip
            pass
    assert first.closed and not first.taking


def test_the_replay_s_senders_are_frame_sinks():
    from mocaprec.stream.client import MqttSender, OscSender

    assert isinstance(OscSender("127.0.0.1", 9000, print), FrameSink)
    assert isinstance(MqttSender("mqtt://127.0.0.1:1883", print), FrameSink)
    assert not isinstance(object(), FrameSink)
