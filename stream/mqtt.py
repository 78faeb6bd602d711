"""MQTT: frames in, recognizer events out, through one broker connection that comes back.

One aiomqtt client both subscribes (``mocap/v1/+/frame``, ``+/channels``,
``+/hierarchy``, ``+/keypoints/+``) and publishes (``recog/v1/...``). The connection is held by
a loop that reconnects with exponential backoff (0.25 s doubling to 8 s) and
logs each loss and recovery; on every (re)connect it publishes the retained
``recog/v1/$state`` ``online`` (the last will says ``offline``) and
republishes the state and latest label of every performer, so a subscriber that joins
after an outage sees the present. A subscriber that sees ``$state`` ``offline`` must
take every performer's state as stale: a service killed outright cannot say
``lost`` for them; the next one to start on the same prefix does (it reads the
retained states, on a connection of its own, and marks those it does not serve ``lost``).
A performer lost for :data:`FORGET_AFTER` seconds has its retained state and label cleared
(an empty retained payload), so that ever new names leave nothing behind. That
housekeeping waits in a lane of its own, published only while no live event waits and at
most :data:`CHORE_RATE` a second, so that thousands of retained states never hold up a
live performer's events.
Outgoing messages wait in a bounded queue:
while the broker is away the oldest are dropped and counted
(``publish_dropped``), never silently. Every :data:`STATS_PERIOD` seconds the
retained ``recog/v1/$stats`` says how the service is doing (JSON: performers
live and refused, malformed packets by reason, the query worker's restarts).

Incoming packets larger than :data:`MAX_PACKET` are refused before they are held: over
MQTT 5 the broker is told not to send them (the CONNECT's Maximum Packet Size); over
3.1.1 such a packet is read past as it arrives, a chunk at a time, and counted (``size``;
:func:`client`). A payload over :data:`mocaprec.stream.wire.MAX_PAYLOAD` is counted (``size``) and
skipped. At most :data:`INBOX` messages wait to be read, the
oldest dropped past it (``inbox_dropped``).

``mqtts://`` connects over TLS (the system's CAs, or ``ca``), with a client
certificate if given; a username and password come from the URL, or from
:data:`USERNAME_ENV` / :data:`PASSWORD_ENV`, or a file, and are never printed
(:class:`BrokerAddress` shows itself without the password).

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
import errno
import functools
import json
import logging
import os
import socket
import ssl
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import aiomqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from mocaprec.engine.errors import TransportError
from mocaprec.engine.session import KeyspaceChange, PoseChange
from mocaprec.stream import wire
from mocaprec.stream.recognizer import (
    HealthEvent,
    LabelEvent,
    MatchEvent,
    Recognizer,
    StateEvent,
)

log = logging.getLogger("mocaprec.mqtt")

IN_FLIGHT = 8
NODELAY = [(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)]
#: incoming messages waiting to be read at most; past it the oldest are dropped, counted
INBOX = 8192
#: bytes of the largest packet the service takes from the broker: a payload of
#: :data:`mocaprec.stream.wire.MAX_PAYLOAD` and room for its topic and properties
MAX_PACKET = wire.MAX_PAYLOAD + 1024
#: seconds a lost performer's retained state and label stay before they are cleared
FORGET_AFTER = 60.0
#: retained states of performers a service before this one left, read at most at start
#: (:meth:`MqttLink.read_stale`), and the seconds their reading takes at most
STALE_MAX = 8192
STALE_SECONDS = 5.0
#: housekeeping publishes (old states said ``lost``, retained topics cleared) per second at
#: most, and only while no live event waits: 20,000 retained ghosts held the first live event
#: back 45 s when they shared the events' queue
CHORE_RATE = 200.0
#: seconds between two retained ``$stats`` documents
STATS_PERIOD = 5.0
#: environment variables read for the broker's username and password when the URL has none
USERNAME_ENV = "MOCAPREC_MQTT_USERNAME"
PASSWORD_ENV = "MOCAPREC_MQTT_PASSWORD"
SCHEMES = {"mqtt": False, "tcp": False, "mqtts": True, "ssl": True}  # scheme: TLS


@dataclass(frozen=True)
class BrokerAddress:
    """Where the broker is and how to log in: from ``mqtt://[user[:password]@]host[:port]``
    (port 1883) or ``mqtts://`` (TLS, port 8883).

    ``ca``: a CA file to trust instead of the system's; ``cert``/``key``: a client
    certificate; ``version``: 4 (MQTT 3.1.1) or 5. ``str()`` of it never shows the password.
    """

    host: str
    port: int
    tls: bool = False
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    ca: str | None = None
    cert: str | None = None
    key: str | None = None
    version: int = 4

    @classmethod
    def parse(
        cls,
        url: str,
        *,
        ca: str | None = None,
        cert: str | None = None,
        key: str | None = None,
        password_file: str | None = None,
        version: int = 4,
        environ: Mapping[str, str] | None = None,
    ) -> BrokerAddress:
        """The address of a URL; the login from it, else ``environ`` (the process's), else
        ``password_file`` (its first line). ``ValueError`` says what is wrong, without the
        password."""
        shown = _without_password(url)
        parsed = urlparse(url if "://" in url else "mqtt://" + url)
        if parsed.scheme not in SCHEMES or not parsed.hostname:
            raise ValueError(
                f"expected an MQTT URL like mqtt://127.0.0.1:1883 or mqtts://host:8883, got {shown!r}"
            )
        tls = SCHEMES[parsed.scheme]
        try:
            port = parsed.port or (8883 if tls else 1883)
        except ValueError:
            raise ValueError(f"bad port in MQTT URL {shown!r}") from None
        if version not in (4, 5):
            raise ValueError(f"MQTT version must be 4 (3.1.1) or 5, got {version}")
        if key is not None and cert is None:
            raise ValueError("a client key needs its certificate (--mqtt-cert)")
        if not tls and (ca or cert):
            raise ValueError(f"a CA or client certificate needs mqtts://, got {shown!r}")
        env = os.environ if environ is None else environ
        username = unquote(parsed.username) if parsed.username else env.get(USERNAME_ENV)
        password = unquote(parsed.password) if parsed.password is not None else None
        if password is None:
            password = env.get(PASSWORD_ENV)
        if password is None and password_file is not None:
            try:
                lines = Path(password_file).read_text().splitlines()
            except (OSError, UnicodeDecodeError) as exc:
                raise ValueError(f"cannot read the password file {password_file}: {exc}") from None
            password = lines[0] if lines else ""
        for what, path in (("CA", ca), ("certificate", cert), ("key", key)):
            if path is not None and not Path(path).is_file():
                raise ValueError(f"no {what} file {path}")
        return cls(parsed.hostname, port, tls, username, password, ca, cert, key, version)

    def __str__(self) -> str:
        who = f"{self.username}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{who}{self.host}:{self.port}"

    def tls_context(self) -> ssl.SSLContext | None:
        """The TLS context of an ``mqtts://`` address (the CA's or the system's trust)."""
        if not self.tls:
            return None
        context = ssl.create_default_context(cafile=self.ca)
        if self.cert is not None:
            context.load_cert_chain(self.cert, self.key)
        return context


def _without_password(url: str) -> str:
    """The URL as it may be printed: ``user:***@`` for ``user:password@``."""
    head, sep, rest = url.partition("://")
    if not sep:
        head, rest = "", url
    login, at, where = rest.rpartition("@")
    if not at or ":" not in login:
        return url
    return f"{head}{sep}{login.split(':', 1)[0]}:***@{where}"


def client(
    address: BrokerAddress,
    *,
    max_packet: int | None = None,
    on_skip: Callable[[int], None] | None = None,
    **kwargs,
) -> aiomqtt.Client:
    """An aiomqtt client with TCP_NODELAY on its socket, logged in and over TLS as the
    address says.

    ``max_packet``: bytes of the largest packet it takes. Over MQTT 5 the client announces it
    in its CONNECT (Maximum Packet Size), and the broker never sends a larger one; over 3.1.1,
    which has no such field, a larger packet is read past, never held
    (:func:`_skip_large_packets`), and ``on_skip`` is told its size.
    """
    try:
        tls = address.tls_context()
    except (OSError, ssl.SSLError) as exc:
        raise TransportError(f"cannot use the TLS files for {address}: {exc}") from exc
    properties = None
    if max_packet is not None and address.version == 5:
        properties = Properties(PacketTypes.CONNECT)
        properties.MaximumPacketSize = max_packet
    said = _Said()
    c = aiomqtt.Client(
        address.host,
        address.port,
        username=address.username,
        password=address.password,
        tls_context=tls,
        protocol=aiomqtt.ProtocolVersion.V5 if address.version == 5 else None,
        socket_options=NODELAY,
        properties=properties,
        logger=said.logger,
        **kwargs,
    )
    _fail_fast(c, said, address)
    if max_packet is not None:
        _skip_large_packets(c, max_packet, on_skip or (lambda size: None))
    return c


def quiet_closed_sockets(loop: asyncio.AbstractEventLoop) -> None:
    """Keep aiomqtt's race with a closing socket off the terminal: it schedules
    ``loop.add_writer(fd)`` from paho's thread, and where the connection is lost first (a
    broker's TLS alert) the fd is closed when the loop runs it, and the loop prints
    "Exception in callback ... add_writer()" with a traceback. That one is logged at debug
    level; every other error goes to the handler there was. For programs (the CLI): a
    library does not set its caller's loop's handler."""
    before = loop.get_exception_handler()

    def handler(loop: asyncio.AbstractEventLoop, context: dict) -> None:
        exc = context.get("exception")
        message = str(context.get("message", ""))
        if (
            isinstance(exc, OSError)
            and exc.errno == errno.EBADF
            and ("add_writer" in message or "add_reader" in message)
        ):
            log.debug("a socket closed before the loop watched it: %s", message)
            return
        if before is not None:
            before(loop, context)
        else:
            loop.default_exception_handler(context)

    loop.set_exception_handler(handler)


class _Said(logging.Handler):
    """paho's log of one client, kept off the terminal (paho prints a socket error raw,
    before aiomqtt's own "timed out"): the last error it said, for :func:`_fail_fast`, and
    the rest at debug level on :data:`log`."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.last: str | None = None
        self.logger = logging.Logger("mocaprec.mqtt.paho")  # not registered: this client's
        self.logger.addHandler(self)
        self.logger.propagate = False

    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if record.levelno >= logging.ERROR:
            self.last = message
        log.debug("paho: %s", message)


def connection_cause(said: str, address: BrokerAddress) -> str:
    """What a user can do about the socket error paho said while connecting."""
    if "CERTIFICATE_REQUIRED" in said:
        return f"the broker asks for a client certificate (--mqtt-cert and --mqtt-key): {said}"
    if not address.tls and ("reset by peer" in said or "EOF" in said or "closed" in said):
        return (
            f"the broker closed the connection before answering; is {address.port} a TLS port "
            f"(then mqtts://)? ({said})"
        )
    return said


def _fail_fast(c: aiomqtt.Client, said: _Said, address: BrokerAddress) -> None:
    """A connection lost before the broker's CONNACK ends ``async with client`` at once
    with its cause, where aiomqtt waits out its timeout and says "Operation timed out"
    (6 to 22 s after a TLS alert). (aiomqtt 2.x's ``_connected`` future and paho's
    ``on_disconnect``.)"""
    paho = c._client
    original = paho.on_disconnect

    def on_disconnect(*args, **kwargs) -> None:
        connected = getattr(c, "_connected", None)
        if connected is not None and not connected.done() and said.last is not None:
            connected.set_exception(aiomqtt.MqttError(connection_cause(said.last, address)))
        if original is not None:
            original(*args, **kwargs)

    paho.on_disconnect = on_disconnect


#: bytes read from the socket at most at once while a packet arrives (paho asks for all of
#: what is left of a packet in one call)
RECV_CHUNK = 1 << 16
_PUBLISH, _PINGRESP = 0x30, 0xD0


class _Skipping:
    """What :func:`_skip_large_packets` knows of the packet it reads past."""

    def __init__(self, packet: dict) -> None:
        self.packet = packet  # paho's dict of the packet being read (a new one per packet)
        command = packet["command"]
        self.qos = (command >> 1) & 3 if command & 0xF0 == _PUBLISH else 0
        self.head = bytearray()  # a PUBLISH's topic and packet id, to acknowledge it


def _skip_large_packets(c: aiomqtt.Client, max_packet: int, on_skip: Callable[[int], None]) -> None:
    """Make ``c`` read past an incoming packet longer than ``max_packet`` bytes without
    holding it, and read every packet at most :data:`RECV_CHUNK` bytes at a time.

    paho reads a packet's remaining length, then all its bytes into one buffer, with no
    bound of its own, through ``_sock_recv``. Once the length of a packet too long is
    known, each read of its bytes is handed to paho as one byte (the rest counted off what
    it waits for), and at its end paho is given an empty PINGRESP to handle; a QoS 1 or 2
    PUBLISH is acknowledged (its packet id read from its first bytes), so that the broker
    does not hold it in flight. (paho 2.x's internals: ``_in_packet``; the tests run this
    against the installed paho.)
    """
    paho: Any = c._client  # its private reader is what is bounded here
    recv = paho._sock_recv
    skipping: list[_Skipping] = []  # the one packet being read past, if any

    def bounded_recv(bufsize: int) -> bytes:
        packet = paho._in_packet
        if not packet["have_remaining"] or packet["remaining_length"] <= max_packet:
            return recv(min(bufsize, RECV_CHUNK))
        if not skipping or skipping[0].packet is not packet:
            skipping[:] = [_Skipping(packet)]
            on_skip(packet["remaining_length"])
        skip = skipping[0]
        data = recv(min(bufsize, RECV_CHUNK))
        if not data:
            return data  # the connection is gone: paho says so
        if skip.qos and len(skip.head) < 65539:
            skip.head += data[: 65539 - len(skip.head)]
        packet["packet"] = bytearray()  # what paho kept of earlier reads: nothing but bytes
        packet["to_process"] -= len(data) - 1  # paho takes off the one byte it is given
        if packet["to_process"] == 1:  # the packet's last bytes: paho handles a PINGRESP
            packet["command"], packet["remaining_length"] = _PINGRESP, 0
            skipping.clear()
            _acknowledge(paho, skip)
        return data[-1:]

    paho._sock_recv = bounded_recv


def _acknowledge(paho, skip: _Skipping) -> None:
    """PUBACK (QoS 1) or PUBREC (QoS 2) a PUBLISH read past, from its topic and packet id."""
    head = bytes(skip.head)
    if not skip.qos or len(head) < 2:
        return
    topic = int.from_bytes(head[:2], "big")
    if len(head) < 2 + topic + 2:
        return
    mid = int.from_bytes(head[2 + topic : 4 + topic], "big")
    if skip.qos == 1:
        paho._send_puback(mid)
    else:
        paho._send_pubrec(mid)


class _Inbox(asyncio.Queue):
    """aiomqtt's queue of incoming messages (its ``queue_type``), made known to the link
    whose reader takes what is queued without yielding. Bounded (:data:`INBOX`): a flood
    drops the oldest, counted, as every queue of the service does."""

    def __init__(self, link: MqttLink, maxsize: int = 0) -> None:
        super().__init__()
        self._link = link
        link._inbox = self

    def put_nowait(self, item) -> None:
        if self.qsize() >= INBOX:
            self.get_nowait()
            self._link.inbox_dropped += 1
        super().put_nowait(item)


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
        self.inbox_dropped = 0
        self._out: deque = deque(maxlen=queue)
        # housekeeping, after live events and paced (CHORE_RATE): bounded, the oldest dropped
        self._chores: deque = deque(maxlen=4 * STALE_MAX)
        self.chores_published = 0
        self.stale_read = 0
        self._sending = 0  # messages taken from the queue whose publish has not returned
        self._wake = asyncio.Event()
        self._labels: dict[str, bytes] = {}
        self._states: dict[str, str] = {}  # every performer's, until forgotten
        self._forget: dict[str, float] = {}  # lost performers: when their retained topics go
        self._stopping = False
        self._client: aiomqtt.Client | None = None
        self._stale_task: asyncio.Task | None = None
        self._inbox: asyncio.Queue | None = None  # the client's, set as aiomqtt makes it

    # -- events → queue -------------------------------------------------------------------

    def _put(self, topic: str, payload: bytes, qos: int, retain: bool, chore: bool = False) -> None:
        lane = self._chores if chore else self._out
        if len(lane) == lane.maxlen:
            self.publish_dropped += 1
        lane.append((topic, payload, qos, retain))
        self._wake.set()

    @property
    def waiting(self) -> int:
        """Messages for the broker not yet published: events and housekeeping queued, and
        the batch whose publish is under way."""
        return len(self._out) + len(self._chores) + self._sending

    def publish(self, event) -> None:
        """Queue one recognizer event for the broker."""
        p = self.out_prefix
        if isinstance(event, LabelEvent):
            payload = wire.json_label(event.label, event.confidence, event.t)
            self._labels[event.performer] = payload
            self._put(wire.mqtt_topic("label", event.performer, p), payload, 1, True)
        elif isinstance(event, MatchEvent):
            self._put(
                wire.mqtt_topic("match", event.performer, p), wire.json_match(event.doc), 0, False
            )
        elif isinstance(event, StateEvent):
            self._states[event.performer] = event.state
            if event.state == "lost":
                self._forget[event.performer] = self.rec.clock.now() + FORGET_AFTER
                if len(self._forget) > STALE_MAX:  # bounded: the longest lost cleared now
                    self._clear(next(iter(self._forget)))
            else:
                self._forget.pop(event.performer, None)
            self._put(wire.mqtt_topic("state", event.performer, p), event.state.encode(), 1, True)
        elif isinstance(event, KeyspaceChange):
            e = event
            payload = wire.json_keyspace(e.joint, e.code, e.start, e.frame)
            self._put(wire.mqtt_topic("keyspace", e.performer, p), payload, 0, False)
        elif isinstance(event, PoseChange):
            payload = wire.json_pose(event.t, event.frame, event.joints)
            self._put(wire.mqtt_topic("pose", event.performer, p), payload, 0, False)
        elif isinstance(event, HealthEvent):
            payload = wire.json_health(event)
            self._put(wire.mqtt_topic("health", event.performer, p), payload, 0, False)

    # -- the connection -------------------------------------------------------------------

    def forget_gone(self, now: float | None = None) -> int:
        """Clear the retained state and label of every performer lost for
        :data:`FORGET_AFTER` s (an empty retained payload deletes a retained message)."""
        now = self.rec.clock.now() if now is None else now
        gone = [p for p, when in self._forget.items() if when <= now]
        for performer in gone:
            self._clear(performer)
        return len(gone)

    def _clear(self, performer: str) -> None:
        """Forget a lost performer: its retained state and label cleared (housekeeping)."""
        del self._forget[performer]
        self._states.pop(performer, None)
        self._labels.pop(performer, None)
        for kind in ("state", "label"):
            topic = wire.mqtt_topic(kind, performer, self.out_prefix)
            self._put(topic, b"", 1, True, chore=True)

    def _stats_document(self) -> bytes:
        snap = self.rec.snapshot()
        live = sum(1 for v in snap["performers"].values() if v["state"] == "active")
        return json.dumps(
            {
                "performers": live,
                "max_performers": snap["max_performers"],
                "refused": snap["refused"],
                "malformed": snap["malformed"],
                "worker": snap["worker"],
                "inbox_dropped": self.inbox_dropped,
                "publish_dropped": self.publish_dropped,
            },
            separators=(",", ":"),
        ).encode()

    async def _tick(self) -> None:
        """Now and then (on the recognizer's clock, as its performers are lost): forget the
        long lost, say how the service is doing."""
        while True:
            await self.rec.clock.sleep(min(STATS_PERIOD, FORGET_AFTER))
            self.forget_gone()
            self._put(wire.service_topic("stats", self.out_prefix), self._stats_document(), 0, True)

    async def run(self) -> None:
        delay = 0.25
        will = aiomqtt.Will(
            wire.service_topic("state", self.out_prefix), b"offline", qos=1, retain=True
        )
        while not self._stopping:
            try:
                self._inbox = None  # this connection's, once aiomqtt has made it
                inbox = functools.partial(_Inbox, self)  # aiomqtt makes it, with its maxsize
                async with client(
                    self.address,
                    will=will,
                    identifier=self.identifier,
                    queue_type=inbox,
                    max_packet=MAX_PACKET,
                    on_skip=self._skipped,
                ) as c:
                    self._client = c
                    self.connects += 1
                    log.info(
                        "connected to %s%s",
                        self.address,
                        " (reconnected)" if self.connects > 1 else "",
                    )
                    delay = 0.25
                    await c.publish(
                        wire.service_topic("state", self.out_prefix), b"online", qos=1, retain=True
                    )
                    for performer, state in list(self._states.items()):
                        await c.publish(
                            wire.mqtt_topic("state", performer, self.out_prefix),
                            state.encode(),
                            qos=1,
                            retain=True,
                        )
                    for performer, payload in list(self._labels.items()):
                        await c.publish(
                            wire.mqtt_topic("label", performer, self.out_prefix),
                            payload,
                            qos=1,
                            retain=True,
                        )
                    if self.connects == 1:  # what a service killed before us left retained
                        self._stale_task = asyncio.create_task(self.read_stale())
                    for kind in ("frame", "channels", "hierarchy", "keypoints/+"):
                        await c.subscribe(wire.mqtt_topic(kind, "+", self.in_prefix), qos=0)
                    self.connected.set()
                    await self._serve(c)
            except aiomqtt.MqttError as exc:
                self.connected.clear()
                self._client = None
                if self._stopping:
                    break
                log.warning(
                    "MQTT broker %s away (%s); retrying in %.2f s, %d messages waiting",
                    self.address,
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
        ticker = asyncio.create_task(self._tick())
        try:
            done, _ = await asyncio.wait({reader, writer}, return_when=asyncio.FIRST_COMPLETED)
        finally:  # also when we are cancelled (shutdown): never leave them behind
            for t in (reader, writer, ticker):
                t.cancel()
            for t in (reader, writer, ticker):
                with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                    await t
        for t in done:
            if not t.cancelled() and (error := t.exception()) is not None:
                raise error  # MqttError into the reconnect loop

    async def _read(self, c: aiomqtt.Client) -> None:
        inbox = self._inbox  # None only if aiomqtt did not make it: a message a wake-up then
        async for message in c.messages:  # waits for a message, or raises on a disconnect
            self._take(message)
            while inbox is not None and not inbox.empty():  # the rest of that read, first
                self._take(inbox.get_nowait())

    def _skipped(self, size: int) -> None:
        self.rec.bad_packet(
            "size", f"mqtt: a packet of {size} bytes, more than {MAX_PACKET}: read past"
        )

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

    async def read_stale(self) -> None:
        """Read the retained performer states a service before this one left (killed, its
        last will covering only ``$state``) on a connection of their own, so that they never
        queue with the frames: at most :data:`STALE_MAX` of them, for at most
        :data:`STALE_SECONDS`. Each that this service does not serve is said ``lost``, then
        forgotten in time like any lost performer, on the housekeeping lane."""
        topic = wire.mqtt_topic("state", "+", self.out_prefix)
        try:
            async with client(self.address, max_packet=MAX_PACKET) as c:
                await c.subscribe(topic, qos=0)
                async with asyncio.timeout(STALE_SECONDS):
                    async for message in c.messages:
                        if not message.retain:  # live traffic: the retained ones came first
                            break
                        self.stale_read += 1
                        self._stale_state(message)
                        if self.stale_read >= STALE_MAX:
                            break
        except TimeoutError:
            pass
        except (aiomqtt.MqttError, TransportError, OSError) as exc:
            log.warning("could not read the retained states under %s: %s", topic, exc)
        log.info("read %d retained performer states", self.stale_read)

    def _stale_state(self, message: aiomqtt.Message) -> None:
        parts = str(message.topic).split("/")
        performer = parts[-2]
        if message.payload in (b"", b"lost") or performer in self._states:
            return
        if not wire.PERFORMER.fullmatch(performer) or len(self._forget) >= STALE_MAX:
            return  # not a name of ours; or more than we keep: bounded, as all a broker sends
        self._states[performer] = "lost"
        self._forget[performer] = self.rec.clock.now() + FORGET_AFTER
        self._put(
            wire.mqtt_topic("state", performer, self.out_prefix), b"lost", 1, True, chore=True
        )

    async def _write(self, c: aiomqtt.Client) -> None:
        """Publish live events first, a few at a time; housekeeping only while none waits,
        at most :data:`CHORE_RATE` a second."""
        loop = asyncio.get_running_loop()
        allowance, last = float(IN_FLIGHT), loop.time()
        while True:
            if not self._out and not self._chores:
                self._wake.clear()
                await self._wake.wait()
            lane = self._out
            if not self._out:
                now = loop.time()
                allowance = min(float(IN_FLIGHT), allowance + (now - last) * CHORE_RATE)
                last = now
                if allowance < 1:
                    self._wake.clear()  # a live event wakes us sooner
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self._wake.wait(), (1 - allowance) / CHORE_RATE)
                    continue
                lane = self._chores
            most = IN_FLIGHT if lane is self._out else int(allowance)
            batch: list = []
            while lane and len(batch) < most:
                batch.append(lane.popleft())
            if lane is self._chores:
                allowance -= len(batch)
            self._sending = len(batch)
            try:
                await asyncio.gather(*(c.publish(t, p, qos=q, retain=r) for t, p, q, r in batch))
            except aiomqtt.MqttError:
                lane.extendleft(reversed(batch))  # resent after the reconnect
                raise
            finally:
                self._sending = 0
            self.published += len(batch)
            if lane is self._chores:
                self.chores_published += len(batch)

    async def flush(self, timeout: float = 2.0) -> None:
        """Wait (bounded) until every queued message is published while connected: the
        queue empty, and the batch taken from it sent (else ``offline`` could overtake it)."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while (self._out or self._sending) and self.connected.is_set() and loop.time() < end:
            await asyncio.sleep(0.01)

    async def stop(self) -> None:
        """Publish ``offline`` and disconnect (the will is not sent on a clean disconnect).
        Housekeeping not done yet is left: the next service does it."""
        if self._stale_task is not None:
            self._stale_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._stale_task
        await self.flush()
        self._stopping = True
        c = self._client
        if c is not None and self.connected.is_set():
            try:
                await c.publish(
                    wire.service_topic("state", self.out_prefix),
                    b"offline",
                    qos=1,
                    retain=True,
                    timeout=2,
                )
            except aiomqtt.MqttError as exc:
                log.warning("could not publish offline state: %s", exc)


async def check_broker(address: BrokerAddress, timeout: float = 5.0) -> None:
    """Connect once; ``TransportError`` with a clear line when the broker refuses."""
    try:
        async with client(address, timeout=timeout):
            pass
    except aiomqtt.MqttError as exc:
        raise TransportError(f"cannot reach the MQTT broker at {address}: {exc}") from exc


class MqttTransport:
    """The broker link as a :class:`mocaprec.stream.transport.Transport`: frames in and
    events out over one connection, kept up by :meth:`MqttLink.run` as a task."""

    name = "mqtt"

    def __init__(self, address: BrokerAddress, *, in_prefix: str = wire.MQTT_IN,
                 out_prefix: str = wire.MQTT_OUT) -> None:  # fmt: skip
        self.address, self.in_prefix, self.out_prefix = address, in_prefix, out_prefix
        self.link: MqttLink | None = None
        self._task: asyncio.Task | None = None

    async def open(self, recognizer: Recognizer) -> None:
        self.link = MqttLink(recognizer, self.address, in_prefix=self.in_prefix,
                             out_prefix=self.out_prefix)  # fmt: skip
        self._task = asyncio.create_task(self.link.run(), name="mocaprec-mqtt")

    def publish(self, event) -> None:
        if self.link is not None:
            self.link.publish(event)

    def stats(self) -> dict | None:
        m = self.link
        if m is None:
            return None
        return {"connected": m.connected.is_set(), "connects": m.connects, "received": m.received,
                "published": m.published, "publish_dropped": m.publish_dropped,
                "inbox_dropped": m.inbox_dropped, "waiting": m.waiting}  # fmt: skip

    def stop_taking(self) -> None:
        pass  # frames keep arriving until the link stops: the recognizer refuses them closed

    async def close(self) -> None:
        if self.link is not None:
            await self.link.stop()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
