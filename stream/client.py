"""Frame senders: what streams frames to ``mocaprec serve``, over OSC or MQTT, in every
form of the wire (:mod:`stream.wire`). ``mocaprec replay`` and the demo send through
them; so can a program of yours::

    async with OscSender("127.0.0.1", 9000, print) as sender:
        await sender.frame("alice", t, index, joints)   # (16, 3) metres, Y up

Each reports once through ``report`` when nobody listens (OSC: the port refuses) and
keeps sending; MQTT retries a broker that refuses, then raises
:class:`engine.errors.TransportError`.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from engine.errors import TransportError
from stream import wire

if TYPE_CHECKING:
    from stream.mqtt import BrokerAddress

#: the keypoints form's layout: what a camera app running MediaPipe would send
KEYPOINT_LAYOUT = "mediapipe33"


class OscSender:
    """Sends frames over UDP; reports once when nobody listens (and keeps sending)."""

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

    def __init__(
        self,
        url: str | BrokerAddress,
        report: Callable[[str], None],
        *,
        binary: bool = False,
        retries: int = 5,
        prefix: str = wire.MQTT_IN,
    ) -> None:
        from stream.mqtt import BrokerAddress  # aiomqtt only for the MQTT sink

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

        from stream.mqtt import client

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
