"""A query's confidence as a probability: the share of such answers that were right.

The raw confidence of a label is its *separation* where the library has motion
features (:func:`mocaprec.engine.retrieval.separation`: how much nearer the label's own nearest
entry is than the nearest of any other label), else its share of the nearest clips'
votes (:attr:`Calibration.score` says which a map was fitted on; libraries built
before the separation keep the share). Whether the label is right depends on more
than that: where the semantic rules see
the activity the vote names, the label is nearly always right even at a small
share; where they overrule the vote, less often. So each *kind* of decision
(:data:`KINDS`) has its own monotone map from the raw share to the share of
right answers, fitted by isotonic regression (pool-adjacent-violators) on the
library's own clips, each queried against a library without its source file
(:func:`mocaprec.engine.training.calibrate`). "unknown" keeps confidence 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: the kinds of label decision: the rules see the vote's activity ("agreed"), the rules
#: overruled the vote ("overruled"), the rules see no activity, the vote alone ("vote")
KINDS = ("agreed", "overruled", "vote")
#: the raw confidences a map can be fitted on
SCORES = ("separation", "vote_share")
#: fewer fitting queries than this in a kind: it takes the map of all kinds pooled
MIN_QUERIES = 20


def pool_adjacent_violators(raw: np.ndarray, right: np.ndarray) -> tuple[list, list, list]:
    """The non-decreasing step function of ``raw`` closest to ``right`` in squared error:
    each step's upper end, sum of ``right`` and count (its value is sum / count)."""
    order = np.argsort(raw, kind="stable")
    x, y = np.asarray(raw, float)[order], np.asarray(right, float)[order]
    # blocks of equal x first: a step cannot split them
    uniq, start = np.unique(x, return_index=True)
    sums = np.add.reduceat(y, start) if len(y) else np.zeros(0)
    counts = np.diff(np.append(start, len(y))).astype(float)
    ends: list[float] = []
    total: list[float] = []
    n: list[float] = []
    for u, s, c in zip(uniq, sums, counts, strict=True):
        ends.append(float(u))
        total.append(float(s))
        n.append(float(c))
        while len(n) > 1 and total[-2] / n[-2] >= total[-1] / n[-1]:
            t, k = total.pop(), n.pop()
            ends.pop(-2)
            total[-1] += t
            n[-1] += k
    return ends, total, n


def isotonic(raw: np.ndarray, right: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """:func:`pool_adjacent_violators` as ``(upper ends, values)``, a raw value taking the
    first step whose upper end is at or above it; one add-one smoothing per step
    ((sum + 1/2) / (count + 1)) keeps a step of few queries off 0 and 1."""
    ends, total, n = pool_adjacent_violators(raw, right)
    values = tuple((t + 0.5) / (k + 1.0) for t, k in zip(total, n, strict=True))
    return tuple(ends), values


@dataclass(frozen=True)
class Calibration:
    """Per kind of decision (:data:`KINDS`), a step map from raw confidence to probability.

    Attributes:
        steps: ``{kind: (upper ends, probabilities)}``; a kind absent takes ``pooled``.
        pooled: the map fitted on every kind's queries together.
        queries: how many library queries it was fitted on.
        accuracy: their share of right labels.
        score: the raw confidence it maps (:data:`SCORES`).
    """

    steps: dict[str, tuple[tuple[float, ...], tuple[float, ...]]]
    pooled: tuple[tuple[float, ...], tuple[float, ...]]
    queries: int
    accuracy: float
    score: str = "vote_share"

    def probability(self, kind: str, raw: float) -> float:
        """The calibrated confidence of a label of ``kind`` with raw confidence ``raw``."""
        ends, values = self.steps.get(kind, self.pooled)
        if not values:
            return raw
        i = int(np.searchsorted(ends, raw, side="left"))
        return float(values[min(i, len(values) - 1)])

    @classmethod
    def fit(
        cls, kinds: list[str], raw: list[float], right: list[bool], score: str = "vote_share"
    ) -> Calibration:
        """The maps from fitting queries: their kinds, raw confidences (``score``) and
        rightness."""
        k, x, y = np.array(kinds), np.array(raw, float), np.array(right, float)
        steps = {
            kind: isotonic(x[k == kind], y[k == kind])
            for kind in KINDS
            if np.count_nonzero(k == kind) >= MIN_QUERIES
        }
        accuracy = float(y.mean()) if len(y) else 0.0
        return cls(steps, isotonic(x, y), len(y), accuracy, score)

    def to_dict(self) -> dict:
        def step(s: tuple[tuple[float, ...], tuple[float, ...]]) -> dict:
            return {"ends": list(s[0]), "values": list(s[1])}

        return {
            "steps": {kind: step(s) for kind, s in self.steps.items()},
            "pooled": step(self.pooled),
            "queries": self.queries,
            "accuracy": self.accuracy,
            "score": self.score,
        }

    @classmethod
    def from_dict(cls, data: dict) -> Calibration:
        """The stored maps; ``ValueError`` (or KeyError, TypeError) says what is wrong."""

        def step(d: dict) -> tuple[tuple[float, ...], tuple[float, ...]]:
            ends = tuple(float(v) for v in d["ends"])
            values = tuple(float(v) for v in d["values"])
            if len(ends) != len(values):
                raise ValueError("calibration: ends and values differ in length")
            if not all(math.isfinite(e) for e in ends) or list(ends) != sorted(ends):
                raise ValueError("calibration: ends must be finite and ascending")
            if not all(0 <= v <= 1 for v in values):
                raise ValueError("calibration: probabilities must be in [0, 1]")
            return ends, values

        steps = {}
        for kind, d in data["steps"].items():
            if kind not in KINDS:
                raise ValueError(f"calibration: unknown kind {kind!r}")
            steps[kind] = step(d)
        score = data.get("score", "vote_share")  # maps stored before the separation
        if score not in SCORES:
            raise ValueError(f"calibration: unknown score {score!r}")
        return cls(steps, step(data["pooled"]), int(data["queries"]), float(data["accuracy"]),
                   score)  # fmt: skip
