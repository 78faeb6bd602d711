"""A fixed-length vector of a clip's 16 keyspace sequences, for finding candidates fast.

The per-joint DTW (:mod:`mocaprec.engine.dtw`) compares element sequences: four rule bits and a
log duration per keyspace, aligned in order. A vector index cannot run a DTW, but it can
find the clips whose sequences *look alike* in a few hundred numbers; the nearest of
those by the index are then ranked by the DTW itself (:mod:`mocaprec.engine.index`). Per joint:

* its **bits along the sequence**: the sequence cut into :data:`BINS` equal parts, and in
  each the share of it each bit is set (``4 · BINS`` numbers in [0, 1]); the DTW aligns
  elements in order, so where in the sequence a bit is set matters, but a quarter of it
  either way little. The parts hold equal numbers of elements (:attr:`Embedding.along`
  ``"elements"``): the DTW divides by the element count, every keyspace weighs alike
  however long it lasts. Parts of equal duration (``"time"``, the index's vectors
  before format 3) find fewer of the exact search's nearest clips among the index's
  candidates, on windows of performers the library does not hold
  (``benchmarks/embedding_choice.py``);
* its **keyspace count**, as log2 (the DTW calls sequences more than twice as long as
  each other dissimilar), times :attr:`Embedding.count_weight`;
* its **mean log duration** times the DTW's own duration weight.

A joint's numbers are scaled by the square root of its ranking weight (the index's L2
distance squared sums them as the ranking sums the weighted joint distances). An empty
sequence (a joint that never left the noise threshold) is all zeros with count -1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mocaprec.engine.kernels import kernel
from mocaprec.engine.skeleton import N_MODEL

#: equal parts of a sequence (of its elements, or of its time) in which each bit's share
#: is measured
BINS = 4
#: numbers per joint: bits along the sequence, the count, the mean log duration
PER_JOINT = 4 * BINS + 2
DIM = N_MODEL * PER_JOINT
ALONG = ("elements", "time")


@dataclass(frozen=True)
class Embedding:
    """How a clip's sequences become its vector (kept in the index file: the library's
    vectors and a query's must be made alike).

    Attributes:
        along: ``"elements"``: the :data:`BINS` parts of a sequence hold equal numbers of
            keyspaces; ``"time"``: equal durations (the index before format 3).
        count_weight: weight of a joint's log2 keyspace count: at 1, a count twice
            another's is as far as one bit set for all of a part (chosen on dataset-1's
            windows from 0.25, 0.5, 1, 1.5 and 2; 0.5 before index format 3).
    """

    along: str = "elements"
    count_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.along not in ALONG:
            raise ValueError(f"along must be one of {', '.join(ALONG)}, got {self.along!r}")
        w = self.count_weight
        if isinstance(w, bool) or not isinstance(w, int | float) or not 0 <= w < math.inf:
            raise ValueError(f"count_weight must be a finite number >= 0, got {w!r}")
        object.__setattr__(self, "count_weight", float(w))


#: the vectors an index is built with
EMBEDDING = Embedding()


@kernel
def _embed_joint(
    elements, start, stop, by_time, count_weight, duration_weight, scale, out, o
):  # pragma: no cover
    m = stop - start
    for k in range(PER_JOINT):
        out[o + k] = 0.0
    if m == 0:
        out[o + 4 * BINS] = -count_weight * scale
        return
    total = 0.0
    mean_log = 0.0
    for k in range(start, stop):
        total += math.exp(elements[k, 4]) if by_time else 1.0
        mean_log += elements[k, 4]
    width = total / BINS
    t = 0.0
    for k in range(start, stop):
        s = math.exp(elements[k, 4]) if by_time else 1.0
        a, b = t, t + s
        t = b
        first = min(int(a / width), BINS - 1)
        last = min(int(b / width), BINS - 1)
        for q in range(first, last + 1):
            lo = max(a, q * width)
            hi = min(b, (q + 1) * width)
            share = (hi - lo) / width
            if share <= 0.0:
                continue
            for f in range(4):
                if elements[k, f] != 0.0:
                    out[o + 4 * q + f] += share * scale
    out[o + 4 * BINS] = count_weight * math.log2(m) * scale
    out[o + 4 * BINS + 1] = duration_weight * mean_log / m * scale


@kernel
def _embed_many(
    elements, starts, ends, weights, by_time, count_weight, duration_weight, out
):  # pragma: no cover
    """Vectors of clips ``0..n-1``: joint j of clip c is ``elements[starts[j, c]:ends[j, c]]``."""
    n = starts.shape[1]
    for c in range(n):
        for j in range(N_MODEL):
            _embed_joint(
                elements,
                starts[j, c],
                ends[j, c],
                by_time,
                count_weight,
                duration_weight,
                math.sqrt(weights[j]),
                out[c],
                j * PER_JOINT,
            )


def embed(
    elements: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    weights: np.ndarray,
    duration_weight: float,
    embedding: Embedding = EMBEDDING,
) -> np.ndarray:
    """``(n, DIM)`` float32 vectors of the ``n`` clips whose element rows (unscaled: bits
    of 0 or 1, log seconds) ``elements[starts[j, c]:ends[j, c]]`` are joint j's of clip c;
    ``weights`` the 16 ranking weights."""
    elements = np.ascontiguousarray(elements, dtype=np.float64).reshape(-1, 5)
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    ends = np.ascontiguousarray(ends, dtype=np.int64)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    if starts.ndim != 2 or starts.shape[0] != N_MODEL or starts.shape != ends.shape:
        raise ValueError(f"starts and ends must both be ({N_MODEL}, n)")
    if weights.shape != (N_MODEL,):
        raise ValueError(f"weights must be ({N_MODEL},)")
    if starts.size and not (
        (starts >= 0).all() and (ends >= starts).all() and ends.max() <= len(elements)
    ):
        raise ValueError("every joint's rows must lie within the elements, start <= end")
    out = np.empty((starts.shape[1], DIM), dtype=np.float64)
    by_time = embedding.along == "time"
    _embed_many(elements, starts, ends, weights, by_time, embedding.count_weight,
                float(duration_weight), out)  # fmt: skip
    return out.astype(np.float32)


def embed_sequences(
    sequences: list[np.ndarray],
    weights: np.ndarray,
    duration_weight: float,
    embedding: Embedding = EMBEDDING,
) -> np.ndarray:
    """The ``(DIM,)`` vector of one query's 16 element sequences."""
    every = np.concatenate([np.asarray(s, dtype=np.float64).reshape(-1, 5) for s in sequences])
    bounds = np.concatenate([[0], np.cumsum([len(s) for s in sequences])])
    return embed(every, bounds[:-1, None], bounds[1:, None], weights, duration_weight,
                 embedding)[0]  # fmt: skip
