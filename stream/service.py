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
from mocaprec.stream.mqtt import BrokerAddress, MqttLink, MqttTransport
from mocaprec.stream.osc import OscIn, OscOut
from mocaprec.stream.recognizer import Event, Recognizer
from mocaprec.stream.transport import Transport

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


def transports_of(settings: ServiceSettings) -> list[Transport]:
    """The transports ``settings`` name, outputs first (the registration of a transport:
    one line here, :mod:`mocaprec.stream.transport`)."""
    s = settings
    out: list[Transport] = []
    if s.osc_out is not None:
        out.append(OscOut(*s.osc_out, prefix=s.osc_out_prefix))
    if s.mqtt is not None:
        assert isinstance(s.mqtt, BrokerAddress)
        out.append(MqttTransport(s.mqtt, in_prefix=s.mqtt_in, out_prefix=s.mqtt_out))
    if s.osc_in is not None:
        out.append(OscIn(*s.osc_in, vmc_performer=s.vmc_performer, prefix=s.osc_in_prefix))
    return out


class Service:
    """A recognizer and the transports around it, as an async context manager: those
    ``settings`` name (:func:`transports_of`), or ``transports`` given instead."""

    def __init__(
        self,
        library: Library | None,
        settings: ServiceSettings | None = None,
        session: SessionSettings | None = None,
        *,
        transports: list[Transport] | None = None,
        **recognizer_kwargs: Any,
    ) -> None:
        self.settings = settings or ServiceSettings()
        self.recognizer = Recognizer(library, session, **recognizer_kwargs)
        self.transports = transports_of(self.settings) if transports is None else list(transports)
        self.stopped = asyncio.Event()
        self._opened: list[Transport] = []
        self._tasks: list[asyncio.Task] = []

    @property
    def osc_port(self) -> int | None:
        """The OSC input's port (the one taken, where the settings asked for 0)."""
        return next((t.port for t in self.transports if isinstance(t, OscIn)), None)

    @property
    def mqtt(self) -> MqttLink | None:
        """The broker link, where there is one."""
        return next((t.link for t in self.transports if isinstance(t, MqttTransport)), None)

    async def __aenter__(self) -> Service:
        rec = self.recognizer
        await rec.__aenter__()
        try:
            events = rec.events()
            for t in self.transports:
                await t.open(rec)
                self._opened.append(t)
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
        for t in self._opened:
            counters = t.stats()
            if counters is not None:
                snap[t.name] = counters
        return snap

    async def _publish(self, events: AsyncIterator[Event]) -> None:
        async for event in events:
            for t in self._opened:
                t.publish(event)

    async def _shutdown(self) -> None:
        for transport in self._opened:
            transport.stop_taking()  # no new frames; the queued ones are still processed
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
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        for transport in self._opened:
            await transport.close()
        self.stopped.set()
