"""Semantic rules over the recent codes of feet, hands and root (paper §3.4).

Over the last ``window`` seconds, with runs shorter than ε (space noise) ignored:

* **steps**: each foot's front bit alternates (front of the root / behind it)
  at least ``min_alternations`` times, and the two feet are in anti-phase
  (one in front while the other is behind) on at least ``min_anti_phase`` of
  the frames — the paper's "left foot moves from S_dk to S_dj and back, the
  right the other way".
* **cadence**: alternations per second of the feet (space speed of the front bit).
* **walk**: steps, and the root moves forward (front bit) on most frames but
  is not fast (far bit) on most.
* **walk-turn-left / walk-turn-right**: a walk while the root turns that way
  (its left / high bit: turning faster than the scheme's ``root_turn_rate``)
  on at least ``turning`` of the frames, more than the other way. A clip in
  which the walker turned is a turning walk (:func:`clip_label`).
* **run**: the root is fast (far bit: faster than the scheme's
  ``root_fast_speed``) on most frames while moving forward; or steps at a
  running cadence (slow runners: the Bandai elderly runs are no faster than
  a walk, but step 2.5 times a second where walks step 1.25–2).
* **idle**: no steps and the root neither moves forward nor fast on most frames.
* **raise-left-hand / raise-right-hand / raise-both-hands**: the hand is high
  (above its shoulder) for a sustained run of at least ``raised_seconds``,
  while not stepping.
* otherwise **unknown**.

Online, a label changes only after the new one has held for ``dwell`` seconds
(hysteresis). :func:`label_timeline` runs the online labeler over a clip, so
batch and live labels agree by construction.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from mocaprec.engine.kernels import kernel
from mocaprec.engine.skeleton import MODEL_INDEX

LOCOMOTION = ("walk", "walk-turn-left", "walk-turn-right", "run")
TURNS = ("walk-turn-left", "walk-turn-right")
RAISES = ("raise-left-hand", "raise-right-hand", "raise-both-hands")
#: rule labels that name an activity (not idle, not unknown): these overrule retrieval
ACTIVITIES = LOCOMOTION + RAISES
LABELS = (
    "walk",
    "walk-turn-left",
    "walk-turn-right",
    "run",
    "idle",
    "raise-left-hand",
    "raise-right-hand",
    "raise-both-hands",
    "unknown",
)


@dataclass(frozen=True)
class RuleSettings:
    """Thresholds of the semantic rules (seconds and fractions of frames).

    Attributes:
        window: seconds of codes the rules look at.
        min_alternations: front-bit changes each foot needs in the window (2 = a stride).
        min_anti_phase: fraction of frames with the feet's front bits opposite.
        moving: fraction of frames with the root's front bit for "moving forward".
        fast: fraction of frames with the root's far bit for "running".
        run_cadence: front-bit alternations per second and foot that make
            steps a run whatever the speed.
        turning: fraction of frames with the root turning one way that makes a
            walk a turning walk (over whole clips, straight Bandai walks turn
            left on 7 % of frames, walk-turn-left clips on 47 %:
            ``benchmarks/root_bits.py``).
        turn_share: fraction of a walking clip's frames with the root turning
            one way that make the clip a turning walk (:func:`clip_label`).
        still: at most this fraction of frames moving, for idle.
        raised_seconds: a hand high at least this long is raised.
        dwell: seconds a new label must hold before an online label changes.
        rate: rule evaluations per second online (at most one per frame):
            labels change on a 30 Hz grid whatever the capture rate, and a
            120 fps stream costs a quarter of the evaluations.
    """

    window: float = 2.0
    min_alternations: int = 2
    min_anti_phase: float = 0.45
    moving: float = 0.6
    fast: float = 0.5
    run_cadence: float = 2.2
    turning: float = 0.4
    turn_share: float = 0.25
    still: float = 0.2
    raised_seconds: float = 0.5
    dwell: float = 0.5
    rate: float = 30.0

    def __post_init__(self) -> None:
        for name in ("window", "raised_seconds", "rate"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be > 0 seconds, got {getattr(self, name)}")
        for name in ("min_anti_phase", "moving", "fast", "turning", "turn_share", "still"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name} must be a fraction in [0, 1], got {getattr(self, name)}")
        if self.dwell < 0 or self.min_alternations < 0:
            raise ValueError("dwell and min_alternations must be >= 0")


def _clean(bits: np.ndarray, min_frames: int) -> np.ndarray:
    """A bit series with runs shorter than ``min_frames`` (noise) given to the run before them
    (leading noise to the first kept run), as keyspaces absorb noise."""
    out = bits.copy()
    if len(out) == 0:
        return out
    edges = np.concatenate([[0], np.flatnonzero(out[1:] != out[:-1]) + 1, [len(out)]])
    runs = list(itertools.pairwise(edges))
    kept = [bits[s] for s, e in runs if e - s >= min_frames]
    if not kept:
        return out
    prev = kept[0]
    for s, e in runs:
        if e - s >= min_frames:
            prev = bits[s]
        out[s:e] = prev
    return out


def _bit(codes: np.ndarray, joint: str, shift: int) -> np.ndarray:
    return (codes[:, MODEL_INDEX[joint]] >> shift) & 1


def _longest(bits: np.ndarray) -> int:
    best = run = 0
    for b in bits:
        run = run + 1 if b else 0
        best = max(best, run)
    return best


def window_measures(codes: np.ndarray, min_frames: int) -> tuple:
    """What the rules read of a window of codes ``(n, 16)`` (the plain numpy form).

    ``(alternations left, right, anti-phase, forward, fast, longest high run
    of the left hand, of the right hand, turning left, turning right)``:
    counts and longest runs in frames, the rest fractions of frames.
    :func:`_ring_measures` is the same in one compiled pass over the online
    labeler's ring buffer.
    """
    lf = _clean(_bit(codes, "l_foot", 3), min_frames)
    rf = _clean(_bit(codes, "r_foot", 3), min_frames)
    lh = _clean(_bit(codes, "l_hand", 1), min_frames)
    rh = _clean(_bit(codes, "r_hand", 1), min_frames)
    return (
        int(np.count_nonzero(lf[1:] != lf[:-1])),
        int(np.count_nonzero(rf[1:] != rf[:-1])),
        float(np.mean(lf != rf)),
        float(np.mean(_bit(codes, "root", 3))),
        float(np.mean(_bit(codes, "root", 0))),
        _longest(lh),
        _longest(rh),
        float(np.mean(_bit(codes, "root", 2))),
        float(np.mean(_bit(codes, "root", 1))),
    )


@kernel
def _clean_ring(ring, start, n, col, shift, min_frames, out):  # pragma: no cover
    """Bit ``shift`` of column ``col`` over ``n`` rows of a ring from ``start``, cleaned like _clean."""
    size = ring.shape[0]
    r = start % size
    for i in range(n):  # an index that wraps, not a modulo per row (a division each)
        out[i] = (ring[r, col] >> shift) & 1
        r += 1
        if r == size:
            r = 0
    first = -1
    i = 0
    while i < n:
        j = i
        while j < n and out[j] == out[i]:
            j += 1
        if j - i >= min_frames:
            first = out[i]
            break
        i = j
    if first < 0:
        return
    prev = first
    i = 0
    while i < n:
        v = out[i]
        j = i
        while j < n and out[j] == v:
            j += 1
        if j - i >= min_frames:
            prev = v
        else:
            for k in range(i, j):
                out[k] = prev
        i = j


@kernel
def _ring_measures(ring, start, n, min_frames, cols, scratch):  # pragma: no cover
    """window_measures of ``n`` rows of a ring buffer from row ``start``, without copying it."""
    lf, rf, lh, rh = scratch[0], scratch[1], scratch[2], scratch[3]
    _clean_ring(ring, start, n, cols[0], 3, min_frames, lf)
    _clean_ring(ring, start, n, cols[1], 3, min_frames, rf)
    _clean_ring(ring, start, n, cols[2], 1, min_frames, lh)
    _clean_ring(ring, start, n, cols[3], 1, min_frames, rh)
    alt_l = 0
    alt_r = 0
    anti = 0
    for i in range(n):
        if i > 0:
            alt_l += lf[i] != lf[i - 1]
            alt_r += rf[i] != rf[i - 1]
        anti += lf[i] != rf[i]
    size = ring.shape[0]
    forward = 0
    fast = 0
    left = 0
    right = 0
    r = start % size
    root = cols[4]
    for _ in range(n):
        c = ring[r, root]
        r += 1
        if r == size:
            r = 0
        forward += (c >> 3) & 1
        left += (c >> 2) & 1
        right += (c >> 1) & 1
        fast += c & 1
    best_l = 0
    best_r = 0
    run_l = 0
    run_r = 0
    for i in range(n):
        run_l = run_l + 1 if lh[i] else 0
        run_r = run_r + 1 if rh[i] else 0
        best_l = max(best_l, run_l)
        best_r = max(best_r, run_r)
    return alt_l, alt_r, anti / n, forward / n, fast / n, best_l, best_r, left / n, right / n


def rule_label(measures: tuple, n: int, fps: float, rules: RuleSettings) -> tuple[str, float]:
    """The rule label and confidence from :func:`window_measures` of ``n`` frames (the
    labeler's form: no measures dict, which cost as much as the decision)."""
    alt_l, alt_r, anti, forward, fast, high_l, high_r, left, right = measures
    steps = min(alt_l, alt_r) >= rules.min_alternations and anti >= rules.min_anti_phase
    if fast >= rules.fast and (steps or forward >= rules.moving):
        return "run", float(min(1.0, (forward + fast) / 2))
    if steps and forward >= rules.moving:
        if (alt_l + alt_r) / 2 / (n / fps) >= rules.run_cadence:
            return "run", float(min(1.0, (anti + forward) / 2))
        confidence = float(min(1.0, (anti + forward) / 2 + 0.25))
        if max(left, right) >= rules.turning and left != right:
            return ("walk-turn-left" if left > right else "walk-turn-right"), confidence
        return "walk", confidence
    frames = rules.raised_seconds * fps
    raised_l, raised_r = high_l >= frames, high_r >= frames
    if (raised_l or raised_r) and not steps:
        side = (
            "both-hands" if raised_l and raised_r else ("left-hand" if raised_l else "right-hand")
        )
        return f"raise-{side}", 0.8
    if not steps and forward <= rules.still and fast <= rules.still:
        return "idle", float(1.0 - max(forward, fast))
    return "unknown", 0.0


def decide(measures: tuple, n: int, fps: float, rules: RuleSettings) -> tuple[str, float, dict]:
    """:func:`rule_label`, and the measures it read (``raised`` once no gait was seen)."""
    label, confidence = rule_label(measures, n, fps, rules)
    alt_l, alt_r, anti, forward, fast, high_l, high_r, left, right = measures
    out = {
        "alternations": [int(alt_l), int(alt_r)],
        "anti_phase": float(anti),
        "cadence": (alt_l + alt_r) / 2 / (n / fps),
        "forward": float(forward),
        "fast": float(fast),
        "turning": [float(left), float(right)],
    }
    if label not in LOCOMOTION:
        out["raised"] = [
            side
            for side, longest in (("left", high_l), ("right", high_r))
            if longest >= rules.raised_seconds * fps
        ]
    return label, confidence, out


def evaluate(
    codes: np.ndarray, fps: float, min_frames: int, rules: RuleSettings
) -> tuple[str, float, dict]:
    """The rule label of a window of codes ``(n, 16)``, its confidence (0..1) and the measures."""
    n = len(codes)
    if n == 0:
        return "unknown", 0.0, {}
    return decide(window_measures(codes, min_frames), n, fps, rules)


_COLUMNS = np.array(
    [MODEL_INDEX[j] for j in ("l_foot", "r_foot", "l_hand", "r_hand", "root")], dtype=np.int64
)


class SemanticLabeler:
    """Online rule labels with hysteresis: push each frame's codes, read ``label``."""

    def __init__(self, fps: float, min_frames: int, rules: RuleSettings | None = None) -> None:
        self.rules = rules or RuleSettings()
        self.fps = float(fps)
        self.min_frames = int(min_frames)
        self.size = max(1, round(self.rules.window * fps))
        #: the codes of the last ``size`` frames, a ring (row ``n % size`` is frame n)
        self.ring = np.zeros((self.size, 16), dtype=np.uint8)
        self._scratch = np.zeros((4, self.size), dtype=np.uint8)
        self.n_frames = 0
        self.label = "unknown"
        self.confidence = 0.0
        self._candidate = "unknown"
        self._since = 0
        self.stride = max(1, round(self.fps / self.rules.rate))

    @property
    def next_row(self) -> int:
        """The row of the ring the next frame's codes go to (for :meth:`push_written`)."""
        return self.n_frames % self.size

    def push(self, codes: np.ndarray) -> tuple[str, float] | None:
        """Add one frame's codes; return ``(label, confidence)`` when the label changes."""
        self.ring[self.n_frames % self.size] = codes
        return self.push_written()

    def push_written(self) -> tuple[str, float] | None:
        """:meth:`push` for codes already written into ``ring[next_row]`` by the caller."""
        t = self.n_frames
        self.n_frames = t + 1
        if t % self.stride:
            return None
        n = min(self.n_frames, self.size)
        start = 0 if self.n_frames < self.size else self.n_frames % self.size
        measures = _ring_measures(self.ring, start, n, self.min_frames, _COLUMNS, self._scratch)
        label, confidence = rule_label(measures, n, self.fps, self.rules)
        if label != self._candidate:
            self._candidate, self._since = label, t
        held = (t - self._since + 1) / self.fps
        if label == self.label:
            self.confidence = confidence
            return None
        if held >= self.rules.dwell or self.n_frames == 1:
            self.label, self.confidence = label, confidence
            return label, confidence
        return None


def label_timeline(
    codes: np.ndarray, fps: float, min_frames: int, rules: RuleSettings | None = None
) -> list[tuple[float, str, float]]:
    """Label changes over a clip: ``[(seconds, label, confidence), ...]`` (the online labeler)."""
    labeler = SemanticLabeler(fps, min_frames, rules)
    out = []
    for t, row in enumerate(codes):
        change = labeler.push(row)
        if change:
            out.append((t / fps, change[0], change[1]))
    return out


def clip_label(
    codes: np.ndarray, fps: float, min_frames: int, rules: RuleSettings | None = None
) -> str:
    """One label for a whole clip: the activity held longest, else idle or unknown,
    whichever held longer.

    Activities (walk, run, raise-…) win over idle: a clip of a raised hand
    is mostly standing still around the raise. An activity counts when it
    held for ``dwell`` or was still the label when the clip ended (short clips).
    A walk with a turn in it is a turning walk: when walking (straight or
    turning) held longest, the clip is a turning walk if the root turned one
    way on ``turn_share`` of its frames (and more than the other way), else a
    walk. The online labels turn only while the turn is under way.
    """
    rules = rules or RuleSettings()
    timeline = label_timeline(codes, fps, min_frames, rules)
    if not timeline:
        return "unknown"  # no frames
    end = len(codes) / fps
    held: dict[str, float] = {}
    for (t, label, _), nxt in zip(timeline, [*timeline[1:], (end, "", 0.0)], strict=True):
        held[label] = held.get(label, 0.0) + nxt[0] - t
    final = timeline[-1][1] if timeline else "unknown"
    active = {
        k: v
        for k, v in held.items()
        if k not in ("idle", "unknown") and (v >= rules.dwell - 1e-9 or k == final)
    }
    if active:
        walking = sum(v for k, v in held.items() if k == "walk" or k in TURNS)
        if walking >= max(active.values()) and ("walk" in active or set(TURNS) & set(active)):
            left = float(np.mean(_bit(codes, "root", 2)))
            right = float(np.mean(_bit(codes, "root", 1)))
            if max(left, right) >= rules.turn_share and left != right:
                return TURNS[0] if left > right else TURNS[1]
            return "walk"
        return max(active, key=lambda label: active[label])
    # standing still most of the clip, or doing what the rules have no label for
    # (dataset-1's walking backwards: steps, the root never moving forward)
    return "idle" if held.get("idle", 0.0) >= held.get("unknown", 0.0) else "unknown"


def query_rule(
    codes: np.ndarray, fps: float, min_frames: int, rules: RuleSettings | None = None
) -> str:
    """The rule label of a query's frames ``(n, 16)``, as retrieval takes it.

    Up to the rules' ``window`` of frames (a live window query) the rules are
    evaluated once over all of them, as the labeler sees its last window
    (one compiled pass, a few microseconds); a longer stretch is labelled by
    :func:`clip_label`.
    """
    rules = rules or RuleSettings()
    n = len(codes)
    if n == 0:
        return "unknown"
    if n > round(rules.window * fps):
        return clip_label(codes, fps, min_frames, rules)
    codes = np.ascontiguousarray(codes, dtype=np.uint8)
    scratch = np.zeros((4, n), dtype=np.uint8)
    measures = _ring_measures(codes, 0, n, int(min_frames), _COLUMNS, scratch)
    return rule_label(measures, n, fps, rules)[0]


#: leg lengths a hand must rise above its own lowest point (both along up, relative to its
#: shoulder) to count as raised where it never goes above the shoulder. The dataset-2 raises
#: and waves made 0.6 as wide (``mocaprec.engine.shifts.smaller_gestures``) rise 0.31 or more (tenth
#: percentiles 0.36 to 0.44), their walks at most 0.57 (median 0.2), dataset-1's bows a median
#: of 0.22 and its guiding gestures 0.5. Each dataset-2 group held apart from a library of the
#: other, its raises and waves made 0.6 as wide keep their labels (active, elderly, exhausted:
#: 0.698 up to 0.3, 0.691 at 0.35, 0.633 at 0.4, the vote alone 0.658, 0.453 without the rise;
#: masculine, normal: 0.974 from 0.3 to 0.4, the vote 0.953, 0.553 without), while dataset-1's
#: motions no library has and the CMU playground takes say unknown less often (0.468 and 0.355
#: at 0.3, 0.5 and 0.387 at 0.35, 0.597 and 0.548 without): 0.35 is the most that keeps the
#: label at the vote's on both (``benchmarks/eval_generalization.py`` scores it)
HAND_RISE = 0.35


def hand_rises(model: np.ndarray, up, scale: float) -> tuple[float, float]:
    """How far the left and the right hand rise above their own lowest point, relative to
    their shoulders along ``up``, in leg lengths: the 98th percentile of a hand's height over
    its shoulder less the 2nd (a raise that stops below the shoulder rises all the same; a
    bow lowers the shoulders with the hands). (0, 0) for fewer than two frames."""
    return rises_of(arm_heights(model, up), scale)


_HANDS = [MODEL_INDEX["l_hand"], MODEL_INDEX["r_hand"]]
_SHOULDERS = [MODEL_INDEX["l_shoulder"], MODEL_INDEX["r_shoulder"]]


def arm_heights(model: np.ndarray, up: ArrayLike) -> np.ndarray:
    """Each hand's height over its shoulder along ``up``, per frame: ``(n, 2)``, left first."""
    model = np.asarray(model, dtype=np.float64)
    return (model[:, _HANDS] - model[:, _SHOULDERS]) @ np.asarray(up, dtype=np.float64)


def rises_of(heights: np.ndarray, scale: float) -> tuple[float, float]:
    """:func:`hand_rises` of :func:`arm_heights`: each column's 98th percentile less its 2nd,
    in leg lengths; (0, 0) for fewer than two frames."""
    if len(heights) < 2:
        return 0.0, 0.0
    low, high = np.percentile(heights, [2, 98], axis=0)
    left, right = (high - low) / scale
    return float(left), float(right)
