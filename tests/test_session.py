"""A performer's session frame by frame: the same labels and windows as the offline path."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocaprec.engine.clip import load_clip
from mocaprec.engine.features import BodyParams, space_codes
from mocaprec.engine.keyspaces import keyspaces
from mocaprec.engine.library import clip_sequences
from mocaprec.engine.samples import sample_path
from mocaprec.engine.semantics import label_timeline
from mocaprec.engine.session import (
    KeyspaceChange,
    LabelChange,
    Session,
    SessionSettings,
    WindowQuery,
)
from mocaprec.engine.skeleton import MIRROR, MODEL_JOINTS
from mocaprec.engine.windows import window_ranges

from conftest import DATA


def play(
    session: Session,
    clip,
    scale: float = 0.01,
    fps: float | None = None,
    first: int = 0,
    positions: np.ndarray | None = None,
):
    fps = fps or clip.body.fps
    out = []
    for i, frame in enumerate(clip.model_positions if positions is None else positions):
        out.extend(session.push((first + i) / fps, first + i, frame * scale))
    return out


@pytest.mark.parametrize("name", ["walk", "run", "wave-both-hands"])
def test_labels_and_windows_equal_the_offline_path(name):
    clip = load_clip(sample_path(name))
    session = Session(name, SessionSettings(window=2.0, hop=0.5))
    out = play(session, clip)
    fps = clip.body.fps
    labels = [
        (round(o.t * fps), o.label) for o in out if isinstance(o, LabelChange) and not o.repeat
    ]
    offline = label_timeline(clip.codes, fps, clip.scheme.noise_frames(fps))
    assert labels == [(round(t * fps), lab) for t, lab, _ in offline]
    windows = [o for o in out if isinstance(o, WindowQuery)]
    assert windows, "a window query every hop once 2 s are there"
    assert all(w.frames == 60 for w in windows)
    starts = [w.first_frame for w in windows]
    assert starts == list(range(0, 15 * len(starts), 15))  # every 0.5 s of capture time
    # the windows `mocaprec query --windows` cuts offline
    ranges = [(w.first_frame, w.last_frame + 1) for w in windows]
    assert ranges == window_ranges(clip.motion.n_frames, fps, 2.0, 0.5)
    for w in windows:
        want = clip_sequences(clip, w.first_frame, w.last_frame + 1)
        for got, exp in zip(w.sequences(), want, strict=True):
            np.testing.assert_array_equal(got, exp)


@pytest.mark.parametrize(
    ("fps", "window", "hop", "phase"),
    [(25.0, 2.0, 0.5, 0.0), (120.0, 1.5, 0.07, 0.0), (30.0, 0.1, 1.0, 0.0),
     (30.0, 2.0, 0.5, 0.309), (120.0, 1.5, 0.07, 0.05), (25.0, 2.0, 0.5, 0.49)],
)  # fmt: skip
def test_offline_window_ranges_are_the_live_windows(fps, window, hop, phase):
    # rates and hops where a hop is not a whole number of frames; phases, as the recognizer
    # gives sessions that start together
    clip = load_clip(sample_path("walk"))
    session = Session("p", SessionSettings(window=window, hop=hop, fps=fps), phase=phase)
    windows = [o for o in play(session, clip, fps=fps) if isinstance(o, WindowQuery)]
    got = [(w.first_frame, w.last_frame + 1) for w in windows]
    assert got == window_ranges(clip.motion.n_frames, fps, window, hop, phase)
    assert len(got) > 3
    w = max(2, round(window * fps))
    first = w - 1 + math.ceil(phase * fps - 1e-9)  # the first frame phase s after a full window
    assert got[0] == (first + 1 - w, first + 1)


_WALK = load_clip(sample_path("walk"))


@settings(max_examples=60, deadline=None)
@given(
    fps=st.floats(20.0, 240.0),
    window=st.floats(0.05, 2.5),
    hop=st.floats(0.02, 1.0),
    share=st.floats(0.0, 0.999),
)
def test_the_live_windows_are_window_ranges_at_any_rate_hop_and_phase(fps, window, hop, share):
    """The same float steps live and offline: any rate, window, hop and phase give the same
    frames (the walk's 273 frames played at ``fps``)."""
    phase = share * hop
    session = Session("p", SessionSettings(window=window, hop=hop, fps=fps), phase=phase)
    windows = [o for o in play(session, _WALK, fps=fps) if isinstance(o, WindowQuery)]
    got = [(w.first_frame, w.last_frame + 1) for w in windows]
    n = _WALK.motion.n_frames
    want = window_ranges(n, fps, window, hop, phase)
    if n < max(2, round(window * fps)):
        assert got == [] and want == [(0, n)]  # offline: one range, all of it; live: none
    else:
        assert got == want


def test_a_phase_is_within_the_hop():
    for phase in (-0.1, 0.5, 0.7, math.nan):
        with pytest.raises(ValueError, match="phase must be in"):
            Session("p", SessionSettings(hop=0.5), phase=phase)
        with pytest.raises(ValueError, match="phase must be in"):
            window_ranges(300, 30.0, 2.0, 0.5, phase)


def test_window_ranges_of_short_or_no_frames_and_bad_settings():
    assert window_ranges(50, 30.0) == [(0, 50)]  # shorter than a window: all of it, once
    assert window_ranges(0, 30.0) == []
    assert window_ranges(60, 30.0) == [(0, 60)]
    for seconds, hop in ((0.0, 0.5), (2.0, -1.0), (float("nan"), 0.5), (2.0, float("inf"))):
        with pytest.raises(ValueError, match="window and hop must be > 0 seconds"):
            window_ranges(100, 30.0, seconds, hop)


def test_rate_and_body_are_measured_from_the_first_frames():
    clip = load_clip(sample_path("walk"))
    session = Session("w")
    play(session, clip)
    assert session.body.fps == pytest.approx(30.0)
    assert session.body.scale == pytest.approx(clip.body.scale * 0.01, rel=1e-9)
    declared = Session("w", SessionSettings(fps=29.0))
    play(declared, clip)
    assert declared.body.fps == 29.0


def test_labels_repeat_every_second_of_capture_time():
    clip = load_clip(sample_path("walk"))
    out = play(Session("w", SessionSettings(label_repeat=1.0)), clip)
    times = [o.t for o in out if isinstance(o, LabelChange)]
    assert max(np.diff(times)) <= 1.0 + 1 / 30 + 1e-9
    assert any(o.repeat for o in out if isinstance(o, LabelChange))


def test_duplicates_and_out_of_order_frames_are_dropped_and_counted():
    clip = load_clip(sample_path("run"))
    s = Session("r")
    frames = clip.model_positions * 0.01
    order = list(range(40)) + [39, 39, 20, 5] + list(range(40, len(frames)))
    for i in order:
        s.push(i / 30, i, frames[i])
    assert s.counts["duplicate"] == 2 and s.counts["out_of_order"] == 2
    assert s.counts["frames"] == len(frames)
    reference = Session("r")
    for i in range(len(frames)):
        reference.push(i / 30, i, frames[i])
    assert s.label == reference.label and s.confidence == reference.confidence


def test_a_gap_resets_the_features_and_the_window():
    clip = load_clip(DATA / "dataset-2/dataset-2_walk_normal_002.bvh.gz")
    s = Session("g", SessionSettings(gap=0.5))
    frames = clip.model_positions * 0.01
    out = []
    for i in range(120):
        out.extend(s.push(i / 30, i, frames[i]))
    for i in range(120, len(frames)):  # one second missing after frame 119
        out.extend(s.push(i / 30 + 1.0, i, frames[i]))
    assert s.counts["resets"] == 1
    windows = [o for o in out if isinstance(o, WindowQuery)]
    after = [w for w in windows if w.first_frame >= 120]
    assert after and after[0].first_frame == 120 and after[0].session_frame == 0
    assert not any(w.first_frame < 120 <= w.last_frame for w in windows)  # no window spans the gap


def test_settings_are_checked():
    with pytest.raises(ValueError, match="window"):
        SessionSettings(window=0)
    with pytest.raises(ValueError, match="top must be >= 1, got 0"):
        SessionSettings(top=0)
    with pytest.raises(ValueError, match="probe_frames must be >= 2, got 1"):
        SessionSettings(probe_frames=1)
    with pytest.raises(ValueError, match="mode"):
        SessionSettings(mode="fast")
    with pytest.raises(ValueError, match="axis"):
        SessionSettings(up="w")


def test_a_frame_lost_among_the_first_two_is_corrected_by_the_probe():
    clip = load_clip(sample_path("walk"))
    frames = clip.model_positions * 0.01
    s = Session("w")
    for i in [0, *range(2, 60)]:  # frame 1 never arrives: the first interval says 15 fps
        s.push(i / 30, i, frames[i])
    assert s.body.fps == pytest.approx(30.0)
    assert s.counts["resets"] == 1
    # the frames replayed at the right rate do not report the same keyspaces twice
    ks = Session("w", SessionSettings(keyspaces=True))
    out = [o for i in [0, *range(2, 60)] for o in ks.push(i / 30, i, frames[i])]
    changes = [(c.joint, c.code, c.frame) for c in out if isinstance(c, KeyspaceChange)]
    assert ks.counts["resets"] == 1 and len(changes) == len(set(changes))
    assert {c[0] for c in changes if c[2] == 0} == set(MODEL_JOINTS)  # each joint's first, once
    ok = Session("w")
    for i in range(60):
        ok.push(i / 30, i, frames[i])
    assert ok.counts["resets"] == 0 and ok.body.fps == pytest.approx(30.0)


@pytest.mark.parametrize(("name", "window"), [("walk", 2.0), ("wave-both-hands", 0.05)])
def test_keyspace_changes_are_the_offline_keyspaces_one_by_one(name, window):
    """With the window's rings (2 s) or past them (a window shorter than ε): the same starts."""
    clip = load_clip(sample_path(name))
    out = play(Session(name, SessionSettings(keyspaces=True, window=window)), clip, first=100)
    fps = clip.body.fps
    changes = [o for o in out if isinstance(o, KeyspaceChange)]
    m = clip.scheme.noise_frames(fps)
    offline = keyspaces(clip.codes, fps, m, final=False)
    want = sorted((j, int(c), 100 + int(s)) for j in range(16) for c, s, _ in offline[j].absorbed)
    assert sorted((MODEL_JOINTS.index(c.joint), c.code, c.frame) for c in changes) == want
    for c in changes:
        assert c.start == pytest.approx(c.frame / fps)
        assert c.t >= c.start + (m - 1) / fps - 1e-9  # confirmed once it lasted ε
    assert not any(isinstance(o, KeyspaceChange) for o in play(Session("quiet"), clip))


def test_a_joint_the_sender_lost_is_held_for_a_while():
    """A camera loses a hand behind the body for 0.3 s: the hand keeps its last position and
    the labels are those of the whole walk. Lost for 2 s: held for ``hold`` (1 s), then its
    frames are dropped and the features start afresh when it is back."""
    clip = load_clip(sample_path("walk"))
    fps = clip.body.fps
    frames = clip.model_positions * 0.01
    hand = MODEL_JOINTS.index("l_hand")

    def run(lost_frames: range) -> tuple[Session, list]:
        session, out = Session("p"), []
        for i, f in enumerate(frames):
            lost = i in lost_frames
            if lost:
                f = f.copy()
                f[hand] = np.nan
            out.extend(session.push(i / fps, i, f, lost))
        return session, [
            (round(o.t * fps), o.label) for o in out if isinstance(o, LabelChange) and not o.repeat
        ]

    clean, clean_labels = run(range(0))
    short, short_labels = run(range(60, 69))
    assert (
        short.counts["held"] == 9
        and short.counts["lost_joint"] == 0
        and short.counts["resets"] == 0
    )
    assert short_labels == clean_labels and short.counts["frames"] == clean.counts["frames"]
    long, _ = run(range(60, 120))
    assert long.counts["held"] == 31  # 1 s: frames 60..90
    assert long.counts["lost_joint"] == 29 and long.counts["resets"] == 1
    # a lost joint with no frame before it to hold from: the frame is dropped
    first = Session("q")
    gone = frames[0].copy()
    gone[hand] = np.nan
    assert first.push(0.0, 0, gone, True) == [] and first.counts["lost_joint"] == 1
    assert first.counts["frames"] == 0
    with pytest.raises(ValueError, match="hold"):
        SessionSettings(hold=0)


def test_a_left_handed_sender_is_read_with_its_sides_exchanged(caplog):
    """A sender in left-handed coordinates (Unity's, say) sends the mirror image: knees bend
    backwards and a walk reads as no walk. Once the knees have said so, the session takes the
    frames with left and right exchanged, its features started afresh on the history ring's
    frames exchanged, and labels the walk from there as the same frames read so offline."""
    clip = load_clip(sample_path("walk"))
    fps = clip.body.fps
    mirrored = clip.model_positions * np.array([1.0, 1.0, -1.0]) * 0.01
    session, out, found = Session("unity"), [], None
    with caplog.at_level(logging.WARNING, logger="mocaprec.session"):
        for i, frame in enumerate(mirrored):
            outs = session.push(i / fps, i, frame)
            if found is None and session.counts["sides_swapped"]:
                found = i
            out.extend(outs if found is not None else [])  # what came once they were found
    assert session.counts["sides_swapped"] == 1
    assert any("unity" in r.getMessage() and "knees" in r.getMessage() for r in caplog.records)
    first = len(mirrored) - session.frames_since_start  # where the features started afresh
    # within a few strides, and a history ring (1.5 s) before the frame that found it
    assert 0 < first < found < 4 * fps and found - first + 1 == session.history_frames
    labels = [
        (round(o.t * fps), o.label) for o in out if isinstance(o, LabelChange) and not o.repeat
    ]
    exchanged = mirrored[first:, list(MIRROR)]
    codes = space_codes(exchanged, BodyParams(clip.body.up, session.body.scale, fps))
    offline = label_timeline(codes, fps, clip.scheme.noise_frames(fps))
    assert labels == [(first + round(t * fps), lab) for t, lab, _ in offline]
    assert labels[-1][1] == "walk"
    # told to take them as sent, the session looks at nothing
    plain = Session("unity", SessionSettings(as_sent=True))
    for i, frame in enumerate(mirrored):
        plain.push(i / fps, i, frame)
    assert plain.counts["sides_swapped"] == 0 and plain.sides_exchanged is None
    # as sent, the same frames are not a walk
    as_sent = space_codes(mirrored, BodyParams(clip.body.up, session.body.scale, fps))
    assert label_timeline(as_sent, fps, clip.scheme.noise_frames(fps))[-1][1] != "walk"


def test_a_sender_captured_as_sent_keeps_its_frames():
    for name in ("walk", "run-2", "wave-both-hands"):
        session = Session(name)
        play(session, load_clip(sample_path(name)))
        assert session.counts["sides_swapped"] == 0 and session.sides_exchanged is False
        # not in place (a walk over the ground says so; a run's flight, or a wave standing
        # about, says nothing either way, and the looks go on)
        assert session.counts["in_place"] == 0 and session.in_place is not True
        assert session.in_place is False or name != "walk"


def test_a_stream_captured_in_place_travels_as_its_feet_step(caplog):
    """A treadmill, or a game engine streaming an animation without root motion: steps under
    a root that never moves, no walk as sent. Once the looks find the feet sliding, the body
    is moved as the supporting foot steps, and the rest of the walk labels as a walk."""
    clip = load_clip(sample_path("walk"))
    fps, up = clip.body.fps, np.asarray(clip.body.up)
    root = clip.model_positions[:, :1]
    still = (clip.model_positions - (root - (root @ up)[..., None] * up)) * 0.01
    session, out = Session("treadmill"), []
    with caplog.at_level(logging.WARNING, logger="mocaprec.session"):
        for i, frame in enumerate(still):
            out.extend(session.push(i / fps, i, frame))
    assert session.counts["in_place"] == 1 and session.counts["sides_swapped"] == 0
    assert any(
        "treadmill" in r.getMessage() and "in place" in r.getMessage() for r in caplog.records
    )
    first = len(still) - session.frames_since_start
    assert 0 < first < 4 * fps
    labels = [o.label for o in out if isinstance(o, LabelChange) and round(o.t * fps) >= first]
    assert labels[-1] == "walk"
    as_sent = space_codes(still, BodyParams(clip.body.up, session.body.scale, fps))
    assert label_timeline(as_sent, fps, clip.scheme.noise_frames(fps))[-1][1] != "walk"


def test_a_jittery_stream_captured_in_place_is_found_by_its_support_phases():
    """Camera-based capture on a treadmill: 2 cm of jitter makes frame-to-frame speeds of a
    standing foot and a sliding one alike; the support phases seen over the looks still
    find the feet sliding. The same jitter on a walk over the ground, or on a performer
    standing about, finds nothing in place."""
    rng = np.random.default_rng(0)
    for name, travels in (("walk", True), ("walk", False), ("wave-both-hands", False)):
        clip = load_clip(sample_path(name))
        fps, up, pos = clip.body.fps, np.asarray(clip.body.up), clip.model_positions
        if travels:
            pos = pos - (pos[:, :1] - (pos[:, :1] @ up)[..., None] * up)
        pos = pos + rng.normal(0, 0.025 * clip.body.scale, pos.shape)
        session = Session(name)
        for i, frame in enumerate(pos):
            session.push(i / fps, i, frame)
        assert session.counts["in_place"] == travels, name


def test_sides_found_a_look_after_in_place_adjust_the_frames_once(monkeypatch):
    """A mirrored treadmill capture whose sides are found a look later than its feet sliding
    (under jitter the two need not decide together): the frames the features restart on
    already carry the travel, so that restart must mirror them, not travel them again, and
    the travel must follow the feet to their new names. The features end as those of a
    session that found both at once."""
    import mocaprec.engine.session as session_module

    clip = load_clip(sample_path("walk"))
    up = np.asarray(clip.body.up)
    root = clip.model_positions[:, :1]
    still = (clip.model_positions - (root - (root @ up)[..., None] * up)) * 0.01
    mirrored = still * [-1.0, 1.0, 1.0]
    at_once = Session("both")
    for i, frame in enumerate(mirrored):
        at_once.push(i / clip.body.fps, i, frame)
    assert at_once.counts["sides_swapped"] == 1 and at_once.counts["in_place"] == 1
    decide = session_module.sides_exchanged
    calls = []

    def later(*knees):  # undecided at the first look, as found at once from the second
        calls.append(knees)
        return None if len(calls) == 1 else decide(*knees)

    monkeypatch.setattr(session_module, "sides_exchanged", later)
    apart = Session("apart")
    for i, frame in enumerate(mirrored):
        apart.push(i / clip.body.fps, i, frame)
    assert len(calls) == 2 and apart.counts["sides_swapped"] == 1 and apart.in_place
    n = len(apart.recent_positions())
    np.testing.assert_allclose(apart.recent_positions(), at_once.recent_positions()[-n:], atol=1e-9)


def test_a_z_up_sender_is_read_upright(caplog):
    """A sender of a Z-up capture's coordinates (Blender, Vicon, Unreal): the first frames
    stand along +z, so the session reads them so, and labels them as the same walk sent Y-up.
    With the wire format's +y imposed the same frames are no walk."""
    clip = load_clip(sample_path("walk"))
    frames = clip.model_positions * 0.01
    z_up = frames[..., [0, 2, 1]] * np.array([1.0, -1.0, 1.0])  # (x, y, z) -> (x, -z, y)

    def labels(session: Session, positions: np.ndarray) -> list:
        return [o.label for o in play(session, clip, 1.0, positions=positions)
                if isinstance(o, LabelChange) and not o.repeat]  # fmt: skip

    y_up = labels(Session("y"), frames)
    z = Session("z")
    with caplog.at_level(logging.WARNING, logger="mocaprec.session"):
        upright = labels(z, z_up)
    # the features start on +y; the probe's frames find +z and start them afresh
    assert z.counts["resets"] == 1 and z.body.up == (0.0, 0.0, 1.0)
    assert upright[-len(y_up) :] == y_up and y_up[-1] == "walk"
    assert any("+z" in r.getMessage() for r in caplog.records)
    assert labels(Session("p", SessionSettings(up="+y")), z_up)[-1] != "walk"


def test_a_short_window_replays_only_the_frames_it_has_times_for():
    """With a window shorter than the history ring, the restart on the adjusted frames takes
    only the frames whose capture times the window still holds: each at its own time."""
    clip = load_clip(sample_path("walk"))
    fps = clip.body.fps
    mirrored = clip.model_positions * np.array([1.0, 1.0, -1.0]) * 0.01
    session = Session("unity", SessionSettings(window=1.0, hop=0.5))
    for i, frame in enumerate(mirrored):
        session.push(i / fps, i, frame)
        if session.counts["sides_swapped"]:
            break
    assert session.history_frames > session.window_frames
    w = session.window_frames
    n = session.frames_since_start  # the frames replayed, the window's worth
    assert n == w
    np.testing.assert_allclose(session.window_times(), (i - n + 1 + np.arange(n)) / fps)


def test_window_times_are_the_ring_s_frames_oldest_first():
    clip = load_clip(sample_path("walk"))
    fps = clip.body.fps
    session = Session("p", SessionSettings(window=1.0, hop=0.5))
    assert session.window_times().size == 0  # nothing started
    frames = clip.model_positions * 0.01
    for i in range(5):
        session.push(i / fps, i, frames[i])
    started = 5 - session.frames_since_start  # frames the start-up probe held back, if any
    np.testing.assert_allclose(session.window_times(), np.arange(started, 5) / fps)
    for i in range(5, 5 + 3 * session.window_frames):
        session.push(i / fps, i, frames[i % len(frames)])
    w = session.window_frames
    np.testing.assert_allclose(session.window_times(), np.arange(i + 1 - w, i + 1) / fps)
