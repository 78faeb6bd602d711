"""The transport seam: what the service asks of a way in for frames or a way out for events.

A :class:`Transport` is opened on the recognizer (an input feeds it frames from then on,
:meth:`Recognizer.feed`; an output starts sending), given every event to send
(:meth:`~Transport.publish`, which must never block: queue or drop, and count it), asked
for its counters (:meth:`~Transport.stats`, under its ``name`` in ``serve --stats``),
told to stop taking frames (:meth:`~Transport.stop_taking`) before the recognizer closes,
and closed once the last events went out. :class:`mocaprec.stream.service.Service` opens
the outputs before the inputs, so that no event of a first frame is lost, and composes
whatever transports it is given (``Service(..., transports=[...])``), by default those
its settings name (:func:`mocaprec.stream.service.transports_of`).

A new transport is one module with such a class, and one line in ``transports_of`` (with
the settings field and the CLI flag that name it): the layout page walks through it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from mocaprec.stream.recognizer import Event, Recognizer


@runtime_checkable
class Transport(Protocol):
    """One input, output or both (see the module docstring)."""

    #: the key of its counters in the service's snapshot ("osc", "mqtt", ...)
    name: str

    async def open(self, recognizer: Recognizer) -> None:
        """Start: bind, connect or spawn what it needs (``TransportError`` if it cannot)."""
        ...

    def publish(self, event: Event) -> None:
        """Send one event, or nothing for an input; never blocks."""
        ...

    def stats(self) -> dict | None:
        """Its counters for the snapshot, or None for none."""
        ...

    def stop_taking(self) -> None:
        """Take no more frames (the recognizer is about to close)."""
        ...

    async def close(self) -> None:
        """Release everything, after the last event was given to :meth:`publish`."""
        ...
