"""The 16 model joints from the keypoints of markerless, camera-based pose estimators.

A pose estimator on video gives keypoints, not a skeleton: shoulders, elbows,
wrists, hips, knees, ankles and a few points of the face, in a fixed order
per layout, and no spine, neck or root joint. :func:`model_positions` turns
such frames into the model joints, which a live session takes as they are
(``mocaprec.stream.wire.Frame``, the wire's frame message); :func:`fill_lost` and
:func:`model_bvh` make a recording of them a BVH file that every command
reads (``mocaprec keypoints``). Layouts (``LAYOUTS``):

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
skeletons' pelvis, chest and neck joints on their walks (``benchmarks/keypoint_trunk.py``).

Units and axes are the estimator's: every threshold is in leg lengths and
the up axis is found from the frames. A keypoint the estimator lost is NaN
(set NaN where its visibility or confidence is too low) or exactly (0, 0, 0),
as OpenPose and YOLO pose write a point they did not find (no estimator's
3D point lands there exactly; the hips' centre of world landmarks is
between two points, not one): every model joint
made from it is NaN, which a live session holds for up to a second
(``SessionSettings.hold``). Monocular depth jitters; the features are built
for jitter of a few centimetres on every joint (docs/results.md).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import BinaryIO

import numpy as np

from mocaprec.engine.files import write_atomically
from mocaprec.engine.skeleton import MODEL_INDEX, MODEL_JOINTS, N_MODEL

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

LAYOUTS: dict[str, tuple[str, ...]] = {
    "coco17": _COCO,
    "body25": _BODY25,
    "mediapipe33": _MEDIAPIPE,
    "h36m17": _H36M,
}
"""Keypoint names in each layout's order: ``coco17``, ``body25``, ``mediapipe33``, ``h36m17``."""

#: the root above the hips' centre, as a share of the hips-to-shoulders line
ROOT_SHARE = 0.05
#: the spine (chest) above the hips' centre, as a share of that line
SPINE_SHARE = 0.67
#: the neck from the shoulders' centre towards the head, as a share of that distance
NECK_SHARE = 0.35

#: the points whose centre is the head (a skeleton's head joint, at the top of the neck)
_HEAD = {"coco17": ("left_ear", "right_ear"), "body25": ("left_ear", "right_ear"),
         "mediapipe33": ("left_ear", "right_ear"), "h36m17": ("thorax", "head")}  # fmt: skip

#: each limb keypoint and the model joint it is (on either side)
_LIMBS_OF = {"shoulder": "shoulder", "elbow": "elbow", "wrist": "hand", "hip": "hip",
             "knee": "knee", "ankle": "foot"}  # fmt: skip
_LIMBS = {
    f"{side[0]}_{joint}": f"{side}_{point}"
    for side in ("left", "right")
    for point, joint in _LIMBS_OF.items()
}


@functools.cache
def weights(layout: str) -> np.ndarray:
    """``(16, K)``: each model joint as a weighted sum of the layout's keypoints (the limbs
    a keypoint each, the trunk and head as the module docstring places them)."""
    names = LAYOUTS[layout]
    w = np.zeros((N_MODEL, len(names)))

    def add(joint: str, share: float, *points: str) -> None:
        for point in points:
            w[MODEL_INDEX[joint], names.index(point)] += share / len(points)

    for joint, point in _LIMBS.items():
        add(joint, 1.0, point)
    hips, shoulders, head = (
        ("left_hip", "right_hip"),
        ("left_shoulder", "right_shoulder"),
        _HEAD[layout],
    )
    for joint, share in (("root", ROOT_SHARE), ("spine", SPINE_SHARE)):
        add(joint, 1.0 - share, *hips)  # hips + share · (shoulders − hips)
        add(joint, share, *shoulders)
    add("head", 1.0, *head)
    add("neck", 1.0 - NECK_SHARE, *shoulders)  # shoulders + share · (head − shoulders)
    add("neck", NECK_SHARE, *head)
    w.setflags(write=False)
    return w


def model_positions(points: np.ndarray, layout: str) -> np.ndarray:
    """The model joints ``(n, 16, 3)`` (or ``(16, 3)`` for one frame) of keypoint frames
    ``(n, K, 3)`` (or ``(K, 3)``) in a layout of ``LAYOUTS``, in the keypoints' units:
    :func:`weights` of the layout times the keypoints.

    Raises ``ValueError`` for an unknown layout, a shape that is not K points of 3
    coordinates or an infinite coordinate; a lost keypoint (NaN, or exactly (0, 0, 0)
    as OpenPose writes a point it did not find) makes the model joints built from it
    NaN, and only those."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown keypoint layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    names = LAYOUTS[layout]
    p = np.asarray(points, dtype=np.float64)
    if p.ndim not in (2, 3) or p.shape[-2:] != (len(names), 3):
        raise ValueError(
            f"{layout} frames are ({len(names)}, 3) keypoints, or (n, {len(names)}, 3) for n "
            f"frames; got shape {p.shape}"
        )
    w = weights(layout)
    if p.all() and np.isfinite(p).all():  # as nearly every frame comes: nothing lost
        return w @ p  # (16, K) @ (…, K, 3)
    if np.isinf(p).any():  # 0 · ∞ is NaN: it would lose joints not made of that point
        raise ValueError(f"{layout} keypoints with an infinite coordinate")
    # lost: NaN, or at exactly (0, 0, 0), where OpenPose and YOLO pose put a point not found
    lost = np.isnan(p).any(axis=-1) | (p == 0.0).all(axis=-1)  # (…, K)
    if not lost.any():
        return w @ p
    out = w @ np.where(lost[..., None], 0.0, p)  # 0 · NaN is NaN: the lost points out first
    out[(lost.astype(np.float64) @ (w != 0).T) > 0] = np.nan  # every joint made of one
    return out


def about_hips(points: np.ndarray, layout: str) -> np.ndarray:
    """Keypoint frames ``(…, K, 3)`` moved so that each frame's hips' centre is at the origin,
    as a pose estimator's world landmarks (MediaPipe) and 3D lifters' poses come."""
    names = LAYOUTS[layout]
    p = np.asarray(points, dtype=np.float64)
    centre = 0.5 * (p[..., names.index("left_hip"), :] + p[..., names.index("right_hip"), :])
    return p - centre[..., None, :]


#: the model joints' parents in the BVH :func:`model_bvh` writes (-1: the root)
MODEL_PARENTS: tuple[int, ...] = tuple(
    -1 if parent is None else MODEL_INDEX[parent]
    for parent in (
        None, "root", "spine", "neck",
        "spine", "l_shoulder", "l_elbow", "spine", "r_shoulder", "r_elbow",
        "root", "l_hip", "l_knee", "root", "r_hip", "r_knee",
    )
)  # fmt: skip


def fill_lost(model: np.ndarray, fps: float, hold: float = 1.0) -> tuple[np.ndarray, int]:
    """Model frames ``(n, 16, 3)`` with each lost (NaN) joint at its last position, as a live
    session holds it (at its first position before it was first seen), for up to ``hold``
    seconds; returns them and how many joint positions were filled.

    Raises ``ValueError`` naming the joint and the frames where it was lost for longer, or
    in every frame."""
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a rate > 0, got {fps}")
    if not (np.isfinite(hold) and hold >= 0):
        raise ValueError(f"hold must be a time >= 0 s, got {hold}")
    out = np.array(model, dtype=np.float64)
    longest = max(0, int(np.floor(hold * fps + 1e-9)))
    filled = 0
    for j, name in enumerate(MODEL_JOINTS):
        lost = np.isnan(out[:, j]).any(axis=1)
        if not lost.any():
            continue
        seen = np.flatnonzero(~lost)
        if not len(seen):
            raise ValueError(f"{name} is lost in every frame: no keypoint to make it of")
        edges = np.flatnonzero(np.diff(np.concatenate([[0], lost.view(np.int8), [0]])))
        for start, end in zip(edges[::2], edges[1::2], strict=True):  # runs of lost frames
            if end - start > longest:
                raise ValueError(
                    f"{name} is lost in frames {start}-{end - 1} ({(end - start) / fps:.2f} s), "
                    f"longer than the {hold:g} s a joint is held"
                )
            out[start:end, j] = out[start - 1, j] if start > 0 else out[end, j]
            filled += end - start
    return out, filled


def model_bvh(model: np.ndarray, fps: float) -> str:
    """A BVH text of model frames ``(n, 16, 3)`` (no NaN): the 16 model joints by their names
    (:data:`MODEL_PARENTS`), every OFFSET zero and every joint's place in position channels
    relative to its parent, rotations zero; mocaprec maps it onto the model as it is."""
    model = np.asarray(model, dtype=np.float64)
    if model.ndim != 3 or model.shape[1:] != (N_MODEL, 3):
        raise ValueError(f"model frames are (n, {N_MODEL}, 3), got shape {model.shape}")
    if not np.isfinite(model).all():
        raise ValueError("model frames with a lost (NaN) or infinite joint: fill_lost first")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a rate > 0, got {fps}")
    children: dict[int, list[int]] = {}
    for j, parent in enumerate(MODEL_PARENTS):
        children.setdefault(parent, []).append(j)
    lines = ["HIERARCHY"]
    order: list[int] = []

    def node(j: int, depth: int) -> None:
        pad = "\t" * depth
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {MODEL_JOINTS[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET 0.0 0.0 0.0")
        if depth == 0:
            lines.append(
                f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
            )
        else:
            lines.append(f"{pad}\tCHANNELS 3 Xposition Yposition Zposition")
        order.append(j)
        for child in children.get(j, []):
            node(child, depth + 1)
        if j not in children:
            end_site = ["End Site", "{", "\tOFFSET 0.0 0.0 0.0", "}"]
            lines.extend(f"{pad}\t{line}" for line in end_site)
        lines.append(f"{pad}}}")

    node(MODEL_PARENTS.index(-1), 0)
    parents = np.array(MODEL_PARENTS)
    local = model - np.where(parents[None, :, None] >= 0, model[:, np.maximum(parents, 0)], 0.0)
    rows = local[:, order].reshape(len(model), -1)
    rows = np.insert(rows, [3, 3, 3], 0.0, axis=1)  # the root's rotations, after its position
    lines += ["MOTION", f"Frames: {len(model)}", f"Frame Time: {1.0 / fps:.10f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def keypoints_of(model: np.ndarray, layout: str, up: np.ndarray, scale: float) -> np.ndarray:
    """The keypoints ``(n, K, 3)`` of a layout that a skeleton's model joints ``(n, 16, 3)``
    stand for (``up`` the capture's unit up vector, ``scale`` its leg length): each limb
    keypoint its joint, the ears 0.08 leg lengths either side of the head joint, eyes and
    nose in front of it, Human3.6M's thorax the shoulders' centre and its head top as far
    above the head joint; points no model joint stands for (fingers, heels, toes, mouth)
    at the head. :func:`model_positions` of them gives the joints back but for the
    trunk it rebuilds: what a pose estimator would see of a capture, without its errors,
    to try a keypoint pipeline on skeleton captures."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown keypoint layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    model = np.asarray(model, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    at = {name: model[:, MODEL_INDEX[name]] for name in MODEL_JOINTS}
    left = at["l_hip"] - at["r_hip"]
    left = left - (left @ up)[:, None] * up
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    front = np.cross(left, up)
    head, shoulders = at["head"], 0.5 * (at["l_shoulder"] + at["r_shoulder"])
    points = {"nose": head + 0.12 * scale * front, "neck": shoulders, "thorax": shoulders,
              "head": 2 * head - shoulders}  # fmt: skip
    for side, sign in (("left", 1.0), ("right", -1.0)):
        for point, joint in _LIMBS_OF.items():
            points[f"{side}_{point}"] = at[f"{side[0]}_{joint}"]
        points[f"{side}_ear"] = head + sign * 0.08 * scale * left
        points[f"{side}_eye"] = head + scale * (sign * 0.04 * left + 0.1 * front + 0.03 * up)
    points["hip"] = points["mid_hip"] = 0.5 * (points["left_hip"] + points["right_hip"])
    points["spine"] = 0.5 * (points["hip"] + shoulders)
    return np.stack([points.get(name, head) for name in LAYOUTS[layout]], axis=1)


def keypoints_file_to_bvh(
    path: str | Path,
    layout: str,
    fps: float,
    out: str | Path | None = None,
    hold: float = 1.0,
    min_confidence: float = 0.5,
) -> tuple[Path, int, int]:
    """Read ``(frames, K, 3)`` keypoints saved by ``numpy.save``, or ``(frames, K, 4)`` with a
    confidence (MediaPipe's visibility, a detector's score) in the fourth column, a point
    below ``min_confidence`` taken as lost; write their model joints as a BVH
    (:func:`mocaprec.engine.keypoints.model_bvh`) beside them or at ``out``; returns the BVH's path,
    the frames and the joint positions of lost keypoints held. Errors name the file."""
    try:
        points = np.load(path, allow_pickle=False)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the file: {exc.strerror or exc}") from None
    except (ValueError, EOFError):  # not .npy, truncated, or objects (pickles are not read)
        raise ValueError(
            f"{path}: not keypoint frames saved by numpy.save (an .npy array of numbers)"
        ) from None
    if not isinstance(points, np.ndarray) or not np.issubdtype(points.dtype, np.number):
        raise ValueError(f"{path}: not an array of numbers (an .npz archive, or text?)")
    try:
        if points.ndim != 3 or len(points) == 0 or points.shape[2] not in (3, 4):
            raise ValueError(
                f"keypoint frames are (frames >= 1, K, 3) for K points of 3 coordinates, or "
                f"(frames, K, 4) with a confidence; got shape {points.shape}"
            )
        if points.shape[2] == 4:  # x, y, z, confidence: a point below the threshold is lost
            if not (np.isfinite(min_confidence) and 0 <= min_confidence <= 1):
                raise ValueError(f"min_confidence must be in [0, 1], got {min_confidence}")
            sure = points[:, :, 3] >= min_confidence
            points = np.where(sure[..., None], points[:, :, :3], np.nan)
        if np.isinf(points).any():
            frame = int(np.flatnonzero(np.isinf(points).any(axis=(1, 2)))[0])
            raise ValueError(f"frame {frame} has an infinite coordinate")
        model, held = fill_lost(model_positions(points, layout), fps, hold)
        text = model_bvh(model, fps)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    target = Path(out) if out else Path(path).with_suffix(".bvh")
    write_atomically(target, lambda fh: _write(fh, text.encode("ascii")), "the BVH file")
    return target, len(model), held


def _write(fh: BinaryIO, data: bytes) -> None:
    fh.write(data)
