"""The per-joint OSC form (``/mocap/v1/<performer>/joint/<joint>``) → whole frames.

A sender of the per-joint form sends each model joint of a frame as its own
message, in one bundle or spread over datagrams, in any order. A frame is
passed on once all 16 joints of its frame index are in; UDP may lose a joint,
so a frame still missing joints is given up (and counted) when a later frame
of the performer is complete, or when more than :data:`PENDING` frames of one
performer wait at once. What waits is bounded: :data:`PENDING` frames per
performer and :data:`PERFORMERS` performers (the one waiting longest gives way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mocaprec.engine.skeleton import MODEL_JOINTS, N_MODEL
from mocaprec.stream.wire import Frame, JointPosition

#: frames of one performer that may wait for their missing joints at once
PENDING = 4
#: performers that may have frames waiting at once
PERFORMERS = 1024
_ALL = (1 << N_MODEL) - 1


@dataclass
class _Partial:
    t: float
    joints: np.ndarray = field(default_factory=lambda: np.zeros((N_MODEL, 3)))
    have: int = 0  # bit k: joint k has come
    lost: bool = False  # some joint came as NaN (the sender lost it)


@dataclass(frozen=True)
class Incomplete:
    """A frame given up with joints missing (``missing``: their names)."""

    performer: str
    index: int
    missing: tuple[str, ...]


class JointFrames:
    """Collects per-joint messages into frames; :meth:`add` returns what is now whole."""

    def __init__(self, pending: int = PENDING, performers: int = PERFORMERS) -> None:
        self.pending = pending
        self.performers = performers
        self._waiting: dict[str, dict[int, _Partial]] = {}  # performer → frame index → partial

    def add(self, packet: JointPosition) -> tuple[Frame | None, list[Incomplete]]:
        """Take one joint; the frame it completes (or None) and the frames given up."""
        p = packet.performer
        frames = self._waiting.get(p)
        dropped: list[Incomplete] = []
        if frames is None:
            if len(self._waiting) >= self.performers:
                oldest = next(iter(self._waiting))
                dropped += [
                    self._given_up(oldest, k, f) for k, f in self._waiting.pop(oldest).items()
                ]
            frames = self._waiting[p] = {}
        part = frames.get(packet.index)
        if part is None:
            if len(frames) >= self.pending:
                first = min(frames)
                dropped.append(self._given_up(p, first, frames.pop(first)))
            part = frames[packet.index] = _Partial(packet.t)
        part.joints[packet.joint] = packet.position
        part.have |= 1 << packet.joint
        part.lost |= any(math.isnan(v) for v in packet.position)
        if part.have != _ALL:
            return None, dropped
        del frames[packet.index]
        for k in [k for k in frames if k < packet.index]:  # earlier frames: their joints were lost
            dropped.append(self._given_up(p, k, frames.pop(k)))
        if not frames:
            del self._waiting[p]
        return Frame(p, part.t, packet.index, part.joints, True, part.lost), dropped

    @staticmethod
    def _given_up(performer: str, index: int, part: _Partial) -> Incomplete:
        missing = tuple(j for k, j in enumerate(MODEL_JOINTS) if not part.have >> k & 1)
        return Incomplete(performer, index, missing)
