"""Synthetic shifts of a clip: the same motion as another performer, body or capture system
would give it, for measuring what generalises (``benchmarks/eval_generalization.py``).

Each takes a clip's model positions ``(n, 16, 3)`` (file units, its up vector and leg
length known) and returns new model positions, and :func:`as_motion` makes a
:class:`mocaprec.engine.bvh.Motion` of them that every reader takes (the 16 model joints in
position channels, as ``mocaprec keypoints`` writes a file). The label is kept, except
by :func:`mirrored`, whose labels swap sides (:func:`mirrored_label`).

* :func:`smaller_gestures`: each arm bone turned toward where it was in the first
  frame (the rest pose: arms down), by ``1 - amplitude`` of the way: a raise kept
  lower, so that a hand may stop below its shoulder;
* :func:`tempo`: the same frames played faster or slower (a frame rate times ``factor``);
* :func:`body_proportions`: arms, legs and trunk bones scaled apart, the root's travel
  and height with the legs (a longer leg covers more ground at the same cadence);
* :func:`mirrored`: the mirror image, left named left (a right-hand raise becomes a
  left-hand raise);
* :func:`jittered`: Gaussian noise on every coordinate (camera-based capture);
* :func:`resampled`: another frame rate, linearly.

The scale benchmark's copies (:func:`augmented`) draw several of these at once.

:func:`cmu_named` renames a model BVH's joints as CMU's ASF-converted files name them.
"""

from __future__ import annotations

import numpy as np

from mocaprec.engine.bvh import Motion, parse_bvh
from mocaprec.engine.keypoints import MODEL_PARENTS, model_bvh
from mocaprec.engine.skeleton import MIRROR, MODEL_INDEX, N_MODEL

__all__ = [
    "ARM_BONES",
    "AUGMENT",
    "JITTER",
    "SHIFTS",
    "as_motion",
    "augmented",
    "body_proportions",
    "cmu_named",
    "jittered",
    "mirrored",
    "mirrored_label",
    "resampled",
    "shift_clip",
    "shifted_label",
    "smaller_gestures",
    "tempo",
]

#: the bones an arm moves, each (parent joint, child joint), shoulder first
ARM_BONES = tuple(
    (MODEL_INDEX[f"{s}_{a}"], MODEL_INDEX[f"{s}_{b}"])
    for s in "lr"
    for a, b in (("shoulder", "elbow"), ("elbow", "hand"))
)
_PARENTS = np.asarray(MODEL_PARENTS)


def _depth(j: int) -> int:
    d = 0
    while MODEL_PARENTS[j] >= 0:
        j = MODEL_PARENTS[j]
        d += 1
    return d


_ORDER = sorted(range(N_MODEL), key=_depth)
_LIMB = {
    **{MODEL_INDEX[f"{s}_{j}"]: "arms" for s in "lr" for j in ("elbow", "hand")},
    **{MODEL_INDEX[f"{s}_{j}"]: "legs" for s in "lr" for j in ("knee", "foot")},
    **{MODEL_INDEX[j]: "trunk" for j in ("spine", "neck", "head")},
    **{MODEL_INDEX[f"{s}_{j}"]: "trunk" for s in "lr" for j in ("shoulder", "hip")},
}


def _slerp(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    """Unit vectors ``a`` turned toward ``b`` by ``t`` of the angle between them (rows)."""
    dot = np.clip(np.sum(a * b, axis=-1, keepdims=True), -1.0, 1.0)
    angle = np.arccos(dot)
    small = np.sin(angle) < 1e-9
    sin = np.where(small, 1.0, np.sin(angle))
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * angle) / sin)
    wb = np.where(small, t, np.sin(t * angle) / sin)
    out = wa * a + wb * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def smaller_gestures(model: np.ndarray, amplitude: float) -> np.ndarray:
    """The arms' motion at ``amplitude`` (0..1) of its angle from the first frame's pose:
    every arm bone keeps its length and turns toward its first-frame direction."""
    out = np.array(model, dtype=np.float64)
    for parent, child in ARM_BONES:  # shoulder to elbow before elbow to hand
        bone = model[:, child] - model[:, parent]
        length = np.linalg.norm(bone, axis=-1, keepdims=True)
        unit = bone / np.maximum(length, 1e-12)
        rest = np.broadcast_to(unit[0], unit.shape)
        out[:, child] = out[:, parent] + _slerp(rest, unit, amplitude) * length
    return out


def tempo(fps: float, factor: float) -> float:
    """The frame rate that plays a clip ``factor`` times as fast (1.4: faster)."""
    return fps * factor


def body_proportions(
    model: np.ndarray, up: np.ndarray, *, arms: float = 1.0, legs: float = 1.0, trunk: float = 1.0
) -> np.ndarray:
    """Bones scaled per limb; the root moved as the legs are scaled about the first frame's
    point on the ground (its height over the lowest foot, and its travel)."""
    model = np.asarray(model, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    feet = model[:, [MODEL_INDEX["l_foot"], MODEL_INDEX["r_foot"]]]
    ground = float((feet @ up).min())
    root = model[:, MODEL_INDEX["root"]]
    anchor = root[0] - (root[0] @ up - ground) * up  # under the first frame's root
    out = np.empty_like(model)
    out[:, MODEL_INDEX["root"]] = anchor + (root - anchor) * legs
    factors = {"arms": arms, "legs": legs, "trunk": trunk}
    for j in _ORDER:
        p = _PARENTS[j]
        if p < 0:
            continue
        out[:, j] = out[:, p] + (model[:, j] - model[:, p]) * factors[_LIMB[j]]
    return out


def mirrored(model: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The mirror image across a vertical plane, each joint named for its own side again."""
    axis = (int(np.argmax(np.abs(up))) + 1) % 3  # the horizontal axis after up's
    flip = np.ones(3)
    flip[axis] = -1.0
    return (np.asarray(model, dtype=np.float64) * flip)[:, list(MIRROR)]


def mirrored_label(label: str) -> str:
    """The label of the mirror image: left for right and right for left."""
    return label.replace("left", "\0").replace("right", "left").replace("\0", "right")


def jittered(model: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise of ``sigma`` (the positions' units) on every coordinate."""
    return model + rng.normal(0.0, sigma, np.shape(model))


def resampled(model: np.ndarray, fps: float, new_fps: float) -> np.ndarray:
    """The frames at ``new_fps``, interpolated linearly over the same span."""
    n = len(model)
    t_old = np.arange(n) / fps
    t_new = np.arange(0.0, t_old[-1] + 1e-9, 1.0 / new_fps)
    flat = np.asarray(model, dtype=np.float64).reshape(n, -1)
    out = np.stack([np.interp(t_new, t_old, flat[:, k]) for k in range(flat.shape[1])], axis=1)
    return out.reshape(len(t_new), N_MODEL, 3)


#: model joint names as CMU's converted BVH files write them
CMU = {
    "root": "Hips", "spine": "Spine1", "neck": "Neck1", "head": "Head",
    "l_shoulder": "LeftArm", "l_elbow": "LeftForeArm", "l_hand": "LeftHand",
    "r_shoulder": "RightArm", "r_elbow": "RightForeArm", "r_hand": "RightHand",
    "l_hip": "LeftUpLeg", "l_knee": "LeftLeg", "l_foot": "LeftFoot",
    "r_hip": "RightUpLeg", "r_knee": "RightLeg", "r_foot": "RightFoot",
}  # fmt: skip


def cmu_named(text: str) -> str:
    """A model BVH text (:func:`mocaprec.engine.keypoints.model_bvh`) with CMU's joint names."""
    lines = []
    for line in text.split("\n"):
        words = line.split()
        if len(words) == 2 and words[0] in ("ROOT", "JOINT") and words[1] in CMU:
            line = line.replace(words[1], CMU[words[1]])
        lines.append(line)
    return "\n".join(lines)


def as_motion(model: np.ndarray, fps: float, source: str, *, cmu: bool = False) -> Motion:
    """A Motion of model positions, read back as a file of them is read."""
    text = model_bvh(model, fps)
    return parse_bvh(cmu_named(text) if cmu else text, source)


#: the shifts :func:`shift_clip` makes, by the names ``mocaprec eval --shift`` takes
SHIFTS = (
    "gestures-0.8",
    "gestures-0.6",
    "tempo-0.7",
    "tempo-1.4",
    "body+15",
    "body-15",
    "mirrored",
    "jittered",
    "120fps-cmu",
)
#: leg lengths of the ``jittered`` shift's noise (4 cm on the Bandai clips' 80-cm legs)
JITTER = 0.05


def shift_clip(clip, name: str, seed: int = 0) -> Motion:
    """The Motion of a clip's frames (:class:`mocaprec.engine.clip.ClipFeatures`) under the shift
    ``name`` of :data:`SHIFTS`: ``gestures-A`` (arms at A of their amplitude), ``tempo-F``
    (F times as fast), ``body+15``/``body-15`` (arms 15 % longer and legs 15 % shorter, or
    the other way), ``mirrored`` (labels: :func:`mirrored_label`), ``jittered``
    (:data:`JITTER`, from ``seed``), ``120fps-cmu`` (120 fps, CMU's joint names)."""
    model, fps, up = clip.model_positions, clip.body.fps, np.asarray(clip.body.up)
    source = f"{clip.motion.source} ({name})"
    kind, _, value = name.partition("-")
    if kind == "gestures":
        return as_motion(smaller_gestures(model, float(value)), fps, source)
    if kind == "tempo":
        return as_motion(model, tempo(fps, float(value)), source)
    if name in ("body+15", "body-15"):
        arms, legs = (1.15, 0.85) if name == "body+15" else (0.85, 1.15)
        return as_motion(body_proportions(model, up, arms=arms, legs=legs), fps, source)
    if name == "mirrored":
        return as_motion(mirrored(model, up), fps, source)
    if name == "jittered":
        rng = np.random.default_rng(seed)
        return as_motion(jittered(model, JITTER * clip.body.scale, rng), fps, source)
    if name == "120fps-cmu":
        return as_motion(resampled(model, fps, 120.0), 120.0, source, cmu=True)
    raise ValueError(f"unknown shift {name!r}: one of {', '.join(SHIFTS)}")


#: ranges each augmented copy draws from (:func:`augmented`): mild enough that the motion
#: stays what its label says, as another take of another performer would vary
AUGMENT = {
    "tempo": (0.85, 1.18),  # times as fast
    "arms": (0.92, 1.08),  # bone lengths, times
    "legs": (0.92, 1.08),
    "gestures": (0.8, 1.0),  # arm amplitude (smaller_gestures)
    "jitter": (0.0, 0.01),  # leg lengths of noise
}
#: chance that a copy is the mirror image (its label's sides swapped)
MIRROR_SHARE = 0.5


def augmented(clip, rng: np.random.Generator) -> tuple[np.ndarray, float, float, bool]:
    """A label-preserving copy of a clip's motion, for scale data: its model positions,
    frame rate, leg length and whether it is the mirror image (then its label is
    :func:`mirrored_label` of the clip's). Each of :data:`AUGMENT` drawn uniformly."""
    draw = {k: float(rng.uniform(*v)) for k, v in AUGMENT.items()}
    up = np.asarray(clip.body.up)
    model = body_proportions(clip.model_positions, up, arms=draw["arms"], legs=draw["legs"])
    model = smaller_gestures(model, draw["gestures"])
    mirror = bool(rng.random() < MIRROR_SHARE)
    if mirror:
        model = mirrored(model, up)
    scale = clip.body.scale * draw["legs"]
    model = jittered(model, draw["jitter"] * scale, rng)
    return model, tempo(clip.body.fps, draw["tempo"]), scale, mirror


def shifted_label(label: str, name: str) -> str:
    """A clip's label under the shift ``name``: swapped sides when mirrored, else the same."""
    return mirrored_label(label) if name == "mirrored" else label
