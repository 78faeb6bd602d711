"""MQTT: frames in, recognizer events out, through one broker connection that comes back.

One aiomqtt client both subscribes (``mocap/v1/+/frame``, ``+/channels``,
``+/hierarchy``, ``+/keypoints/+``) and publishes (``recog/v1/...``). The connection is held by
a loop that reconnects with exponential backoff (0.25 s doubling to 8 s) and
logs each loss and recovery; on every (re)connect it publishes the retained
``recog/v1/$state`` ``online`` (the last will says ``offline``) and
republishes the latest label of every performer, so a subscriber that joins
after an outage sees the present. Outgoing messages wait in a bounded queue:
while the broker is away the oldest are dropped and counted
(``publish_dropped``), never silently.

Incoming messages are taken a socket read at a time: aiomqtt's message
iterator starts a task per message and so hands the loop back after each,
and the recognizer then woke for every frame; after each message from the
iterator the reader takes what else that read queued (:class:`_Inbox`, the
client's ``queue_type``) before it yields, so that 32 performers' frames
of one tick reach the recognizer as one batch, as datagrams do over OSC.

The socket gets TCP_NODELAY: QoS 1 round trips otherwise wait on Nagle's
algorithm and publishing collapses about 15-fold. Publishes go out a few at a
time (at most :data:`IN_FLIGHT` pending), below aiomqtt's warning threshold.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import socket
from collections import deque
from dataclasses import dataclass
from urllib.parse import urlparse

import aiomqtt

from engine.errors import TransportError
from stream import wire
from stream.recognizer import LabelEvent, MatchEvent, Recognizer, StateEvent
from stream.session import KeyspaceChange

log = logging.getLogger("mocaprec.mqtt")

IN_FLIGHT = 8
NODELAY = [(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)]


@dataclass(frozen=True)
class BrokerAddress:
    """Where the broker is: from ``mqtt://host[:port]`` (port 1883 by default)."""

    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> BrokerAddress:
        parsed = urlparse(url if "://" in url else "mqtt://" + url)
        if parsed.scheme not in ("mqtt", "tcp") or not parsed.hostname:
            raise ValueError(f"expected an MQTT URL like mqtt://127.0.0.1:1883, got {url!r}")
        try:
            port = parsed.port or 1883
        except ValueError:
            raise ValueError(f"bad port in MQTT URL {url!r}") from None
        return cls(parsed.hostname, port)


def client(address: BrokerAddress, **kwargs) -> aiomqtt.Client:
    """An aiomqtt client with TCP_NODELAY on its socket."""
    return aiomqtt.Client(address.host, address.port, socket_options=NODELAY, **kwargs)


class _Inbox(asyncio.Queue):
    """aiomqtt's queue of incoming messages (its ``queue_type``), made known to the link
    whose reader takes what is queued without yielding."""

    def __init__(self, link: MqttLink, maxsize: int = 0) -> None:
        super().__init__(maxsize)
        link._inbox = self


class MqttLink:
    """The service's broker connection (see the module docstring). Run :meth:`run` as a task."""

    def __init__(
        self,
        rec: Recognizer,
        address: BrokerAddress,
        *,
        in_prefix: str = wire.MQTT_IN,
        out_prefix: str = wire.MQTT_OUT,
        queue: int = 10000,
        identifier: str | None = None,
    ) -> None:
        self.rec = rec
        self.address = address
        self.in_prefix = in_prefix
        self.out_prefix = out_prefix
        self.identifier = identifier
        self.connected = asyncio.Event()
        self.connects = 0
        self.published = 0
        self.publish_dropped = 0
        self.received = 0
        self._out: deque = deque(maxlen=queue)
        self._sending = 0  # messages taken from the queue whose publish has not returned
        self._wake = asyncio.Event()
        self._labels: dict[str, bytes] = {}
        self._stopping = False
        self._client: aiomqtt.Client | None = None
        self._inbox: asyncio.Queue | None = None  # the client's, set as aiomqtt makes it

    # -- events → queue -------------------------------------------------------------------

    def _put(self, topic: str, payload: bytes, qos: int, retain: bool) -> None:
        if len(self._out) == self._out.maxlen:
            self.publish_dropped += 1
        self._out.append((topic, payload, qos, retain))
        self._wake.set()

    def publish(self, event) -> None:
        """Queue one recognizer event for the broker."""
        p = self.out_prefix
        if isinstance(event, LabelEvent):
            payload = wire.json_label(event.label, event.confidence, event.t)
            self._labels[event.performer] = payload
            self._put(f"{p}/{event.performer}/label", payload, 1, True)
        elif isinstance(event, MatchEvent):
            self._put(f"{p}/{event.performer}/match", json.dumps(event.doc).encode(), 0, False)
        elif isinstance(event, StateEvent):
            self._put(f"{p}/{event.performer}/state", event.state.encode(), 1, True)
        elif isinstance(event, KeyspaceChange):
            e = event
            payload = wire.json_keyspace(e.joint, e.code, e.start, e.frame)
            self._put(f"{p}/{e.performer}/keyspace", payload, 0, False)

    # -- the connection -------------------------------------------------------------------

    async def run(self) -> None:
        delay = 0.25
        will = aiomqtt.Will(f"{self.out_prefix}/$state", b"offline", qos=1, retain=True)
        while not self._stopping:
            try:
                self._inbox = None  # this connection's, once aiomqtt has made it
                inbox = functools.partial(_Inbox, self)  # aiomqtt makes it, with its maxsize
                async with client(
                    self.address, will=will, identifier=self.identifier, queue_type=inbox
                ) as c:
                    self._client = c
                    self.connects += 1
                    log.info(
                        "connected to mqtt://%s:%d%s",
                        self.address.host,
                        self.address.port,
                        " (reconnected)" if self.connects > 1 else "",
                    )
                    delay = 0.25
                    await c.publish(f"{self.out_prefix}/$state", b"online", qos=1, retain=True)
                    for performer, payload in self._labels.items():
                        await c.publish(
                            f"{self.out_prefix}/{performer}/label", payload, qos=1, retain=True
                        )
                    for kind in ("frame", "channels", "hierarchy", "keypoints/+"):
                        await c.subscribe(f"{self.in_prefix}/+/{kind}", qos=0)
                    self.connected.set()
                    await self._serve(c)
            except aiomqtt.MqttError as exc:
                self.connected.clear()
                self._client = None
                if self._stopping:
                    break
                log.warning(
                    "MQTT broker mqtt://%s:%d away (%s); retrying in %.2f s, %d messages waiting",
                    self.address.host,
                    self.address.port,
                    exc,
                    delay,
                    len(self._out),
                )
                await asyncio.sleep(delay)
                delay = min(delay * 2, 8.0)
        self.connected.clear()

    async def _serve(self, c: aiomqtt.Client) -> None:
        reader = asyncio.create_task(self._read(c))
        writer = asyncio.create_task(self._write(c))
        try:
            done, _ = await asyncio.wait({reader, writer}, return_when=asyncio.FIRST_COMPLETED)
        finally:  # also when we are cancelled (shutdown): never leave the two behind
            for t in (reader, writer):
                t.cancel()
            for t in (reader, writer):
                with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                    await t
        for t in done:
            if not t.cancelled() and t.exception() is not None:
                raise t.exception()  # MqttError into the reconnect loop

    async def _read(self, c: aiomqtt.Client) -> None:
        inbox = self._inbox  # None only if aiomqtt did not make it: a message a wake-up then
        async for message in c.messages:  # waits for a message, or raises on a disconnect
            self._take(message)
            while inbox is not None and not inbox.empty():  # the rest of that read, first
                self._take(inbox.get_nowait())

    def _take(self, message: aiomqtt.Message) -> None:
        self.received += 1
        try:
            packet = wire.decode_mqtt(str(message.topic), message.payload, self.in_prefix)
        except wire.WireError as exc:
            self.rec.bad_packet(exc.reason, f"mqtt {message.topic}: {exc}")
            return
        except Exception as exc:  # a decoder bug: one packet lost, counted; not a reconnect
            self.rec.bad_packet("internal", f"mqtt {message.topic}: {exc!r}")
            return
        self.rec.feed(packet)

    async def _write(self, c: aiomqtt.Client) -> None:
        while True:
            if not self._out:
                self._wake.clear()
                await self._wake.wait()
            batch = []
            while self._out and len(batch) < IN_FLIGHT:
                batch.append(self._out.popleft())
            self._sending = len(batch)
            try:
                await asyncio.gather(*(c.publish(t, p, qos=q, retain=r) for t, p, q, r in batch))
            except aiomqtt.MqttError:
                self._out.extendleft(reversed(batch))  # resent after the reconnect
                raise
            finally:
                self._sending = 0
            self.published += len(batch)

    async def flush(self, timeout: float = 2.0) -> None:
        """Wait (bounded) until every queued message is published while connected: the
        queue empty, and the batch taken from it sent (else ``offline`` could overtake it)."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while (self._out or self._sending) and self.connected.is_set() and loop.time() < end:
            await asyncio.sleep(0.01)

    async def stop(self) -> None:
        """Publish ``offline`` and disconnect (the will is not sent on a clean disconnect)."""
        await self.flush()
        self._stopping = True
        c = self._client
        if c is not None and self.connected.is_set():
            try:
                await c.publish(
                    f"{self.out_prefix}/$state", b"offline", qos=1, retain=True, timeout=2
                )
            except aiomqtt.MqttError as exc:
                log.warning("could not publish offline state: %s", exc)


async def check_broker(address: BrokerAddress, timeout: float = 5.0) -> None:
    """Connect once; ``TransportError`` with a clear line when the broker refuses."""
    try:
        async with client(address, timeout=timeout):
            pass
    except aiomqtt.MqttError as exc:
        raise TransportError(
            f"cannot reach the MQTT broker at mqtt://{address.host}:{address.port}: {exc}"
        ) from exc
