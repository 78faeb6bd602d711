"""Hostile and careless senders (issue 26): a session or the service fed what breaks it,
with a good performer streaming beside the attacker whose labels must keep coming.

Each test was checked to fail (or hang, bounded by its timeout) without its fix.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from engine.clip import load_clip
from engine.samples import sample_path
from stream.session import (
    MAX_FPS,
    REANCHOR,
    LabelChange,
    Session,
    WindowQuery,
)

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def walk() -> np.ndarray:
    """The sample walk's model positions in metres (273 frames at 30 fps)."""
    return load_clip(sample_path("walk")).model_positions * 0.01


def looped(frames: np.ndarray, n: int) -> np.ndarray:
    """``n`` frames of a clip played again and again, each time on from where it ended."""
    step = frames[-1, 0] - frames[0, 0]
    step[1] = 0.0  # along the floor
    i = np.arange(n)
    return frames[i % len(frames)] + (i // len(frames))[:, None, None] * step


def kinds(out: list) -> tuple[list[LabelChange], list[WindowQuery]]:
    return (
        [o for o in out if isinstance(o, LabelChange)],
        [o for o in out if isinstance(o, WindowQuery)],
    )


# --- 1. a clock in nanoseconds ----------------------------------------------------------------


@pytest.mark.timeout(20)
def test_a_clock_in_nanoseconds_does_not_hang_a_session(walk):
    """``float(time.time_ns())``: the hop is below the float spacing of such a time, and the
    window queries were stepped to in a loop that then never ended."""
    s = Session("ns")
    t0 = float(time.time_ns())
    out = []
    for i, frame in enumerate(walk[:120]):
        out.extend(s.push(t0 + i * 1e9 / 30, i, frame))  # nanoseconds, 30 fps
    assert s.counts["frames"] + s.counts["glitch"] <= 120
    # the same frames with the clock in seconds from a Unix time: recognized as ever
    s = Session("unix")
    t0 = time.time()
    out = [o for i, f in enumerate(walk) for o in s.push(t0 + i / 30, i, f)]
    labels, windows = kinds(out)
    assert labels[-1].label == "walk" and len(windows) >= 10


def test_window_queries_come_every_hop_however_large_the_capture_time(walk):
    """The queries are due every hop from the first, computed: the same windows whether the
    clock starts at 0 or at 10^9 s (a Unix time)."""
    frames = looped(walk, 600)

    def windows(t0: float) -> list[int]:
        s = Session("w")
        return [
            w.first_frame for i, f in enumerate(frames) for w in kinds(s.push(t0 + i / 30, i, f))[1]
        ]

    at_zero = windows(0.0)
    assert len(at_zero) == pytest.approx((600 - 60) / 15, abs=1)
    assert windows(1.7e9) == at_zero


def test_a_rate_faster_than_the_cap_is_refused_not_allocated(walk):
    """Frames a nanosecond apart would size the window rings at 2e9 frames."""
    s = Session("fast")
    for i, frame in enumerate(walk[:40]):
        s.push(i * 1e-9, i, frame)
    assert s.body is None and s.counts["rate"] >= 2
    assert MAX_FPS > 30  # the sample walk at 30 fps is well inside the cap


# --- 5. one glitched time stamp ---------------------------------------------------------------


def test_one_glitched_time_stamp_is_dropped_and_the_performer_goes_on(walk):
    """Frame 300 sent with t = 1005 s: before, every later frame was out of order."""
    frames = looped(walk, 450)
    s = Session("glitch")
    reference = Session("clean")
    out, ref = [], []
    for i, frame in enumerate(frames):
        ref.extend(reference.push(i / 30, i, frame))
        out.extend(s.push(1005.0 if i == 300 else i / 30, i, frame))
    assert s.counts["glitch"] == 1 and s.counts["resets"] == 0
    assert s.counts["frames"] == len(frames) - 1
    labels, windows = kinds(out)
    ref_labels, ref_windows = kinds(ref)
    assert [w.last_frame for w in windows if w.last_frame > 300]  # windows after the glitch
    assert len(windows) == len(ref_windows)
    assert labels[-1].t == pytest.approx(ref_labels[-1].t, abs=0.1)  # a frame fewer
    assert labels[-1].label == ref_labels[-1].label == "walk"


@pytest.mark.parametrize("jump", [+100.0, -100.0])
def test_a_clock_that_moves_for_good_is_followed_after_a_few_frames(walk, jump):
    """A pause of the sender (or its clock restarted, going back): once REANCHOR frames go on
    from each other on the new time, the session starts afresh there."""
    frames = looped(walk, 450)
    s = Session("moved")
    out = []
    for i, frame in enumerate(frames):
        t = i / 30 + (jump + 200 if i >= 200 else 200)  # times stay positive either way
        out.extend(s.push(t, i, frame))
    assert s.counts["resets"] == 1
    assert s.counts["glitch"] + s.counts["out_of_order"] == 0
    assert s.counts["frames"] == len(frames)  # the frames held apart were taken after all
    labels, windows = kinds(out)
    after = [w for w in windows if w.first_frame >= 200]
    assert after and after[0].first_frame == 200 and after[0].session_frame == 0
    assert labels[-1].label == "walk" and labels[-1].t > 200 / 30 + jump + 200
    assert REANCHOR >= 2  # one frame never moves a session


# --- 6. an uncalibrated suit's zeros ---------------------------------------------------------


@pytest.mark.parametrize("zeros", [1, 7, 30])
def test_all_zero_first_frames_are_refused_and_the_good_frames_calibrate(walk, zeros):
    """Before: 7 or more all-zero frames first broke the performer for good (IndexError on
    every later frame)."""
    s = Session("suit")
    out = []
    for i in range(zeros):
        out.extend(s.push(i / 30, i, np.zeros((16, 3))))
    for i, frame in enumerate(walk, start=zeros):
        out.extend(s.push(i / 30, i, frame))
    assert s.counts["degenerate"] == zeros
    assert s.counts["frames"] == len(walk)
    clean = Session("clean")
    for i, frame in enumerate(walk):
        clean.push(i / 30, i, frame)
    assert s.body.scale == pytest.approx(clean.body.scale)
    assert s.body.fps == pytest.approx(30.0)
    labels, windows = kinds(out)
    assert labels[-1].label == "walk" and windows


def test_degenerate_frames_among_good_ones_are_counted(walk):
    s = Session("suit")
    out = []
    for i, frame in enumerate(walk):
        if i in (100, 150):
            frame = np.full((16, 3), 0.5)  # every joint in one place
        elif i == 200:
            frame = frame * 0.1  # a body a tenth of the size, for one frame
        out.extend(s.push(i / 30, i, frame))
    assert s.counts["degenerate"] == 3
    assert s.counts["frames"] == len(walk) - 3
    assert kinds(out)[0][-1].label == "walk"
