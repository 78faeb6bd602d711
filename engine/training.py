"""Learning the tree from library clip pairs (paper §4.1) and its learning curve (§4.2, fig. 4)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from mocaprec.engine.calibration import Calibration
from mocaprec.engine.dtw import dtw_batch
from mocaprec.engine.library import Library, TreeModel
from mocaprec.engine.retrieval import default_mode, query
from mocaprec.engine.skeleton import MODEL_JOINTS, N_MODEL
from mocaprec.engine.tree import classify, gain, id3, joint_weights, learn_thresholds, simplify


@dataclass(frozen=True)
class TrainSettings:
    """How the tree is learned.

    Attributes:
        pairs: training pairs of library clips.
        same_fraction: share of pairs whose clips have the same label (the
            rest differ); a random pair would almost never share a label.
        max_depth: levels of the tree; None for the paper's ID3 with only its three
            stopping rules. On the Bandai clips (4,000 pairs) the full tree has
            about 1,200 nodes and 16 levels: the cascade then walks deep and is
            slower than a shallow tree with no better labels, so the default
            stops at 3 levels (7 joints tested at most).
        reject_quantile: the rejection distance is this quantile of the
            ranked distances of same-label training pairs.
        same_recall: None learns τ_j by information gain (the paper's
            criterion for a split); a fraction makes τ_j the distance within
            which that share of same-label pairs fall, so that "different"
            rarely skips a clip of the query's label (what a cascade needs).
            0.95 (one same-label pair in twenty beyond τ_j at each node) keeps
            the cascade's nearest clip that of ``all`` across the two capture
            sessions of the Bandai clips, where 0.8 skipped it for 4 % of the
            queries one way (``benchmarks/eval_retrieval.py --same-recall``).
        weight_mix: share of the ranking weights that comes from each joint's
            own information gain over the training pairs; the rest comes from the
            gains of the tree's splits (DESIGN). A tree learned on one capture
            session tests few joints, and ranking by those alone matched runs to
            waves across sessions; a 0.3 share of every joint's own gain raised
            cross-session accuracy (see the docs' results).
        uniform_mix: share of the ranking weights spread evenly over the 16
            joints, after ``weight_mix``. Gains favour the feet so strongly
            that hands get little weight (``mocaprec library info`` shows
            them). For 2-second windows against a library of segments, a 0.5
            share lifted the nearest clips' vote across sessions from 0.57 to
            0.63 and the label with the rules from 0.74 to 0.75 (a third of
            session A, by ``benchmarks/eval_windows.py``); for the demo
            library's 60 clips it is about even now (vote 0.64 and 0.63, label
            0.75 and 0.74), where before the root's heading was averaged it
            lifted them from 0.49 to 0.66 and from 0.66 to 0.75.
            ``library build --segment`` uses 0.5.
        calibration_queries: library clips queried (against the library without their
            source file's clips) to fit the map from vote share to probability
            (:mod:`mocaprec.engine.calibration`); 0 keeps the vote share as the confidence.
        calibration_folds: the library's groups, or without them its source files, are
            split into this many folds, each queried against the others.
        seed: random seed of the pair sampling and of the calibration's folds.
    """

    pairs: int = 4000
    same_fraction: float = 0.5
    max_depth: int | None = 3
    reject_quantile: float = 0.95
    same_recall: float | None = 0.95
    weight_mix: float = 0.3
    uniform_mix: float = 0.0
    calibration_queries: int = 600
    calibration_folds: int = 5
    seed: int = 0

    def __post_init__(self) -> None:
        if self.pairs < 2:
            raise ValueError(f"pairs must be >= 2, got {self.pairs}")
        if not 0 < self.same_fraction < 1:
            raise ValueError(f"same_fraction must be in (0, 1), got {self.same_fraction}")
        if not 0 <= self.weight_mix <= 1:
            raise ValueError(f"weight_mix must be in [0, 1], got {self.weight_mix}")
        if not 0 <= self.uniform_mix <= 1:
            raise ValueError(f"uniform_mix must be in [0, 1], got {self.uniform_mix}")
        if self.same_recall is not None and not 0 < self.same_recall <= 1:
            raise ValueError(f"same_recall must be in (0, 1] or None, got {self.same_recall}")
        if not 0 < self.reject_quantile <= 1:
            raise ValueError(f"reject_quantile must be in (0, 1], got {self.reject_quantile}")
        if self.calibration_queries < 0 or self.calibration_folds < 2:
            raise ValueError("calibration_queries must be >= 0 and calibration_folds >= 2")


def sample_pairs(
    labels: list[str],
    n: int,
    same_fraction: float,
    rng: np.random.Generator,
    sources: list[str] | None = None,
) -> np.ndarray:
    """``(n', 2)`` distinct clip pairs, about ``same_fraction`` of them with equal labels.

    With ``sources`` (a library of segments), two segments of one source clip
    are never paired: they would teach the tree what one take looks like,
    not what one content looks like across takes.
    """
    labels_arr = np.asarray(labels)
    by_label = {
        lab: np.flatnonzero(labels_arr == lab) for lab in sorted(set(labels))
    }  # no hash order
    groups = [g for g in by_label.values() if g.size >= 2]
    pairs: set[tuple[int, int]] = set()
    n_same = round(n * same_fraction) if groups else 0
    tries = 0
    while len(pairs) < n_same and tries < 20 * n:
        tries += 1
        g = groups[rng.integers(len(groups))]
        a, b = rng.choice(g, 2, replace=False)
        if sources is not None and sources[a] == sources[b]:
            continue
        pairs.add((int(min(a, b)), int(max(a, b))))
    tries = 0
    count = len(labels)
    while len(pairs) < n and tries < 20 * n:
        tries += 1
        a, b = rng.integers(count, size=2)
        if a != b and labels[a] != labels[b]:
            pairs.add((int(min(a, b)), int(max(a, b))))
    return np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)


def pair_distances(library: Library, pairs: np.ndarray) -> np.ndarray:
    """Per-joint D ``(n_pairs, 16)`` of clip pairs; one kernel call per first clip and joint."""
    out = np.empty((len(pairs), N_MODEL))
    if len(pairs) == 0:
        return out
    order = np.argsort(pairs[:, 0], kind="stable")
    firsts, starts = np.unique(pairs[order, 0], return_index=True)
    ends = np.append(starts[1:], len(order))
    for a, s, e in zip(firsts, starts, ends, strict=True):
        rows = order[s:e]
        partners = pairs[rows, 1]
        for j in range(N_MODEL):
            query = library.scaled(j)[library.offsets[j, a] : library.offsets[j, a + 1]]
            d, _ = dtw_batch(query, library.scaled(j), library.offsets[j], partners, library.dtw)
            out[rows, j] = d
    return out


def fit(
    distances: np.ndarray, same: np.ndarray, library: Library, settings: TrainSettings
) -> TreeModel:
    """τ per joint, the ID3 tree, weights and rejection distance from pair distances."""
    taus = learn_thresholds(distances, same)
    if settings.same_recall is not None and same.any():
        capped = np.where(np.isfinite(distances[same]), distances[same], np.inf)
        taus = np.quantile(capped, settings.same_recall, axis=0, method="higher")
        # where no same-label pair is finite: the joint's largest finite D, and 0 at a joint
        # no pair matched at (nothing is similar there, as learn_thresholds has it)
        largest = np.where(np.isfinite(distances), distances, -np.inf).max(axis=0)
        taus = np.where(np.isfinite(taus), taus, np.where(np.isfinite(largest), largest, 0.0))
    attributes = (distances > taus).astype(np.int8)  # 0 = similar, 1 = different
    grown = id3(attributes, same, list(range(N_MODEL)), settings.max_depth)
    weights = joint_weights(grown)  # every split's gain counts, deciding or not
    if settings.weight_mix > 0:
        own = np.array([gain(attributes[:, j], same) for j in range(N_MODEL)])
        if own.sum() > 0:
            weights = (1 - settings.weight_mix) * weights + settings.weight_mix * own / own.sum()
    if settings.uniform_mix > 0:
        weights = (1 - settings.uniform_mix) * weights + settings.uniform_mix / N_MODEL
    tree = simplify(grown)  # the same decisions with fewer DTWs in the cascade
    ranked = (np.minimum(distances, library.dtw.cap) * weights).sum(axis=1)
    same_ranked = ranked[same]
    reject = (
        float(np.quantile(same_ranked, settings.reject_quantile)) if same_ranked.size else math.inf
    )
    return TreeModel(
        tuple(float(t) for t in taus),
        tree,
        tuple(float(w) for w in weights),
        reject,
        len(same),
    )


def untrainable(library: Library) -> str | None:
    """Why no tree can be learned from the library, or None: it needs two labels, and a
    label with two clips (of two source files, for segments) to show what "same" is: a
    tree learned from different-label pairs alone says "different" to every clip."""
    by_label: dict[str, set[str]] = {}
    for c in library.clips:
        by_label.setdefault(c.label, set()).add(c.source)
    if len(by_label) < 2:
        return "all clips have one label"
    if max(len(s) for s in by_label.values()) < 2:
        return "no label has clips of two files"
    return None


def train(library: Library, settings: TrainSettings | None = None) -> Library:
    """The library with a learned model (needs :func:`untrainable` to find nothing amiss)."""
    settings = settings or TrainSettings()
    labels = library.labels
    reason = untrainable(library)
    if reason is not None:
        raise ValueError(f"no tree can be learned: {reason}")
    rng = np.random.default_rng(settings.seed)
    sources = [c.source for c in library.clips]
    pairs = sample_pairs(labels, settings.pairs, settings.same_fraction, rng, sources)
    d = pair_distances(library, pairs)
    same = np.array([labels[a] == labels[b] for a, b in pairs])
    out = library.with_model(fit(d, same, library, settings))
    if settings.calibration_queries:
        assert out.model is not None
        model = replace(out.model, calibration=calibrate(out, settings, rng))
        out = out.with_model(model)
    if library.build is None:
        return out
    return replace(out, build={**library.build, "train": asdict(settings)})  # for `library add`


def calibrate(library: Library, settings: TrainSettings, rng: np.random.Generator) -> Calibration:
    """The map from raw confidence (the separation where the library has motion features,
    else the vote share: :mod:`mocaprec.engine.calibration`) to probability, fitted on library clips
    each queried as a query is (cascade, top 5, the clip's rule label) against the library
    without the clips of its fold (:func:`calibration_folds`: of its group, where the
    library names groups, else of its source file): right where the label is the clip's
    own."""
    folds, count = calibration_folds(library, settings.calibration_folds, rng)
    picked = rng.permutation(len(library))[: settings.calibration_queries]
    kinds, raw, right = [], [], []
    score = "separation" if library.motion is not None else "vote_share"
    for f in range(count):
        asked = [int(k) for k in picked if folds[k] == f]
        rest = np.flatnonzero(folds != f)
        if not asked or len(rest) == 0:
            continue
        others = library.subset(rest.tolist()).with_model(library.model)
        mode = default_mode(others)
        for k in asked:
            seqs = [library.sequence(j, k) for j in range(N_MODEL)]
            clip = library.clips[k]
            motion = library.motion.entry(k) if library.motion is not None else None
            got = query(others, seqs, mode=mode, rule=clip.rule or None, motion=motion)
            if got.label == "unknown":
                continue  # keeps confidence 0
            share = got.stats.confidence or {}
            kinds.append(share.get("kind", "vote"))
            raw.append(share.get(score, got.confidence))
            right.append(got.label == clip.label)
    return Calibration.fit(kinds, raw, right, score)


def calibration_folds(
    library: Library, folds: int, rng: np.random.Generator
) -> tuple[np.ndarray, int]:
    """Each clip's calibration fold and how many there are: by group where two or more
    groups are named (each group a fold, up to ``folds`` groups to a fold), so that the map
    is fitted on performers its library has not seen, as a new performer is queried; else
    by source file, the files dealt into ``folds`` at random."""
    groups = library.clips.column("groups")
    keys = sorted(set(groups))
    if len([g for g in keys if g]) >= 2:
        count = min(folds, len(keys))
        fold_of = dict(zip(keys, rng.permutation(len(keys)) % count, strict=True))
        return np.array([fold_of[g] for g in groups]), count
    sources = library.clips.column("sources")
    keys = sorted(set(sources))
    fold_of = dict(zip(keys, rng.permutation(len(keys)) % folds, strict=True))
    return np.array([fold_of[s] for s in sources]), folds


def learning_curve(
    library: Library,
    sizes: list[int],
    *,
    repeats: int = 5,
    test_pairs: int = 2000,
    settings: TrainSettings | None = None,
) -> list[dict]:
    """Paper §4.2: tree accuracy on held-apart pairs vs training-set size (pairs).

    Pairs are drawn once; the test pairs never share a clip with the training pool.
    Each size is trained ``repeats`` times on random subsets of the pool.
    """
    settings = settings or TrainSettings()
    if not sizes or min(sizes) < 2 or repeats < 1 or test_pairs < 1:
        raise ValueError(
            f"a learning curve needs sizes of at least 2 pairs and repeats >= 1, got sizes "
            f"{list(sizes)} and repeats {repeats}"
        )
    reason = untrainable(library)
    if reason is not None:
        raise ValueError(f"no tree can be learned: {reason}")
    rng = np.random.default_rng(settings.seed)
    labels = library.labels
    n = len(labels)
    clips = rng.permutation(n)
    held = set(clips[: n // 3].tolist())
    pool_size = max(sizes) * 2
    sources = [c.source for c in library.clips]
    pairs = sample_pairs(labels, pool_size + test_pairs * 3, settings.same_fraction, rng, sources)
    is_test = np.array([a in held and b in held for a, b in pairs])
    is_train = np.array([a not in held and b not in held for a, b in pairs])
    test, train_pool = pairs[is_test][:test_pairs], pairs[is_train]
    if len(test) == 0 or len(train_pool) < 2:
        raise ValueError(
            f"too few clips for a learning curve: {len(test)} held-apart pairs and "
            f"{len(train_pool)} training pairs among {n} clips (a third of the clips is held apart)"
        )
    d_test, d_pool = pair_distances(library, test), pair_distances(library, train_pool)
    y_test = np.array([labels[a] == labels[b] for a, b in test])
    y_pool = np.array([labels[a] == labels[b] for a, b in train_pool])
    rows = []
    for size in sizes:
        accs = []
        for _ in range(repeats):
            pick = rng.choice(len(train_pool), size=min(size, len(train_pool)), replace=False)
            model = fit(d_pool[pick], y_pool[pick], library, settings)
            taus = np.asarray(model.taus)
            predictions = [
                classify(
                    model.tree, {MODEL_JOINTS[j]: bool(row[j] <= taus[j]) for j in range(N_MODEL)}
                )
                for row in d_test
            ]
            accs.append(float(np.mean(np.array(predictions) == y_test)))
        rows.append(
            {
                "train_pairs": int(min(size, len(train_pool))),
                "accuracy": float(np.mean(accs)),
                "std": float(np.std(accs)),
                "test_pairs": len(test),
            }
        )
    return rows
