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

import math

import numpy as np

from engine._numba import kernel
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
_LF, _RF = _FEET


@kernel
def _steps(pos, up, margin, out):  # pragma: no cover
    """``out[t − 1]`` = the horizontal step from frame t − 1 to t of frame t's supporting
    foot: the lower one, kept until the other is lower by ``margin`` (capture units)."""
    k = -1
    for t in range(pos.shape[0]):
        ha = pos[t, _LF, 0] * up[0] + pos[t, _LF, 1] * up[1] + pos[t, _LF, 2] * up[2]
        hb = pos[t, _RF, 0] * up[0] + pos[t, _RF, 1] * up[1] + pos[t, _RF, 2] * up[2]
        if k < 0:
            k = _LF if ha <= hb else _RF
        elif k == _LF and hb < ha - margin:
            k = _RF
        elif k == _RF and ha < hb - margin:
            k = _LF
        if t == 0:
            continue
        dx = pos[t, k, 0] - pos[t - 1, k, 0]
        dy = pos[t, k, 1] - pos[t - 1, k, 1]
        dz = pos[t, k, 2] - pos[t - 1, k, 2]
        d = dx * up[0] + dy * up[1] + dz * up[2]
        out[t - 1, 0] = dx - d * up[0]
        out[t - 1, 1] = dy - d * up[1]
        out[t - 1, 2] = dz - d * up[2]


@kernel
def _median_speeds(pos, up, steps):  # pragma: no cover
    """Median step lengths (capture units a frame) of the supporting foot (``steps``, from
    :func:`_steps`) and of the root, both horizontal."""
    n = steps.shape[0]
    foot = np.empty(n)
    root = np.empty(n)
    for i in range(n):
        foot[i] = math.sqrt(steps[i, 0] ** 2 + steps[i, 1] ** 2 + steps[i, 2] ** 2)
        dx = pos[i + 1, 0, 0] - pos[i, 0, 0]
        dy = pos[i + 1, 0, 1] - pos[i, 0, 1]
        dz = pos[i + 1, 0, 2] - pos[i, 0, 2]
        d = dx * up[0] + dy * up[1] + dz * up[2]
        dx, dy, dz = dx - d * up[0], dy - d * up[1], dz - d * up[2]
        root[i] = math.sqrt(dx * dx + dy * dy + dz * dz)
    return np.median(foot), np.median(root)


def _support_steps(pos: np.ndarray, up: np.ndarray, scale: float) -> np.ndarray:
    steps = np.zeros((max(len(pos) - 1, 0), 3))
    _steps(pos, up, MARGIN * scale, steps)
    return steps


def ground_speeds(
    model_positions: np.ndarray, up: np.ndarray, scale: float, fps: float
) -> tuple[float, float]:
    """Median speeds over the ground (leg lengths/s, frame to frame) of the supporting foot
    and of the root (two compiled passes: a live session looks every second and a half)."""
    pos = np.ascontiguousarray(model_positions, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    if len(pos) < 2:
        return 0.0, 0.0
    foot, root = _median_speeds(pos, up, _support_steps(pos, up, scale))
    return float(foot * fps / scale), float(root * fps / scale)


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
    pos = np.ascontiguousarray(model_positions, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    travel = np.zeros((len(pos), 3))
    if len(pos) > 1:
        travel[1:] = -np.cumsum(_support_steps(pos, up, scale), axis=0)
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
