"""Nearest library clips for a query (paper §4): exhaustive, tree cascade, and exact.

A clip's ranked distance to the query is ``Σ_j w_j · min(D_j, cap)`` over the
16 per-joint DTW distances, with the weights the tree learned (uniform
without a model). Three ways to find the nearest:

* ``all`` — the paper's baseline: every joint of every clip.
* ``cascade`` — the paper's method: every clip walks the learned tree from its
  root, computing only the joint of each node it reaches; a *different* leaf
  skips the clip, a *same* leaf admits it, and admitted clips are ranked.
  Candidates at one node are computed in one kernel call.
* ``exact`` — beyond the paper: clips in order of a cheap lower bound,
  per-joint DTW abandoned against the current k-th best; returns the same
  top-K as ``all`` (ties broken by clip order in both).

The kNN label is the distance-weighted vote of the top-K; it is "unknown" when
the nearest distance is beyond the library's learned rejection distance (where the
codes rank alone: with motion features, :mod:`mocaprec.engine.rerank` ranks and the codes'
distance does not reject). A
query with no keyspace in any joint (shorter than the noise threshold ε) has
no nearest clips: no matches, "unknown", ``stats.no_keyspaces``.

Given the query's semantic rule label (``rule``), an activity the rules see
(walk, walk-turn-left/right, run, a raised left, right or both hands)
overrules a kNN label of another activity, or "unknown": the label becomes
the best-voted label of that activity among the matches, else among the
nearest clips of that activity (a second, exact search over only the
library's clips of those labels — the cascade's tree would skip them again;
they are in ``stats.rule_matches``, the matches stay the nearest of
all). Which labels are which activity the library learned from what the
rules call its own clips
(:attr:`mocaprec.engine.library.Library.rule_labels`): a library's "wave-left-hand"
is a raised left hand to the rules. A label of an activity needs what makes
it one (:data:`NEEDS`): a raised hand a hand above its shoulder in some keyspace of
the query, or (where the query's positions are known: ``hand_rises``) a hand risen
:data:`mocaprec.engine.semantics.HAND_RISE` leg lengths above its own lowest point, relative
to its shoulder (a performer who raises a hand by 40 cm but stops below the shoulder;
so too, rules that see one hand above its shoulder do not overrule nearest clips that
raise both where both rose);
a gait the root moving forward in some keyspace; without it (and where the rules
do not see an activity of the kind themselves) the label is "unknown"
(``stats.lacks``): a bow, a guiding gesture or a backward walk, which a
library of raises, waves and forward gaits has nothing for, is otherwise
named as its nearest raise or walk. The rules measure speed, cadence, turns
and which hands are up the same way for every performer, where the nearest
clips of another performer may be walks of a brisk walker, a turn the other
way or one hand where there were two (docs/results.md: with and without the
rules, across the two capture sessions of the Bandai clips).
"""

from __future__ import annotations

import itertools
import math
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import NamedTuple

import numpy as np

from mocaprec.engine.cascade import (
    ADMITTED,
    BY_BOUND,
    CASCADE_STATS,
    CELLS,
    COMPUTED,
    EXACT_STATS,
    NODE_TESTS,
    RANKED,
    WALK_CELLS,
    _cascade_kernel,
    _exact_kernel,
    _gather_packed,
    flat_library,
    tree_arrays,
)
from mocaprec.engine.dtw import (
    N_FEATURES,
    dtw_batch,
    element_codes,
    elements_valid,
    joint_lower_bounds,
    lower_bounds,
)
from mocaprec.engine.embedding import embed
from mocaprec.engine.index import ClipIndex
from mocaprec.engine.library import Library, ranking_weights
from mocaprec.engine.motion import N_DIMS
from mocaprec.engine.packed import BITS
from mocaprec.engine.rerank import CODE_SHORTLIST, Ranked, nearest_motion, shortlist
from mocaprec.engine.semantics import ACTIVITIES, HAND_RISE, LOCOMOTION, RAISES
from mocaprec.engine.skeleton import MODEL_INDEX, MODEL_JOINTS, N_MODEL

MODES = ("cascade", "exact", "all", "indexed")
#: a library of this many clips or more, with its index, is searched ``indexed`` by default;
#: below it the cascade, the paper's search, stays the default (about 15 ms a window at
#: 10,000 segments, fast enough for a live session: ``benchmarks/bench_scale.py``)
INDEXED_FROM = 20000
ONE_HAND = ("raise-left-hand", "raise-right-hand")
BOTH_HANDS = "raise-both-hands"
UNKNOWN = "unknown"


class Need(NamedTuple):
    """What a label of an activity the rules know needs in some keyspace of the query."""

    kinds: tuple[str, ...]  #: the activities of its kind
    joints: tuple[int, ...]  #: the model joints one of which must show it
    column: int  #: the element bit's column in the DTW elements
    what: str  #: what it is, in ``stats.lacks``


#: a raise needs a hand above its shoulder (high), a gait the root moving forward (front);
#: else the label is "unknown"
NEEDS = {
    **dict.fromkeys(
        RAISES, Need(RAISES, (MODEL_INDEX["l_hand"], MODEL_INDEX["r_hand"]), 2, "raised hand")
    ),
    **dict.fromkeys(LOCOMOTION, Need(LOCOMOTION, (MODEL_INDEX["root"],), 0, "forward motion")),
}


@dataclass(frozen=True)
class Match:
    """A library clip near the query: index, id, label, ranked distance, per-joint D computed."""

    clip: int
    id: str
    label: str
    distance: float
    joints: dict[str, float]
    #: the codes' ranked distance, where the codes' search computed it; ``distance`` is the
    #: motion distance where the library has motion features (:mod:`mocaprec.engine.rerank`)
    code_distance: float | None = None


@dataclass
class QueryStats:
    """What a query did and why it said what it said; :meth:`to_dict` is the ``stats``
    of the query documents (``mocaprec query --json``, the live match events)."""

    mode: str
    candidates: int  #: clips in the library searched
    dtw_cells: int = 0  #: DTW matrix cells computed, the rules' own search's too
    joint_distances: int = 0  #: per-joint distances computed
    kernel_calls: int = 0
    seconds: float = 0.0
    #: the search's own counters: the cascade's admitted, walk_cells, node_tests…, the
    #: exact search's pruned_by_lower_bound, ranking_dtws… (mocaprec.engine.cascade)
    search: dict = field(default_factory=dict)
    no_keyspaces: bool = False  #: the query had no keyspace at all: nothing compared
    knn_label: str | None = None  #: the vote's label, before the rules (given a rule)
    rule: str | None = None  #: the rules' label of the query
    lacks: str | None = None  #: what the query lacks for the label of its nearest clips
    rule_matches: list[dict] | None = None  #: the nearest clips of the rules' activity
    confidence: dict | None = None  #: ``{"kind", "vote_share"}`` before calibration

    def to_dict(self) -> dict:
        out: dict = {"mode": self.mode, "candidates": self.candidates}
        if self.no_keyspaces:
            out["no_keyspaces"] = True
        out |= self.search
        for name in ("knn_label", "rule", "rule_matches", "lacks", "confidence"):
            if (value := getattr(self, name)) is not None:
                out[name] = value
        out |= {"dtw_cells": self.dtw_cells, "joint_distances": self.joint_distances,
                "kernel_calls": self.kernel_calls, "seconds": self.seconds}  # fmt: skip
        return out


@dataclass
class QueryResult:
    """Nearest clips (nearest first), the kNN label and confidence, and what it cost."""

    matches: list[Match]
    label: str
    confidence: float
    stats: QueryStats


def _bad_element(raw: list[np.ndarray]) -> None:
    """Raise for the first element whose bits are not 0 or 1 or whose duration is not finite."""
    for j, s in enumerate(raw):
        for k, e in enumerate(s):
            if not (np.isin(e[:4], (0.0, 1.0)).all() and np.isfinite(e[4])):
                raise ValueError(
                    f"query joint {MODEL_JOINTS[j]}, element {k}: bits must be 0 or 1 and "
                    f"the duration finite, got {e.tolist()}"
                )


def _elements(joint: int, seq: object) -> np.ndarray:
    """One joint's query sequence as rows of the element features, or a ValueError naming it."""
    try:
        return np.asarray(seq, dtype=np.float64).reshape(-1, N_FEATURES)
    except (ValueError, TypeError) as exc:
        raise ValueError(
            f"query joint {MODEL_JOINTS[joint]}: elements must be rows of {N_FEATURES} numbers "
            f"(front, left, high, far bits and log seconds): {exc}"
        ) from None


def _scale(library: Library) -> np.ndarray:
    """The library's DTW feature scale (cached: a query's Python counts on short windows)."""
    scale = library.cache.get("scale")
    if scale is None:
        scale = library.cache["scale"] = library.dtw.scale()
    return scale


class _Distances:
    """Per-joint distances of the query to the library's clips, computed on demand."""

    def __init__(self, library: Library, sequences: list[np.ndarray]) -> None:
        self.lib = library
        # sequences as element_features makes them, (k, 5) each, concatenate as they are;
        # anything else is read as before (on short windows this Python is a fair share)
        raw = sequences
        try:
            every = np.concatenate(sequences, dtype=np.float64)
        except (ValueError, TypeError):  # shapes that do not stack, or values cast unsafely
            every = None
        if every is None or every.ndim != 2 or every.shape[1] != N_FEATURES:
            raw = [_elements(j, s) for j, s in enumerate(sequences)]
            every = np.concatenate(raw)
        if not elements_valid(every):
            _bad_element([_elements(j, s) for j, s in enumerate(raw)])
        self.every = every
        # one scaled array for the kernels that take the query whole
        self.offsets = np.fromiter(
            itertools.accumulate(map(len, raw), initial=0), np.int64, len(raw) + 1
        )
        self.flat = every * _scale(library)
        self.cells = 0
        self.calls = 0
        self.ranked_distances = 0  # per-joint distances of the indexed search, which has no d

    @cached_property
    def d(self) -> np.ndarray:
        """Per clip and joint, D computed so far (NaN: not computed): one row a clip, made
        when first asked for (the indexed search keeps its candidates' apart)."""
        return np.full((len(self.lib), N_MODEL), np.nan)

    def computed(self) -> int:
        """Per-joint distances computed so far."""
        made = "d" in self.__dict__
        return self.ranked_distances + (int(np.count_nonzero(~np.isnan(self.d))) if made else 0)

    def shows(self, joints: tuple[int, ...], column: int) -> bool:
        """Whether one of ``joints`` has the element bit ``column`` in some keyspace."""
        o = self.offsets
        return any((self.every[o[j] : o[j + 1], column] == 1.0).any() for j in joints)

    # Made when first asked for: the fused cascade, the live service's mode, needs neither,
    # and on short windows a query's Python is a fair share of its time.
    @cached_property
    def codes(self) -> np.ndarray:
        """The query elements' codes, for the exact mode's lower bounds."""
        return element_codes(self.every) if len(self.every) else np.zeros(0, np.int64)

    @cached_property
    def query(self) -> list[np.ndarray]:
        """Per joint, a view of the scaled query."""
        o = self.offsets.tolist()
        return [self.flat[o[j] : o[j + 1]] for j in range(len(o) - 1)]

    def compute(
        self, joint: int, clips: np.ndarray, bounds: np.ndarray | None = None
    ) -> np.ndarray:
        """D of ``joint`` for ``clips`` (computing the missing ones). With ``bounds``, a result
        past its bound is ∞: only the exact mode, which drops such clips, passes bounds."""
        need = np.isnan(self.d[clips, joint])
        todo = clips[need]
        if todo.size:
            b = None if bounds is None else bounds[need]
            out, cells = dtw_batch(
                self.query[joint],
                self.lib.scaled(joint),
                self.lib.offsets[joint],
                todo,
                self.lib.dtw,
                b,
            )
            self.cells += cells
            self.calls += 1
            self.d[todo, joint] = out
        return self.d[clips, joint]


weights_of = ranking_weights  # the name the benchmarks and tests know


def ranked(d: np.ndarray, w: np.ndarray, cap: float) -> np.ndarray:
    """Σ_j w_j · min(D_j, cap) per row of ``d`` (clips × 16), in joint order; joints of weight 0 skipped."""
    used = w > 0
    return (np.minimum(d[:, used], cap) * w[used]).sum(axis=1)


def votes(matches: list[Match]) -> Counter[str]:
    """Each label's distance-weighted vote among the matches."""
    out: Counter[str] = Counter()
    for m in matches:
        # float counts, as Counter allows (its stubs say int)
        out[m.label] += 1.0 / (m.distance + 1e-3)  # type: ignore[assignment]
    return out


def knn_label(
    matches: list[Match], reject: float | None, nearest: float | None = None
) -> tuple[str, float]:
    """Distance-weighted vote of the matches; 'unknown' where the nearest code distance
    (``nearest``, else the first match's) is beyond the rejection distance."""
    if nearest is None and matches:
        nearest = matches[0].distance
    if not matches or (reject is not None and nearest is not None and nearest > reject):
        return UNKNOWN, 0.0
    tally = votes(matches)
    label, score = tally.most_common(1)[0]
    return label, float(score / sum(tally.values()))


def overruling(library: Library, label: str, rule: str | None) -> set[str]:
    """The library labels of the activity the rules see, where it overrules ``label`` (the
    kNN label is another activity or "unknown"); else an empty set."""
    kinds = library.rule_labels
    if rule not in ACTIVITIES or (label != UNKNOWN and kinds.get(label, rule) == rule):
        return set()
    return {lab for lab, kind in kinds.items() if kind == rule}


def with_rule(
    library: Library, matches: list[Match], label: str, confidence: float, rule: str | None
) -> tuple[str, float]:
    """The kNN label overruled by the activity the rules see where they disagree (module
    docstring); the confidence is then the new label's share of the matches' votes (0 if none)."""
    allowed = overruling(library, label, rule)
    if not allowed:
        return label, confidence
    tally = votes(matches)
    mine = [(v, lab) for lab, v in tally.items() if lab in allowed]
    if mine:
        v, new = max(mine)
        return new, float(v / sum(tally.values()))
    if len(allowed) == 1:
        return next(iter(allowed)), 0.0
    return label, confidence


def _rule_subset(library: Library, allowed: set[str]) -> tuple[Library, np.ndarray]:
    """The library's clips of the labels ``allowed``, with its model, and their indices (cached)."""
    subsets = library.cache.setdefault("rule_subsets", {})
    key = frozenset(allowed)
    if key not in subsets:
        clips = library.clips
        wanted = [k for k, name in enumerate(clips.names["labels"]) if name in allowed]
        idx = np.flatnonzero(np.isin(clips.refs["labels"], wanted)).astype(np.int64)
        subsets[key] = (library.subset(idx.tolist()).with_model(library.model), idx)
    return subsets[key]


def default_mode(library: Library) -> str:
    """The mode a query takes when none is asked for: ``indexed`` for a library of
    :data:`INDEXED_FROM` clips or more that has its index (:func:`mocaprec.engine.index.attach`), else the
    cascade where the library has a learned tree, else exact (a library of one label, or
    of unlabelled clips, has none)."""
    if len(library) >= INDEXED_FROM and library.cache.get("index") is not None:
        return "indexed"
    return "cascade" if library.model is not None else "exact"


def query(
    library: Library,
    sequences: list[np.ndarray],
    *,
    top: int = 5,
    mode: str = "cascade",
    fused: bool = True,
    rule: str | None = None,
    hand_rises: tuple[float, float] | None = None,
    motion: np.ndarray | None = None,
    stage: str | None = None,
) -> QueryResult:
    """The ``top`` nearest clips to a query given as 16 element sequences (unscaled:
    bits 0 or 1 and log seconds, as :func:`mocaprec.engine.dtw.element_features` makes them).

    ``motion``: the query's motion features (:func:`mocaprec.engine.motion.stored_motion` of its
    frames); where the library has them too, the codes' search proposes and the motion
    distance ranks (:mod:`mocaprec.engine.rerank`); the matches' ``distance`` is then the motion
    distance and ``code_distance`` the codes'. ``stage``: the mode whose shortlist the
    motion stage ranks (default ``mode``; the rules' own exact search of a cascade's
    query ranks a cascade's shortlist, not every clip).

    ``rule``: the query's semantic rule label (:func:`mocaprec.engine.semantics.query_rule`
    of its codes); an activity there overrules a kNN label of another activity.
    ``hand_rises``: :func:`mocaprec.engine.semantics.hand_rises` of the query's frames, where known:
    a raise label then needs a hand above its shoulder or risen that far (module docstring).

    ``fused`` runs the cascade and the exact mode as one kernel call per query
    (:mod:`mocaprec.engine.cascade`); ``fused=False`` runs them node by node / joint by
    joint in Python, the slower reference the tests compare with.
    """
    _check_query(library, sequences, top, mode)
    started = time.perf_counter()
    if not any(len(seq) for seq in sequences):
        # shorter than ε: no keyspace, nothing to compare (D is ∞ against any clip that
        # has one); a top-K would be clips in file order at the cap, not nearest clips
        empty = QueryStats(mode, len(library), no_keyspaces=True)
        if rule is not None:
            empty.knn_label, empty.rule = UNKNOWN, rule
        empty.seconds = time.perf_counter() - started
        return QueryResult([], UNKNOWN, 0.0, empty)
    dist = _Distances(library, sequences)
    stats = QueryStats(mode, len(library))
    moving = _checked_motion(motion) if library.motion is not None else None
    stage = stage or mode
    wide = top if moving is None or stage in ("exact", "all") else max(top, CODE_SHORTLIST)
    matches = nearest(library, dist, wide, mode, fused, stats.search)
    code_nearest = matches[0].distance if matches else None
    ranked = None
    if moving is not None:
        matches, ranked = reranked(library, matches, moving, top, stage, stats.search)
    label, confidence, cells = decide(
        library, matches, dist, sequences, top, mode, rule, hand_rises, stats,
        motion=moving, code_nearest=code_nearest, ranked=ranked,
    )  # fmt: skip
    stats.dtw_cells = dist.cells + cells
    stats.joint_distances = dist.computed()
    stats.kernel_calls = dist.calls
    stats.seconds = time.perf_counter() - started
    return QueryResult(matches, label, confidence, stats)


def _check_query(library: Library, sequences: list[np.ndarray], top: int, mode: str) -> None:
    """``ValueError`` saying what a query asks that its library cannot do."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    if len(sequences) != N_MODEL:
        raise ValueError(f"a query needs {N_MODEL} element sequences, got {len(sequences)}")
    if top < 1:
        raise ValueError(f"top must be >= 1, got {top}")
    if mode == "indexed" and library.cache.get("index") is None:
        raise ValueError(
            "the indexed search needs the library's index: make it with `mocaprec library "
            "index LIB` (or mocaprec.engine.index.build_index) and load it with the library"
        )
    if mode == "cascade" and library.model is None:
        raise ValueError(
            "the cascade needs a library with a learned tree, and this one has none (one label, "
            "or built without training): use mode exact or all, or rebuild it with two labels"
        )


def _checked_motion(motion: np.ndarray | None) -> np.ndarray | None:
    """The query's motion features as the stage takes them, or a ValueError saying why not."""
    if motion is None:
        return None
    m = np.asarray(motion)
    if m.dtype != np.int8 or m.ndim != 2 or m.shape[1] != N_DIMS:
        raise ValueError(
            f"query motion must be int8 rows of {N_DIMS} (mocaprec.engine.motion.stored_motion), "
            f"got {m.dtype} {m.shape}"
        )
    return m


def reranked(
    library: Library, matches: list[Match], motion: np.ndarray, top: int, mode: str, stats: dict
) -> tuple[list[Match], Ranked]:
    """The ``top`` nearest entries by motion among the stage's shortlist (:mod:`mocaprec.engine.rerank`)
    of the codes' ``matches``, each keeping its code distances where the codes computed
    them, and what the stage measured (for the label's rival)."""
    table = library.motion
    assert table is not None
    codes = {m.clip: m for m in matches}
    candidates = shortlist(table, motion, np.array(list(codes), dtype=np.int64), mode)
    clips, d, dtws, every = nearest_motion(table, motion, candidates, top, exact=mode == "exact")
    ranked = Ranked(table, motion, candidates, every, summaries=mode != "indexed")
    stats["reranked"] = len(candidates)
    stats["motion_dtws"] = dtws
    out = []
    for c, v in zip(clips.tolist(), d.tolist(), strict=True):
        code = codes.get(c)
        out.append(
            Match(c, library.clips.id(c), library.clips.text("labels", c), v,
                  code.joints if code else {}, code.distance if code else None)
        )  # fmt: skip
    return out, ranked


def separation(
    library: Library, matches: list[Match], label: str, ranked: Ranked
) -> tuple[float, float]:
    """How far apart ``label``'s nearest entry and the nearest of any other label lie:
    ``1 - own / rival`` of their motion distances (0 where the label has no match, or the
    rival is nearer), and the rival's distance. The raw confidence where motion ranks."""
    own = min((m.distance for m in matches if m.label == label), default=np.inf)
    codes, names = library.label_codes()
    rival = ranked.rival(codes != names[label]) if label in names else np.inf
    if not np.isfinite(own):
        return 0.0, rival
    if not np.isfinite(rival):
        return 1.0, rival
    return float(max(0.0, 1.0 - own / max(rival, 1e-12))), rival


def nearest(
    library: Library, dist: _Distances, top: int, mode: str, fused: bool, stats: dict
) -> list[Match]:
    """The ``top`` nearest clips by the search ``mode`` (:data:`MODES`), the per-joint
    distances it computed in ``dist``; the search's own counters go into ``stats``."""
    w = weights_of(library)
    cap = library.dtw.cap
    if mode == "indexed":
        return _indexed(library, dist, w, cap, top, stats)
    every = np.arange(len(library))
    if mode == "all":
        for j in range(N_MODEL):
            dist.compute(j, every)
        totals = ranked(dist.d, w, cap)
        order = np.lexsort((every, totals))[:top]
        picked = [(int(c), float(totals[c])) for c in order]
    elif mode == "cascade":
        picked = (_cascade_fused if fused else _cascade)(library, dist, w, cap, top, stats)
    else:
        picked = (_exact_fused if fused else _exact)(library, dist, w, cap, top, stats)
    rows = dist.d[[c for c, _ in picked]].tolist()  # Python floats: numpy scalars cost here
    return [
        Match(
            c,
            library.clips.id(c),
            library.clips.text("labels", c),
            d,
            {MODEL_JOINTS[j]: v for j, v in enumerate(row) if not math.isnan(v)},
        )
        for (c, d), row in zip(picked, rows, strict=True)
    ]


def decide(
    library: Library,
    matches: list[Match],
    dist: _Distances,
    sequences: list[np.ndarray],
    top: int,
    mode: str,
    rule: str | None,
    hand_rises: tuple[float, float] | None,
    stats: QueryStats,
    *,
    motion: np.ndarray | None = None,
    code_nearest: float | None = None,
    ranked: Ranked | None = None,
) -> tuple[str, float, int]:
    """The label of a query's nearest clips (the vote, the rules over it, what a label of
    an activity needs: module docstring), its confidence (calibrated where the library
    is), and the DTW cells of the rules' own search, if it ran; its reasons in ``stats``."""
    # the codes' rejection distance only where the codes rank: a sensor's noise flickers
    # codes and pushes their distance past it where the motion's nearest clips are right
    # (jittered held-apart takes: a quarter of them "unknown"), and on whole takes of other
    # contents it said "unknown" of none more (benchmarks/eval_generalization.py's curve)
    reject = library.model.reject if library.model and motion is None else None
    label, confidence = knn_label(matches, reject, code_nearest)
    cells = 0
    kind = "vote"
    pool = matches  # the matches the label's own nearest distance is taken from
    if rule is not None:
        stats.knn_label = label
        stats.rule = rule
        rises = hand_rises or (0.0, 0.0)
        if (
            rule in ONE_HAND
            and min(rises) >= HAND_RISE
            and library.rule_labels.get(label) == BOTH_HANDS
        ):
            rule = BOTH_HANDS  # one hand above its shoulder, both risen: the clips' both hands
        allowed = overruling(library, label, rule)
        if allowed and not any(m.label in allowed for m in matches):
            # none of the nearest clips is of the activity the rules see: the nearest of
            # those; the confidence is then the vote's share of both searches' votes, low
            # where the nearest clips of all are much nearer than those of that activity
            ruled, cells = _nearest_of(library, dist, sequences, top, mode, allowed, motion)
            stats.rule_matches = [
                {"clip": m.id, "label": m.label, "distance": m.distance} for m in ruled
            ]
            pool = matches + ruled
        voted = label
        label, confidence = with_rule(library, pool, label, confidence, rule)
        kind = "vote" if rule not in ACTIVITIES else "agreed" if label == voted else "overruled"
        need = NEEDS.get(library.rule_labels.get(label, ""))
        risen = need is not None and need.kinds is RAISES and max(rises) >= HAND_RISE
        if (
            need
            and rule not in need.kinds
            and not risen
            and not dist.shows(need.joints, need.column)
        ):
            stats.lacks = need.what  # the nearest clips raise a hand (walk); the query never
            label, confidence = UNKNOWN, 0.0
    return label, _confidence(library, label, confidence, kind, pool, ranked, stats), cells


def _nearest_of(
    library: Library,
    dist: _Distances,
    sequences: list[np.ndarray],
    top: int,
    mode: str,
    allowed: set[str],
    motion: np.ndarray | None,
) -> tuple[list[Match], int]:
    """The ``top`` nearest clips of the ``allowed`` labels, and the DTW cells it cost."""
    if mode == "indexed":  # among more of the index's candidates: no linear search
        return _indexed_of(library, dist, top, allowed), 0
    sub, idx = _rule_subset(library, allowed)
    # exact, not the cascade: its tree skipped them once already
    inner = query(sub, sequences, top=top, mode="all" if mode == "all" else "exact",
                  motion=motion, stage=mode)  # fmt: skip
    return [replace(m, clip=int(idx[m.clip])) for m in inner.matches], inner.stats.dtw_cells


def _confidence(
    library: Library,
    label: str,
    share: float,
    kind: str,
    pool: list[Match],
    ranked: Ranked | None,
    stats: QueryStats,
) -> float:
    """The label's confidence: its raw one (the separation where motion ranked, else the
    vote ``share``) through the library's calibration of that raw confidence; the raw ones
    in ``stats.confidence``."""
    stats.confidence = {"kind": kind, "vote_share": share}
    raw = share
    if ranked is not None and label != UNKNOWN:
        # the vote's share says nothing of a new performer whose nearest clips agree on the
        # wrong label; how much nearer the label's clips are than any other label's does
        apart, rival = separation(library, pool, label, ranked)
        stats.confidence |= {"separation": apart,
                             "rival_distance": rival if np.isfinite(rival) else None}  # fmt: skip
        raw = apart
    calibration = library.model.calibration if library.model else None
    if calibration is None or label == UNKNOWN:
        return share
    if calibration.score == "separation":
        return calibration.probability(kind, raw) if ranked is not None else share
    return calibration.probability(kind, share)


#: candidates the rules' search takes from the index, times the search's own, to find the
#: nearest clips of the activity the rules see when none of the nearest clips is of it
RULE_CANDIDATES = 4


def _settings(library: Library, cap: float, top: int) -> tuple[float, float, bool, int]:
    """The kernels' settings tuple: (cap, threshold, normalise, top), typed as they compile."""
    return float(cap), float(library.dtw.threshold), bool(library.dtw.normalise), int(top)


def _gathered(
    library: Library, clips: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the exact search's kernels take of a library, for ``clips`` alone: their scaled
    elements one joint after another, the ``(16, k + 1)`` offsets, the elements' codes and
    each sequence's ``(16, k)`` code set (from the elements packed clip by clip: a
    candidate is one run of memory there)."""
    packed = library.packed()
    k = len(clips)
    rows = int(packed.counts[clips].sum())
    flat = np.empty((rows, N_FEATURES))
    codes = np.empty(rows, dtype=np.int64)
    offsets = np.empty((N_MODEL, k + 1), dtype=np.int64)
    masks = np.empty((N_MODEL, k), dtype=np.int64)
    _gather_packed(packed.codes, packed.durations, packed.starts, packed.counts, clips,
                   _scale(library), BITS, flat, offsets, codes, masks)  # fmt: skip
    return flat, offsets, codes, masks


def _rank_candidates(
    library: Library,
    dist: _Distances,
    clips: np.ndarray,
    w: np.ndarray,
    cap: float,
    top: int,
    stats: dict,
) -> list[Match]:
    """The ``top`` of ``clips`` by the ranked distance, as ``exact`` ranks a library: in
    order of a lower bound, each clip's joints abandoned once past the k-th best."""
    lflat, loff, lcodes, masks = _gathered(library, clips)
    k = len(clips)
    order = _plan(library).order
    lbs = joint_lower_bounds(
        dist.flat, dist.offsets, dist.codes, lflat, loff, lcodes, masks, order, library.dtw
    )
    lb_total = (np.minimum(lbs, cap) * w).sum(axis=1)
    by_bound = np.lexsort((np.arange(k), lb_total)).astype(np.int64)
    d = np.full((k, N_MODEL), np.nan)
    best_d, best_c = np.full(top, np.inf), np.full(top, -1, dtype=np.int64)
    counters = np.zeros(EXACT_STATS, dtype=np.int64)
    count = _exact_kernel(
        (dist.flat, dist.offsets),
        (lflat, loff),
        (w, order),
        (lbs, lb_total, by_bound),
        _settings(library, cap, top),
        (d, best_d, best_c, counters),
    )
    dist.cells += int(counters[CELLS])
    dist.calls += 1 + len(order)
    dist.ranked_distances += int(counters[COMPUTED])
    stats["ranked"] = stats.get("ranked", 0) + int(counters[ADMITTED])
    stats["ranking_dtws"] = stats.get("ranking_dtws", 0) + int(counters[COMPUTED])
    out = []
    for local, total in zip(best_c[:count].tolist(), best_d[:count].tolist(), strict=True):
        c = int(clips[local])
        row = d[local].tolist()
        joints = {MODEL_JOINTS[j]: v for j, v in enumerate(row) if not math.isnan(v)}
        out.append(Match(c, library.clips.id(c), library.clips.text("labels", c), total, joints))
    return out


def _query_vector(library: Library, dist: _Distances) -> np.ndarray:
    o = dist.offsets
    index: ClipIndex = library.cache["index"]
    return embed(dist.every, o[:-1, None], o[1:, None], index.weights,
                 library.dtw.duration_weight, index.embedding)[0]  # fmt: skip


def _indexed(
    library: Library, dist: _Distances, w: np.ndarray, cap: float, top: int, stats: dict
) -> list[Match]:
    """The index's candidates (:mod:`mocaprec.engine.index`), ranked by the DTW."""
    index: ClipIndex = library.cache["index"]
    clips = index.candidates(_query_vector(library, dist))
    # in the library's order, as exact meets them: clips at the same distance (copies of a
    # still pose) are then exact's, the first of the library
    clips = np.sort(clips[clips >= 0])
    stats["index_candidates"] = len(clips)
    return _rank_candidates(library, dist, clips, w, cap, top, stats)


def _indexed_of(library: Library, dist: _Distances, top: int, allowed: set[str]) -> list[Match]:
    """The nearest clips of the labels ``allowed`` among :data:`RULE_CANDIDATES` times the
    index's candidates (none where none of those is of them)."""
    index: ClipIndex = library.cache["index"]
    k = RULE_CANDIDATES * index.count
    clips = index.candidates(_query_vector(library, dist), k)
    codes, names = library.label_codes()
    wanted = np.array([names[a] for a in allowed if a in names], dtype=np.int64)
    clips = np.sort(clips[(clips >= 0) & np.isin(codes[np.maximum(clips, 0)], wanted)])
    stats: dict = {}
    return _rank_candidates(library, dist, clips, weights_of(library), library.dtw.cap, top, stats)


#: the heaviest joints holding this share of the ranking weight get an upper bound
#: per admitted clip before the cascade ranks them (the rest count at the cap): the
#: light joints' bounds cost more than they tighten (0.5 to 0.99 timed alike, every
#: joint slower on short windows)
BOUNDED_SHARE = 0.8


@dataclass(frozen=True)
class _Plan:
    """What the fused kernels take of a library besides its clips, made once per library
    and model (:func:`_plan`): on short windows a query's Python is a fair share of it."""

    order: np.ndarray  #: the weighted joints, heaviest first
    n_bounded: int  #: how many of them get an upper bound before the cascade ranks
    tree: tuple | None  #: :func:`mocaprec.engine.cascade.tree_arrays`, None without a model
    taus: np.ndarray | None  #: τ_j per joint, None without a model
    depth: int  #: the tree's deepest level (0 without a model)


def _plan(library: Library) -> _Plan:
    plan = library.cache.get("plan")
    if plan is None:
        w = weights_of(library)  # the model's, as the query's: the plan cannot disagree
        order = np.array([j for j in np.argsort(-w, kind="stable") if w[j] > 0], dtype=np.int64)
        share = np.cumsum(w[order]) / max(w.sum(), 1e-300)
        model = library.model
        tree = tree_arrays(model.tree) if model else None
        plan = library.cache["plan"] = _Plan(
            order=order,
            n_bounded=int(np.searchsorted(share, BOUNDED_SHARE)) + 1,
            tree=tree,
            taus=np.asarray(model.taus, dtype=np.float64) if model else None,
            depth=int(tree[4].max()) if tree else 0,
        )
    return plan


def _cascade_fused(
    library: Library, dist: _Distances, w: np.ndarray, cap: float, top: int, stats: dict
) -> list:
    plan = _plan(library)
    assert plan.tree is not None  # query() checked: the cascade needs a tree
    lflat, loff = flat_library(library)
    best_d, best_c = np.full(top, np.inf), np.full(top, -1, dtype=np.int64)
    skipped = np.zeros(plan.depth + 1, dtype=np.int64)
    counters = np.zeros(CASCADE_STATS, dtype=np.int64)
    count = _cascade_kernel(
        (dist.flat, dist.offsets),
        (lflat, loff),
        (plan.taus, w, plan.order, plan.n_bounded),
        plan.tree,
        _settings(library, cap, top),
        (dist.d, best_d, best_c, skipped, counters),
    )
    c = counters.tolist()
    dist.cells += c[CELLS]
    dist.calls += 1
    stats["admitted"] = c[ADMITTED]
    stats["walk_cells"] = c[WALK_CELLS]
    stats["node_tests"] = c[NODE_TESTS]
    stats["node_tests_by_bound"] = c[BY_BOUND]
    stats["ranked"] = c[RANKED]  # admitted clips not passed over by their lower bound
    stats["ranking_dtws"] = c[COMPUTED]  # joint DTWs the ranking ran (abandoned ones too)
    stats["skipped_at_level"] = {str(k): v for k, v in enumerate(skipped.tolist()) if v}
    return list(zip(best_c[:count].tolist(), best_d[:count].tolist(), strict=True))


def _exact_fused(
    library: Library, dist: _Distances, w: np.ndarray, cap: float, top: int, stats: dict
) -> list:
    n = len(library)
    order = _plan(library).order
    qflat, qoff = dist.flat, dist.offsets
    lflat, loff = flat_library(library)
    lcodes, masks = _flat_codes(library)
    every = np.arange(n)
    lbs = joint_lower_bounds(
        qflat, qoff, dist.codes, lflat, loff, lcodes, masks, order, library.dtw
    )
    lb_total = (np.minimum(lbs, cap) * w).sum(axis=1)  # the kernel keeps 1e-9 slack for order
    by_bound = np.lexsort((every, lb_total)).astype(np.int64)
    best_d, best_c = np.full(top, np.inf), np.full(top, -1, dtype=np.int64)
    counters = np.zeros(EXACT_STATS, dtype=np.int64)
    count = _exact_kernel(
        (qflat, qoff),
        (lflat, loff),
        (w, order),
        (lbs, lb_total, by_bound),
        _settings(library, cap, top),
        (dist.d, best_d, best_c, counters),
    )
    dist.cells += int(counters[CELLS])
    dist.calls += 1 + len(order)
    stats["pruned_by_lower_bound"] = n - int(counters[ADMITTED])
    stats["ranking_dtws"] = int(counters[COMPUTED])
    return list(zip(best_c[:count].tolist(), best_d[:count].tolist(), strict=True))


def _cascade(
    library: Library, dist: _Distances, w: np.ndarray, cap: float, top: int, stats: dict
) -> list:
    model = library.model
    assert model is not None  # query() checked: the cascade needs a tree
    taus = np.asarray(model.taus)
    skipped: dict[int, int] = {}
    admitted: list[np.ndarray] = []
    frontier = [(model.tree, np.arange(len(library)), 0)]
    tests = 0  # every one by its DTW
    while frontier:
        node, clips, depth = frontier.pop()
        if clips.size == 0:
            continue
        if "leaf" in node:
            if node["leaf"] == "same":
                admitted.append(clips)
            else:
                skipped[depth] = skipped.get(depth, 0) + int(clips.size)
            continue
        j = MODEL_JOINTS.index(node["joint"])
        tests += int(clips.size)
        d = dist.compute(j, clips)
        similar = d <= taus[j]
        frontier.append((node["branches"]["similar"], clips[similar], depth + 1))
        frontier.append((node["branches"]["different"], clips[~similar], depth + 1))
    chosen = np.sort(np.concatenate(admitted)) if admitted else np.zeros(0, dtype=np.int64)
    stats["admitted"] = int(chosen.size)
    stats["walk_cells"] = dist.cells
    stats["node_tests"], stats["node_tests_by_bound"] = tests, 0
    stats["skipped_at_level"] = {str(k): v for k, v in sorted(skipped.items())}
    if chosen.size == 0:
        return []
    # rank the admitted clips exactly as `all` would rank them, without computing them all
    return _top_k(library, dist, w, cap, top, chosen, stats)


def _exact(
    library: Library, dist: _Distances, w: np.ndarray, cap: float, top: int, stats: dict
) -> list:
    return _top_k(library, dist, w, cap, top, np.arange(len(library)), stats)


def _top_k(
    library: Library,
    dist: _Distances,
    w: np.ndarray,
    cap: float,
    top: int,
    clips: np.ndarray,
    stats: dict,
) -> list:
    """The ``top`` of ``clips`` by ranked distance, exactly: lower bounds first, DTW abandoned
    against the current k-th best."""
    n = len(clips)
    used = [int(j) for j in np.argsort(-w) if w[j] > 0]
    lb = _joint_bounds(library, dist, used, cap, clips)
    lb_total = np.zeros(len(library))
    lb_total[clips] = (lb[np.ix_(clips, np.asarray(used))] * w[used]).sum(axis=1)
    order = clips[np.lexsort((clips, lb_total[clips]))]
    best: list[tuple[float, int]] = []  # (total, clip), sorted
    slack = 1e-9  # keep exact ties: the totals are summed in another order than the bounds
    entered = abandoned = dtws = 0
    chunk = 32
    for start in range(0, n, chunk):
        kth = best[-1][0] if len(best) >= top else np.inf
        block = order[start : start + chunk]
        if lb_total[block[0]] > kth + slack:
            break  # in lower-bound order: no later clip can enter the top-K
        block = block[lb_total[block] <= kth + slack]
        entered += int(block.size)
        partial = lb_total[block].copy()  # lower bound of each total, tightened joint by joint
        for j in used:
            kth = best[-1][0] if len(best) >= top else np.inf
            alive = partial <= kth + slack
            block, partial = block[alive], partial[alive]
            abandoned += int((~alive).sum())
            if block.size == 0:
                break
            room = (kth + slack - (partial - w[j] * lb[block, j])) / w[j]
            bounds = np.where(room >= cap, np.inf, room)
            dtws += int(np.isnan(dist.d[block, j]).sum())
            d = dist.compute(j, block, bounds)
            d = np.where(np.isnan(d), np.inf, d)
            partial = partial - w[j] * lb[block, j] + w[j] * np.minimum(d, cap)
        if block.size:
            totals = ranked(dist.d[block], w, cap)
            for c, t in zip(block, totals, strict=True):
                best.append((float(t), int(c)))
            best.sort()
            del best[top:]
    stats["pruned_by_lower_bound"] = n - entered
    stats["abandoned"] = int(abandoned)
    stats["ranked"] = entered  # not passed over by their lower bounds
    stats["ranking_dtws"] = dtws  # joint DTWs run here (abandoned ones too)
    return [(c, t) for t, c in best]


def _joint_bounds(
    library: Library, dist: _Distances, used: list[int], cap: float, clips: np.ndarray
) -> np.ndarray:
    """``(len(library), 16)``: each of ``clips``' joint distances where known, else its lower
    bound, capped (the other rows 0)."""
    codes, masks = _code_index(library)
    lb = np.zeros((len(library), N_MODEL))
    for j in used:
        known = dist.d[clips, j]
        fresh = np.isnan(known)
        bound = np.where(fresh, 0.0, np.minimum(known, cap))
        if fresh.any():
            found = lower_bounds(dist.query[j], library.scaled(j), codes[j], library.offsets[j],
                                 masks[j], clips[fresh], library.dtw)  # fmt: skip
            bound[fresh] = np.minimum(found, cap)
        lb[clips, j] = bound
    return lb


def _code_index(library: Library) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per joint: element codes (flat) and each clip's 16-bit set of codes (cached on the library)."""
    cached = library.cache.get("codes")
    if cached is None:
        codes, masks = [], []
        for j in range(N_MODEL):
            c = (
                element_codes(library.elements[j])
                if len(library.elements[j])
                else np.zeros(0, np.int64)
            )
            codes.append(c)
            o = library.offsets[j]
            m = np.zeros(len(library), dtype=np.int64)
            bits = np.left_shift(1, c)
            for k in range(len(library)):
                m[k] = np.bitwise_or.reduce(bits[o[k] : o[k + 1]]) if o[k + 1] > o[k] else 0
            masks.append(m)
        cached = library.cache["codes"] = (codes, masks)
    return cached


def _flat_codes(library: Library) -> tuple[np.ndarray, np.ndarray]:
    """The codes of :func:`mocaprec.engine.cascade.flat_library`'s rows, and the ``(16, n)`` code sets."""
    cached = library.cache.get("flat_codes")
    if cached is None:
        codes, masks = _code_index(library)
        cached = library.cache["flat_codes"] = (
            np.concatenate(codes).astype(np.int64),
            np.ascontiguousarray(np.stack(masks)),
        )
    return cached
