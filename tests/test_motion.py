"""The motion stage: features relative to the body, the compiled DTW against a plain one,
the re-rank's exact mode against an exhaustive search, and the library's format 4."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocaprec.cli.demo import demo_library_path
from mocaprec.engine import shifts
from mocaprec.engine.arrayfile import read_arrays, write_arrays
from mocaprec.engine.clip import clip_features, load_clip
from mocaprec.engine.errors import LibraryError
from mocaprec.engine.library import (
    clip_motion,
    clip_sequences,
    load_library,
    motion_hint,
    save_library,
)
from mocaprec.engine.motion import (
    N_DIMS,
    MotionTable,
    motion_distance,
    motion_distances,
    stored_motion,
)
from mocaprec.engine.retrieval import query
from mocaprec.engine.samples import sample_path

import naive


def random_stored(rng: np.random.Generator, frames: int) -> np.ndarray:
    walk = np.cumsum(rng.integers(-6, 7, size=(frames, N_DIMS)), axis=0)
    return np.clip(walk, -127, 127).astype(np.int8)


def test_the_compiled_distance_is_the_plain_one_and_a_bound_only_abandons_what_is_past_it():
    rng = np.random.default_rng(3)
    entries = [random_stored(rng, n) for n in (20, 17, 26, 9, 40, 1)]
    table = MotionTable.of(entries)
    query_ = random_stored(rng, 21)
    got = motion_distances(query_, table, np.arange(len(entries)))
    want = [naive.motion_distance(query_, e) for e in entries]
    np.testing.assert_allclose(got, want, rtol=1e-9)
    bound = float(np.median(want))
    bounded = motion_distances(query_, table, np.arange(len(entries)), np.full(6, bound))
    for g, w in zip(bounded, want, strict=True):
        assert g == pytest.approx(w) if w <= bound else (g == math.inf or g == pytest.approx(w))
    assert motion_distance(query_, query_) == 0.0


@pytest.fixture(scope="module")
def walk():
    return load_clip(sample_path("walk"))


def test_features_are_the_same_wherever_the_performer_stands_faces_or_how_tall(walk):
    """Moved, turned about up and scaled as a whole, a take has the same features: they are
    about the root, in the body's own heading, in leg lengths."""
    p = walk.model_positions
    up = np.asarray(walk.body.up)
    angle = 0.7
    # a rotation about the up axis (Rodrigues), a shift, twice the size
    k = np.array([[0, -up[2], up[1]], [up[2], 0, -up[0]], [-up[1], up[0], 0]])
    turn = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)
    moved = 2.0 * (p @ turn.T) + np.array([3.0, 0.0, -5.0])
    a = stored_motion(p, walk.body.up, walk.body.scale, walk.body.fps)
    b = stored_motion(moved, walk.body.up, 2.0 * walk.body.scale, walk.body.fps)
    assert a.shape == b.shape and a.shape[1] == N_DIMS
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 1  # one int8 step of rounding


def test_the_features_travel_forward_on_a_walk_and_keep_still_on_a_raise(walk):
    moving = stored_motion(walk.model_positions, walk.body.up, walk.body.scale, walk.body.fps)
    raise_ = load_clip(sample_path("raise-left-hand"))
    still = clip_motion(raise_)
    forward = 48  # the first travel column: leg lengths a second forward, in 1/16 steps
    assert np.median(moving[:, forward]) > 8  # a walk: over half a leg length a second
    assert np.abs(np.median(still[:, forward])) <= 2


@pytest.fixture(scope="module")
def demo():
    return load_library(demo_library_path())


def test_exact_reranks_to_what_every_entry_ranked_gives(demo):
    """``exact`` abandons DTWs past the k-th best, ``all`` runs every one: the same top-K."""
    assert demo.motion is not None and len(demo.motion) == len(demo)
    for name in ("walk", "run-2", "raise-left-hand", "wave-both-hands"):
        clip = load_clip(sample_path(name), demo.scheme)
        for first in (0, 30):
            seqs = clip_sequences(clip, first, first + 60)
            motion = clip_motion(clip, first, first + 60)
            exact = query(demo, seqs, top=5, mode="exact", motion=motion)
            every = query(demo, seqs, top=5, mode="all", motion=motion)
            assert [m.clip for m in exact.matches] == [m.clip for m in every.matches]
            assert [m.distance for m in exact.matches] == [m.distance for m in every.matches]
            assert every.stats.search["motion_dtws"] == len(demo)
            assert exact.stats.search["motion_dtws"] <= len(demo)


def test_a_small_raise_of_one_hand_is_that_hand_among_the_nearest_clips(demo):
    """The left hand raised at 0.6 of its amplitude (peaking below the shoulder): the codes
    barely see it; the motion stage ranks left-hand raises nearest."""
    clip = load_clip(sample_path("raise-left-hand"), demo.scheme)
    small = clip_features(shifts.shift_clip(clip, "gestures-0.6"), demo.scheme)
    got = query(demo, clip_sequences(small), top=5, mode="cascade", motion=clip_motion(small))
    assert got.matches[0].label == "raise-up-left-hand"
    assert got.stats.search["reranked"] >= 5


def test_a_library_keeps_its_motion_through_save_and_load_and_a_format_3_one_says_rebuild(
    demo, tmp_path
):
    part = demo.subset(range(40)).with_model(demo.model)
    back = load_library(save_library(part, tmp_path / "part.lib"))
    assert back.motion is not None
    np.testing.assert_array_equal(back.motion.frames, demo.motion.take(np.arange(40)).frames)
    path = save_library(demo, tmp_path / "a.lib")
    assert motion_hint(back) is None
    # the same file as format 3 wrote it: no motion arrays, no motion in the header
    header, arrays = read_arrays(path)
    old = {k: np.asarray(v) for k, v in arrays.items() if not k.startswith("motion")}
    with open(tmp_path / "old.lib", "wb") as fh:
        write_arrays(fh, {**header, "version": 3, "motion": None}, old)
    older = load_library(tmp_path / "old.lib")
    assert older.motion is None
    assert "rebuild it with `mocaprec library build`" in (motion_hint(older) or "")
    clip = load_clip(sample_path("run-2"), older.scheme)
    got = query(older, clip_sequences(clip, 0, 60), motion=clip_motion(clip, 0, 60))
    assert got.label == "run" and got.matches[0].code_distance is None  # the codes alone
    # motion starts that do not cover the rows: one line naming the file
    bad = dict(arrays)
    starts = np.asarray(arrays["motion_starts"]).copy()
    starts[-1] += 7
    bad["motion_starts"] = starts
    with open(tmp_path / "bad.lib", "wb") as fh:
        write_arrays(fh, header, {k: np.asarray(v) for k, v in bad.items()})
    with pytest.raises(LibraryError, match=r"bad\.lib: corrupt library: motion_starts"):
        load_library(tmp_path / "bad.lib")


def test_a_query_motion_of_the_wrong_kind_is_refused_saying_what_it_must_be(demo):
    clip = load_clip(sample_path("run-2"), demo.scheme)
    with pytest.raises(ValueError, match="int8 rows of 51"):
        query(demo, clip_sequences(clip), motion=np.zeros((10, 48), np.float32))
