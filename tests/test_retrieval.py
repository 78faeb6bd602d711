"""Retrieval: all, cascade and exact on a real library; exact always equals all."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mocaprec.engine import load_clip
from mocaprec.engine.library import clip_sequences
from mocaprec.engine.retrieval import UNKNOWN, Match, knn_label, query, with_rule
from mocaprec.engine.semantics import query_rule
from mocaprec.engine.training import TrainSettings, train

from conftest import DATA, manifest


def held_apart(n=12):
    """Clips of the small library's contents in a style it does not hold."""
    rows = [r for r in manifest() if r["dataset"] == "dataset-2" and r["style"] == "masculine"]
    picked = []
    for content in ("walk", "run", "raise-up-left-hand", "wave-both-hands"):
        picked += [r for r in rows if r["content"] == content][: n // 4]
    return picked


def test_exact_returns_the_top_k_of_all_every_time(small_library, data_dir):
    _, lib = small_library
    checked = 0
    for r in held_apart():
        clip = load_clip(DATA / r["path"], lib.scheme)
        for start, end in ((0, None), (10, 70), (0, 40)):
            seqs = clip_sequences(clip, start, end)
            for top in (1, 5):
                a = query(lib, seqs, top=top, mode="all")
                e = query(lib, seqs, top=top, mode="exact")
                assert [m.clip for m in e.matches] == [m.clip for m in a.matches]
                np.testing.assert_allclose(
                    [m.distance for m in e.matches], [m.distance for m in a.matches]
                )
                assert e.stats.joint_distances <= a.stats.joint_distances
                checked += 1
    assert checked == 72


def test_cascade_follows_the_tree(small_library, data_dir):
    _, lib = small_library
    right = 0
    queries = held_apart()
    for r in queries:
        seqs = clip_sequences(load_clip(DATA / r["path"], lib.scheme))
        c = query(lib, seqs, top=5, mode="cascade")
        a = query(lib, seqs, top=5, mode="all")
        s = c.stats.to_dict()
        assert s["candidates"] == len(lib)
        assert s["admitted"] + sum(s["skipped_at_level"].values()) == len(lib)
        assert s["joint_distances"] < a.stats.joint_distances == 16 * len(lib)
        # the cascade ranks what it admits by the same distance as `all`, nearest first
        full = {m.clip: m.distance for m in query(lib, seqs, top=len(lib), mode="all").matches}
        assert [m.distance for m in c.matches] == sorted(m.distance for m in c.matches)
        for m in c.matches:
            assert m.distance == pytest.approx(full[m.clip])
        right += c.label == r["content"]
    assert right >= 0.75 * len(queries)


def test_a_clip_finds_itself_first(small_library, data_dir):
    _, lib = small_library
    for c in (0, 25, 50):
        seqs = clip_sequences(load_clip(lib.clips[c].source, lib.scheme))
        for mode in ("all", "exact", "cascade"):
            res = query(lib, seqs, top=3, mode=mode)
            assert res.matches[0].clip == c and res.matches[0].distance == 0.0
            assert res.label == lib.clips[c].label and 0 < res.confidence <= 1


def test_knn_label_and_rejection():
    from mocaprec.engine.retrieval import Match

    ms = [
        Match(0, "a", "walk", 0.1, {}),
        Match(1, "b", "run", 0.2, {}),
        Match(2, "c", "walk", 0.3, {}),
    ]
    label, conf = knn_label(ms, reject=1.0)
    assert label == "walk" and 0.5 < conf < 1
    assert knn_label(ms, reject=0.05) == (UNKNOWN, 0.0)
    assert knn_label([], reject=None) == (UNKNOWN, 0.0)


def test_an_unlike_query_is_unknown(small_library):
    _, lib = small_library
    strange = [
        np.array([[1.0, 1.0, 1.0, 1.0, 3.0]] * 9) for _ in range(16)
    ]  # all bits set, 20 s each
    res = query(lib, strange, top=5, mode="all")
    assert res.label == UNKNOWN


def test_a_query_without_keyspaces_has_no_nearest_clips(small_library, data_dir):
    """Frames fewer than ε give no keyspace at all: nothing to compare, so no matches (not
    the first clips of the library at the cap)."""
    _, lib = small_library
    clip = load_clip(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz", lib.scheme)
    empty = clip_sequences(clip, 30, 32)
    assert not any(len(s) for s in empty)
    for mode in ("cascade", "exact", "all"):
        res = query(lib, empty, top=5, mode=mode, rule="unknown")
        assert res.matches == [] and res.label == UNKNOWN and res.stats.no_keyspaces
        assert res.stats.dtw_cells == 0 and res.stats.knn_label == UNKNOWN


def test_bad_queries(small_library):
    _, lib = small_library
    with pytest.raises(ValueError, match="mode"):
        query(lib, [np.zeros((1, 5))] * 16, mode="fast")
    with pytest.raises(ValueError, match="joint root, element 0: bits must be 0 or 1"):
        query(lib, [np.array([[0.5, 0, 0, 0, 0.1]])] * 16)
    bad = [np.zeros((2, 5))] * 3 + [np.array([[0, 0, 0, 0, 0.1], [0, 0, 0, 0, np.nan]])]
    with pytest.raises(ValueError, match=r"element 1: .* the duration finite"):
        query(lib, bad + [np.zeros((2, 5))] * 12)
    with pytest.raises(ValueError, match="query joint root: elements must be rows of 5 numbers"):
        query(lib, [np.zeros((2, 4))] * 16)
    with pytest.raises(ValueError, match=r"query joint neck: .* could not convert string"):
        query(lib, [np.zeros((1, 5))] * 2 + [[["a"] * 5]] + [np.zeros((1, 5))] * 13)
    with pytest.raises(ValueError, match="16 element sequences"):
        query(lib, [np.zeros((1, 5))] * 3)
    with pytest.raises(ValueError, match="learned tree"):
        query(lib.with_model(None), [np.zeros((1, 5))] * 16, mode="cascade")


def test_a_query_in_other_shapes_is_the_same_query(small_library, data_dir):
    """Sequences as nested lists (JSON), as flat rows of 5 numbers, or with an empty joint of
    shape (0,) read as the (k, 5) arrays ``clip_sequences`` makes."""
    _, lib = small_library
    clip = load_clip(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz", lib.scheme)
    seqs = clip_sequences(clip, 0, 90)
    want = query(lib, seqs, top=3, mode="cascade")
    shapes = {
        "lists": [s.tolist() for s in seqs],
        "flat": [s.ravel() for s in seqs],
    }
    for name, other in shapes.items():
        got = query(lib, other, top=3, mode="cascade")
        assert [(m.clip, m.distance) for m in got.matches] == [
            (m.clip, m.distance) for m in want.matches
        ], name
    one_empty = [np.zeros(0)] + list(seqs[1:])
    padded = [np.zeros((0, 5))] + list(seqs[1:])
    assert [m.distance for m in query(lib, one_empty, mode="all").matches] == [
        m.distance for m in query(lib, padded, mode="all").matches
    ]


def test_fused_kernels_equal_the_python_versions(small_library, data_dir):
    """One kernel call per query gives what the node-by-node Python cascade and the
    joint-by-joint Python exact search give."""
    _, lib = small_library
    for r in held_apart():
        seqs = clip_sequences(load_clip(DATA / r["path"], lib.scheme))
        for mode in ("cascade", "exact"):
            fused = query(lib, seqs, top=5, mode=mode)
            slow = query(lib, seqs, top=5, mode=mode, fused=False)
            assert [m.clip for m in fused.matches] == [m.clip for m in slow.matches], mode
            np.testing.assert_allclose(
                [m.distance for m in fused.matches], [m.distance for m in slow.matches]
            )
            assert fused.stats.kernel_calls < slow.stats.kernel_calls or mode == "exact"
        c = query(lib, seqs, top=5, mode="cascade")
        s = c.stats.to_dict()
        assert s["admitted"] + sum(s["skipped_at_level"].values()) == len(lib)
        # every clip is tested at the root, some tests are decided without a DTW; the
        # ranking computes what the walk left unknown
        assert len(lib) <= s["node_tests"] < 16 * len(lib)
        assert 0 < s["node_tests_by_bound"] <= s["node_tests"]
        assert s["walk_cells"] > 0 and (s["admitted"] == 0 or s["walk_cells"] < s["dtw_cells"])


@pytest.mark.parametrize("scale", [0.6, 0.9])
def test_the_fused_cascade_decides_node_tests_as_the_dtw_does(small_library, data_dir, scale):
    """Small τ: the straight-path bound decides fewer tests, the boundary cells' bound
    (D_j > τ_j) some, the kernel's DTW abandoned at τ the rest; the branches taken, so
    the matches, stay those of the Python cascade."""
    _, lib = small_library
    tight = lib.with_model(replace(lib.model, taus=tuple(scale * t for t in lib.model.taus)))
    admitted = tests = by_bound = ranked = dtws = 0
    for r in held_apart(8):
        seqs = clip_sequences(load_clip(DATA / r["path"], lib.scheme), 0, 90)
        fused = query(tight, seqs, top=5, mode="cascade")
        slow = query(tight, seqs, top=5, mode="cascade", fused=False)
        assert fused.stats.search["skipped_at_level"] == slow.stats.search["skipped_at_level"]
        assert fused.stats.search["node_tests"] == slow.stats.search["node_tests"]
        assert fused.stats.search["admitted"] == slow.stats.search["admitted"]
        assert [m.clip for m in fused.matches] == [m.clip for m in slow.matches]
        np.testing.assert_allclose(
            [m.distance for m in fused.matches], [m.distance for m in slow.matches]
        )
        tests += fused.stats.search["node_tests"]
        by_bound += fused.stats.search["node_tests_by_bound"]
        admitted += fused.stats.search["admitted"]
        assert fused.stats.search["ranked"] <= fused.stats.search["admitted"]
        # the reference ranks in the order of other lower bounds: its own counts, same bounds
        assert slow.stats.search["ranked"] <= slow.stats.search["admitted"]
        assert (
            slow.stats.search["ranked"]
            <= slow.stats.search["ranking_dtws"]
            <= 16 * slow.stats.search["ranked"]
        )
        ranked += fused.stats.search["ranked"]
        dtws += fused.stats.search["ranking_dtws"]
    assert 0 < by_bound < tests  # the bounds and the DTW both decided tests
    assert ranked > 0 and dtws > 0  # the ranking ran DTWs for the joints the walk left
    assert 0 < admitted < 8 * len(lib)  # both branches taken


def test_the_library_learns_which_labels_are_which_activity_from_its_own_clips(small_library):
    _, lib = small_library
    # every clip was labelled by the rules at build time
    assert all(c.rule for c in lib.clips)
    kinds = lib.rule_labels
    assert kinds["walk"] == "walk" and kinds["run"] == "run"
    assert kinds["walk-turn-left"] == "walk-turn-left"
    assert kinds["raise-up-left-hand"] == "raise-left-hand"
    assert kinds["wave-both-hands"] == "raise-both-hands"  # a wave is a raised hand to the rules
    # a library written before the rule labels were recorded knows none: nothing overrules
    old = replace(lib, clips=tuple(replace(c, rule="") for c in lib.clips), cache={})
    assert old.rule_labels == {}


def test_an_activity_the_rules_see_overrules_a_knn_label_of_another(small_library):
    _, lib = small_library
    ids = {c.label: k for k, c in enumerate(lib.clips)}

    def match(label, distance):
        k = ids[label]
        return Match(k, lib.clips[k].id, label, distance, {})

    walks = [match("walk", 0.1), match("walk", 0.2), match("run", 0.4)]
    # the rules say run: the best-voted run among the matches wins, with its vote share
    label, confidence = with_rule(lib, walks, "walk", 0.9, "run")
    assert label == "run" and 0 < confidence < 0.5
    # no run among the matches: the library's only run label
    assert with_rule(lib, walks[:2], "walk", 0.9, "run") == ("run", 0.0)
    # agreement, or nothing the rules call an activity: unchanged
    assert with_rule(lib, walks, "walk", 0.9, "walk") == ("walk", 0.9)
    assert with_rule(lib, walks, "walk", 0.9, "idle") == ("walk", 0.9)
    assert with_rule(lib, walks, "walk", 0.9, None) == ("walk", 0.9)
    waves = [match("wave-both-hands", 0.1), match("raise-up-left-hand", 0.3)]
    assert with_rule(lib, waves, "wave-both-hands", 0.8, "raise-both-hands") == (
        "wave-both-hands",
        0.8,
    )
    # one hand up to the rules: the matches' label of a raised left hand
    assert with_rule(lib, waves, "wave-both-hands", 0.8, "raise-left-hand")[0] == (
        "raise-up-left-hand"
    )
    # nothing near enough (rejected), but the rules see a run the library has a label for
    assert with_rule(lib, waves, UNKNOWN, 0.0, "run") == ("run", 0.0)
    assert with_rule(lib, waves, UNKNOWN, 0.0, "idle") == (UNKNOWN, 0.0)
    # a turn the rules see overrules a straight walk
    turning = [match("walk", 0.1), match("walk-turn-left", 0.3)]
    assert with_rule(lib, turning, "walk", 0.9, "walk-turn-left")[0] == "walk-turn-left"


def test_query_with_the_rule_label_reports_both_labels(small_library, data_dir):
    _, lib = small_library
    r = next(r for r in held_apart() if r["content"] == "run")
    clip = load_clip(DATA / r["path"], lib.scheme)
    rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
    plain = query(lib, clip_sequences(clip), top=5)
    ruled = query(lib, clip_sequences(clip), top=5, rule=rule)
    assert [m.clip for m in ruled.matches] == [m.clip for m in plain.matches]
    assert ruled.stats.knn_label == plain.label and ruled.stats.rule == rule
    expected, _ = with_rule(lib, plain.matches, plain.label, plain.confidence, rule)
    assert ruled.label == expected
    assert "knn_label" not in plain.stats.to_dict()


@pytest.mark.parametrize(
    ("content", "joints", "column", "lacks"),
    [
        ("raise-up-left-hand", ("l_hand", "r_hand"), 2, "raised hand"),
        ("wave-both-hands", ("l_hand", "r_hand"), 2, "raised hand"),
        ("walk", ("root",), 0, "forward motion"),
        ("run", ("root",), 0, "forward motion"),
    ],
)
def test_a_label_needs_what_makes_its_activity(
    small_library, data_dir, content, joints, column, lacks
):
    """A raise (a wave is one to the rules) needs a hand above its shoulder, a gait the root
    moving forward: the same query with those bits cleared, whose nearest clips are still
    of its activity, says unknown unless the rules see the activity; as captured, its label."""
    from mocaprec.engine.retrieval import NEEDS
    from mocaprec.engine.skeleton import MODEL_INDEX

    _, lib = small_library
    r = next(r for r in held_apart() if r["content"] == content)
    clip = load_clip(DATA / r["path"], lib.scheme)
    seqs = clip_sequences(clip)
    rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
    plain = query(lib, seqs, top=5, rule=rule)
    kind = lib.rule_labels[plain.label]
    assert NEEDS[kind].what == lacks and "lacks" not in plain.stats.to_dict()
    cleared = [s.copy() for s in seqs]
    for j in joints:
        cleared[MODEL_INDEX[j]][:, column] = 0.0  # never high (hands), never forward (root)
    res = query(lib, cleared, top=5, rule="idle")
    assert lib.rule_labels[res.stats.knn_label] in NEEDS[kind].kinds  # nearest: still of it
    assert res.label == UNKNOWN and res.confidence == 0.0 and res.stats.lacks == lacks
    assert query(lib, cleared, top=5).label == res.stats.knn_label  # the vote alone
    # the rules seeing the activity themselves (a run by its cadence, in place) stand
    seen = query(lib, cleared, top=5, rule=kind)
    assert seen.label != UNKNOWN and "lacks" not in seen.stats.to_dict()


def test_the_rules_search_the_clips_of_their_activity_when_no_match_is_one(small_library, data_dir):
    """A run queried as if the rules saw a raised left hand: none of the nearest clips is
    one, so the nearest clips of that activity decide, found exactly among only them."""
    _, lib = small_library
    r = next(r for r in held_apart() if r["content"] == "run")
    seqs = clip_sequences(load_clip(DATA / r["path"], lib.scheme))
    allowed = {lab for lab, kind in lib.rule_labels.items() if kind == "raise-left-hand"}
    mine = [k for k, c in enumerate(lib.clips) if c.label in allowed]
    for mode in ("cascade", "exact", "all"):
        plain = query(lib, seqs, top=3, mode=mode)
        assert not any(m.label in allowed for m in plain.matches)
        ruled = query(lib, seqs, top=3, mode=mode, rule="raise-left-hand")
        assert [m.clip for m in ruled.matches] == [m.clip for m in plain.matches]
        near = ruled.stats.rule_matches
        assert near and all(m["label"] in allowed for m in near)
        ref = query(lib.subset(mine).with_model(lib.model), seqs, top=3, mode="all")
        assert [m["clip"] for m in near] == [m.id for m in ref.matches]
        both = votes_of(near + [{"label": m.label, "distance": m.distance} for m in plain.matches])
        best = max((v, lab) for lab, v in both.items() if lab in allowed)
        assert ruled.label == best[1]
        share = ruled.stats.confidence
        assert share["kind"] == "overruled"
        assert share["vote_share"] == pytest.approx(best[0] / sum(both.values()))
        # asked without motion: the vote share itself (the library's map is of separations)
        assert lib.model.calibration.score == "separation"
        assert ruled.confidence == share["vote_share"]
        assert share["vote_share"] < 0.5  # the runs were much nearer
        assert ruled.stats.dtw_cells > plain.stats.dtw_cells
    # where a match is of the rules' activity, no second search
    assert "rule_matches" not in query(lib, seqs, top=3, rule="run").stats.to_dict()


def votes_of(matches: list[dict]) -> dict:
    out: dict = {}
    for m in matches:
        out[m["label"]] = out.get(m["label"], 0.0) + 1.0 / (m["distance"] + 1e-3)
    return out


def test_two_models_of_one_library_do_not_share_the_cascade_tree(small_library, data_dir):
    """A model trained from a library that already ran cascades gets its own tree arrays."""
    _, lib = small_library
    r = held_apart()[0]
    seqs = clip_sequences(load_clip(DATA / r["path"], lib.scheme))
    query(lib, seqs, mode="cascade")  # fills the first model's cached tree arrays
    other = train(lib, TrainSettings(pairs=600, max_depth=1, same_recall=0.5))
    assert other.model.tree != lib.model.tree
    fresh = other.subset(range(len(other))).with_model(other.model)  # nothing cached
    got, want = query(other, seqs, mode="cascade"), query(fresh, seqs, mode="cascade")
    assert [m.clip for m in got.matches] == [m.clip for m in want.matches]
    assert got.stats.search["skipped_at_level"] == want.stats.search["skipped_at_level"]
    assert (
        query(lib, seqs, mode="cascade").stats.search["skipped_at_level"]
        != want.stats.search["skipped_at_level"]
    )


def test_a_query_is_its_nearest_clips_then_the_label_decided_over_them(small_library):
    """query() in two named steps: the search (nearest) and the label (decide), each
    callable alone with the same answer."""
    from mocaprec.engine.retrieval import QueryStats, _Distances, decide, nearest

    _, lib = small_library
    for r in held_apart():
        clip = load_clip(DATA / r["path"], lib.scheme)
        seqs = clip_sequences(clip)
        rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
        whole = query(lib, seqs, rule=rule)
        dist, stats = _Distances(lib, seqs), QueryStats("cascade", len(lib))
        matches = nearest(lib, dist, 5, "cascade", True, stats.search)
        label, confidence, _ = decide(lib, matches, dist, seqs, 5, "cascade", rule, None, stats)
        assert matches == whole.matches
        assert (label, confidence) == (whole.label, whole.confidence)
        assert stats.knn_label == whole.stats.knn_label


def test_the_stats_document_keeps_its_keys(small_library):
    """The typed stats give the query documents' ``stats`` as before: the common counts,
    the search's own (flat beside them), the rules' reasons where they gave any."""
    _, lib = small_library
    clip = load_clip(DATA / held_apart(4)[0]["path"], lib.scheme)
    rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
    doc = query(lib, clip_sequences(clip), rule=rule).stats.to_dict()
    assert list(doc)[:2] == ["mode", "candidates"] and list(doc)[-4:] == [
        "dtw_cells", "joint_distances", "kernel_calls", "seconds"
    ]  # fmt: skip
    assert {"admitted", "walk_cells", "node_tests", "ranked", "skipped_at_level"} <= set(doc)
    assert doc["knn_label"] and doc["rule"] == rule and doc["confidence"]["kind"] in (
        "vote", "agreed", "overruled"
    )  # fmt: skip
    plain = query(lib, clip_sequences(clip), mode="exact").stats.to_dict()
    assert "knn_label" not in plain and "pruned_by_lower_bound" in plain
