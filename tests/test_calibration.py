"""Confidence as a probability: the isotonic fit, its stored form, and a trained library's use."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from test_retrieval import held_apart

from mocaprec.engine import load_clip
from mocaprec.engine.calibration import (
    KINDS,
    MIN_QUERIES,
    Calibration,
    isotonic,
    pool_adjacent_violators,
)
from mocaprec.engine.cliptable import ClipTable
from mocaprec.engine.library import TreeModel, clip_motion, clip_sequences
from mocaprec.engine.retrieval import query
from mocaprec.engine.semantics import query_rule
from mocaprec.engine.training import TrainSettings, calibration_folds, train

from conftest import DATA


def _best_monotone(raw, right) -> float:
    """The least squared error of any non-decreasing step function of the distinct raw values
    (every split into ordered blocks whose means do not decrease, by brute force)."""
    xs = sorted(set(raw))
    ys = {x: [y for v, y in zip(raw, right, strict=True) if v == x] for x in xs}
    best = np.inf
    for cuts in itertools.product([False, True], repeat=len(xs) - 1):
        blocks, cur = [], [xs[0]]
        for x, cut in zip(xs[1:], cuts, strict=True):
            if cut:
                blocks.append(cur)
                cur = []
            cur.append(x)
        blocks.append(cur)
        values = [[y for x in b for y in ys[x]] for b in blocks]
        means = [np.mean(v) for v in values]
        if all(a <= b for a, b in itertools.pairwise(means)):
            best = min(
                best,
                sum(((np.array(v) - m) ** 2).sum() for v, m in zip(values, means, strict=True)),
            )
    return float(best)


@pytest.mark.parametrize("seed", range(6))
def test_pool_adjacent_violators_is_the_least_squares_monotone_fit(seed):
    rng = np.random.default_rng(seed)
    raw = rng.choice([0.1, 0.2, 0.35, 0.5, 0.7, 0.9, 1.0], size=30)
    right = (rng.random(30) < raw).astype(float)
    ends, sums, counts = pool_adjacent_violators(raw, right)
    assert ends == sorted(ends) and sum(counts) == 30
    means = np.array(sums) / np.array(counts)
    assert all(a < b for a, b in itertools.pairwise(means))
    step = np.searchsorted(ends, raw, side="left")
    error = float(((means[step] - right) ** 2).sum())
    assert error == pytest.approx(_best_monotone(raw.tolist(), right.tolist()))
    # the stored map: the same steps, each value pulled toward a half by one query's weight
    cal_ends, values = isotonic(raw, right)
    assert list(cal_ends) == ends
    assert np.allclose(values, (np.array(sums) + 0.5) / (np.array(counts) + 1))


def test_probability_is_monotone_and_kinds_fall_back_to_the_pooled_map():
    rng = np.random.default_rng(1)
    n = 200
    raw = rng.random(n)
    right = rng.random(n) < raw
    kinds = ["agreed"] * (n - 5) + ["overruled"] * 5  # too few overruled to fit their own map
    cal = Calibration.fit(kinds, raw.tolist(), right.tolist())
    assert set(cal.steps) == {"agreed"} and MIN_QUERIES > 5
    grid = np.linspace(-0.5, 1.5, 101)
    p = [cal.probability("agreed", x) for x in grid]
    assert all(a <= b for a, b in itertools.pairwise(p)) and min(p) > 0 and max(p) < 1
    assert cal.probability("overruled", 0.4) == Calibration({}, cal.pooled, 0, 0).probability(
        "vote", 0.4
    )
    assert cal.queries == n and cal.accuracy == pytest.approx(right.mean())
    # where right answers grow with the raw share, so does the probability
    assert cal.probability("agreed", 0.05) < cal.probability("agreed", 0.95)


def test_a_calibration_is_stored_and_read_back_and_a_damaged_one_is_refused():
    raw = np.linspace(0, 1, 30)
    cal = Calibration.fit(["vote"] * 30, raw.tolist(), (raw > 0.5).tolist())
    assert len(cal.pooled[0]) == 2
    again = Calibration.from_dict(cal.to_dict())
    assert again == cal
    model = TreeModel((0.0,) * 16, {"leaf": "same"}, (1 / 16,) * 16, 1.0, 10, cal)
    assert TreeModel.from_dict(model.to_dict()) == model
    older = model.to_dict()
    del older["calibration"]  # a library built before: the vote share stays the confidence
    assert TreeModel.from_dict(older).calibration is None
    for damage, message in [
        (lambda d: d["pooled"]["values"].append(0.5), "differ in length"),
        (lambda d: d["pooled"]["ends"].reverse(), "ascending"),
        (lambda d: d["pooled"]["values"].__setitem__(0, 1.5), r"in \[0, 1\]"),
        (lambda d: d["steps"].update({"guess": d["pooled"]}), "unknown kind 'guess'"),
    ]:
        doc = cal.to_dict()
        damage(doc)
        with pytest.raises(ValueError, match=message):
            Calibration.from_dict(doc)


def test_a_trained_library_s_confidence_is_its_calibrated_separation(small_library):
    """The confidence of a query is the library's map at the query's kind and separation
    (how much nearer its label's nearest clip is than another label's); the map was fitted
    on the library's clips queried without their source file. Asked without its motion, a
    query's confidence is its vote share, which that map was not fitted on."""
    _, lib = small_library
    cal = lib.model.calibration
    assert cal is not None and 0 < cal.queries <= len(lib) and set(cal.steps) <= set(KINDS)
    assert cal.score == "separation"
    kinds = set()
    for r in held_apart():
        clip = load_clip(DATA / r["path"], lib.scheme)
        rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
        res = query(lib, clip_sequences(clip), rule=rule, motion=clip_motion(clip))
        share = res.stats.confidence
        kinds.add(share["kind"])
        if res.label == "unknown":
            assert res.confidence == 0.0
            continue
        assert 0.0 <= share["separation"] <= 1.0
        assert res.confidence == cal.probability(share["kind"], share["separation"])
        ruled = [m["distance"] for m in res.stats.rule_matches or [] if m["label"] == res.label]
        own = min([m.distance for m in res.matches if m.label == res.label] + ruled)
        rival = share["rival_distance"]
        assert rival is None or share["separation"] == pytest.approx(max(0, 1 - own / rival))
        bare = query(lib, clip_sequences(clip), rule=rule)
        if bare.label != "unknown":
            assert bare.confidence == bare.stats.confidence["vote_share"]
    assert "agreed" in kinds
    plain = train(lib.subset(range(len(lib))), TrainSettings(pairs=600, calibration_queries=0))
    assert plain.model.calibration is None


def test_the_calibration_folds_are_the_library_s_groups_where_it_names_them(small_library):
    """A library that names its clips' groups (performers) is calibrated on each group's
    clips queried against the other groups', as a new performer is queried; one that
    names none, on folds of its source files."""
    _, lib = small_library
    groups = np.array(lib.clips.column("groups"))
    assert set(groups) == {"active", "normal"}  # conftest's styles
    folds, count = calibration_folds(lib, 5, np.random.default_rng(0))
    assert count == 2
    for g in ("active", "normal"):
        assert len(set(folds[groups == g])) == 1  # a group is never split
    assert len(set(folds)) == 2
    ungrouped = dataclasses.replace(
        lib, clips=ClipTable.of([dataclasses.replace(c, group="") for c in lib.clips])
    )
    folds, count = calibration_folds(ungrouped, 5, np.random.default_rng(0))
    sources = np.array(ungrouped.clips.column("sources"))
    assert count == 5 and len(set(folds)) == 5
    for s in set(sources):
        assert len(set(folds[sources == s])) == 1
