"""The stage that decides: the entries the space codes propose, ranked by their motion.

The codes' search (the cascade, the index, or exact) is the filter: cheap, and it drops
most of a library early, but a raise that stops below the shoulder barely changes a
hand's code. So the nearest clips a query is given are its nearest by
:func:`engine.motion.motion_distances` among a shortlist:

- ``cascade``: the codes' :data:`CODE_SHORTLIST` nearest, and the :data:`SUMMARY_SHORTLIST`
  entries whose motion summaries are nearest (:meth:`engine.motion.MotionTable.nearest_summaries`:
  a plain Euclidean distance over every entry, which proposes what the codes miss);
- ``indexed``: the codes' :data:`CODE_SHORTLIST` nearest of the index's candidates (a
  summary of every entry of a million would not fit the memory the index saves);
- ``exact`` and ``all``: every entry, so that both return what an exhaustive search of
  the motion distance returns; ``exact`` takes them in order of their summaries'
  distance, a batch at a time, each DTW abandoned once past the k-th best so far.

The shortlists' sizes were chosen in ``benchmarks/rerank_choice.py``: the codes' first
30 alone cap the stage near 0.8 on a held-apart performer group, where the summaries'
first 50 beside them come within 0.01 of every entry.
"""

from __future__ import annotations

import numpy as np

from engine.motion import MotionTable, motion_distances, summary

#: the codes' nearest entries the stage takes
CODE_SHORTLIST = 30
#: the entries of nearest motion summaries the stage takes beside them
SUMMARY_SHORTLIST = 50
#: entries a batch of the exact stage: its bound tightens between batches
BATCH = 64


def shortlist(table: MotionTable, query: np.ndarray, codes: np.ndarray, mode: str) -> np.ndarray:
    """The entries the stage ranks for a query (stored motion features) in ``mode``, given
    the codes' nearest entries ``codes`` (module docstring): sorted, distinct."""
    if mode in ("exact", "all"):
        return np.arange(len(table), dtype=np.int64)
    picked = np.asarray(codes, dtype=np.int64)[:CODE_SHORTLIST]
    if mode != "indexed":
        picked = np.concatenate([picked, table.nearest_summaries(query, SUMMARY_SHORTLIST)])
    return np.unique(picked)


def nearest_motion(
    table: MotionTable, query: np.ndarray, candidates: np.ndarray, top: int, exact: bool
) -> tuple[np.ndarray, np.ndarray, int]:
    """The ``top`` of ``candidates`` nearest the query by motion, nearest first (ties: the
    first entry), their distances and how many DTWs ran to the end. ``exact`` abandons
    DTWs past the k-th best (the same result, fewer cells)."""
    candidates = np.asarray(candidates, dtype=np.int64)
    if not exact or len(candidates) <= BATCH:
        d = motion_distances(query, table, candidates)
    else:
        s = table.summaries()[candidates]
        near = np.argsort(((s - summary(query)) ** 2).sum(axis=1), kind="stable")
        d = np.full(len(candidates), np.inf)
        for first in range(0, len(near), BATCH):
            part = near[first : first + BATCH]
            done = d[np.isfinite(d)]
            # a hair over the k-th best: its own ties are kept, as the exhaustive search keeps them
            bound = (
                np.partition(done, top - 1)[top - 1] * (1 + 1e-9) if len(done) >= top else np.inf
            )
            d[part] = motion_distances(query, table, candidates[part], np.full(len(part), bound))
    order = np.lexsort((candidates, d))[:top]
    order = order[np.isfinite(d[order])]
    return candidates[order], d[order], int(np.count_nonzero(np.isfinite(d)))
