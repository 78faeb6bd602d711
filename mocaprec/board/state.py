"""What the board shows of each performer, kept from the event documents it is given.

Pure and synchronous: :meth:`BoardState.take` takes one checked document
(:mod:`mocaprec.stream.documents`) at a time, however it came (a service in this process,
OSC, MQTT); a page is sent :meth:`BoardState.card` and :meth:`BoardState.pose` of the
performers that changed since it last looked (:attr:`Card.version`, :attr:`Card.pose_version`),
so that however many events arrive, a page gets each performer's latest state at its own
pace and nothing queues for it.
"""

from __future__ import annotations

import base64
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: seconds of labels the timeline keeps
TIMELINE_SECONDS = 60.0
#: label changes kept per performer and strip (a change every 0.1 s for the whole minute)
TIMELINE_MOST = 600
#: nearest clips shown per performer
NEAREST = 5
#: performers the board keeps; past it the one heard from longest ago goes
MOST_PERFORMERS = 256


@dataclass
class Card:
    """One performer as the board shows it (times on the board's clock, seconds)."""

    performer: str
    rule: str = "unknown"
    rule_confidence: float = 0.0
    library: str | None = None
    library_confidence: float = 0.0
    nearest: list[dict] = field(default_factory=list)
    state: str = "active"
    health: dict | None = None
    #: (time, strip, label) of each change: strip "rules" or "library"
    timeline: deque = field(default_factory=lambda: deque(maxlen=TIMELINE_MOST))
    #: the latest pose, ``(16, 3)`` float32 in the figure's frame
    pose: np.ndarray | None = None
    #: the pose as the page is sent it (a JSON string of its float32 bytes in base64), made
    #: once for every page that is sent it (None: not yet)
    pose_json: str | None = None
    heard: float = 0.0
    version: int = 0
    pose_version: int = 0


class BoardState:
    """Every performer's :class:`Card`, from the documents :meth:`take` is given."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.started = clock()
        self.cards: dict[str, Card] = {}
        self.events = 0

    def now(self) -> float:
        """Seconds since the board started (the timeline's clock)."""
        return self.clock() - self.started

    def take(self, doc: dict) -> None:
        """One event document: the performer's card updated."""
        self.events += 1
        p = doc["performer"]
        card = self.cards.get(p)
        if card is None:
            if len(self.cards) >= MOST_PERFORMERS:
                oldest = min(self.cards.values(), key=lambda c: c.heard)
                del self.cards[oldest.performer]
            card = self.cards[p] = Card(p)
        now = self.now()
        card.heard = now
        kind = doc["kind"]
        if kind == "pose":
            card.pose, card.pose_json = np.asarray(doc["joints"], dtype=np.float32), None
            card.pose_version += 1
            return
        if kind == "label":
            if doc["label"] != card.rule:
                card.timeline.append((now, "rules", doc["label"]))
            card.rule, card.rule_confidence = doc["label"], float(doc["confidence"])
        elif kind == "match":
            label = doc["knn"]["label"]
            if label != card.library:
                card.timeline.append((now, "library", label))
            card.library, card.library_confidence = label, float(doc["knn"]["confidence"])
            card.nearest = [_near(m) for m in doc["matches"][:NEAREST]]
        elif kind == "state":
            card.state = doc["state"]
        elif kind == "health":
            card.health = {k: doc[k] for k in ("fps", "frames_in", "frames", "dropped",
                                               "queued", "refused", "worker")}  # fmt: skip
        else:
            return  # keyspaces: not on the board
        if card.state != "active" and kind != "state":
            card.state = "active"  # a performer lost and back
        card.version += 1

    def card(self, performer: str) -> dict:
        """The JSON of a performer's card (its pose apart), the timeline the last minute's."""
        c = self.cards[performer]
        now = self.now()
        while c.timeline and now - c.timeline[0][0] > TIMELINE_SECONDS and len(c.timeline) > 1:
            c.timeline.popleft()
        return {
            "performer": c.performer,
            "rule": c.rule,
            "rule_confidence": round(c.rule_confidence, 3),
            "library": c.library,
            "library_confidence": round(c.library_confidence, 3),
            "nearest": c.nearest,
            "state": c.state,
            "health": c.health,
            "timeline": [[round(t, 2), strip, label] for t, strip, label in c.timeline],
            "now": round(now, 2),
        }

    def pose(self, performer: str) -> np.ndarray | None:
        return self.cards[performer].pose

    def pose_json(self, performer: str) -> str:
        """The performer's latest pose as the page reads it: its 48 little-endian float32 in
        base64, a JSON string (made once, whatever the pages; a tenth of the time a list of
        numbers takes to write)."""
        c = self.cards[performer]
        if c.pose_json is None:
            assert c.pose is not None
            c.pose_json = '"' + base64.b64encode(c.pose.astype("<f4").tobytes()).decode() + '"'
        return c.pose_json


def _near(m: dict) -> dict:
    """A nearest clip as the card lists it (its id names it to the clip and source routes)."""
    return {"clip": m["clip"], "label": m["label"], "distance": round(float(m["distance"]), 4)}
