"""A fixed-length vector of a clip's 16 keyspace sequences, for finding candidates fast.

The per-joint DTW (:mod:`engine.dtw`) compares element sequences: four rule bits and a
log duration per keyspace, aligned in order. A vector index cannot run a DTW, but it can
find the clips whose sequences *look alike* in a few hundred numbers; the nearest of
those by the index are then ranked by the DTW itself (:mod:`engine.index`). Per joint:

* its **bits over time**: the sequence's duration cut into :data:`BINS` equal parts, and
  in each the share of the time each bit is set (``4 · BINS`` numbers in [0, 1]); the
  DTW aligns elements in order, so where in the window a bit is set matters, but a
  quarter of a window either way little;
* its **keyspace count**, as log2 (the DTW calls sequences more than twice as long as
  each other dissimilar), times :data:`COUNT_WEIGHT`;
* its **mean log duration** times the DTW's own duration weight.

A joint's numbers are scaled by the square root of its ranking weight (the index's L2
distance squared sums them as the ranking sums the weighted joint distances). An empty
sequence (a joint that never left the noise threshold) is all zeros with count -1.
"""

from __future__ import annotations

import math

import numpy as np

from engine._numba import kernel
from engine.skeleton import N_MODEL

#: equal parts of a sequence's duration in which each bit's share of the time is measured
BINS = 4
#: weight of a joint's log2 keyspace count (a count twice another's is about one bit set
#: for all of a bin's time)
COUNT_WEIGHT = 0.5
#: numbers per joint: bits over time, the count, the mean log duration
PER_JOINT = 4 * BINS + 2
DIM = N_MODEL * PER_JOINT


@kernel
def _embed_joint(elements, start, stop, duration_weight, scale, out, o):  # pragma: no cover
    m = stop - start
    for k in range(PER_JOINT):
        out[o + k] = 0.0
    if m == 0:
        out[o + 4 * BINS] = -COUNT_WEIGHT * scale
        return
    total = 0.0
    mean_log = 0.0
    for k in range(start, stop):
        total += math.exp(elements[k, 4])
        mean_log += elements[k, 4]
    width = total / BINS
    t = 0.0
    for k in range(start, stop):
        s = math.exp(elements[k, 4])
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
    out[o + 4 * BINS] = COUNT_WEIGHT * math.log2(m) * scale
    out[o + 4 * BINS + 1] = duration_weight * mean_log / m * scale


@kernel
def _embed_many(elements, starts, ends, weights, duration_weight, out):  # pragma: no cover
    """Vectors of clips ``0..n-1``: joint j of clip c is ``elements[starts[j, c]:ends[j, c]]``."""
    n = starts.shape[1]
    for c in range(n):
        for j in range(N_MODEL):
            _embed_joint(
                elements,
                starts[j, c],
                ends[j, c],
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
    _embed_many(elements, starts, ends, weights, float(duration_weight), out)
    return out.astype(np.float32)


def embed_sequences(
    sequences: list[np.ndarray], weights: np.ndarray, duration_weight: float
) -> np.ndarray:
    """The ``(DIM,)`` vector of one query's 16 element sequences."""
    every = np.concatenate([np.asarray(s, dtype=np.float64).reshape(-1, 5) for s in sequences])
    bounds = np.concatenate([[0], np.cumsum([len(s) for s in sequences])])
    return embed(every, bounds[:-1, None], bounds[1:, None], weights, duration_weight)[0]
