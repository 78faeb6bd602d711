"""Keyspaces, space speed and noise: by hand, against plain Python, and online equals batch."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mocaprec.engine.keyspaces import (
    absorb,
    absorbed_packed,
    joint_keyspaces,
    keyspaces,
    noise,
    runs,
)
from mocaprec.engine.online import RunTracker
from mocaprec.engine.skeleton import MODEL_JOINTS

import naive


def test_runs_by_hand():
    r = runs(np.array([5, 5, 5, 1, 5, 5, 9, 9, 9, 9]))
    assert r.tolist() == [[5, 0, 3], [1, 3, 1], [5, 4, 2], [9, 6, 4]]
    assert runs(np.array([], dtype=np.uint8)).shape == (0, 3)


def test_noise_and_absorption_by_hand():
    codes = np.array([5, 5, 5, 1, 5, 5, 9, 9, 9, 9, 2])
    ks = joint_keyspaces(codes, min_frames=2, final=True)
    # the 1-frame run of 1 is noise; so is the trailing 2 once the clip is complete
    assert ks.noise.tolist() == [[1, 3, 1], [2, 10, 1]]
    # 5 (3 frames) + noise + 5 (2 frames) merge into one keyspace of 6 frames
    assert ks.absorbed.tolist() == [[5, 0, 6], [9, 6, 5]]
    frames, seconds = ks.speed(30.0)
    assert frames.tolist() == [3, 1, 2, 4, 1]
    np.testing.assert_allclose(seconds, np.array([3, 1, 2, 4, 1]) / 30)
    # on a live prefix the trailing short run is pending, not noise
    assert joint_keyspaces(codes, 2, final=False).noise.tolist() == [[1, 3, 1]]
    # noise before the first keyspace goes to it
    assert absorb(runs(np.array([3, 7, 7, 7])), 4, 2).tolist() == [[7, 0, 4]]
    # nothing lasts: no keyspace yet
    assert absorb(runs(np.array([1, 2, 3])), 3, 2).shape == (0, 3)


def test_min_frames_one_keeps_every_run():
    codes = np.array([1, 2, 2, 3])
    ks = joint_keyspaces(codes, 1)
    assert ks.absorbed.tolist() == ks.raw.tolist() == [[1, 0, 1], [2, 1, 2], [3, 3, 1]]
    assert ks.noise.shape == (0, 3)


code_lists = st.lists(st.integers(0, 15), min_size=0, max_size=120)


@given(code_lists, st.integers(1, 6))
def test_equals_plain_python(seq, m):
    codes = np.array(seq, dtype=np.uint8)
    assert runs(codes).tolist() == naive.runs(seq)
    assert absorb(runs(codes), len(seq), m).tolist() == naive.absorbed(seq, m)
    raw = naive.runs(seq)
    expect = [r for r in raw[:-1] if r[2] < m] + ([raw[-1]] if raw and raw[-1][2] < m else [])
    assert noise(runs(codes), m, final=True).tolist() == expect


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.lists(st.integers(0, 3), min_size=16, max_size=16), min_size=0, max_size=80),
    st.integers(1, 6),
)
def test_the_compiled_absorption_of_all_joints_equals_plain_python(frames, m):
    """Few codes per joint, so that runs meet with equal codes and merge."""
    codes = np.array(frames, dtype=np.uint8).reshape(-1, 16)
    flat, offsets = absorbed_packed(codes, m)
    for j in range(16):
        expect = naive.absorbed(codes[:, j].tolist(), m)
        assert flat[offsets[j] : offsets[j + 1]].tolist() == expect
    assert offsets[0] == 0 and offsets[-1] == len(flat)


def test_the_compiled_absorption_of_a_real_clip_is_the_library_packing():
    from mocaprec.engine.clip import load_clip
    from mocaprec.engine.samples import sample_path

    clip = load_clip(sample_path("walk"))
    m = clip.keyspaces.min_frames
    flat, offsets = absorbed_packed(clip.codes, m)
    ref_flat, ref_offsets = keyspaces(clip.codes, clip.body.fps, m).packed()
    assert flat.tolist() == ref_flat.tolist() and offsets.tolist() == ref_offsets.tolist()


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.lists(st.integers(0, 3), min_size=16, max_size=16), min_size=1, max_size=80),
    st.integers(1, 5),
)
def test_online_runs_equal_batch_after_every_frame(frames, m):
    """Few distinct codes, so that runs of every length, noise and resumes all occur."""
    codes = np.array(frames, dtype=np.uint8)
    tracker = RunTracker(m, fps=30.0)
    for t in range(len(codes)):
        events = tracker.advance(codes[t])
        batch = keyspaces(codes[: t + 1], 30.0, m, final=False)
        for j in range(16):
            online = tracker.joint_state(j)
            assert online.raw.tolist() == batch[j].raw.tolist()
            assert online.noise.tolist() == batch[j].noise.tolist()
            assert online.absorbed.tolist() == batch[j].absorbed.tolist()
        kinds = {e.kind for e in events}
        assert kinds <= {"enter", "keyspace", "resume", "noise"}
        # exactly the joints whose code changed report an 'enter'
        changed = {j for j in range(16) if t == 0 or codes[t, j] != codes[t - 1, j]}
        entered = {MODEL_JOINTS.index(e.joint) for e in events if e.kind == "enter"}
        assert entered == changed


def test_events_tell_the_story():
    tracker = RunTracker(3, fps=10.0, n_joints=1)
    seen = []
    for c in [4, 4, 4, 7, 4, 4, 4, 9, 9, 9]:
        seen.append([(e.kind, e.code, e.start, e.length) for e in tracker.advance(np.array([c]))])
    assert seen[0] == [("enter", 4, 0, 1)]
    assert seen[2] == [("keyspace", 4, 0, 3)]
    assert seen[3] == [("enter", 7, 3, 1)]
    assert seen[4] == [("noise", 7, 3, 1), ("enter", 4, 4, 1)]
    assert seen[6] == [("resume", 4, 0, 7)]
    assert seen[9] == [("keyspace", 9, 7, 3)]
    assert tracker.joint_state(0).absorbed.tolist() == [[4, 0, 7], [9, 7, 3]]
