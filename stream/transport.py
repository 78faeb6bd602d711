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

The other way, a :class:`FrameSink` takes frames to send (the replay's OSC and MQTT
senders, :mod:`mocaprec.stream.client`): the player asks only that of it, so a new way to
send frames is one class with these methods.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    import numpy as np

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


@runtime_checkable
class FrameSink(Protocol):
    """A way out for frames (the replay's senders). Forms only some links carry (OSC's
    ``joints`` and ``timed``) are methods of those names where they are."""

    #: whether the link keeps a skeleton's hierarchy for late subscribers (MQTT, retained),
    #: so the player announces it once; else again every second (OSC: UDP may lose one)
    retains_hierarchy: bool

    async def open(self) -> FrameSink:
        """Connect (``TransportError`` if it cannot); returns itself."""
        ...

    async def hierarchy(self, performer: str, text: str) -> None:
        """Announce a performer's BVH hierarchy (before its channel rows)."""
        ...

    async def frame(self, performer: str, t: float, index: int, joints: np.ndarray) -> None:
        """Send one frame of the 16 model joints (metres) at capture time ``t``."""
        ...

    async def channels(self, performer: str, t: float, index: int, values: np.ndarray) -> None:
        """Send one row of the announced hierarchy's channel values."""
        ...

    async def keypoints(self, performer: str, t: float, index: int, points: np.ndarray) -> None:
        """Send one frame of a pose estimator's landmarks (the wire's keypoints form)."""
        ...

    async def close(self) -> None:
        """Release the link once the last frame was sent."""
        ...
