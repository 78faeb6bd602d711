"""The 16 model joints from the keypoints of markerless, camera-based pose estimators.

A pose estimator on video gives keypoints, not a skeleton: shoulders, elbows,
wrists, hips, knees, ankles and a few points of the face, in a fixed order
per layout, and no spine, neck or root joint. :func:`model_positions` turns
such frames into the model joints, which a live session takes as they are
(``stream.wire.Frame``, the wire's frame message). Layouts (``LAYOUTS``):

* ``coco17``: COCO's 17 keypoints (OpenPose's COCO model, MMPose, YOLO pose
  models, MoveNet);
* ``body25``: OpenPose's BODY_25;
* ``mediapipe33``: MediaPipe Pose / BlazePose's 33 landmarks (its world
  landmarks are metres about the hips' centre: the root never moves, and the
  session reads such frames as captured in place);
* ``h36m17``: Human3.6M's 17 joints, as 3D lifting models (VideoPose3D and
  those after it) give them.

The limbs are the keypoints of the same name: a wrist is the hand and an
ankle the foot, as the model's hand and foot joints are a skeleton's wrist
and ankle. The trunk is placed as a skeleton has it, along the line from the
hips' centre to the shoulders' (``t``): the root ``ROOT_SHARE`` of ``t`` above
the hips' centre (above the hip joints, as a pelvis joint is, so that a hip's
"high" bit does not flicker), the spine (the chest, where a skeleton's arms
meet) ``SPINE_SHARE`` of it; the head at the ears' centre (Human3.6M, whose
"head" is the top of the head: halfway from its thorax to that, about the
ears' height; its "neck" point, often at the nose, is not read) and the neck
``NECK_SHARE`` of the way from
the shoulders' centre to the head. The shares are those of the Bandai Namco
skeletons' pelvis, chest and neck joints, measured on their walks.

Units and axes are the estimator's: every threshold is in leg lengths and
the up axis is found from the frames. A keypoint the estimator lost is NaN
(set NaN where its visibility or confidence is too low): every model joint
made from it is NaN, which a live session holds for up to a second
(``SessionSettings.hold``). Monocular depth jitters; the features are built
for jitter of a few centimetres on every joint (README, "Retrieval results").
"""

from __future__ import annotations

import numpy as np

from engine.skeleton import MODEL_INDEX, N_MODEL

_COCO = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip
_BODY25 = (
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist", "mid_hip", "right_hip", "right_knee",
    "right_ankle", "left_hip", "left_knee", "left_ankle", "right_eye", "left_eye",
    "right_ear", "left_ear", "left_big_toe", "left_small_toe", "left_heel",
    "right_big_toe", "right_small_toe", "right_heel",
)  # fmt: skip
_MEDIAPIPE = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_pinky", "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip
_H36M = (
    "hip", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
    "spine", "thorax", "neck", "head",
    "left_shoulder", "left_elbow", "left_wrist", "right_shoulder", "right_elbow", "right_wrist",
)  # fmt: skip

#: keypoint names in each layout's order
LAYOUTS: dict[str, tuple[str, ...]] = {
    "coco17": _COCO,
    "body25": _BODY25,
    "mediapipe33": _MEDIAPIPE,
    "h36m17": _H36M,
}

#: the root above the hips' centre, as a share of the hips-to-shoulders line
ROOT_SHARE = 0.05
#: the spine (chest) above the hips' centre, as a share of that line
SPINE_SHARE = 0.67
#: the neck from the shoulders' centre towards the head, as a share of that distance
NECK_SHARE = 0.35

#: the points whose centre is the head (a skeleton's head joint, at the top of the neck)
_HEAD = {"coco17": ("left_ear", "right_ear"), "body25": ("left_ear", "right_ear"),
         "mediapipe33": ("left_ear", "right_ear"), "h36m17": ("thorax", "head")}  # fmt: skip

_LIMBS = {
    f"{side[0]}_{model}": f"{side}_{point}"
    for side in ("left", "right")
    for model, point in (
        ("shoulder", "shoulder"), ("elbow", "elbow"), ("hand", "wrist"),
        ("hip", "hip"), ("knee", "knee"), ("foot", "ankle"),
    )
}  # fmt: skip


def model_positions(points: np.ndarray, layout: str) -> np.ndarray:
    """The model joints ``(n, 16, 3)`` (or ``(16, 3)`` for one frame) of keypoint frames
    ``(n, K, 3)`` (or ``(K, 3)``) in a layout of ``LAYOUTS``, in the keypoints' units.

    Raises ``ValueError`` for an unknown layout or a shape that is not K points of 3
    coordinates; a NaN keypoint makes the model joints built from it NaN."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown keypoint layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    names = LAYOUTS[layout]
    p = np.asarray(points, dtype=np.float64)
    if p.ndim not in (2, 3) or p.shape[-2:] != (len(names), 3):
        raise ValueError(
            f"{layout} frames are ({len(names)}, 3) keypoints, or (n, {len(names)}, 3) for n "
            f"frames; got shape {p.shape}"
        )
    one = p.ndim == 2
    if one:
        p = p[None]
    at = {name: p[:, k] for k, name in enumerate(names)}
    out = np.empty((p.shape[0], N_MODEL, 3))
    for model, point in _LIMBS.items():
        out[:, MODEL_INDEX[model]] = at[point]
    hips = 0.5 * (at["left_hip"] + at["right_hip"])
    shoulders = 0.5 * (at["left_shoulder"] + at["right_shoulder"])
    trunk = shoulders - hips
    out[:, MODEL_INDEX["root"]] = hips + ROOT_SHARE * trunk
    out[:, MODEL_INDEX["spine"]] = hips + SPINE_SHARE * trunk
    a, b = _HEAD[layout]
    head = 0.5 * (at[a] + at[b])
    out[:, MODEL_INDEX["head"]] = head
    out[:, MODEL_INDEX["neck"]] = shoulders + NECK_SHARE * (head - shoulders)
    return out[0] if one else out
