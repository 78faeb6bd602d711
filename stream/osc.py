"""OSC over UDP: frames in (wire v1, its per-joint form, and VMC), recognizer events out.

Datagrams are decoded in ``datagram_received`` (the fixed-layout frame message
by one ``struct`` unpack) and handed to the recognizer, which only queues
them; nothing here blocks the socket. A bad message is counted by reason and
the rest of its datagram (a bundle's other elements) is still read.
"""

from __future__ import annotations

import asyncio
import os
import socket
import time

from mocaprec.engine.errors import TransportError
from mocaprec.engine.session import KeyspaceChange, PoseChange
from mocaprec.stream import wire
from mocaprec.stream.joint_frames import JointFrames
from mocaprec.stream.recognizer import (
    HealthEvent,
    LabelEvent,
    MatchEvent,
    Recognizer,
    StateEvent,
)
from mocaprec.stream.vmc import VmcAssembler

RCVBUF = 4 << 20  # bytes: room for a burst while the loop is busy with other work
READ_BATCH = 256  # datagrams read per readiness callback


def parse_address(text: str, default_port: int) -> tuple[str, int]:
    """``host:port``, ``:port`` or ``host`` → ``(host, port)``; ``ValueError`` says what was expected."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(default_port)
    host = host or "127.0.0.1"
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got {text!r}") from None
    if not 0 <= number < 65536:
        raise ValueError(f"port must be 0..65535, got {number}")
    return host, number


class OscInput:
    """Reads datagrams into the recognizer. VMC bundles become frames of ``vmc_performer``.

    The socket is read directly, up to :data:`READ_BATCH` datagrams each time
    it is readable, rather than through asyncio's datagram transport (one
    datagram per loop turn): under a flood the kernel buffer is emptied into
    the recognizer's bounded queues, which drop the *oldest* frames and count
    them, instead of the kernel silently dropping the newest.
    ``kernel_drops`` reads what the kernel still dropped (Linux).
    """

    def __init__(
        self,
        rec: Recognizer,
        sock: socket.socket,
        vmc_performer: str = "vmc",
        prefix: str = wire.MQTT_IN,
    ) -> None:
        self.rec = rec
        self.prefix = wire.check_prefix(prefix)
        self.sock = sock
        self.datagrams = 0
        self.vmc = VmcAssembler(vmc_performer)
        self.joints = JointFrames()
        self._loop = asyncio.get_running_loop()
        sock.setblocking(False)
        self._loop.add_reader(sock.fileno(), self._readable)
        self._inode = os.fstat(sock.fileno()).st_ino

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def close(self) -> None:
        if self.sock.fileno() >= 0:
            self._loop.remove_reader(self.sock.fileno())
            self.sock.close()

    def _readable(self) -> None:
        recv = self.sock.recvfrom
        for _ in range(READ_BATCH):
            try:
                data, addr = recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ICMP errors reported on the socket
                self.rec.bad_packet("socket", str(exc))
                return
            self.datagram_received(data, addr)

    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped on this socket (from /proc/net/udp), None where unknown."""
        try:
            with open("/proc/net/udp") as fh:
                for line in fh.readlines()[1:]:
                    cols = line.split()
                    if len(cols) > 12 and cols[9] == str(self._inode):
                        return int(cols[-1])
        except OSError:
            return None
        return None

    def datagram_received(self, data: bytes, addr) -> None:
        self.datagrams += 1
        messages, errors = wire.split_timed(data)
        for reason in errors:
            what = (
                "truncated bundle"
                if reason == "truncated"
                else f"bundles nested deeper than {wire.MAX_BUNDLE_DEPTH}"
            )
            self.rec.bad_packet(reason, f"datagram from {addr[0]}:{addr[1]}: {what}")
        vmc = False
        arrived = time.time()  # the capture time of a frame without one, nor a bundle time tag
        for m, timetag in messages:
            try:
                packet = wire.decode_osc_message(
                    m, self.prefix, arrived if timetag is None else timetag
                )
            except wire.WireError as exc:
                self.rec.bad_packet(exc.reason, f"from {addr[0]}:{addr[1]}: {exc}")
                continue
            except Exception as exc:  # a decoder bug: this message lost, counted, the rest read
                self.rec.bad_packet("internal", f"from {addr[0]}:{addr[1]}: {exc!r}")
                continue
            if type(packet) is wire.Frame:  # the common case first
                self.rec.feed(packet)
            elif isinstance(packet, wire.JointPosition):
                frame, dropped = self.joints.add(packet)
                for d in dropped:
                    self.rec.bad_packet(
                        "incomplete",
                        f"{d.performer}: frame {d.index} given up without {', '.join(d.missing)}"
                        f" (seen on a datagram from {addr[0]}:{addr[1]})",
                    )
                if frame is not None:
                    self.rec.feed(frame)
            elif isinstance(packet, wire.VmcBone | wire.VmcTime):
                self.vmc.add(packet)
                vmc = True
            elif packet is not None:
                self.rec.feed(packet)
        if vmc:
            try:
                frame = self.vmc.frame(time.monotonic())
            except ValueError as exc:
                self.rec.bad_packet("vmc", f"from {addr[0]}:{addr[1]}: {exc}")
            else:
                if frame is not None:
                    self.rec.feed(frame)


async def open_input(rec: Recognizer, host: str, port: int, **kwargs) -> OscInput:
    """Bind the OSC input; ``port`` 0 takes a free one (read it from ``.port``)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise TransportError(f"cannot listen for OSC on {host}:{port}: {exc}") from exc
    return OscInput(rec, sock, **kwargs)


class _Sender(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.errors = 0

    def error_received(self, exc: Exception) -> None:
        self.errors += 1  # nobody listening on loopback: ICMP port unreachable; keep sending


class OscOutput:
    """Sends recognizer events to one UDP address (``/recog/v1/...``, or ``/<prefix>/...``)."""

    def __init__(self, host: str, port: int, prefix: str = wire.MQTT_OUT) -> None:
        self.address = (host, port)
        self.prefix = wire.check_prefix(prefix)
        self.sent = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._protocol: _Sender | None = None

    async def open(self) -> OscOutput:
        loop = asyncio.get_running_loop()
        try:
            self._transport, self._protocol = await loop.create_datagram_endpoint(
                _Sender, remote_addr=self.address
            )
        except OSError as exc:
            raise TransportError(
                f"cannot send OSC to {self.address[0]}:{self.address[1]}: {exc}"
            ) from exc
        return self

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    def send(self, data: bytes) -> None:
        if self._transport is not None and not self._transport.is_closing():
            self._transport.sendto(data)
            self.sent += 1

    def publish(self, event) -> None:
        """Encode and send one event."""
        if isinstance(event, LabelEvent):
            self.send(wire.osc_label(event.performer, event.label, event.confidence, self.prefix))
        elif isinstance(event, MatchEvent):
            self.send(wire.osc_match(event.performer, event.doc, self.prefix))
        elif isinstance(event, StateEvent):
            self.send(wire.osc_state(event.performer, event.state, self.prefix))
        elif isinstance(event, KeyspaceChange):
            e = event
            self.send(
                wire.osc_keyspace(e.performer, e.joint, e.code, e.start, e.frame, self.prefix)
            )
        elif isinstance(event, PoseChange):
            pose = event
            self.send(wire.osc_pose(pose.performer, pose.t, pose.frame, pose.joints, self.prefix))
        elif isinstance(event, HealthEvent):
            self.send(wire.osc_health(event.performer, event, self.prefix))


class OscIn:
    """The OSC input as a :class:`mocaprec.stream.transport.Transport` (frames, VMC and the
    per-joint form on one UDP port; ``port`` 0 takes a free one, read it from :attr:`port`)."""

    name = "osc"

    def __init__(self, host: str, port: int, *, vmc_performer: str = "vmc",
                 prefix: str = wire.MQTT_IN) -> None:  # fmt: skip
        self.host, self.requested = host, port
        self.vmc_performer, self.prefix = vmc_performer, prefix
        self.input: OscInput | None = None

    @property
    def port(self) -> int | None:
        return self.input.port if self.input is not None else None

    async def open(self, recognizer: Recognizer) -> None:
        self.input = await open_input(recognizer, self.host, self.requested,
                                      vmc_performer=self.vmc_performer, prefix=self.prefix)  # fmt: skip

    def publish(self, event) -> None:
        pass  # an input only

    def stats(self) -> dict | None:
        if self.input is None:
            return None
        return {"datagrams": self.input.datagrams, "kernel_drops": self.input.kernel_drops()}

    def stop_taking(self) -> None:
        if self.input is not None:
            self.input.close()  # no new frames; the queued ones are still processed

    async def close(self) -> None:
        self.stop_taking()


class OscOut:
    """The OSC output as a :class:`mocaprec.stream.transport.Transport`: every event to one
    UDP address."""

    name = "osc_out"

    def __init__(self, host: str, port: int, *, prefix: str = wire.MQTT_OUT) -> None:
        self.output = OscOutput(host, port, prefix=prefix)

    async def open(self, recognizer: Recognizer) -> None:
        await self.output.open()

    def publish(self, event) -> None:
        self.output.publish(event)

    def stats(self) -> dict | None:
        return None  # what it sent is the recognizer's events, counted there

    def stop_taking(self) -> None:
        pass  # an output only

    async def close(self) -> None:
        self.output.close()
