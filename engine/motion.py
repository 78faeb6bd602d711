"""Continuous motion features and their elastic distance: the stage that decides among
the clips the space codes propose (:mod:`mocaprec.engine.rerank`).

A space code says on which side of four planes a joint is; a hand raised to just below
its shoulder, or by half as much as the library's performers raise it, barely changes
its code. This stage compares the joints' trajectories themselves, each relative to the
performer's own body:

- **body frame**: every joint about the root, turned so that the hips' line across
  (averaged over :data:`TRAVEL_SPAN`) is +x and the body faces +z, divided by the
  performer's leg length (a child and an adult alike);
- **posture-free**: less the entry's own mean pose, so that a stooped or upright style is
  one offset for the whole entry and what is compared is what moved: a hand's height
  relative to its own rest (the mean pose kept at :data:`POSE_WEIGHT`: 0.5 and 1 ranked
  worse on held-apart performers, ``benchmarks/rerank_choice.py``'s first runs);
- **travel**: the root's speed forward and sideways in the body frame (leg lengths a
  second) and its turn (radians a second), over :data:`TRAVEL_SPAN`, weighed at
  :data:`TRAVEL_WEIGHT` (what tells a walk from a run, and a turning walk, apart);
- at :data:`MOTION_FPS` frames a second, each taken frame the mean of its tick
  (:func:`motion_frames`, :func:`smoothed`): a live window and the library segment of the
  same frames have the same features, and a sensor's frame-to-frame noise is averaged.

Stored per library entry as int8 steps (:data:`STEP`, :data:`TRAVEL_STEP`), ``(frames,
51)``: a 2-s segment is 1,020 bytes. The distance (:func:`motion_distances`) is a DTW over
frames with squared Euclidean frame costs in a Sakoe-Chiba band of :data:`BAND` of the
longer sequence (at least their length difference), the root of the path's sum over
``n + m`` (a root mean square along the path): tempo within the band costs nothing, and
a long clip is not farther for being long.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mocaprec.engine.kernels import kernel
from mocaprec.engine.skeleton import MODEL_INDEX, N_MODEL

#: frames a second of the features: a 2-s window is 20 frames (the DTW's cost grows with
#: the square of it)
MOTION_FPS = 10.0
#: leg lengths per int8 step of the stored features (±127 steps: ±2 leg lengths about the
#: root, which a hand or foot never leaves)
STEP = 1.0 / 64.0
#: the mean pose's weight beside the posture-free motion
POSE_WEIGHT = 0.0
#: leg lengths a second (and radians a second) per int8 step of the stored travel
TRAVEL_STEP = 1.0 / 16.0
#: seconds over which the travel is measured
TRAVEL_SPAN = 0.5
#: the travel's weight beside the joints' positions (leg lengths a second to leg lengths)
TRAVEL_WEIGHT = 0.2
#: the band's half width, a share of the longer sequence
BAND = 0.2
N_POSE = N_MODEL * 3
#: the compared features a frame: 16 joints' positions, the root's travel forward and left,
#: its turn
N_DIMS = N_POSE + 3

#: what a library file's header says of its motion features: a file whose features were
#: made otherwise is read without them (:func:`mocaprec.engine.library.motion_hint`)
MOTION_HEADER = {"version": 1, "fps": MOTION_FPS, "dims": N_DIMS, "step": STEP,
                 "travel_step": TRAVEL_STEP, "travel_span": TRAVEL_SPAN}  # fmt: skip

_ROOT = MODEL_INDEX["root"]
_L_HIP = MODEL_INDEX["l_hip"]
_R_HIP = MODEL_INDEX["r_hip"]


def motion_frames(n: int, fps: float) -> np.ndarray:
    """Which of ``n`` frames at ``fps`` the features take: the one nearest each tick of
    :data:`MOTION_FPS` from the first (every frame when ``fps`` is lower)."""
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    step = max(fps / MOTION_FPS, 1.0)
    ticks = np.arange(0.0, n - 0.5, step)
    return np.minimum(np.rint(ticks).astype(np.int64), n - 1)


def body_axes(positions: np.ndarray, up: tuple[float, float, float], half: int = 0) -> np.ndarray:
    """Per frame the body's axes ``(frames, 3, 3)``, rows across (+x: the hips' line, right
    to left), up and forward; the hips' line averaged over ``half`` frames either side (a
    heading that a sensor's noise on two close joints does not swing)."""
    p = np.asarray(positions, dtype=np.float64)
    u = np.asarray(up, dtype=np.float64)
    across = box(p[:, _L_HIP] - p[:, _R_HIP], half)
    across = across - (across @ u)[:, None] * u
    norm = np.linalg.norm(across, axis=1, keepdims=True)
    # hips on one point (a broken frame): face the way the previous sane frame did, else +x
    across = np.where(norm > 1e-9, across / np.maximum(norm, 1e-9), np.nan)
    across = _filled(across, _any_across(u))
    forward = np.cross(across, u)
    return np.stack([across, np.broadcast_to(u, across.shape), forward], axis=1)


def body_frame(
    positions: np.ndarray, up: tuple[float, float, float], scale: float, half: int = 0
) -> np.ndarray:
    """Model positions ``(frames, 16, 3)`` about the root in the body's own frame (module
    docstring), in leg lengths: ``(frames, 16, 3)`` float64."""
    p = np.asarray(positions, dtype=np.float64)
    rel = p - p[:, _ROOT : _ROOT + 1]
    return np.einsum("fjc,fac->fja", rel, body_axes(p, up, half)) / float(scale)


def travel(
    positions: np.ndarray, up: tuple[float, float, float], scale: float, fps: float
) -> np.ndarray:
    """Per frame how the body travels ``(frames, 3)``: the root's speed forward and to the
    left (leg lengths a second, in the body's own frame) and its turn (radians a second,
    to the left positive), each over :data:`TRAVEL_SPAN` about the frame (a step's sway
    and a sensor's noise averaged out)."""
    p = np.asarray(positions, dtype=np.float64)
    n = len(p)
    if n < 2:
        return np.zeros((n, 3))
    half = max(1, round(TRAVEL_SPAN * fps / 2))
    axes = body_axes(p, up, half)
    k = np.arange(n)
    lo, hi = np.maximum(k - half, 0), np.minimum(k + half, n - 1)
    span = ((hi - lo) / fps)[:, None]
    velocity = (p[hi, _ROOT] - p[lo, _ROOT]) / span / float(scale)
    forward = np.einsum("fc,fc->f", velocity, axes[:, 2])
    left = np.einsum("fc,fc->f", velocity, axes[:, 0])
    u = np.asarray(up, dtype=np.float64)
    e1 = _any_across(u)  # the heading's angle about up, from two fixed axes square to it
    e2 = np.cross(u, e1)
    heading = np.unwrap(np.arctan2(axes[:, 2] @ e2, axes[:, 2] @ e1))
    turn = (heading[hi] - heading[lo]) / span[:, 0]
    return np.stack([forward, left, turn], axis=1)


def _any_across(up: np.ndarray) -> np.ndarray:
    """A unit vector square to ``up``."""
    other = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    v = other - (other @ up) * up
    return v / np.linalg.norm(v)


def _filled(across: np.ndarray, default: np.ndarray) -> np.ndarray:
    """NaN rows replaced by the last good row before them (``default`` before any)."""
    bad = np.isnan(across[:, 0])
    if not bad.any():
        return across
    out = across.copy()
    last = default
    for k in range(len(out)):
        if bad[k]:
            out[k] = last
        else:
            last = out[k]
    return out


def stored_motion(
    positions: np.ndarray, up: tuple[float, float, float], scale: float, fps: float
) -> np.ndarray:
    """What a library entry (or a window) keeps of its frames ``(n, 16, 3)``: at each of
    :func:`motion_frames` the body-frame positions (int8 steps of :data:`STEP`) and the
    travel (:func:`travel`, steps of :data:`TRAVEL_STEP`), both smoothed over the tick,
    ``(frames, 51)``."""
    p = np.asarray(positions, dtype=np.float64)
    local = body_frame(p, up, scale, max(1, round(TRAVEL_SPAN * fps / 2)))
    local = local.reshape(len(p), N_POSE) / STEP
    moving = travel(p, up, scale, fps) / TRAVEL_STEP
    both = smoothed(np.concatenate([local, moving], axis=1), fps)[motion_frames(len(p), fps)]
    return np.clip(np.rint(np.nan_to_num(both)), -127, 127).astype(np.int8)


def smoothed(x: np.ndarray, fps: float) -> np.ndarray:
    """Each frame the mean of the frames within half a tick of :data:`MOTION_FPS` either
    side of it (a box filter: the ticks taken stand for their whole tick, and a sensor's
    frame-to-frame noise is averaged out rather than sampled)."""
    return box(x, int(fps / MOTION_FPS / 2))


def box(x: np.ndarray, half: int) -> np.ndarray:
    """Each row the mean of the rows within ``half`` either side of it (fewer at the ends)."""
    if half < 1 or len(x) < 2:
        return x
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    k = np.arange(len(x))
    lo, hi = np.maximum(k - half, 0), np.minimum(k + half + 1, len(x))
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def compared(stored: np.ndarray) -> np.ndarray:
    """The features the distance compares, from stored steps ``(frames, 51)``: the
    posture-free positions (the mean pose at :data:`POSE_WEIGHT`) and the travel at
    :data:`TRAVEL_WEIGHT`, float64."""
    x = np.asarray(stored, dtype=np.float64)
    if not len(x):
        return x.reshape(0, N_DIMS)
    pose = x[:, :N_POSE] * STEP
    mean = pose.mean(axis=0)
    moving = x[:, N_POSE:] * (TRAVEL_STEP * TRAVEL_WEIGHT)
    return np.concatenate([pose - mean + POSE_WEIGHT * mean, moving], axis=1)


def weights() -> np.ndarray:
    """Per stored dimension, what a step of it counts in the compared features."""
    w = np.full(N_DIMS, STEP)
    w[N_POSE:] = TRAVEL_STEP * TRAVEL_WEIGHT
    return w


@kernel(inline=True)
def _pair(a, b, band, bound2):  # pragma: no cover - compiled
    """The DTW of two feature sequences ``(n, d)``, ``(m, d)`` in the band: the path's
    least sum of squared frame distances; ∞ once a whole row's cost is past ``bound2``."""
    n, m, dims = a.shape[0], b.shape[0], a.shape[1]
    inf = np.inf
    prev = np.full(m + 1, inf)
    cur = np.full(m + 1, inf)
    prev[0] = 0.0
    for i in range(1, n + 1):
        cur[:] = inf
        lo = max(1, i - band)
        hi = min(m, i + band)
        row_min = inf
        for j in range(lo, hi + 1):
            c = 0.0
            for k in range(dims):
                t = a[i - 1, k] - b[j - 1, k]
                c += t * t
            best = prev[j - 1]
            if prev[j] < best:
                best = prev[j]
            if cur[j - 1] < best:
                best = cur[j - 1]
            v = c + best
            cur[j] = v
            if v < row_min:
                row_min = v
        if row_min > bound2:
            return inf
        prev, cur = cur, prev
    return prev[m]


@kernel
def _batch(
    query, lib, starts, candidates, scale, n_pose, pose_weight, bounds, out
):  # pragma: no cover - compiled
    """Per candidate c, its stored rows ``lib[starts[c]:starts[c + 1]]`` made compared
    features (scaled, the pose less its mean) and their distance to ``query``."""
    n, dims = query.shape
    for k in range(candidates.shape[0]):
        c = candidates[k]
        a, e = starts[c], starts[c + 1]
        m = e - a
        if n == 0 or m == 0:
            out[k] = np.inf
            continue
        b = np.empty((m, dims))
        for i in range(m):
            for d in range(dims):
                b[i, d] = lib[a + i, d] * scale[d]
        for d in range(n_pose):
            mean = 0.0
            for i in range(m):
                mean += b[i, d]
            mean /= m
            for i in range(m):
                b[i, d] -= (1.0 - pose_weight) * mean
        band = max(abs(n - m), int(math.ceil(BAND * max(n, m))))  # noqa: RUF046 (numba typing)
        norm = float(n + m)
        total = _pair(query, b, band, bounds[k] * bounds[k] * norm)
        out[k] = math.sqrt(total / norm) if total < np.inf else np.inf


def motion_distances(
    query: np.ndarray,
    table: MotionTable,
    candidates: np.ndarray,
    bounds: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`motion_distance` of a query (its stored features ``(n, 51)``) to each entry
    of ``candidates`` in ``table``; with ``bounds``, ∞ where a distance is sure to be past
    its bound (the DTW abandoned once a whole row is)."""
    candidates = np.ascontiguousarray(candidates, dtype=np.int64)
    if bounds is None:
        bounds = np.full(len(candidates), np.inf)
    out = np.empty(len(candidates))
    _batch(compared(query), table.frames, table.starts, candidates, weights(), N_POSE,
           float(POSE_WEIGHT), np.ascontiguousarray(bounds, dtype=np.float64), out)  # fmt: skip
    return out


def motion_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The distance of two entries' stored features (module docstring)."""
    table = MotionTable.of([b])
    return float(motion_distances(a, table, np.array([0]))[0])


#: frames of an entry's summary, the filter over every entry (:meth:`MotionTable.summaries`)
SUMMARY_FRAMES = 8


def summary(stored: np.ndarray) -> np.ndarray:
    """An entry's compared features at :data:`SUMMARY_FRAMES` evenly spaced instants
    (linearly between frames), flat, over the root of their number: the Euclidean
    distance of two summaries is the root mean square of their instants' distances, the
    distance's own unit with no time warped."""
    x = compared(stored)
    out = np.zeros((SUMMARY_FRAMES, N_DIMS), dtype=np.float32)
    if len(x):
        t = np.linspace(0.0, len(x) - 1.0, SUMMARY_FRAMES)
        below = np.floor(t).astype(np.int64)
        above = np.minimum(below + 1, len(x) - 1)
        f = (t - below)[:, None]
        out[:] = x[below] * (1.0 - f) + x[above] * f
    return (out / math.sqrt(SUMMARY_FRAMES)).reshape(-1)


@dataclass(frozen=True, eq=False)
class MotionTable:
    """Every library entry's stored features: ``frames`` int8 ``(rows, 51)``, entry after
    entry, and ``starts`` int64 ``(n + 1,)``: entry c's rows are ``starts[c]:starts[c + 1]``.
    In the library file as the arrays ``motion`` and ``motion_starts``."""

    frames: np.ndarray
    starts: np.ndarray
    cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.starts) - 1

    @classmethod
    def of(cls, entries: Sequence[np.ndarray]) -> MotionTable:
        starts = np.zeros(len(entries) + 1, dtype=np.int64)
        np.cumsum([len(e) for e in entries], out=starts[1:])
        frames = np.concatenate(entries) if entries else np.zeros((0, N_DIMS), np.int8)
        return cls(np.ascontiguousarray(frames, dtype=np.int8).reshape(-1, N_DIMS), starts)

    @classmethod
    def checked(cls, arrays: dict[str, np.ndarray], n: int) -> MotionTable:
        """The table of ``n`` entries from a file's arrays; ``ValueError`` unless the starts
        cover the frames exactly (the kernel reads them without bounds checks)."""
        frames, starts = arrays["motion"], arrays["motion_starts"]
        if frames.dtype != np.int8 or frames.ndim != 2 or frames.shape[1] != N_DIMS:
            raise ValueError(
                f"motion is {frames.dtype} {frames.shape}, expected int8 (rows, {N_DIMS})"
            )
        if (
            starts.dtype != np.int64
            or starts.shape != (n + 1,)
            or starts[0] != 0
            or starts[-1] != len(frames)
            or np.any(np.diff(starts) < 0)
        ):
            raise ValueError(f"motion_starts do not rise from 0 to the {len(frames)} rows")
        return cls(frames, starts)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"motion": self.frames, "motion_starts": self.starts}

    def entry(self, c: int) -> np.ndarray:
        return self.frames[self.starts[c] : self.starts[c + 1]]

    def take(self, idx: np.ndarray) -> MotionTable:
        return MotionTable.of([self.entry(int(c)) for c in np.asarray(idx).reshape(-1)])

    def __add__(self, other: MotionTable) -> MotionTable:
        return MotionTable(
            np.concatenate([self.frames, other.frames]),
            np.concatenate([self.starts, other.starts[1:] + self.starts[-1]]),
        )

    def summaries(self) -> np.ndarray:
        """Every entry's :func:`summary`, ``(n, 8 · 51)`` float32 (made once)."""
        cached = self.cache.get("summaries")
        if cached is None:
            cached = np.empty((len(self), SUMMARY_FRAMES * N_DIMS), dtype=np.float32)
            for c in range(len(self)):
                cached[c] = summary(self.entry(c))
            self.cache["summaries"] = cached
        return cached

    def nearest_summaries(
        self, query: np.ndarray, k: int, among: np.ndarray | None = None
    ) -> np.ndarray:
        """The ``k`` entries whose summaries are nearest the query's (stored features), of
        those where ``among`` (a mask over the entries) is true if it is given."""
        s = self.summaries()
        norms = self.cache.get("norms")
        if norms is None:
            norms = self.cache["norms"] = np.einsum("ij,ij->i", s, s)
        q = summary(query)
        d = norms - 2.0 * (s @ q)  # |s - q|² less |q|², the same order: one product, no copy
        if among is not None:
            d = np.where(among, d, np.inf)
            k = min(k, int(np.count_nonzero(among)))
        k = min(k, len(d))
        if k <= 0:
            return np.zeros(0, dtype=np.int64)
        part = np.argpartition(d, k - 1)[:k]
        return part[np.lexsort((part, d[part]))].astype(np.int64)
