"""The MQTT broker fixture is a real broker: a message goes through it over loopback."""

from __future__ import annotations

import asyncio
import os

import aiomqtt


def test_publish_and_receive_through_the_broker(mqtt_broker):
    async def roundtrip() -> tuple[str, bytes, bool]:
        async with (
            aiomqtt.Client(mqtt_broker.host, mqtt_broker.port, identifier="sub") as sub,
            aiomqtt.Client(mqtt_broker.host, mqtt_broker.port, identifier="pub") as pub,
        ):
            await sub.subscribe("mocaprec/test/#", qos=1)
            await pub.publish("mocaprec/test/hello", b"frame 1", qos=1, retain=True)
            async with asyncio.timeout(5):
                async for message in sub.messages:
                    return str(message.topic), message.payload, message.retain
        raise AssertionError("no message")

    topic, payload, _ = asyncio.run(roundtrip())
    assert topic == "mocaprec/test/hello" and payload == b"frame 1"
    if os.environ.get("CI", "").lower() == "true":
        assert mqtt_broker.kind == "mosquitto"
