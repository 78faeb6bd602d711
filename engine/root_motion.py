"""Root motion for clips captured in place (treadmill captures, "in place" game animations).

The root's rules read its motion over the ground: a walk moves forward. A clip
captured in place has steps but a root that never moves, so its walks would
read as no walk. In such a clip the supporting foot slides backwards under a
still root; over the ground the supporting foot stands still and the root
moves. The speed of the supporting foot against that of the root tells the
two apart, and moving the whole body each frame by the opposite of the
supporting foot's step gives the motion over the ground back.

Frame to frame, camera jitter moves a standing foot as much as a sliding one,
so under jitter those speeds say nothing. Over a whole support phase the
jitter does not add up (the foot's displacement is its end minus its start):
the displacements summed over the phases, each held against what the jitter
alone would displace a point by (estimated from the root's second
differences), tell the two apart where the frame speeds cannot.

Frames centred on the root (a pose estimator's world landmarks about the hips,
a 3D lifter's root-relative poses) have lost its height as well: where the
root's height stays within ``STILL_HEIGHT`` (:func:`root_still`), the body is
moved by the supporting foot's whole step, so that the foot stands on the
ground and the root rises and falls over it.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from mocaprec.engine.kernels import kernel
from mocaprec.engine.skeleton import MIRROR, MODEL_INDEX, N_MODEL, _flat

#: the supporting foot's median speed over the ground above which the feet slide (leg
#: lengths/s; the root's forward-speed threshold: slower is standing about)
SLIDING = 0.25
#: in place when the root's median speed is below this share of the supporting foot's
STILL_SHARE = 0.3
#: leg lengths the other foot must be lower by to take over the support: a tired walker
#: drags the swinging foot about as low as the supporting one (without a margin, many of
#: the Bandai "exhausted" walks and runs lost their labels in place)
MARGIN = 0.05

#: seconds a support phase must last to count (shorter ones are jitter passing the support
#: between feet at about the same height, as a standing performer's are)
PHASE_SECONDS = 0.2
#: phases, and seconds of them, before the phases decide anything
PHASES = 2
PHASE_TOTAL = 0.8
#: the moving point (the supporting foot in place, the root over the ground) must have moved,
#: summed over the phases, by this many times what the jitter alone moves a point by: with
#: 2 phases of a standing performer under jitter, chance alone made either seem to move
SIGNIFICANCE = 3.0
#: leg lengths: a root whose height varies less than this (standard deviation) while the
#: feet slide is one the frames are centred on (a pose estimator's world landmarks about the
#: hips, a 3D lifter's root-relative poses): it has lost its rise and fall as well as its
#: travel, and the supporting foot gives the body its height too. A capture's root rises
#: and falls with every step: each Bandai walk's, run's and dash's in place varies by more,
#: the same clips as keypoints centred on the hips (mocaprec.engine.keypoints), with jitter, by
#: less (``benchmarks/keypoint_trunk.py`` measures both; a test holds every clip to its side).
STILL_HEIGHT = 0.004
#: E|n(t1) − n(t0)| over the two horizontal coordinates, for white jitter of σ = 1 on each
#: coordinate: the difference is normal with σ √2 per coordinate, its length Rayleigh
_JITTER_DISPLACEMENT = math.sqrt(2.0) * math.sqrt(math.pi / 2.0)

_FEET = (MODEL_INDEX["l_foot"], MODEL_INDEX["r_foot"])
_LF, _RF = _FEET


@kernel
def _support(pos, t, k, up, margin):  # pragma: no cover
    """Frame t's supporting foot after ``k`` (-1 before the first frame): the lower one,
    kept until the other is lower by ``margin`` (capture units)."""
    ha = pos[t, _LF, 0] * up[0] + pos[t, _LF, 1] * up[1] + pos[t, _LF, 2] * up[2]
    hb = pos[t, _RF, 0] * up[0] + pos[t, _RF, 1] * up[1] + pos[t, _RF, 2] * up[2]
    if k < 0:
        return _LF if ha <= hb else _RF
    if k == _LF and hb < ha - margin:
        return _RF
    if k == _RF and ha < hb - margin:
        return _LF
    return k


@kernel
def _step(dx, dy, dz, up, vertical):  # pragma: no cover
    """A foot's step: its horizontal part, or all of it where ``vertical``."""
    if vertical:
        return dx, dy, dz
    return _flat(dx, dy, dz, up)


@kernel
def _steps(pos, up, margin, vertical, out):  # pragma: no cover
    """``out[t − 1]`` = the step from frame t − 1 to t of frame t's supporting foot
    (:func:`_support`): horizontal, or whole where ``vertical``."""
    k = -1
    for t in range(pos.shape[0]):
        k = _support(pos, t, k, up, margin)
        if t > 0:
            out[t - 1, 0], out[t - 1, 1], out[t - 1, 2] = _step(
                pos[t, k, 0] - pos[t - 1, k, 0],
                pos[t, k, 1] - pos[t - 1, k, 1],
                pos[t, k, 2] - pos[t - 1, k, 2],
                up,
                vertical,
            )


@kernel
def _median_speeds(pos, up, steps):  # pragma: no cover
    """Median step lengths (capture units a frame) of the supporting foot (``steps``, from
    :func:`_steps`) and of the root, both horizontal."""
    n = steps.shape[0]
    foot = np.empty(n)
    root = np.empty(n)
    for i in range(n):
        foot[i] = math.sqrt(steps[i, 0] ** 2 + steps[i, 1] ** 2 + steps[i, 2] ** 2)
        dx, dy, dz = _flat(
            pos[i + 1, 0, 0] - pos[i, 0, 0],
            pos[i + 1, 0, 1] - pos[i, 0, 1],
            pos[i + 1, 0, 2] - pos[i, 0, 2],
            up,
        )
        root[i] = math.sqrt(dx * dx + dy * dy + dz * dz)
    return np.median(foot), np.median(root)


def _support_steps(
    pos: np.ndarray, up: np.ndarray, scale: float, vertical: bool = False
) -> np.ndarray:
    steps = np.zeros((max(len(pos) - 1, 0), 3))
    _steps(pos, up, MARGIN * scale, vertical, steps)
    return steps


def root_still(model_positions: np.ndarray, up: ArrayLike, scale: float) -> bool:
    """Whether the root's height varies by less than ``STILL_HEIGHT`` (standard deviation, in
    leg lengths) over the frames: frames centred on the root, which has lost its height."""
    pos = np.asarray(model_positions, dtype=np.float64)
    height = pos[:, 0] @ np.asarray(up, dtype=np.float64)
    height = height[np.isfinite(height)]
    return len(height) > 1 and float(np.std(height)) < STILL_HEIGHT * scale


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


@kernel
def _phase_sums(pos, up, margin, min_frames, out):  # pragma: no cover
    """Over the support phases (frames with the same supporting foot, as :func:`_steps` picks
    it) of at least ``min_frames`` steps: ``out`` += (the supporting foot's horizontal
    displacement, the root's, steps, phases) summed, distances in capture units; also
    ``out[4]`` += the sum of squared horizontal second differences of the root and ``out[5]``
    += their count (the jitter's estimate, :func:`in_place_by_phases`)."""
    n = pos.shape[0]
    k = -1
    start = 0
    for t in range(n + 1):
        was = k
        if t < n:
            k = _support(pos, t, k, up, margin)
            if t == 0 or k == was:
                continue
        # the phase of foot `was` ran over frames start .. t − 1
        if t - 1 - start >= min_frames:
            for joint, slot in ((was, 0), (0, 1)):
                dx, dy, dz = _flat(
                    pos[t - 1, joint, 0] - pos[start, joint, 0],
                    pos[t - 1, joint, 1] - pos[start, joint, 1],
                    pos[t - 1, joint, 2] - pos[start, joint, 2],
                    up,
                )
                out[slot] += math.sqrt(dx * dx + dy * dy + dz * dz)
            out[2] += t - 1 - start
            out[3] += 1
        start = t
    for t in range(1, n - 1):
        dx, dy, dz = _flat(
            pos[t + 1, 0, 0] - 2.0 * pos[t, 0, 0] + pos[t - 1, 0, 0],
            pos[t + 1, 0, 1] - 2.0 * pos[t, 0, 1] + pos[t - 1, 0, 1],
            pos[t + 1, 0, 2] - 2.0 * pos[t, 0, 2] + pos[t - 1, 0, 2],
            up,
        )
        out[4] += dx * dx + dy * dy + dz * dz
        out[5] += 1


def phase_sums(model_positions: np.ndarray, up: np.ndarray, scale: float, fps: float) -> np.ndarray:
    """``(foot, root, seconds, phases, squared second differences, their count)`` summed over
    the support phases of at least ``PHASE_SECONDS``, in leg lengths and seconds: the sums of
    successive stretches of frames add up (a live session's looks keep a running total)."""
    pos = np.ascontiguousarray(model_positions, dtype=np.float64)
    out = np.zeros(6)
    if len(pos) > 1:
        _phase_sums(pos, np.asarray(up, dtype=np.float64), MARGIN * scale,
                    max(1, round(PHASE_SECONDS * fps)), out)  # fmt: skip
    out[0:2] /= scale
    out[2] /= fps
    out[4] /= scale * scale
    return out


def in_place_by_phases(sums: np.ndarray) -> bool | None:
    """:func:`in_place` of the phases' mean speeds (:func:`phase_sums`), once there are
    ``PHASES`` phases over ``PHASE_TOTAL`` s, and only where the point that moves (the foot
    in place, the root over the ground) moved ``SIGNIFICANCE`` times farther than the jitter
    explains: σ per coordinate from the root's horizontal second differences (white jitter
    gives them 6σ² per coordinate; a body's own accelerations add little at capture rates),
    each phase's share E|Δn| = 1.77σ."""
    foot, root, seconds, phases, squares, count = (float(x) for x in sums)
    if phases < PHASES or seconds < PHASE_TOTAL:
        return None
    found = in_place(foot / seconds, root / seconds)
    if found is None:
        return None
    sigma = math.sqrt(squares / (12.0 * count)) if count else 0.0
    moved = foot if found else root
    return found if moved > SIGNIFICANCE * phases * _JITTER_DISPLACEMENT * sigma else None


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
    """Whether the feet slide under a still root: :func:`in_place` of the frame-to-frame
    speeds, and where those say nothing (under jitter), of the support phases
    (:func:`in_place_by_phases`). No Bandai clip (captured over the ground), as shipped or
    under 2 or 4 cm of jitter, reads so; with the root's horizontal motion taken out every
    walk, run and dash does, clean or under 2 cm of jitter, most under 4 cm, and given the
    root motion of its feet nearly every clean one keeps its rule label (a test reads them
    all)."""
    return looks_in_place(model_positions, up, scale, fps, np.zeros(6)) is True


def looks_in_place(
    model_positions: np.ndarray, up: ArrayLike, scale: float, fps: float, sums: np.ndarray
) -> bool | None:
    """:func:`in_place` of these frames' frame-to-frame speeds, else of the support phases
    of ``sums`` (:func:`phase_sums`) with these frames' added in place: a file passes
    zeros, a live session the running sums of its looks."""
    axis = np.asarray(up, dtype=np.float64)
    sums += phase_sums(model_positions, axis, scale, fps)
    found = in_place(*ground_speeds(model_positions, axis, scale, fps))
    return found if found is not None else in_place_by_phases(sums)


def with_root_motion(
    model_positions: np.ndarray, up: np.ndarray, scale: float, vertical: bool = False
) -> np.ndarray:
    """The positions with the whole body moved, frame by frame, by the opposite of the
    supporting foot's horizontal step (its whole step where ``vertical``: frames centred on
    the root, :func:`root_still`): that foot stands still and the body travels."""
    pos = np.ascontiguousarray(model_positions, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    travel = np.zeros((len(pos), 3))
    if len(pos) > 1:
        travel[1:] = -np.cumsum(_support_steps(pos, up, scale, vertical), axis=0)
    return np.ascontiguousarray(pos + travel[:, None, :])


@kernel
def _travel_step(frame, last, k, up, margin, vertical, travel):  # pragma: no cover
    """One live frame ``(16, 3)`` into the travel: its supporting foot (:func:`_support`,
    after ``k``; -1 before the first) and, past the first, the opposite of that foot's
    step since ``last`` (the previous frame with both feet; horizontal, or whole where
    ``vertical``) added to ``travel``. A frame with a lost foot (NaN) changes nothing.
    Returns the supporting foot."""
    for f in _FEET:
        for a in range(3):
            if not math.isfinite(frame[f, a]):
                return k
    was = k
    k = _support(frame.reshape((1, frame.shape[0], 3)), 0, k, up, margin)
    if was >= 0:
        dx, dy, dz = _step(
            frame[k, 0] - last[k, 0],
            frame[k, 1] - last[k, 1],
            frame[k, 2] - last[k, 2],
            up,
            vertical,
        )
        travel[0] -= dx
        travel[1] -= dy
        travel[2] -= dz
    for f in _FEET:
        for a in range(3):
            last[f, a] = frame[f, a]
    return k


class RootTravel:
    """:func:`with_root_motion` frame by frame, for a live stream found captured in place
    (the same support choice and steps, :func:`_travel_step`)."""

    def __init__(self, up: ArrayLike, scale: float, vertical: bool = False) -> None:
        self.up = np.asarray(up, dtype=np.float64)
        self.margin = MARGIN * scale
        self.vertical = bool(vertical)  # the whole step: frames centred on the root
        self.travel = np.zeros(3)
        self._support = -1  # which foot supports; -1 before the first frame with both feet
        self._last = np.zeros((N_MODEL, 3))  # the feet of that frame (other rows unused)

    def exchange_sides(self) -> None:
        """From now on the frames come with left and right exchanged: the supporting foot and
        the last feet follow their new names (a step then compares a foot with itself)."""
        if self._support >= 0:
            self._support = MIRROR[self._support]
        self._last = np.ascontiguousarray(self._last[list(MIRROR)])

    def add(self, frame: np.ndarray) -> np.ndarray:
        """The frame ``(16, 3)`` moved by the travel so far, its supporting foot's step taken
        in first (a frame with a lost foot, NaN, moves by the travel so far only)."""
        frame = np.ascontiguousarray(frame, dtype=np.float64)
        self._support = _travel_step(
            frame, self._last, self._support, self.up, self.margin, self.vertical, self.travel
        )
        return frame + self.travel
