"""ID3 (paper §4): information gain by hand, the stopping rules, and a plain reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocaprec.engine.skeleton import MODEL_JOINTS
from mocaprec.engine.tree import (
    classify,
    depth_order,
    entropy,
    gain,
    id3,
    joint_weights,
    learn_thresholds,
    tree_size,
)

import naive


def test_entropy_and_gain_by_hand():
    y = np.array([True, True, False, False])
    assert entropy(y) == 1.0
    assert entropy(np.array([True, True, True])) == 0.0
    # a perfect split gains all; a useless one nothing
    assert gain(np.array([0, 0, 1, 1]), y) == 1.0
    assert gain(np.array([0, 1, 0, 1]), y) == 0.0
    # 3 of 4 on one side: E = 1 - 3/4 * H(1/3)
    h = -(1 / 3) * math.log2(1 / 3) - (2 / 3) * math.log2(2 / 3)
    assert gain(np.array([0, 0, 0, 1]), y) == pytest.approx(1 - 0.75 * h)


def strip(node):
    if "leaf" in node:
        return {"leaf": node["leaf"]}
    return {"joint": node["joint"], "branches": {k: strip(v) for k, v in node["branches"].items()}}


def test_stopping_rules():
    x = np.zeros((0, 16), dtype=np.int8)
    assert id3(x, np.zeros(0, dtype=bool), list(range(16)))["leaf"] == "different"  # (1) no example
    x = np.random.default_rng(0).integers(0, 2, (10, 16)).astype(np.int8)
    assert id3(x, np.ones(10, dtype=bool), list(range(16)))["leaf"] == "same"  # (2) one class
    y = np.array([True] * 6 + [False] * 4)
    assert id3(x, y, [])["leaf"] == "same"  # (3) no attribute left: the majority
    assert id3(x, ~y, [])["leaf"] == "different"


def test_learns_the_informative_joint_first():
    rng = np.random.default_rng(1)
    n = 400
    same = rng.random(n) < 0.5
    x = rng.integers(0, 2, (n, 16)).astype(np.int8)
    foot = MODEL_JOINTS.index("l_foot")
    hand = MODEL_JOINTS.index("r_hand")
    x[:, foot] = np.where(rng.random(n) < 0.9, ~same, same)  # similar (0) when same, 90 %
    x[:, hand] = np.where(rng.random(n) < 0.75, ~same, same)
    tree = id3(x, same, list(range(16)), max_depth=2)
    assert tree["joint"] == "l_foot"
    assert depth_order(tree)[:2] == ["l_foot", "r_hand"]
    assert tree_size(tree) == (3, 2)
    w = joint_weights(tree)
    assert w.sum() == pytest.approx(1.0) and w[foot] > w[hand] > 0
    assert classify(tree, {j: j in ("l_foot", "r_hand") for j in MODEL_JOINTS})


def test_equals_plain_reference_on_random_data():
    rng = np.random.default_rng(2)
    for _ in range(5):
        n, k = 60, 5
        x = rng.integers(0, 2, (n, k)).astype(np.int8)
        y = (x[:, 0] ^ (rng.random(n) < 0.2)).astype(bool)
        ours = strip(id3(x, y, list(range(k))))
        rows = [dict(enumerate(r)) for r in x.tolist()]
        ref = naive.id3(rows, y.tolist(), list(range(k)))

        def names(node):
            if "leaf" in node:
                return node
            return {
                "joint": MODEL_JOINTS[node["joint"]],
                "branches": {b: names(c) for b, c in node["branches"].items()},
            }

        assert ours == names(ref)


def test_thresholds_separate_same_from_different():
    rng = np.random.default_rng(3)
    same = rng.random(1000) < 0.5
    d = np.where(same[:, None], rng.uniform(0, 0.5, (1000, 16)), rng.uniform(0.6, 2.0, (1000, 16)))
    d[:10, 3] = np.inf
    taus = learn_thresholds(d, same)
    assert ((taus >= 0.45) & (taus < 0.65)).all(), taus


def test_simplify_keeps_every_decision_and_drops_idle_tests():
    from mocaprec.engine.tree import simplify

    rng = np.random.default_rng(4)
    n = 300
    same = rng.random(n) < 0.5
    x = rng.integers(0, 2, (n, 16)).astype(np.int8)
    x[:, 12] = np.where(rng.random(n) < 0.9, ~same, same)
    grown = id3(x, same, list(range(16)), max_depth=4)
    small = simplify(grown)
    assert tree_size(small)[0] < tree_size(grown)[0]
    for row in rng.integers(0, 2, (500, 16)):
        sim = {j: not row[k] for k, j in enumerate(MODEL_JOINTS)}
        assert classify(small, sim) == classify(grown, sim)

    # no internal node is left whose leaves all agree
    def check(node):
        if "leaf" in node:
            return {node["leaf"]}
        values = set().union(*(check(c) for c in node["branches"].values()))
        assert len(values) == 2
        return values

    check(small)


def test_pairs_never_join_two_segments_of_one_take():
    from mocaprec.engine.training import sample_pairs

    labels = ["walk"] * 6 + ["run"] * 6
    sources = [f"take{i // 3}" for i in range(12)]  # three segments per take
    pairs = sample_pairs(labels, 40, 0.5, np.random.default_rng(0), sources)
    assert len(pairs) > 10
    assert all(sources[a] != sources[b] for a, b in pairs)
    same = [labels[a] == labels[b] for a, b in pairs]
    assert any(same) and not all(same)


def test_uniform_mix_spreads_part_of_the_weight_evenly(small_library):
    from mocaprec.engine.training import TrainSettings, train

    _, lib = small_library
    plain = np.array(train(lib, TrainSettings(pairs=300)).model.weights)
    mixed = np.array(train(lib, TrainSettings(pairs=300, uniform_mix=0.5)).model.weights)
    np.testing.assert_allclose(mixed, 0.5 * plain + 0.5 / 16)
    with pytest.raises(ValueError, match="uniform_mix"):
        TrainSettings(uniform_mix=1.5)
    with pytest.raises(ValueError, match="same_recall"):
        TrainSettings(same_recall=1.5)


def test_a_joint_no_pair_matched_at_gets_a_finite_tau(small_library):
    """A joint whose D is ∞ for every training pair (too few or too unlike clips): τ 0, so
    that training and queries both call it different; no NaN, no warning."""
    import warnings

    from mocaprec.engine.training import TrainSettings, fit

    _, lib = small_library
    rng = np.random.default_rng(4)
    same = rng.random(400) < 0.4
    d = np.where(same[:, None], rng.uniform(0, 0.5, (400, 16)), rng.uniform(0.6, 2.0, (400, 16)))
    d[:, 3] = np.inf  # never matched
    d[same, 5] = np.inf  # matched, but never for a same-label pair
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = fit(d, same, lib, TrainSettings())
    taus = np.array(model.taus)
    assert np.isfinite(taus).all()
    assert taus[3] == 0.0 and taus[5] == d[:, 5][np.isfinite(d[:, 5])].max()
