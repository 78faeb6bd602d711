"""The live service's windows: how many seconds of frames a nearest-clip query takes, how
often a performer is queried, and which frames those windows are offline.

Every default reads these two numbers: the session's (``SessionSettings``), ``serve
--window`` and ``--hop``, ``query --windows``, ``eval --windows`` and the demo.
Changing the window from 2 s to 3 s is one line here.
"""

from __future__ import annotations

import math

WINDOW_SECONDS = 2.0
"""Seconds of frames in a nearest-clip query of the live service."""
WINDOW_HOP = 0.5
"""Seconds of capture time between a performer's two queries."""


def window_ranges(
    n_frames: int,
    fps: float,
    seconds: float = WINDOW_SECONDS,
    hop: float = WINDOW_HOP,
    phase: float = 0.0,
) -> list[tuple[int, int]]:
    """Frame ranges ``[start, end)`` of the windows the live service would query in a stream
    of these frames: ``seconds`` of frames (at least 2) once that many are there (and
    ``phase`` seconds more, a live session's phase), then the last ``seconds`` at the first
    frame ``hop`` seconds of capture time after the previous query (``mocaprec.engine.session``; the
    same float steps, so the same frames). Frames shorter than one window give one range,
    all of them (the service would not query them at all).
    """
    if not (math.isfinite(seconds) and seconds > 0 and math.isfinite(hop) and hop > 0):
        raise ValueError(f"window and hop must be > 0 seconds, got {seconds} and {hop}")
    if not (math.isfinite(phase) and 0 <= phase < hop):
        raise ValueError(f"phase must be in [0, hop = {hop}) seconds, got {phase}")
    w = max(2, round(seconds * fps))
    if n_frames < w:
        return [(0, n_frames)] if n_frames > 0 else []
    out = []
    due = -math.inf  # capture time of the next query
    i = w - 1
    while i < n_frames:
        t = i / fps
        if due == -math.inf:
            due = t + phase
        if t >= due - 1e-9:
            out.append((i + 1 - w, i + 1))
            while due <= t + 1e-9:
                due += hop
            # straight to a frame just before the next query is due (float-safe: the test above decides)
            i = max(i + 1, math.floor((due - 1e-9) * fps) - 1)
        else:
            i += 1
    return out
