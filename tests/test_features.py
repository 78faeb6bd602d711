"""Temporal-spatial features: the kernel against the plain rules, by hand, and on real motion."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mocaprec.engine import BodyParams, PartitionScheme, code_bits, load_clip, space_codes
from mocaprec.engine.keyspaces import runs
from mocaprec.engine.skeleton import MODEL_INDEX as I

import naive
from conftest import DATA, manifest

UP_Y = (0.0, 1.0, 0.0)


def test_kernel_equals_plain_rules_on_real_clips(data_dir):
    for name in (
        "dataset-2_walk_normal_001",
        "dataset-2_walk-turn-left_active_001",
        "dataset-2_run_active_002",
    ):
        clip = load_clip(DATA / "dataset-2" / f"{name}.bvh.gz")
        pos = clip.model_positions[:120]
        ref = naive.space_codes(pos, clip.body.up, clip.body.scale, clip.body.fps, clip.scheme)
        np.testing.assert_array_equal(clip.codes[:120], ref)


@pytest.mark.parametrize(
    ("fps", "smooth"), [(50.0, 0.2), (120.0, 0.2), (120.0, 0.0), (30.0, 0.5)]
)  # heading means of 10 frames, of 24, single frames, longer than the window
@pytest.mark.parametrize("heading", ["hips", "hips+shoulders"])
def test_kernel_equals_plain_rules_on_random_poses(fps, smooth, heading):
    rng = np.random.default_rng(3)
    scheme = PartitionScheme(
        lean_margin=0.1,
        root_window=0.1,
        root_turn_window=0.3,
        root_turn_smooth=smooth,
        root_heading=heading,
    )
    for up in ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (-1.0, 0.0, 0.0)):
        pos = rng.normal(size=(80, 16, 3)).cumsum(axis=0) * 0.1
        body = BodyParams(up, 0.8, fps)
        ref = naive.space_codes(pos, up, 0.8, fps, scheme)
        np.testing.assert_array_equal(space_codes(pos, body, scheme), ref)


def standing(n: int = 10) -> np.ndarray:
    """A T-ish pose, Y up, facing +Z, left at +X, leg length 1."""
    p = np.zeros((16, 3))
    p[I["root"]] = [0, 1, 0]
    p[I["spine"]] = [0, 1.4, 0]
    p[I["neck"]] = [0, 1.6, 0]
    p[I["head"]] = [0, 1.75, 0]
    for side, x in (("l", 1), ("r", -1)):
        p[I[f"{side}_shoulder"]] = [0.2 * x, 1.55, 0]
        p[I[f"{side}_elbow"]] = [0.22 * x, 1.27, 0]
        p[I[f"{side}_hand"]] = [0.24 * x, 1.0, 0]
        p[I[f"{side}_hip"]] = [0.1 * x, 1, 0]
        p[I[f"{side}_knee"]] = [0.1 * x, 0.5, 0]
        p[I[f"{side}_foot"]] = [0.1 * x, 0.0, 0]
    return np.repeat(p[None], n, axis=0)


def test_codes_by_hand():
    body = BodyParams(UP_Y, 1.0, 10.0)
    pos = standing(12)
    # left hand raised above the shoulder and forward in the last frames
    pos[6:, I["l_hand"]] = [0.25, 2.0, 0.3]
    # right foot forward, far from the left foot
    pos[6:, I["r_foot"]] = [-0.1, 0.05, 0.6]
    # body walks forward (+Z) from frame 6 on, 1 unit/s
    pos[6:] += (np.arange(6)[:, None, None] + 1) * np.array([0, 0, 0.1])
    codes = space_codes(pos, body)
    bits = code_bits
    assert bits(int(codes[0, I["l_hand"]])) == {"front": 0, "left": 1, "high": 0, "far": 1}
    assert bits(int(codes[8, I["l_hand"]])) == {"front": 1, "left": 1, "high": 1, "far": 1}
    assert bits(int(codes[0, I["r_hand"]])) == {"front": 0, "left": 0, "high": 0, "far": 1}
    assert bits(int(codes[8, I["r_foot"]])) == {"front": 1, "left": 0, "high": 0, "far": 1}
    assert bits(int(codes[0, I["r_foot"]])) == {"front": 0, "left": 0, "high": 0, "far": 0}
    # the root: still, then moving forward at 1 unit/s (> 0.25) but not running (< 2.2)
    assert int(codes[0, 0]) == 0
    assert bits(int(codes[11, 0])) == {"front": 1, "left": 0, "high": 0, "far": 0}
    # head and spine straight above the root: not front, not left (lean margin)
    assert int(codes[0, I["head"]]) == 2 and int(codes[0, I["spine"]]) == 2


def test_root_turning_left_and_running():
    body = BodyParams(UP_Y, 1.0, 30.0)
    n = 60
    pos = standing(n)
    out = np.empty_like(pos)
    for t in range(n):
        a = 0.5 * t / 30  # heading turns left (about +Y) at 0.5 rad/s
        c, s = np.cos(a), np.sin(a)
        rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        out[t] = (pos[t] - [0, 0, 0]) @ rot.T + np.array([0, 0, 3.0 * t / 30])  # 3 units/s
    codes = space_codes(out, body)
    late = codes[40:, 0]
    assert all(code_bits(int(c))["left"] == 1 for c in late)
    assert all(code_bits(int(c))["far"] == 1 for c in late)  # 3 > 2.2 units/s
    mirrored = out * [-1, 1, 1]  # turning right, mirrored skeleton: swap sides back
    swap = mirrored.copy()
    for a, b in (("l_hip", "r_hip"), ("l_shoulder", "r_shoulder")):
        swap[:, [I[a], I[b]]] = mirrored[:, [I[b], I[a]]]
    right = [code_bits(int(c)) for c in space_codes(swap, body)[40:, 0]]
    assert all(b["left"] == 0 and b["high"] == 1 and b["far"] == 1 for b in right)
    straight = [code_bits(int(c)) for c in space_codes(standing(n), body)[40:, 0]]
    assert all(b["left"] == 0 and b["high"] == 0 for b in straight)


def test_root_rising_counts_as_fast():
    body = BodyParams(UP_Y, 1.0, 30.0)
    pos = standing(30)
    pos[15:] += np.array([0, 1.0, 0]) * (np.arange(15)[:, None, None] / 30)  # up at 1 unit/s
    bits = [code_bits(int(c)) for c in space_codes(pos, body)[:, 0]]
    assert all(b["far"] == 0 for b in bits[:15]) and all(b["far"] == 1 for b in bits[22:])
    assert all(b["front"] == 0 and b["left"] == 0 and b["high"] == 0 for b in bits)


def test_scheme_is_validated_and_round_trips():
    s = PartitionScheme()
    assert PartitionScheme.from_dict(s.to_dict()) == s
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.noise_seconds = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="noise_seconds"):
        PartitionScheme(noise_seconds=-1)
    with pytest.raises(ValueError, match="high_ref"):
        PartitionScheme(high_ref=s.high_ref[:-1])
    with pytest.raises(ValueError, match="λ"):
        PartitionScheme(far_ref=((*s.far_ref[0][:2], 0.0), *s.far_ref[1:]))
    with pytest.raises(ValueError, match="reference"):
        PartitionScheme(high_ref=(("spine", "spine"), *s.high_ref[1:]))
    assert s.noise_frames(30) == 3 and s.noise_frames(120) == 12
    assert s.root_window_frames(30) == (6, 30) and s.root_window_frames(120) == (24, 120)
    assert s.root_turn_span(30) == 15 and s.root_turn_span(120) == 60
    # a scheme written before the heading was averaged (a library file) reads single frames
    old = {k: v for k, v in s.to_dict().items() if k != "root_turn_smooth"}
    assert PartitionScheme.from_dict(old).root_turn_smooth == 0.0
    # and one written before the shoulders joined the heading, the hips alone
    old = {k: v for k, v in s.to_dict().items() if k != "root_heading"}
    assert PartitionScheme.from_dict(old).root_heading == "hips"
    assert PartitionScheme.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="root_heading"):
        PartitionScheme(root_heading="shoulders")


def test_bad_positions_are_named():
    body = BodyParams(UP_Y, 1.0, 30.0)
    with pytest.raises(ValueError, match=r"\(n_frames, 16, 3\)"):
        space_codes(np.zeros((4, 15, 3)), body)
    pos = standing(5)
    pos[3, 2, 1] = np.nan
    with pytest.raises(ValueError, match="frame 3"):
        space_codes(pos, body)
    with pytest.raises(ValueError, match="unit"):
        BodyParams((0.0, 2.0, 0.0), 1.0, 30.0)


# --- the features mean what they say on the shipped clips ------------------------------


def longest_run(bits: np.ndarray) -> int:
    r = runs(bits)
    r = r[r[:, 0] == 1]
    return int(r[:, 2].max()) if len(r) else 0


def bit(codes: np.ndarray, joint: str, name: str) -> np.ndarray:
    shift = {"front": 3, "left": 2, "high": 1, "far": 0}[name]
    return (codes[:, I[joint]] >> shift) & 1


def rows_of(content: str) -> list[dict]:
    return [r for r in manifest() if r["content"] == content]


@pytest.mark.parametrize("content", ["walk", "run"])
def test_walks_and_runs_move_forward_with_feet_in_anti_phase(content, data_dir):
    fractions = []
    for r in rows_of(content):
        clip = load_clip(DATA / r["path"])
        c = clip.codes
        assert bit(c, "root", "front").mean() > 0.8, r["path"]  # clips start from a stand
        fractions.append(float((bit(c, "l_foot", "front") != bit(c, "r_foot", "front")).mean()))
    fractions = np.array(fractions)
    assert len(fractions) >= 50
    # on most frames: every walk; runs (the stance foot stays behind a forward-leaning
    # pelvis longer) on most frames over all clips and in most clips
    if content == "walk":
        assert np.median(fractions) > 0.7 and (fractions > 0.5).mean() > 0.9
    else:
        assert np.median(fractions) > 0.5 and (fractions > 0.5).mean() > 0.6
    # and not on motions without steps
    still = [load_clip(DATA / r["path"]).codes for r in rows_of("wave-both-hands")[:10]]
    assert (
        np.mean([(bit(c, "l_foot", "front") != bit(c, "r_foot", "front")).mean() for c in still])
        < 0.1
    )


@pytest.mark.parametrize(
    ("content", "up", "down"),
    [("raise-up-left-hand", "l_hand", "r_hand"), ("raise-up-right-hand", "r_hand", "l_hand")],
)
def test_raised_hand_is_high_for_a_sustained_run_and_the_other_is_not(content, up, down, data_dir):
    sustained = round(0.5 * 30)  # frames: half a second at the clips' 30 fps
    ok = []
    for r in rows_of(content):
        clip = load_clip(DATA / r["path"])
        ok.append(longest_run(bit(clip.codes, up, "high")) >= sustained)
        assert longest_run(bit(clip.codes, down, "high")) < sustained, r["path"]
    assert len(ok) > 300
    # one elderly performer (raise-up-right-hand_elderly_003) lifts the hand only to
    # shoulder height, which is not "high"; all other clips pass
    assert np.mean(ok) >= 0.99, f"{np.sum(~np.array(ok))} clips without a sustained high hand"
