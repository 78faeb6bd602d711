"""The capture-session board: what a service recognizes, live, in a browser.

A board is a client of the wire: it takes the event documents ``listen`` prints
(:mod:`mocaprec.stream.documents`), and the live view's poses and health besides
(``serve --poses``), from a service in the same process (``serve --board``), over OSC or
over MQTT (``mocaprec board``); it keeps each performer's latest state
(:class:`~mocaprec.board.state.BoardState`) and serves a page that draws it
(:class:`~mocaprec.board.server.Board`). It needs aiohttp (``pip install
'mocaprec[board]'``).
"""

from __future__ import annotations

from collections.abc import AsyncIterable

from mocaprec.board.state import BoardState
from mocaprec.engine.session import PoseChange
from mocaprec.stream.documents import event_document
from mocaprec.stream.recognizer import Event

NEEDS = "the board needs aiohttp: pip install 'mocaprec[board]'"


async def feed(state: BoardState, docs: AsyncIterable[dict]) -> None:
    """Give the board every document ``docs`` yields, until it ends."""
    async for doc in docs:
        state.take(doc)


def board_document(event: Event) -> dict:
    """An event of a service in this process as the board takes it: its document
    (:func:`~mocaprec.stream.documents.event_document`), a pose's joints kept as the array
    they are (no list made for the board to make an array of again)."""
    if isinstance(event, PoseChange):
        return {"performer": event.performer, "kind": "pose", "t": event.t,
                "frame": event.frame, "joints": event.joints}  # fmt: skip
    return event_document(event)
