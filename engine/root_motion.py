"""Root motion for clips captured in place (treadmill captures, "in place" game animations).

The root's rules read its motion over the ground: a walk moves forward. A clip
captured in place has steps but a root that never moves, so its walks would
read as no walk. In such a clip the supporting foot slides backwards under a
still root; over the ground the supporting foot stands still and the root
moves. The speed of the supporting foot against that of the root tells the
two apart, and moving the whole body each frame by the opposite of the
supporting foot's step gives the motion over the ground back.
"""

from __future__ import annotations

import numpy as np

from engine.skeleton import MODEL_INDEX

#: the supporting foot's median speed over the ground above which the feet slide (leg
#: lengths/s; the root's forward-speed threshold: slower is standing about)
SLIDING = 0.25
#: in place when the root's median speed is below this share of the supporting foot's
STILL_SHARE = 0.3
#: leg lengths the other foot must be lower by to take over the support: a tired walker
#: drags the swinging foot about as low as the supporting one (without a margin, many of
#: the Bandai "exhausted" walks and runs lost their labels in place)
MARGIN = 0.05

_FEET = (MODEL_INDEX["l_foot"], MODEL_INDEX["r_foot"])


def _support(pos: np.ndarray, up: np.ndarray, margin: float) -> np.ndarray:
    """Per frame, 0 or 1: which foot supports the body, the lower one, kept until the other
    is lower by ``margin`` (capture units)."""
    height = pos[:, _FEET] @ up
    out = np.zeros(len(pos), dtype=np.int64)
    k = 0 if len(pos) == 0 or height[0, 0] <= height[0, 1] else 1
    for t in range(len(pos)):
        if height[t, 1 - k] < height[t, k] - margin:
            k = 1 - k
        out[t] = k
    return out


def _steps(pos: np.ndarray, up: np.ndarray, scale: float) -> np.ndarray:
    """``(n - 1, 3)``: the horizontal step from frame t − 1 to t of frame t's supporting foot."""
    flat = pos[:, _FEET] - (pos[:, _FEET] @ up)[..., None] * up
    k = _support(pos, up, MARGIN * scale)[1:]
    t = np.arange(1, len(pos))
    return flat[t, k] - flat[t - 1, k]


def ground_speeds(
    model_positions: np.ndarray, up: np.ndarray, scale: float, fps: float
) -> tuple[float, float]:
    """Median speeds over the ground (leg lengths/s, frame to frame) of the supporting foot
    and of the root."""
    pos = np.asarray(model_positions, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    if len(pos) < 2:
        return 0.0, 0.0
    foot = np.median(np.linalg.norm(_steps(pos, up, scale), axis=1)) * fps / scale
    flat = pos[:, 0] - (pos[:, 0] @ up)[:, None] * up
    root = np.median(np.linalg.norm(np.diff(flat, axis=0), axis=1)) * fps / scale
    return float(foot), float(root)


def in_place(foot: float, root: float) -> bool | None:
    """From :func:`ground_speeds`: True when the feet slide under a still root (the foot over
    ``SLIDING``, the root under ``STILL_SHARE`` of it), False when the body travels over
    standing feet (the same the other way round), None when neither (standing about)."""
    if foot > SLIDING and root < STILL_SHARE * foot:
        return True
    if root > SLIDING and foot < STILL_SHARE * root:
        return False
    return None


def captured_in_place(
    model_positions: np.ndarray, up: np.ndarray, scale: float, fps: float
) -> bool:
    """Whether the feet slide under a still root (:func:`in_place`). No Bandai clip
    (captured over the ground), as shipped or under 4 cm of jitter, reads so; with the
    root's horizontal motion taken out every walk, run and dash does, and given the root
    motion of its feet nearly every one keeps its rule label (a test reads them all).
    Speeds are from frame to frame: under heavy jitter a clip in place is not found (and
    is read as it is)."""
    return in_place(*ground_speeds(model_positions, up, scale, fps)) is True


def with_root_motion(model_positions: np.ndarray, up: np.ndarray, scale: float) -> np.ndarray:
    """The positions with the whole body moved, frame by frame, by the opposite of the
    supporting foot's horizontal step: that foot stands still and the body travels."""
    pos = np.asarray(model_positions, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    travel = np.zeros((len(pos), 3))
    if len(pos) > 1:
        travel[1:] = -np.cumsum(_steps(pos, up, scale), axis=0)
    return np.ascontiguousarray(pos + travel[:, None, :])


class RootTravel:
    """:func:`with_root_motion` frame by frame, for a live stream found captured in place."""

    def __init__(self, up: np.ndarray, scale: float) -> None:
        self.up = np.asarray(up, dtype=np.float64)
        self.margin = MARGIN * scale
        self.travel = np.zeros(3)
        self._support = -1  # which foot supports; -1 before the first frame
        self._last: np.ndarray | None = None  # the feet's horizontal positions, last frame

    def add(self, frame: np.ndarray) -> np.ndarray:
        """The frame ``(16, 3)`` moved by the travel so far, its supporting foot's step taken
        in first (a frame with a lost foot, NaN, moves by the travel so far only)."""
        feet = frame[list(_FEET)]
        if np.isfinite(feet).all():
            height = feet @ self.up
            k = self._support
            if k < 0:
                k = 0 if height[0] <= height[1] else 1
            elif height[1 - k] < height[k] - self.margin:
                k = 1 - k
            flat = feet - height[:, None] * self.up
            if self._last is not None:
                self.travel -= flat[k] - self._last[k]
            self._support, self._last = k, flat
        return frame + self.travel
