"""Clients of a service: frame senders, which stream frames to ``mocaprec serve`` over OSC
or MQTT in every form of the wire (:mod:`mocaprec.stream.wire`), and event listeners, which read
what it publishes as documents (:class:`OscEvents`, :class:`MqttEvents`). ``mocaprec
replay``, ``listen`` and the demo use them; so can a program of yours::

    async with OscSender("127.0.0.1", 9000, print) as sender:
        await sender.frame("alice", t, index, joints)   # (16, 3) metres, Y up

Each reports once through ``report`` when nobody listens (OSC: the port refuses) and
keeps sending; MQTT retries a broker that refuses, then raises
:class:`mocaprec.engine.errors.TransportError`.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from mocaprec.engine.errors import TransportError
from mocaprec.engine.printable import printable
from mocaprec.stream import wire
from mocaprec.stream.documents import KINDS, MAX_EVENT_PAYLOAD, mqtt_document, osc_documents

if TYPE_CHECKING:
    from mocaprec.stream.mqtt import BrokerAddress

#: the keypoints form's layout: what a camera app running MediaPipe would send
KEYPOINT_LAYOUT = "mediapipe33"


class OscSender:
    """Sends frames over UDP; reports once when nobody listens (and keeps sending)."""

    #: a hierarchy sent over UDP may be lost: the player announces it again now and then
    retains_hierarchy = False

    def __init__(
        self, host: str, port: int, report: Callable[[str], None], prefix: str = wire.MQTT_IN
    ) -> None:
        self.address = (host, port)
        self.report = report
        self.prefix = wire.check_prefix(prefix)
        self.sent = 0
        self.refused = 0
        self._transport: Any = None  # asyncio.DatagramTransport once open

    async def __aenter__(self) -> OscSender:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def open(self) -> OscSender:
        loop = asyncio.get_running_loop()
        sink = self

        class Proto(asyncio.DatagramProtocol):
            def error_received(self, exc: Exception) -> None:
                sink.refused += 1
                if sink.refused == 1:
                    sink.report(
                        f"mocaprec replay: nobody is listening on {sink.address[0]}:{sink.address[1]} "
                        f"({exc.__class__.__name__}); still sending"
                    )

        try:
            self._transport, _ = await loop.create_datagram_endpoint(
                Proto, remote_addr=self.address
            )
        except OSError as exc:
            raise TransportError(
                f"cannot send OSC to {self.address[0]}:{self.address[1]}: {exc}"
            ) from exc
        return self

    async def hierarchy(self, performer: str, text: str) -> None:
        self._transport.sendto(wire.encode_hierarchy(performer, text, self.prefix))

    async def frame(self, performer: str, t: float, index: int, joints: np.ndarray) -> None:
        self._transport.sendto(wire.encode_frame(performer, t, index, joints, self.prefix))
        self.sent += 1

    async def channels(self, performer: str, t: float, index: int, values: np.ndarray) -> None:
        self._transport.sendto(wire.encode_channels(performer, t, index, values, self.prefix))
        self.sent += 1

    async def keypoints(self, performer: str, t: float, index: int, points: np.ndarray) -> None:
        self._transport.sendto(
            wire.encode_keypoints(performer, t, index, points, KEYPOINT_LAYOUT, self.prefix)
        )
        self.sent += 1

    async def joints(self, performer: str, t: float, index: int, joints: np.ndarray) -> None:
        self._transport.sendto(wire.encode_joints(performer, t, index, joints, self.prefix))
        self.sent += 1

    async def timed(self, performer: str, t: float, index: int, joints: np.ndarray) -> None:
        """``t``: Unix seconds, for the bundle's time tag."""
        self._transport.sendto(wire.encode_timed_frame(performer, t, index, joints, self.prefix))
        self.sent += 1

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()


class MqttSender:
    """Publishes frames at QoS 0 (JSON or the binary payload); the hierarchy retained at QoS 1."""

    #: the broker keeps the hierarchy (retained): announced once
    retains_hierarchy = True

    def __init__(
        self,
        url: str | BrokerAddress,
        report: Callable[[str], None],
        *,
        binary: bool = False,
        retries: int = 5,
        prefix: str = wire.MQTT_IN,
    ) -> None:
        from mocaprec.stream.mqtt import BrokerAddress  # aiomqtt only for the MQTT sink

        self.address = url if isinstance(url, BrokerAddress) else BrokerAddress.parse(url)
        self.prefix = wire.check_prefix(prefix)
        self.url = str(self.address)  # shown in errors: never the password
        self.report = report
        self.binary = binary
        self.retries = retries
        self.sent = 0
        self._client: Any = None  # aiomqtt.Client once open (aiomqtt only imported then)
        self._stack: contextlib.AsyncExitStack | None = None

    async def __aenter__(self) -> MqttSender:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def open(self) -> MqttSender:
        import aiomqtt

        from mocaprec.stream.mqtt import client

        delay = 0.5
        for attempt in range(1, self.retries + 1):
            stack = contextlib.AsyncExitStack()
            try:
                self._client = await stack.enter_async_context(client(self.address))
                self._stack = stack
                return self
            except aiomqtt.MqttError as exc:
                await stack.aclose()
                if attempt == self.retries:
                    raise TransportError(
                        f"cannot reach the MQTT broker at {self.url} after {attempt} attempts: {exc}"
                    ) from exc
                self.report(
                    f"mocaprec replay: MQTT broker {self.url} refused ({exc}); retrying in {delay:.1f} s"
                )
                await asyncio.sleep(delay)
                delay = min(delay * 2, 5.0)
        raise AssertionError("unreachable")

    async def hierarchy(self, performer: str, text: str) -> None:
        await self._client.publish(
            wire.mqtt_topic("hierarchy", performer, self.prefix), text.encode(), qos=1, retain=True
        )

    async def frame(self, performer: str, t: float, index: int, joints: np.ndarray) -> None:
        payload = (
            wire.encode_binary(t, index, joints)
            if self.binary
            else wire.encode_json_frame(t, index, joints)
        )
        await self._client.publish(wire.mqtt_topic("frame", performer, self.prefix), payload, qos=0)
        self.sent += 1

    async def channels(self, performer: str, t: float, index: int, values: np.ndarray) -> None:
        payload = (
            wire.encode_binary(t, index, values, wire.KIND_CHANNELS)
            if self.binary
            else wire.encode_json_channels(t, index, values)
        )
        await self._client.publish(
            wire.mqtt_topic("channels", performer, self.prefix), payload, qos=0
        )
        self.sent += 1

    async def keypoints(self, performer: str, t: float, index: int, points: np.ndarray) -> None:
        payload = (
            wire.encode_binary(t, index, points, wire.KIND_KEYPOINTS)
            if self.binary
            else wire.encode_json_keypoints(t, index, points)
        )
        topic = wire.mqtt_topic(f"keypoints/{KEYPOINT_LAYOUT}", performer, self.prefix)
        await self._client.publish(topic, payload, qos=0)
        self.sent += 1

    async def close(self) -> None:
        if self._stack is not None:
            await self._stack.aclose()


# --- event listeners: what a service publishes, as documents --------------------------------

#: documents an event listener holds for a reader that is behind (the oldest go first)
LISTEN_QUEUE = 10_000


class OscEvents:
    """The events a service sends over OSC, as documents (:mod:`mocaprec.stream.documents`), in the
    order they arrive::

        async with OscEvents("127.0.0.1", 9001) as events:
            async for doc in events:
                print(doc["performer"], doc["kind"])

    A datagram that is not the wire's, or whose documents are not of their shapes
    (:func:`mocaprec.stream.documents.checked_document`), is counted (``bad``), reported through
    ``report`` (its sender's address escaped) and skipped; at most :data:`LISTEN_QUEUE` documents wait (the oldest dropped, counted
    in ``dropped``). ``address`` is where it listens once open (port 0 takes a free one).
    ``kinds``: the kinds of document taken (the others skipped; a live view adds
    :data:`mocaprec.stream.documents.VIEW_KINDS`).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 9001,
        prefix: str = wire.MQTT_OUT,
        report: Callable[[str], None] | None = None,
        kinds: tuple[str, ...] = KINDS,
    ) -> None:
        self.address = (host, port)
        self.prefix = wire.check_prefix(prefix)
        self.report = report
        self.kinds = kinds
        self.bad = 0
        self.dropped = 0
        self._docs: deque[dict] = deque()
        self._ready = asyncio.Event()
        self._transport: asyncio.DatagramTransport | None = None

    async def __aenter__(self) -> OscEvents:
        events = self

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                events._received(data, addr)

        loop = asyncio.get_running_loop()
        host, port = self.address
        try:
            self._transport, _ = await loop.create_datagram_endpoint(Proto, local_addr=(host, port))
        except OSError as exc:
            raise TransportError(f"cannot listen for OSC on {host}:{port}: {exc}") from exc
        self.address = self._transport.get_extra_info("sockname")[:2]
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._transport is not None:
            self._transport.close()

    def _received(self, data: bytes, addr: Any) -> None:
        try:
            docs = osc_documents(data, self.prefix)
        except wire.WireError as exc:
            self._bad(
                f"ignored a datagram from {printable(addr[0])}:{addr[1]}: {printable(exc, 200)}"
            )
            return
        except Exception as exc:  # a decoder bug: this datagram lost, counted; the next read
            self._bad(f"ignored a datagram from {printable(addr[0])}:{addr[1]}: {exc!r:.200}")
            return
        for doc in docs:
            if doc["kind"] not in self.kinds:
                continue
            if len(self._docs) >= LISTEN_QUEUE:
                self._docs.popleft()
                self.dropped += 1
            self._docs.append(doc)
        self._ready.set()

    def _bad(self, line: str) -> None:
        self.bad += 1
        if self.report is not None:
            self.report(line)

    def __aiter__(self) -> OscEvents:
        return self

    async def __anext__(self) -> dict:
        while not self._docs:
            self._ready.clear()
            await self._ready.wait()
        return self._docs.popleft()


class MqttEvents:
    """The events a service publishes at an MQTT broker (``<prefix>/<performer>/label``,
    ``match``, ``state``, ``keyspace``), as documents, for one performer or all (``+``)::

        async with MqttEvents(BrokerAddress.parse("mqtt://127.0.0.1:1883")) as events:
            async for doc in events:
                ...

    A message that is not an event of the wire (not UTF-8, not JSON, of another shape:
    :func:`mocaprec.stream.documents.mqtt_document`) is counted (``bad``), reported through ``report``
    and skipped; an empty one (a retained message cleared) is skipped. Over MQTT 5 the
    client tells the broker the largest packet it takes (:data:`MAX_EVENT_PAYLOAD` and a
    topic's room), so that a larger one is never sent to it; over 3.1.1 a larger one is read
    past a chunk at a time, never held, and counted. The broker's errors are aiomqtt's
    ``MqttError``.
    """

    def __init__(
        self,
        address: BrokerAddress,
        prefix: str = wire.MQTT_OUT,
        performer: str = "+",
        report: Callable[[str], None] | None = None,
        kinds: tuple[str, ...] = KINDS,
    ) -> None:
        self.address = address
        self.prefix = wire.check_prefix(prefix)
        self.performer = performer
        self.report = report
        self.kinds = kinds
        self.bad = 0
        self._stack: contextlib.AsyncExitStack | None = None
        self._messages: Any = None

    async def __aenter__(self) -> MqttEvents:
        from mocaprec.stream.mqtt import client  # aiomqtt only for MQTT

        stack = contextlib.AsyncExitStack()
        try:
            c = await stack.enter_async_context(
                client(self.address, max_packet=MAX_EVENT_PAYLOAD + 4096, on_skip=self._too_large)
            )
            for kind in self.kinds:
                await c.subscribe(wire.mqtt_topic(kind, self.performer, self.prefix), qos=1)
        except BaseException:
            await stack.aclose()
            raise
        self._stack = stack
        self._messages = c.messages.__aiter__()
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._stack is not None:
            await self._stack.aclose()

    def __aiter__(self) -> MqttEvents:
        return self

    async def __anext__(self) -> dict:
        while True:
            m = await self._messages.__anext__()
            topic = str(m.topic)
            payload = m.payload if isinstance(m.payload, bytes | bytearray) else b""
            try:
                doc = mqtt_document(topic, bytes(payload), self.prefix)
            except wire.WireError as exc:
                self._bad(f"ignored a message on {printable(topic, 200)}: {printable(exc, 200)}")
                continue
            except Exception as exc:  # a decoder bug: this message lost, counted
                self._bad(f"ignored a message on {printable(topic, 200)}: {exc!r:.200}")
                continue
            if doc is not None:
                return doc

    def _bad(self, line: str) -> None:
        self.bad += 1
        if self.report is not None:
            self.report(line)

    def _too_large(self, size: int) -> None:
        self._bad(f"ignored a packet of {size} bytes (at most {MAX_EVENT_PAYLOAD + 4096})")
