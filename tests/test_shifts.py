"""The synthetic shifts of mocaprec.engine.shifts, and the raise that stops below the shoulder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mocaprec.engine import shifts
from mocaprec.engine.clip import clip_features, load_clip
from mocaprec.engine.keypoints import MODEL_PARENTS, model_bvh
from mocaprec.engine.library import build_library, clip_sequences
from mocaprec.engine.retrieval import query
from mocaprec.engine.samples import sample_path
from mocaprec.engine.semantics import HAND_RISE, clip_label, hand_rises, query_rule
from mocaprec.engine.skeleton import MODEL_INDEX
from mocaprec.engine.training import TrainSettings, train

from conftest import DATA, clips, manifest


@pytest.fixture(scope="module")
def raise_clip():
    return load_clip(sample_path("raise-left-hand"))


def bones(model: np.ndarray) -> np.ndarray:
    parents = np.asarray(MODEL_PARENTS)
    kids = [j for j, p in enumerate(MODEL_PARENTS) if p >= 0]
    return np.linalg.norm(model[:, kids] - model[:, parents[kids]], axis=-1)


def test_smaller_gestures_keep_the_bones_and_scale_the_angle(raise_clip):
    m = raise_clip.model_positions
    assert np.allclose(shifts.smaller_gestures(m, 1.0), m)
    frozen = shifts.smaller_gestures(m, 0.0)
    hand = MODEL_INDEX["l_hand"]
    rel = frozen[:, hand] - frozen[:, MODEL_INDEX["l_elbow"]]
    assert np.allclose(rel, rel[0], atol=1e-6 * raise_clip.body.scale)  # the first pose held
    half = shifts.smaller_gestures(m, 0.6)
    assert np.allclose(bones(half), bones(m))
    up = np.asarray(raise_clip.body.up)
    height = (m[:, hand] - m[:, MODEL_INDEX["l_shoulder"]]) @ up
    lower = (half[:, hand] - half[:, MODEL_INDEX["l_shoulder"]]) @ up
    assert height.max() > 0 > lower.max()  # the raise now stops below the shoulder


def test_mirror_body_and_rate_shifts(raise_clip):
    m, up, fps = raise_clip.model_positions, np.asarray(raise_clip.body.up), raise_clip.body.fps
    assert np.allclose(shifts.mirrored(shifts.mirrored(m, up), up), m)
    assert shifts.mirrored_label("raise-up-left-hand") == "raise-up-right-hand"
    assert shifts.mirrored_label("walk-turn-right") == "walk-turn-left"
    assert shifts.mirrored_label("walk") == "walk"
    big = shifts.body_proportions(m, up, arms=1.15, legs=0.85)
    ratio = bones(big) / bones(m)
    kids = [j for j, p in enumerate(MODEL_PARENTS) if p >= 0]
    for k, j in enumerate(kids):
        name = next(n for n, i in MODEL_INDEX.items() if i == j)
        want = (
            1.15 if name[2:] in ("elbow", "hand") else 0.85 if name[2:] in ("knee", "foot") else 1
        )
        assert np.allclose(ratio[:, k], want), name
    fast = shifts.resampled(m, fps, 120.0)
    assert len(fast) == pytest.approx(len(m) * 4, abs=4)
    assert np.allclose(fast[::4][: len(m)], m[: len(fast[::4])], atol=1e-9)


def test_shifted_clips_read_back_as_their_labels(raise_clip):
    m, up, fps = raise_clip.model_positions, np.asarray(raise_clip.body.up), raise_clip.body.fps

    def label(model, rate=fps, cmu=False):
        c = clip_features(shifts.as_motion(model, rate, "shifted", cmu=cmu))
        return clip_label(c.codes, c.body.fps, c.keyspaces.min_frames)

    assert label(m) == "raise-left-hand"
    assert label(shifts.mirrored(m, up)) == "raise-right-hand"
    assert label(shifts.resampled(m, fps, 120.0), 120.0, cmu=True) == "raise-left-hand"
    assert label(m, shifts.tempo(fps, 1.4)) == "raise-left-hand"
    assert "LeftForeArm" in shifts.cmu_named(model_bvh(m[:2], fps))


def test_a_raise_below_the_shoulder_has_risen(raise_clip):
    """The rule of a raise needs the hand above its shoulder; the evidence that a nearest
    raise label needs does not, where the query's frames are known."""
    m, up, scale = raise_clip.model_positions, raise_clip.body.up, raise_clip.body.scale
    left, right = hand_rises(m, up, scale)
    assert left > 0.7 and right < HAND_RISE  # the left hand was raised
    assert hand_rises(shifts.smaller_gestures(m, 0.6), up, scale)[0] >= HAND_RISE
    walk = load_clip(sample_path("walk"))
    assert max(hand_rises(walk.model_positions, walk.body.up, walk.body.scale)) < HAND_RISE
    assert hand_rises(m[:1], up, scale) == (0.0, 0.0)


def test_the_rise_keeps_a_lower_raise_labelled(small_library):
    """A raise made 0.6 as wide stops below the shoulder: the nearest clips still say raise;
    without the rise the query lacks a raised hand and is unknown (the issue's group Y)."""
    _, lib = small_library
    rescued = 0
    for path in clips("raise-up-left-hand", style="normal", n=12)[6:]:  # not in the library
        c = load_clip(path)
        model = shifts.smaller_gestures(c.model_positions, 0.6)
        q = clip_features(shifts.as_motion(model, c.body.fps, str(path)), lib.scheme)
        rule = query_rule(q.codes, q.body.fps, q.keyspaces.min_frames)
        seqs = clip_sequences(q)
        before = query(lib, seqs, rule=rule)
        rise = hand_rises(q.model_positions, q.body.up, q.body.scale)
        after = query(lib, seqs, rule=rule, hand_rises=rise)
        if before.stats.lacks == "raised hand":
            assert after.label == before.stats.knn_label != "unknown"
            rescued += 1
        else:
            assert after.label == before.label
    assert rescued >= 3


def test_one_hand_above_its_shoulder_does_not_overrule_both_risen():
    """Both hands raised, the left stopping below its shoulder: the rules see the right hand
    raised; where both rose, they no longer overrule nearest clips that raise both."""
    items = [
        (p, c)
        for c in ("raise-up-both-hands", "raise-up-left-hand", "raise-up-right-hand", "walk")
        for p in clips(c, style="normal", n=6)
    ]
    lib = train(build_library(items), TrainSettings(pairs=600))
    lib = lib.with_model(dataclasses.replace(lib.model, reject=None))  # every query voted on
    right_arm = [MODEL_INDEX[j] for j in ("r_elbow", "r_hand")]
    seen = 0
    for path in clips("raise-up-both-hands", style="masculine", n=12):
        c = load_clip(path)
        for amplitude in (0.7, 0.6, 0.55, 0.5):
            model = shifts.smaller_gestures(c.model_positions, amplitude)
            model[:, right_arm] = c.model_positions[:, right_arm]  # the right arm as it was
            q = clip_features(shifts.as_motion(model, c.body.fps, str(path)), lib.scheme)
            rule = query_rule(q.codes, q.body.fps, q.keyspaces.min_frames)
            rises = hand_rises(q.model_positions, q.body.up, q.body.scale)
            res = query(lib, clip_sequences(q), mode="exact", rule=rule, hand_rises=rises)
            if rule != "raise-right-hand" or res.stats.knn_label != "raise-up-both-hands":
                continue
            if min(rises) < HAND_RISE:  # the left hand barely rose: the rules' one hand
                assert res.label == "raise-up-right-hand"
                continue
            assert res.label == "raise-up-both-hands"
            alone = query(
                lib, clip_sequences(q), mode="exact", rule=rule, hand_rises=(0.0, rises[1])
            )
            assert alone.label == "raise-up-right-hand"  # the left hand's rise decides
            seen += 1
    assert seen >= 2


def test_a_live_window_rises_as_its_frames_do_offline():
    """The hands' rise a window query carries (made in the worker) is that of the same frames
    read from the file."""
    from mocaprec.engine.session import Session, WindowQuery

    rows = [r for r in manifest() if r["content"].startswith("wave") and int(r["frames"]) > 150]
    clip = load_clip(DATA / rows[0]["path"])
    frames = clip.model_positions * 0.01  # metres, as the wire sends them
    s = Session("p")
    windows = [o for i, f in enumerate(frames) for o in s.push(i / 30, i, f)]
    windows = [w for w in windows if isinstance(w, WindowQuery)]
    assert windows
    for w in windows:
        offline = hand_rises(
            clip.model_positions[w.first_frame : w.last_frame + 1],
            clip.body.up,
            clip.body.scale,
        )
        assert w.hand_rises() == pytest.approx(offline, rel=0.02)


def test_augmented_copies_keep_the_motion_and_say_when_they_are_mirrored(raise_clip):
    """The scale data's copies: each draws its own tempo, bone lengths, amplitude and jitter
    within :data:`shifts.AUGMENT`, the same for the same seed; a mirrored copy raises the
    other hand, and the rules read each copy's raise as the raise its label says."""
    from mocaprec.engine.features import BodyParams, space_codes
    from mocaprec.engine.shifts import AUGMENT, augmented, mirrored_label

    fps, scale = raise_clip.body.fps, raise_clip.body.scale
    seen = set()
    for seed in range(12):
        model, new_fps, leg, mirror = augmented(raise_clip, np.random.default_rng(seed))
        again = augmented(raise_clip, np.random.default_rng(seed))
        np.testing.assert_array_equal(model, again[0])
        lo, hi = AUGMENT["tempo"]
        assert lo * fps <= new_fps <= hi * fps and model.shape == raise_clip.model_positions.shape
        assert AUGMENT["legs"][0] * scale <= leg <= AUGMENT["legs"][1] * scale
        codes = space_codes(model, BodyParams(raise_clip.body.up, leg, new_fps))
        label = mirrored_label("raise-left-hand") if mirror else "raise-left-hand"
        rule = query_rule(codes, new_fps, raise_clip.scheme.noise_frames(new_fps))
        assert rule == label, (seed, mirror)
        seen.add(mirror)
    assert seen == {True, False}
