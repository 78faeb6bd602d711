"""The online form equals the batch result on every prefix of real clips; rates do not matter."""

from __future__ import annotations

import numpy as np
import pytest

from mocaprec.engine import (
    BodyParams,
    OnlineChannels,
    OnlineKeyspaces,
    keyspaces,
    load_clip,
    space_codes,
)
from mocaprec.engine.skeleton import MODEL_JOINTS

from conftest import DATA

CLIPS = [
    "dataset-2/dataset-2_walk_normal_001.bvh.gz",
    "dataset-2/dataset-2_run_exhausted_001.bvh.gz",
    "dataset-2/dataset-2_raise-up-left-hand_active_001.bvh.gz",
    "dataset-1/dataset-1_kick_normal_001.bvh.gz",
]


def assert_same(online, batch):
    assert online.n_frames == batch.n_frames
    for j, name in enumerate(MODEL_JOINTS):
        for part in ("raw", "noise", "absorbed"):
            got, want = getattr(online[j], part), getattr(batch[j], part)
            assert got.tolist() == want.tolist(), f"{name} {part} at frame {batch.n_frames}"


@pytest.mark.parametrize("path", CLIPS)
def test_online_equals_batch_on_every_prefix(path, data_dir):
    clip = load_clip(DATA / path)
    pos = clip.model_positions[:300]
    online = OnlineKeyspaces(clip.scheme, clip.body)
    m = clip.scheme.noise_frames(clip.body.fps)
    n_events = 0
    for t in range(len(pos)):
        n_events += len(online.push(pos[t]))
        prefix_codes = space_codes(pos[: t + 1], clip.body, clip.scheme)
        np.testing.assert_array_equal(online.codes, prefix_codes)
        assert_same(online.state(), keyspaces(prefix_codes, clip.body.fps, m, final=False))
    assert n_events > 16
    np.testing.assert_array_equal(online.codes, clip.codes[: len(pos)])


def test_online_from_bvh_channel_rows(data_dir):
    clip = load_clip(DATA / CLIPS[1])
    m = clip.motion
    online = OnlineChannels(m.hierarchy, clip.smap, clip.scheme, clip.body)
    for row in m.channels:
        online.push_channels(row)
    np.testing.assert_array_equal(online.keyspaces.codes, clip.codes)
    assert_same(
        online.keyspaces.state(),
        keyspaces(clip.codes, m.fps, clip.keyspaces.min_frames, final=False),
    )
    with pytest.raises(ValueError, match="132 values"):
        online.push_channels(m.channels[0][:-1])


def test_bad_frames_are_refused_and_leave_the_state_alone(data_dir):
    clip = load_clip(DATA / CLIPS[0])
    online = OnlineKeyspaces(clip.scheme, clip.body)
    online.push(clip.model_positions[0])
    bad = clip.model_positions[1].copy()
    bad[4, 0] = np.inf
    with pytest.raises(ValueError, match="frame 1"):
        online.push(bad)
    with pytest.raises(ValueError, match=r"\(16, 3\)"):
        online.push(np.zeros((15, 3)))
    assert online.n_frames == 1
    online.push(clip.model_positions[1])
    np.testing.assert_array_equal(online.codes, clip.codes[:2])


# --- independent of the capture rate -----------------------------------------------------


def upsample(pos: np.ndarray, factor: int) -> np.ndarray:
    """Positions at ``factor`` times the rate, linearly interpolated between the frames."""
    n = pos.shape[0]
    t_new = np.arange((n - 1) * factor + 1) / factor
    lo = np.floor(t_new).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    w = (t_new - lo)[:, None, None]
    return pos[lo] * (1 - w) + pos[hi] * w


def timeline(absorbed: np.ndarray, n: int) -> np.ndarray:
    """The absorbed keyspace code of each frame."""
    out = np.full(n, -1)
    for code, start, length in absorbed:
        out[start : start + length] = code
    return out


def spans(ks, fps: float, n: int, min_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Per 30 fps frame: distance (in 30 fps frames) to the nearest keyspace boundary, and the
    duration (seconds) of the run that made the keyspace holding it (before absorbing noise)."""
    absorbed, raw = ks.absorbed, ks.raw
    starts = absorbed[:, 1] / fps
    kept = raw[raw[:, 2] >= min_frames]
    core = {int(s): int(length) for _, s, length in kept}
    first = int(kept[0, 2]) if len(kept) else 0
    lengths = (
        np.array([first if i == 0 else core[int(s)] for i, s in enumerate(absorbed[:, 1])]) / fps
    )
    t = np.arange(n) / 30.0
    nearest = (
        np.min(np.abs(t[:, None] - starts[None, 1:]), axis=1) * 30
        if len(starts) > 1
        else np.full(n, 1e9)
    )
    holder = np.searchsorted(starts, t + 1e-9, side="right") - 1
    return nearest, lengths[holder]


@pytest.mark.parametrize("path", CLIPS[:3])
def test_120_fps_and_30_fps_give_the_same_keyspaces(path, data_dir):
    """The same motion at 120 fps and at 30 fps: the same keyspace codes at the same times, up
    to one 30 fps frame at keyspace boundaries. The one thing a rate can change is a keyspace
    within a frame of the noise threshold ε, which one rate keeps and the other absorbs."""
    clip = load_clip(DATA / path)
    slow = clip.model_positions
    fast = upsample(slow, 4)
    body30 = clip.body
    body120 = BodyParams(body30.up, body30.scale, 120.0)
    c30 = space_codes(slow, body30, clip.scheme)
    c120 = space_codes(fast, body120, clip.scheme)
    np.testing.assert_array_equal(c120[::4], c30)  # the shared instants agree exactly
    k30 = keyspaces(c30, 30.0, clip.scheme.noise_frames(30.0))
    k120 = keyspaces(c120, 120.0, clip.scheme.noise_frames(120.0))
    n = len(slow)
    borderline = clip.scheme.noise_seconds + 2 / 30 + 1e-9
    agree = []
    for j, name in enumerate(MODEL_JOINTS):
        a, b = k30[j].absorbed, k120[j].absorbed
        ta, tb = timeline(a, n), timeline(b, 4 * (n - 1) + 1)[::4]
        near_a, dur_a = spans(k30[j], 30.0, n, k30.min_frames)
        near_b, dur_b = spans(k120[j], 120.0, n, k120.min_frames)
        differ = np.flatnonzero(ta != tb)
        explained = (
            (near_a[differ] <= 1)
            | (near_b[differ] <= 1)
            | (dur_a[differ] <= borderline)
            | (dur_b[differ] <= borderline)
        )
        assert explained.all(), f"{name}: frames {differ[~explained][:10]} differ"
        agree.append(1 - len(differ) / n)
        if len(a) == len(b):  # no borderline keyspace: same codes, starts within one frame
            assert a[:, 0].tolist() == b[:, 0].tolist(), name
            np.testing.assert_allclose(
                a[:, 1] / 30.0, b[:, 1] / 120.0, atol=1 / 30 + 1e-9, err_msg=name
            )
    print(f"{path}: {np.mean(agree):.3f} of joint-frames agree")
    assert np.mean(agree) > 0.95, agree


def test_a_live_session_forgets_old_runs_but_gives_the_same_events(data_dir):
    clip = load_clip(DATA / CLIPS[0])
    full = OnlineKeyspaces(clip.scheme, clip.body)
    lean = OnlineKeyspaces(clip.scheme, clip.body, keep_codes=False, keep_runs=False)
    for t, frame in enumerate(clip.model_positions):
        assert lean.push(frame) == full.push(frame), f"frame {t}"
        np.testing.assert_array_equal(lean.last_codes, clip.codes[t])
    assert lean.runs_held == 1 < full.runs_held  # memory stays flat
    with pytest.raises(RuntimeError, match="keep_runs"):
        lean.state()


def test_the_live_one_call_push_writes_the_same_codes_to_both_rings(data_dir):
    from mocaprec.engine.online import OnlineCodes

    clip = load_clip(DATA / CLIPS[1])
    plain, fused = OnlineCodes(clip.scheme, clip.body), OnlineCodes(clip.scheme, clip.body)
    a = np.zeros((7, 16), dtype=np.uint8)
    b = np.zeros((5, 16), dtype=np.uint8)
    for t, frame in enumerate(clip.model_positions):  # well past the ring's wrap
        want = plain.push(frame).copy()
        fused.push_into(np.ascontiguousarray(frame), a, t % 7, b, t % 5)
        np.testing.assert_array_equal(a[t % 7], want)
        np.testing.assert_array_equal(b[t % 5], want)
    np.testing.assert_array_equal(want, clip.codes[-1])


@pytest.mark.parametrize("path", CLIPS)
def test_the_compiled_keyspace_changes_are_the_trackers_keyspace_events(path, data_dir):
    """:class:`KeyspaceChanges` against :class:`RunTracker`, the plain-Python reference, frame by
    frame; and over a whole clip the changes are the batch absorbed keyspaces."""
    from mocaprec.engine.online import KeyspaceChanges, RunTracker

    clip = load_clip(DATA / path)
    for m in (clip.scheme.noise_frames(clip.body.fps), 12, 1):  # 12: ε at 120 fps
        tracker, changes = RunTracker(m, clip.body.fps), KeyspaceChanges(m)
        seen = []
        for t, codes in enumerate(clip.codes):
            want = [(MODEL_JOINTS.index(e.joint), e.code, e.start)
                    for e in tracker.advance(codes) if e.kind == "keyspace"]  # fmt: skip
            got = [tuple(row) for row in changes.push(codes).tolist()]
            assert got == want, f"frame {t}, ε {m} frames"
            seen += got
        batch = keyspaces(clip.codes, clip.body.fps, m, final=False)
        absorbed = sorted((j, int(c), int(s)) for j in range(16) for c, s, _ in batch[j].absorbed)
        assert sorted(seen) == absorbed and len(seen) >= (16 if m == 3 else 1)


def test_online_equals_batch_at_120_fps_past_the_ring(data_dir):
    """At 120 fps the ring holds the turn window and the heading span (181 frames): 600 frames
    wrap it three times, and the online codes stay the batch codes."""
    clip = load_clip(DATA / CLIPS[0])
    fast = upsample(clip.model_positions, 4)[:600]
    body = BodyParams(clip.body.up, clip.body.scale, 120.0)
    online = OnlineKeyspaces(clip.scheme, body)
    for frame in fast:
        online.push(frame)
    assert online.history == 181 < len(fast) // 3
    np.testing.assert_array_equal(online.codes, space_codes(fast, body, clip.scheme))


@pytest.mark.parametrize("poison", [np.nan, 1e9])
def test_the_ring_is_never_read_before_it_is_written(poison, data_dir, monkeypatch):
    """The ring and its running sums are not zeroed at the start (``np.empty``): filled with
    garbage first, every frame's codes are still the batch codes, at 30 and at 120 fps, and
    what :meth:`recent` hands the looks holds only frames pushed."""
    from mocaprec.engine.online import OnlineCodes

    empty = np.empty

    def poisoned(*args, **kwargs):  # what np.empty may hand out: garbage
        a = empty(*args, **kwargs)
        if a.dtype.kind == "f":
            a.fill(poison)
        return a

    clip = load_clip(DATA / CLIPS[0])
    for positions, fps in ((clip.model_positions, clip.body.fps),
                           (upsample(clip.model_positions, 4)[:400], 120.0)):  # fmt: skip
        body = BodyParams(clip.body.up, clip.body.scale, fps)
        with monkeypatch.context() as m:
            m.setattr(np, "empty", poisoned)
            online = OnlineCodes(clip.scheme, body)
        want = space_codes(positions, body, clip.scheme)
        for t, frame in enumerate(positions):
            np.testing.assert_array_equal(online.push(frame), want[t], err_msg=f"frame {t}")
            recent = online.recent()
            assert len(recent) == min(t + 1, online.history)
            np.testing.assert_array_equal(recent[-1], frame)
            assert np.isfinite(recent).all() and np.abs(recent).max() < 1e8


def test_channel_rows_become_the_model_positions_the_clip_has(data_dir):
    """ChannelPositions, which the live service runs for every channel frame and
    OnlineChannels runs above, gives each row's model joints as the batch reading does."""
    from mocaprec.engine import ChannelPositions

    clip = load_clip(DATA / CLIPS[1])
    rows = ChannelPositions(clip.motion.hierarchy, clip.smap)
    got = np.array([rows.positions(r) for r in clip.motion.channels])
    np.testing.assert_allclose(got, clip.model_positions, atol=1e-9)
    with pytest.raises(ValueError, match="beyond"):
        rows.positions(np.full(clip.motion.channels.shape[1], 1e300))
    with pytest.raises(ValueError, match="has 132 values, got 133"):
        rows.positions(np.zeros(133))
