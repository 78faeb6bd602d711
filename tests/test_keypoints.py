"""Camera keypoints (COCO, BODY_25, MediaPipe, Human3.6M) onto the 16 model joints.

No pose estimator's output is at hand: the keypoints are made from real Bandai
clips (each limb keypoint the clip's joint, the ears beside its head joint, the
face in front of it), so these tests check the trunk the module rebuilds and the
path into a live session, not an estimator's accuracy.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from mocaprec.cli import main
from mocaprec.engine import load_clip
from mocaprec.engine.bvh import parse_bvh
from mocaprec.engine.clip import clip_features
from mocaprec.engine.features import BodyParams, space_codes
from mocaprec.engine.keypoints import (
    LAYOUTS,
    MODEL_PARENTS,
    NECK_SHARE,
    ROOT_SHARE,
    SPINE_SHARE,
    about_hips,
    fill_lost,
    model_bvh,
    model_positions,
    weights,
)
from mocaprec.engine.keypoints import keypoints_of as make_keypoints
from mocaprec.engine.semantics import clip_label
from mocaprec.engine.session import Session, SessionSettings
from mocaprec.engine.skeleton import (
    MODEL_INDEX,
    MODEL_JOINTS,
    axis_vector,
    detect_up_axis,
    leg_length_from_positions,
    map_skeleton,
)

from conftest import DATA

LIMBS = ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
CLIPS = {
    "walk": "dataset-2/dataset-2_walk_normal_001.bvh.gz",
    "run": "dataset-2/dataset-2_run_masculine_003.bvh.gz",
    "raise-up-left-hand": "dataset-2/dataset-2_raise-up-left-hand_elderly_004.bvh.gz",
    "wave-both-hands": "dataset-2/dataset-2_wave-both-hands_normal_002.bvh.gz",
    "walk-turn-right": "dataset-2/dataset-2_walk-turn-right_exhausted_004.bvh.gz",
}


def keypoints_of(model: np.ndarray, up: np.ndarray, scale: float, layout: str) -> np.ndarray:
    return make_keypoints(model, layout, up, scale)


def codes_of(model: np.ndarray, fps: float, scheme) -> np.ndarray:
    """Codes of model positions as a live session measures them: up axis and leg length
    from the frames."""
    body = BodyParams(
        tuple(axis_vector(detect_up_axis(model))), leg_length_from_positions(model), fps
    )
    return space_codes(model, body, scheme)


def test_layouts_name_their_points_once_and_in_their_sizes():
    assert {k: len(v) for k, v in LAYOUTS.items()} == {
        "coco17": 17, "body25": 25, "mediapipe33": 33, "h36m17": 17,
    }  # fmt: skip
    for layout, names in LAYOUTS.items():
        assert len(set(names)) == len(names)
        # each joint an average of points: moving every keypoint moves every joint alike
        np.testing.assert_allclose(weights(layout).sum(axis=1), 1.0, rtol=1e-12)
        for side in ("left", "right"):
            assert all(f"{side}_{p}" in names for p in LIMBS)
    # a few places the formats fix: OpenPose's neck and mid-hip, MediaPipe's hips
    assert LAYOUTS["body25"].index("mid_hip") == 8 and LAYOUTS["body25"].index("neck") == 1
    assert LAYOUTS["mediapipe33"][23:25] == ("left_hip", "right_hip")
    assert LAYOUTS["coco17"][5:7] == ("left_shoulder", "right_shoulder")
    assert LAYOUTS["h36m17"][:4] == ("hip", "right_hip", "right_knee", "right_ankle")


def test_the_trunk_by_hand_on_one_frame():
    names = LAYOUTS["coco17"]
    p = np.zeros((17, 3))
    put = {"left_hip": (1, 0, 0), "right_hip": (-1, 0, 0), "left_shoulder": (2, 10, 0),
           "right_shoulder": (-2, 10, 0), "left_ear": (1, 14, 1), "right_ear": (-1, 14, 1),
           "left_wrist": (5, 5, 5)}  # fmt: skip
    for name, xyz in put.items():
        p[names.index(name)] = xyz
    m = model_positions(p, "coco17")
    assert m.shape == (16, 3)
    close = {"rtol": 1e-12, "atol": 1e-12}
    np.testing.assert_allclose(m[MODEL_INDEX["root"]], (0, 10 * ROOT_SHARE, 0), **close)
    np.testing.assert_allclose(m[MODEL_INDEX["spine"]], (0, 10 * SPINE_SHARE, 0), **close)
    np.testing.assert_allclose(m[MODEL_INDEX["head"]], (0, 14, 1), **close)
    np.testing.assert_allclose(
        m[MODEL_INDEX["neck"]], (0, 10 + 4 * NECK_SHARE, NECK_SHARE), **close
    )
    np.testing.assert_array_equal(m[MODEL_INDEX["l_hand"]], (5, 5, 5))
    np.testing.assert_array_equal(m[MODEL_INDEX["r_shoulder"]], (-2, 10, 0))
    assert (ROOT_SHARE, SPINE_SHARE, NECK_SHARE) == (0.05, 0.67, 0.35)


@pytest.mark.parametrize("layout", list(LAYOUTS))
@pytest.mark.parametrize("content", list(CLIPS))
def test_keypoints_of_a_real_clip_keep_its_codes_and_rule_label(layout, content, data_dir):
    clip = load_clip(DATA / CLIPS[content])
    up, scale, fps = np.asarray(clip.body.up), clip.body.scale, clip.body.fps
    m = model_positions(keypoints_of(clip.model_positions, up, scale, layout), layout)
    for joint in ("l_hand", "r_elbow", "l_knee", "r_foot", "head"):  # as the clip has them
        np.testing.assert_allclose(
            m[:, MODEL_INDEX[joint]], clip.model_positions[:, MODEL_INDEX[joint]]
        )
    codes = codes_of(m, fps, clip.scheme)
    same = codes == clip.codes
    # the hips' front bit reads a fraction of a millimetre in the clips (the hip joints beside
    # the pelvis joint): the rebuilt root flips it with the trunk's lean; every other code holds
    hips = [MODEL_INDEX["l_hip"], MODEL_INDEX["r_hip"]]
    others = np.delete(same, hips, axis=1)
    assert others.mean() >= 0.95, others.mean(axis=0)
    # the feet and hands, which the rules read, all but exactly
    assert all(
        same[:, MODEL_INDEX[j]].mean() >= 0.97 for j in ("l_foot", "r_foot", "l_hand", "r_hand")
    )
    assert ((codes[:, hips] ^ clip.codes[:, hips]) & 0b0111 == 0).all()  # left, high, far hold
    want = clip_label(clip.codes, fps, clip.keyspaces.min_frames)
    assert clip_label(codes, fps, clip.keyspaces.min_frames) == want


def test_a_lost_keypoint_loses_the_joints_made_from_it():
    names = LAYOUTS["mediapipe33"]
    p = np.random.default_rng(0).normal(size=(3, 33, 3))
    p[1, names.index("left_hip")] = np.nan
    p[2, names.index("right_ear")] = np.nan
    m = model_positions(p, "mediapipe33")
    lost = np.isnan(m).any(axis=2)
    assert not lost[0].any()
    assert {MODEL_JOINTS[j] for j in np.flatnonzero(lost[1])} == {"root", "spine", "l_hip"}
    assert {MODEL_JOINTS[j] for j in np.flatnonzero(lost[2])} == {"head", "neck"}


def test_a_point_at_exactly_the_origin_is_lost_as_openpose_writes_one():
    """OpenPose and YOLO pose write a point they did not find as zeros; a point with one
    coordinate or two at 0 is a point (on an axis of the estimator's frame)."""
    names = LAYOUTS["body25"]
    p = np.random.default_rng(1).normal(size=(4, 25, 3))
    p[1, names.index("left_knee")] = 0.0
    p[2, names.index("left_knee")] = (0.0, 0.4, 0.0)
    p[2, names.index("right_ankle")] = (0.3, 0.0, 0.0)
    p[3] = 0.0  # no one found in this frame
    lost = np.isnan(model_positions(p, "body25")).any(axis=2)
    assert not lost[0].any() and not lost[2].any()
    assert {MODEL_JOINTS[j] for j in np.flatnonzero(lost[1])} == {"l_knee"}
    assert lost[3].all()


@pytest.mark.parametrize(
    ("layout", "shape"),
    [("coco17", (17, 2)), ("coco17", (33, 3)), ("mediapipe33", (10, 17, 3)), ("body25", (25,)),
     ("h36m17", (2, 3, 17, 3))],
)  # fmt: skip
def test_a_wrong_shape_names_the_layout_and_the_shape(layout, shape):
    with pytest.raises(ValueError, match=rf"{layout} frames are .*got shape \({shape[0]}"):
        model_positions(np.zeros(shape), layout)


def test_an_infinite_keypoint_is_a_value_error():
    p = np.zeros((2, 17, 3))
    p[1, 0, 2] = np.inf  # the nose: no joint is made of it, yet 0 · inf would spread
    with pytest.raises(ValueError, match="coco17 keypoints with an infinite coordinate"):
        model_positions(p, "coco17")


def test_an_unknown_layout_lists_the_layouts():
    with pytest.raises(ValueError, match="unknown keypoint layout 'openpose'; layouts: coco17"):
        model_positions(np.zeros((17, 3)), "openpose")
    with pytest.raises(ValueError, match="unknown keypoint layout 'coco'"):
        make_keypoints(np.zeros((1, 16, 3)), "coco", np.array([0.0, 1.0, 0.0]), 1.0)


def test_an_estimators_hip_centred_y_down_frames_are_recognised_live(caplog, data_dir):
    """As MediaPipe's world landmarks come: metres about the hips' centre (the root never
    moves), y down, a keypoint now and then lost. The session finds the up axis, reads the
    frames as captured in place and holds the lost joints."""
    clip = load_clip(DATA / CLIPS["walk"], as_captured=True)
    up, scale = np.asarray(clip.body.up), clip.body.scale
    points = keypoints_of(clip.model_positions, up, scale, "mediapipe33")
    names = LAYOUTS["mediapipe33"]
    # y down and z away from the camera (a turn, not a mirror image), metres
    points = about_hips(points, "mediapipe33") * np.array([1.0, -1.0, -1.0]) / scale * 0.9
    points[::25, names.index("left_wrist")] = np.nan  # the estimator lost the wrist
    session = Session("cam", SessionSettings())
    with caplog.at_level(logging.WARNING):
        for i, frame in enumerate(model_positions(points, "mediapipe33")):
            session.push(i / clip.body.fps, i, frame, lost=bool(np.isnan(frame).any()))
    assert session.label == "walk"
    assert session.counts["in_place"] == 1 and session.counts["held"] > 0
    assert session.counts["sides_swapped"] == 0
    assert "-y" in caplog.text  # read along the axis the frames stand on
    assert "whose height never changes either" in caplog.text  # its height from the feet


def test_a_lost_joint_is_held_as_live_and_a_longer_loss_named():
    m = np.arange(10 * 16 * 3, dtype=float).reshape(10, 16, 3)
    m[0, 6] = np.nan  # before the hand was first seen: its first place
    m[4:7, 12] = np.nan  # three frames lost: the last place before
    filled, n = fill_lost(m, fps=3.0, hold=1.0)
    assert n == 4 and not np.isnan(filled).any()
    np.testing.assert_array_equal(filled[0, 6], m[1, 6])
    np.testing.assert_array_equal(filled[4:7, 12], np.repeat(m[3:4, 12], 3, axis=0))
    np.testing.assert_array_equal(np.delete(filled, [6, 12], axis=1), np.delete(m, [6, 12], axis=1))
    m[4:8, 12] = np.nan  # four frames at 3 fps: longer than a second
    with pytest.raises(ValueError, match=r"l_foot is lost in frames 4-7 \(1\.33 s\)"):
        fill_lost(m, fps=3.0, hold=1.0)
    m[:, 3] = np.nan
    with pytest.raises(ValueError, match="head is lost in every frame"):
        fill_lost(m, fps=30.0)
    for fps, hold in ((0.0, 1.0), (np.nan, 1.0), (30.0, -1.0)):
        with pytest.raises(ValueError, match="must be"):
            fill_lost(np.zeros((2, 16, 3)), fps, hold)


def test_the_model_bvh_reads_back_as_the_same_joints(data_dir):
    clip = load_clip(DATA / CLIPS["run"])
    m = model_positions(
        keypoints_of(clip.model_positions, np.asarray(clip.body.up), clip.body.scale, "body25"),
        "body25",
    )
    motion = parse_bvh(model_bvh(m, 120.0), "kp.bvh")
    assert motion.fps == 120.0 and motion.n_frames == len(m)
    assert map_skeleton(MODEL_JOINTS, MODEL_PARENTS).mapping == {j: j for j in MODEL_JOINTS}
    back = clip_features(motion)
    assert back.smap.mapping == {j: j for j in MODEL_JOINTS}
    np.testing.assert_allclose(back.model_positions, m, atol=1e-5)  # six decimals in the file
    with pytest.raises(ValueError, match="fill_lost first"):
        model_bvh(np.full((2, 16, 3), np.nan), 30.0)
    with pytest.raises(ValueError, match=r"\(n, 16, 3\)"):
        model_bvh(np.zeros((2, 17, 3)), 30.0)


def test_the_keypoints_command_makes_a_bvh_every_command_reads(tmp_path, capsys, data_dir):
    clip = load_clip(DATA / CLIPS["walk"])
    points = keypoints_of(clip.model_positions, np.asarray(clip.body.up), clip.body.scale, "coco17")
    points[::40, LAYOUTS["coco17"].index("left_wrist")] = np.nan  # lost now and then
    np.save(tmp_path / "take.npy", points.astype(np.float32))
    assert main(["keypoints", str(tmp_path / "take.npy"), "--layout", "coco17", "--fps", "30"]) == 0
    out = capsys.readouterr().out
    held = len(range(0, len(points), 40))
    assert f"take.bvh: {len(points)} frames at 30 fps" in out and f"({held} joint" in out
    assert main(["label", str(tmp_path / "take.bvh"), "--json"]) == 0
    assert '"label": "walk"' in capsys.readouterr().out
    # as OpenPose writes what it did not find: zeros for a point, or for all in a frame
    points[20::40, LAYOUTS["coco17"].index("left_wrist")] = 0.0
    points[1::40] = 0.0
    np.save(tmp_path / "take.npy", points.astype(np.float32))
    assert main(["keypoints", str(tmp_path / "take.npy"), "--layout", "coco17", "--fps", "30"]) == 0
    held += len(range(20, len(points), 40)) + 16 * len(range(1, len(points), 40))
    assert f"({held} joint" in capsys.readouterr().out


def test_a_confidence_column_loses_the_points_below_it(tmp_path, capsys, data_dir):
    """MediaPipe's landmarks carry a visibility: (frames, K, 4). Points under the threshold
    are lost, held up to a second like NaN; a hand hidden for longer is named."""
    clip = load_clip(DATA / CLIPS["walk"])
    points = keypoints_of(
        clip.model_positions, np.asarray(clip.body.up), clip.body.scale, "mediapipe33"
    )
    seen = np.ones(points.shape[:2] + (1,))
    wrist = LAYOUTS["mediapipe33"].index("left_wrist")
    seen[::40, wrist] = 0.2  # unsure now and then
    np.save(tmp_path / "vis.npy", np.concatenate([points, seen], axis=2))
    args = ["keypoints", str(tmp_path / "vis.npy"), "--layout", "mediapipe33", "--fps", "30"]
    assert main(args) == 0
    assert f"({len(range(0, len(points), 40))} joint positions" in capsys.readouterr().out
    assert main([*args, "--min-confidence", "0.1"]) == 0  # all sure enough: nothing held
    assert "(0 joint positions" in capsys.readouterr().out
    seen[:60, wrist] = 0.2  # two seconds unsure
    np.save(tmp_path / "vis.npy", np.concatenate([points, seen], axis=2))
    assert main(args) == 1
    assert "l_hand is lost in frames 0-59" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a usage error: the option's range is 0 to 1
        main([*args, "--min-confidence", "2"])
    assert "expected a number from 0 to 1, got 2" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda p: p.write_text("x"), "not keypoint frames saved by numpy.save"),
        (lambda p: np.save(p, np.zeros((5, 17, 2))), r"or \(frames, K, 4\) with a confidence; got shape \(5, 17, 2\)"),
        (lambda p: np.save(p, np.zeros((5, 16, 3))), r"coco17 frames are \(17, 3\)"),
        (lambda p: np.save(p, np.zeros((17, 3))), r"\(frames >= 1, K, 3\).*got shape \(17, 3\)"),
        (lambda p: np.save(p, np.zeros((5, 17, 5))), r"with a confidence; got shape \(5, 17, 5\)"),
        (lambda p: np.save(p, np.zeros((0, 17, 3))), "got shape \\(0, 17, 3\\)"),
        (lambda p: np.save(p, np.array([["a"] * 3] * 17)), "not an array of numbers"),
        (lambda p: np.save(p, np.full((40, 17, 3), np.nan)), "root is lost in every frame"),
        (lambda p: np.save(p, np.where(np.arange(3)[None, None] == 0, np.inf, 0.0) * np.ones((3, 17, 3))),
         "frame 0 has an infinite coordinate"),
    ],
)  # fmt: skip
def test_bad_keypoint_files_name_the_file_and_what_was_expected(make, says, tmp_path, capsys):
    path = tmp_path / "bad.npy"
    make(path)
    assert main(["keypoints", str(path), "--layout", "coco17", "--fps", "30"]) == 1
    err = capsys.readouterr().err
    assert "bad.npy" in err and __import__("re").search(says, err), err
    assert not (tmp_path / "bad.bvh").exists()
