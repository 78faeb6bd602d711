"""The stage that decides: the entries the space codes propose, ranked by their motion.

The codes' search (the cascade, the index, or exact) is the filter: cheap, and it drops
most of a library early, but a raise that stops below the shoulder barely changes a
hand's code. So the nearest clips a query is given are its nearest by
:func:`mocaprec.engine.motion.motion_distances` among a shortlist:

- ``cascade``: the codes' :data:`CODE_SHORTLIST` nearest, and the :data:`SUMMARY_SHORTLIST`
  entries whose motion summaries are nearest (:meth:`mocaprec.engine.motion.MotionTable.nearest_summaries`:
  a plain Euclidean distance over every entry, which proposes what the codes miss);
- ``indexed``: the codes' :data:`CODE_SHORTLIST` nearest of the index's candidates (a
  summary of every entry of a million would not fit the memory the index saves);
- ``exact`` and ``all``: every entry, so that both return what an exhaustive search of
  the motion distance returns; ``exact`` takes them in order of their summaries'
  distance, a batch at a time, each DTW abandoned once past the k-th best so far.

The shortlists' sizes were chosen in ``benchmarks/rerank_choice.py``: the codes' first
30 alone cap the stage near 0.8 on a held-apart performer group, where the summaries'
first 50 beside them come within 0.01 of every entry.

A label's confidence asks one more thing of the stage (:meth:`Ranked.rival`): the
nearest entry of any *other* label. The ratio of the label's own nearest distance to
that one tells right from wrong labels on performers the library has never seen far
better than the nearest clips' vote does (``benchmarks/eval_generalization.py``: AUROC
0.86-0.97 against about 0.5), since a new performer's wrong label is one whose nearest
clips agree but lie about as far as another label's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocaprec.engine.motion import MotionTable, motion_distances, summary

#: the codes' nearest entries the stage takes
CODE_SHORTLIST = 30
#: the entries of nearest motion summaries the stage takes beside them
SUMMARY_SHORTLIST = 50
#: entries a batch of the exact stage: its bound tightens between batches
BATCH = 64
#: entries of other labels, by their summaries' distance, the rival search adds to those
#: the shortlist already measured (none in ``indexed`` mode: no summaries there)
RIVAL_SHORTLIST = 20


def shortlist(table: MotionTable, query: np.ndarray, codes: np.ndarray, mode: str) -> np.ndarray:
    """The entries the stage ranks for a query (stored motion features) in ``mode``, given
    the codes' nearest entries ``codes`` (module docstring): sorted, distinct."""
    if mode in ("exact", "all"):
        return np.arange(len(table), dtype=np.int64)
    picked = np.asarray(codes, dtype=np.int64)[:CODE_SHORTLIST]
    if mode != "indexed":
        picked = np.concatenate([picked, table.nearest_summaries(query, SUMMARY_SHORTLIST)])
    return np.unique(picked)


@dataclass
class Ranked:
    """What the stage measured of one query: the shortlisted ``entries`` and their motion
    ``distances`` (∞ where an exact DTW was abandoned), for the rival search after them.
    ``summaries``: whether the rival search may add entries by their summaries."""

    table: MotionTable
    query: np.ndarray
    entries: np.ndarray
    distances: np.ndarray
    summaries: bool

    def rival(self, others: np.ndarray) -> float:
        """The nearest motion distance among the entries where ``others`` (a mask over the
        table) is true: the measured ones, and the :data:`RIVAL_SHORTLIST` of them whose
        summaries are nearest; ∞ if there are none."""
        done = np.isfinite(self.distances) & others[self.entries]
        best = float(self.distances[done].min()) if done.any() else np.inf
        if not self.summaries:
            return best
        extra = self.table.nearest_summaries(self.query, RIVAL_SHORTLIST, others)
        extra = extra[~np.isin(extra, self.entries[done])]
        if len(extra):
            d = motion_distances(self.query, self.table, extra, np.full(len(extra), best))
            best = min(best, float(d.min()))
        return best


def nearest_motion(
    table: MotionTable, query: np.ndarray, candidates: np.ndarray, top: int, exact: bool
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """The ``top`` of ``candidates`` nearest the query by motion, nearest first (ties: the
    first entry), their distances, how many DTWs ran to the end, and every candidate's
    distance (∞ where abandoned). ``exact`` abandons DTWs past the k-th best (the same
    result, fewer cells)."""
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
    return candidates[order], d[order], int(np.count_nonzero(np.isfinite(d))), d
