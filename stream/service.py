"""The service: a recognizer with its transports, until told to stop.

::

    async with Service(library, ServiceSettings(osc_in=("127.0.0.1", 9000))) as svc:
        await svc.stopped.wait()   # set by stop(), SIGINT or SIGTERM in `mocaprec serve`

On the way out every session is closed (``lost`` published), the MQTT state
becomes ``offline`` and the sockets are released.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

from mocaprec.engine.library import Library
from mocaprec.engine.session import SessionSettings
from mocaprec.stream import wire
from mocaprec.stream.mqtt import BrokerAddress, MqttLink
from mocaprec.stream.osc import OscInput, OscOutput, open_input
from mocaprec.stream.recognizer import Event, Recognizer

log = logging.getLogger("mocaprec.service")


@dataclass(frozen=True)
class ServiceSettings:
    """Where the service listens and publishes.

    Attributes:
        osc_in: (host, port) for OSC frames; port 0 takes a free one; None: no OSC input.
        osc_out: (host, port) that receives OSC events; None: no OSC output.
        mqtt: the broker: a :class:`mocaprec.stream.mqtt.BrokerAddress`, or a URL (``mqtt://host:port``,
            ``mqtts://user@host``: :meth:`BrokerAddress.parse`); None: no MQTT.
        mqtt_in: topic prefix of frames (``mocap/v1``).
        mqtt_out: topic prefix of events (``recog/v1``).
        osc_in_prefix: OSC address prefix of frames (``mocap/v1``: ``/mocap/v1/<performer>/frame``).
        osc_out_prefix: OSC address prefix of events (``recog/v1``).
        vmc_performer: performer name given to VMC frames.
    """

    osc_in: tuple[str, int] | None = ("127.0.0.1", 9000)
    osc_out: tuple[str, int] | None = ("127.0.0.1", 9001)
    mqtt: BrokerAddress | str | None = None
    mqtt_in: str = wire.MQTT_IN
    mqtt_out: str = wire.MQTT_OUT
    osc_in_prefix: str = wire.MQTT_IN
    osc_out_prefix: str = wire.MQTT_OUT
    vmc_performer: str = "vmc"

    def __post_init__(self) -> None:
        if isinstance(self.mqtt, str):
            object.__setattr__(self, "mqtt", BrokerAddress.parse(self.mqtt))
        wire.check_prefix(self.mqtt_in)
        wire.check_prefix(self.mqtt_out)
        wire.check_prefix(self.osc_in_prefix)
        wire.check_prefix(self.osc_out_prefix)
        if self.mqtt_in == self.mqtt_out:
            raise ValueError(
                f"frames and events need different topic prefixes, got {self.mqtt_in!r}"
            )
        wire.check_performer(self.vmc_performer)


class Service:
    """Recognizer + OSC in/out + MQTT link, as an async context manager."""

    def __init__(
        self,
        library: Library | None,
        settings: ServiceSettings | None = None,
        session: SessionSettings | None = None,
        **recognizer_kwargs: Any,
    ) -> None:
        self.settings = settings or ServiceSettings()
        self.recognizer = Recognizer(library, session, **recognizer_kwargs)
        self.stopped = asyncio.Event()
        self.osc_port: int | None = None
        self.osc_out: OscOutput | None = None
        self.mqtt: MqttLink | None = None
        self._input: OscInput | None = None
        self._tasks: list[asyncio.Task] = []

    async def __aenter__(self) -> Service:
        s = self.settings
        rec = self.recognizer
        await rec.__aenter__()
        try:
            events = rec.events()
            if s.osc_out is not None:
                self.osc_out = await OscOutput(*s.osc_out, prefix=s.osc_out_prefix).open()
            if s.mqtt is not None:
                assert isinstance(s.mqtt, BrokerAddress)
                self.mqtt = MqttLink(rec, s.mqtt, in_prefix=s.mqtt_in, out_prefix=s.mqtt_out)
                self._tasks.append(asyncio.create_task(self.mqtt.run(), name="mocaprec-mqtt"))
            if s.osc_in is not None:
                self._input = await open_input(
                    rec, *s.osc_in, vmc_performer=s.vmc_performer, prefix=s.osc_in_prefix
                )
                self.osc_port = self._input.port
            self._tasks.append(asyncio.create_task(self._publish(events), name="mocaprec-out"))
        except BaseException:
            await self._shutdown()
            raise
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._shutdown()

    def stop(self) -> None:
        self.stopped.set()

    def snapshot(self) -> dict:
        """The recognizer's counters plus the transports' (the ``serve --stats`` document)."""
        snap = self.recognizer.snapshot()
        if self._input is not None:
            snap["osc"] = {
                "datagrams": self._input.datagrams,
                "kernel_drops": self._input.kernel_drops(),
            }
        if self.mqtt is not None:
            m = self.mqtt
            snap["mqtt"] = {
                "connected": m.connected.is_set(),
                "connects": m.connects,
                "received": m.received,
                "published": m.published,
                "publish_dropped": m.publish_dropped,
                "inbox_dropped": m.inbox_dropped,
                "waiting": len(m._out),
            }
        return snap

    async def _publish(self, events: AsyncIterator[Event]) -> None:
        async for event in events:
            if self.osc_out is not None:
                self.osc_out.publish(event)
            if self.mqtt is not None:
                self.mqtt.publish(event)

    async def _shutdown(self) -> None:
        if self._input is not None:
            self._input.close()  # no new frames; the queued ones are still processed
        await self.recognizer.close()  # closes sessions: "lost" events, then the event stream ends
        publisher = (
            self._tasks[-1]
            if self._tasks and self._tasks[-1].get_name() == "mocaprec-out"
            else None
        )
        if publisher is not None:
            try:
                await asyncio.wait_for(publisher, 5)
            except TimeoutError:  # the last events are lost, said; the shutdown goes on
                log.warning("the last events were not all published within 5 s")
            except asyncio.CancelledError:
                pass
        if self.mqtt is not None:
            await self.mqtt.stop()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        if self.osc_out is not None:
            self.osc_out.close()
        self.stopped.set()
