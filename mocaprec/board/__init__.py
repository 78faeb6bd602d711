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

NEEDS = "the board needs aiohttp: pip install 'mocaprec[board]'"


async def feed(state: BoardState, docs: AsyncIterable[dict]) -> None:
    """Give the board every document ``docs`` yields, until it ends."""
    async for doc in docs:
        state.take(doc)
