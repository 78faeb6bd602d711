"""Semantic rules (paper §3.4) on real clips, and the online labeler's hysteresis."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from mocaprec.engine import load_clip
from mocaprec.engine.samples import sample_path
from mocaprec.engine.semantics import (
    RuleSettings,
    SemanticLabeler,
    clip_label,
    evaluate,
    label_timeline,
    query_rule,
)

from conftest import DATA, manifest


def label_of(path):
    c = load_clip(path)
    return clip_label(c.codes, c.body.fps, c.keyspaces.min_frames)


@pytest.mark.parametrize(
    ("content", "want"),
    [("walk", "walk"), ("run", "run"), ("walk-turn-left", "walk-turn-left"),
     ("walk-turn-right", "walk-turn-right"), ("raise-up-left-hand", "raise-left-hand"),
     ("raise-up-right-hand", "raise-right-hand"), ("wave-both-hands", "raise-both-hands")],
)  # fmt: skip
def test_rules_label_real_clips(content, want, data_dir):
    rows = [r for r in manifest() if r["dataset"] == "dataset-2" and r["content"] == content][::9][
        :12
    ]
    got = [label_of(DATA / r["path"]) for r in rows]
    assert np.mean([g == want for g in got]) >= 0.8, got


def test_walk_measures_mean_what_they_say(data_dir):
    c = load_clip(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz")
    label, conf, m = evaluate(c.codes[120:180], 30.0, 3, RuleSettings())
    assert label == "walk" and conf > 0.5
    assert min(m["alternations"]) >= 2 and m["anti_phase"] > 0.5 and m["forward"] > 0.9
    assert 0.8 < m["cadence"] < 2.2  # front-bit changes per second and foot
    r = load_clip(DATA / "dataset-2" / "dataset-2_run_normal_001.bvh.gz")
    assert evaluate(r.codes[-60:], 30.0, 3, RuleSettings())[0] == "run"


def test_standing_still_is_idle():
    codes = np.zeros((90, 16), dtype=np.uint8)
    codes[:, 12] = 4  # left foot left of the root, right foot not: no steps
    assert evaluate(codes, 30.0, 3, RuleSettings())[0] == "idle"


def test_walking_backwards_is_not_idle(data_dir):
    """Steps while the root never moves forward: the rules have no label, and a clip that
    is mostly that is unknown, not idle for the moments the walker stands at its ends."""
    rows = [r for r in manifest() if r["dataset"] == "dataset-1" and r["content"] == "walk-back"]
    c = load_clip(DATA / rows[0]["path"])
    fps, m = c.body.fps, c.keyspaces.min_frames
    label, _, measures = evaluate(
        c.codes[len(c.codes) // 2 :][: int(2 * fps)], fps, m, RuleSettings()
    )
    assert label == "unknown" and min(measures["alternations"]) >= 2 and measures["forward"] == 0
    assert [label_of(DATA / r["path"]) for r in rows[:4]] == ["unknown"] * 4
    # a clip that mostly stands is idle still
    codes = np.zeros((300, 16), dtype=np.uint8)
    codes[:, 12] = 4
    assert clip_label(codes, 30.0, 3) == "idle"


def test_hysteresis_holds_a_label_for_the_dwell():
    labeler = SemanticLabeler(30.0, 3, RuleSettings(window=1.0, dwell=0.5))
    still = np.zeros(16, dtype=np.uint8)
    changes = [labeler.push(still) for _ in range(30)]
    assert changes[0] == ("idle", 1.0) and all(c is None for c in changes[1:])
    raised = still.copy()
    raised[6] = 2  # the left hand high
    out = [labeler.push(raised) for _ in range(45)]
    first = next(i for i, c in enumerate(out) if c)
    # high for 0.5 s makes the window's label raise-left-hand; it must then hold 0.5 s more
    assert out[first][0] == "raise-left-hand" and first >= 0.5 * 30 + 0.5 * 30 - 2
    assert labeler.label == "raise-left-hand"


def test_timeline_of_a_sample():
    from mocaprec.engine.samples import sample_path

    c = load_clip(sample_path("walk"))
    timeline = label_timeline(c.codes, 30.0, 3)
    assert timeline[0][1] in ("idle", "unknown") and timeline[-1][1] == "walk"
    assert all(a[0] < b[0] for a, b in itertools.pairwise(timeline))


def test_no_frames_is_unknown():
    empty = np.zeros((0, 16), dtype=np.uint8)
    assert clip_label(empty, 30.0, 3) == "unknown"
    assert label_timeline(empty, 30.0, 3) == []


def test_compiled_ring_measures_equal_the_numpy_measures():
    """The labeler's one-pass kernel over its ring against the plain numpy form."""
    from mocaprec.engine.semantics import _COLUMNS, _ring_measures, window_measures

    rng = np.random.default_rng(4)
    walk = load_clip(sample_path("walk")).codes
    cases = [rng.integers(0, 16, size=(n, 16)).astype(np.uint8) for n in (1, 2, 7, 60)]
    cases += [np.repeat(rng.integers(0, 16, size=(12, 16)), 5, axis=0).astype(np.uint8)]
    cases += [walk[s : s + 60] for s in (0, 37, 200)]
    for codes in cases:
        n = len(codes)
        for start in {0, n // 3, n - 1}:
            ring = np.roll(codes, start, axis=0)  # frame i sits at row (start + i) % n
            scratch = np.zeros((4, n), dtype=np.uint8)
            for min_frames in (1, 3):
                got = _ring_measures(ring, start, n, min_frames, _COLUMNS, scratch)
                want = window_measures(codes, min_frames)
                assert np.allclose(got, want), (n, start, min_frames)


def test_query_rule_is_one_window_or_the_clip_label(data_dir):
    """A window up to the rules' 2 s gets the compiled one-pass evaluation, which equals the
    plain numpy one; a longer stretch gets the clip label."""
    rules = RuleSettings()
    checked = 0
    for content in ("walk", "run", "walk-turn-right", "raise-up-left-hand"):
        r = next(r for r in manifest() if r["dataset"] == "dataset-2" and r["content"] == content)
        c = load_clip(DATA / r["path"])
        fps, k = c.body.fps, c.keyspaces.min_frames
        for start in range(0, len(c.codes) - 60, 15):
            window = c.codes[start : start + 60]
            assert query_rule(window, fps, k) == evaluate(window, fps, k, rules)[0]
            checked += 1
        assert query_rule(c.codes, fps, k) == clip_label(c.codes, fps, k)
    assert checked >= 16
    assert query_rule(np.zeros((0, 16), np.uint8), 30.0, 3) == "unknown"
