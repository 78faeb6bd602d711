"""The 16-joint model (paper §3.1, fig. 1) and the mapping of source skeletons onto it.

Model joints, in the order used everywhere (arrays, JSON, the wire)::

    root, spine, neck, head,
    l_shoulder, l_elbow, l_hand, r_shoulder, r_elbow, r_hand,
    l_hip, l_knee, l_foot, r_hip, r_knee, r_foot

"shoulder" is the shoulder *joint* (the top of the upper arm), not the
clavicle; "hip" is the top of the thigh; "spine" is the chest, where neck and
arms branch off. Source joints are found by name (case-insensitive, for the
Bandai, Mixamo, CMU, Rokoko, VMC/Unity, VRoid, Unreal, OptiTrack Motive, 3ds Max
Biped and CAT, Xsens (MVN and its BVH), iPi, SMPL, Kinect, DAZ Genesis, Blender Rigify, the
BVH format's Biovision sample and MikuMikuDance (``左ひじ``) conventions: ``Hand_L``, ``LeftHand``,
``mixamorig:LeftHand``, ``lhand``, ``L_Wrist``, ``Bip01 L Hand``, ``WRIST_LEFT``,
``lShldrBend``, ``J_Bip_L_Hand``, ``hand_l``, ``LFArm`` …; a prefix shared by every
joint, such as Motive's asset name ``Skeleton1_``, is read past)
and by structure where names leave a choice (spine = the joint where neck and
both arms meet; where the head hangs straight from it, that joint is the neck and
the spine is the one below it, or where there is none but the root, that joint is
the spine, the head joint the neck and the head its End Site (:func:`map_hierarchy`);
where the neck ends the chain, its End Site the
head, the head is read at the neck's joint and the neck below it) or say nothing
(neck and head: the chain leaving the arms' meeting point towards neither arm),
or given explicitly by a JSON mapping file ``{"root": "Hips", "spine": "Chest", ...}``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from mocaprec.engine.errors import SkeletonError
from mocaprec.engine.kernels import kernel

MODEL_JOINTS: tuple[str, ...] = (
    "root",
    "spine",
    "neck",
    "head",
    "l_shoulder",
    "l_elbow",
    "l_hand",
    "r_shoulder",
    "r_elbow",
    "r_hand",
    "l_hip",
    "l_knee",
    "l_foot",
    "r_hip",
    "r_knee",
    "r_foot",
)
"""The 16 joints of the model every skeleton is mapped to, in the order of every array."""
MODEL_INDEX: dict[str, int] = {name: i for i, name in enumerate(MODEL_JOINTS)}
N_MODEL = len(MODEL_JOINTS)
#: model joint k's other side (itself for root, spine, neck and head)
MIRROR: tuple[int, ...] = tuple(
    MODEL_INDEX[{"l": "r", "r": "l"}[m[0]] + m[1:]] if m[:2] in ("l_", "r_") else k
    for k, m in enumerate(MODEL_JOINTS)
)

# Base names per sided model part, best first. "shoulder" comes last for the
# shoulder joint: in Bandai, Mixamo, Rokoko and Unity skeletons it names the
# clavicle, and is the shoulder joint only where nothing better exists.
# "wrist" and "ankle" come first: where a skeleton has both (SMPL, Kinect, CMU
# ASF), "hand" and "foot" name the palm or the toes beyond them (3ds Max CAT calls
# the hand the palm); DAZ Genesis
# splits a limb joint into bend and twist joints, the bend being the joint.
_SIDED_BASES: dict[str, tuple[str, ...]] = {
    "shoulder": ("upperarm", "uparm", "uarm", "arm", "humerus", "shldrbend", "shldr", "shoulder"),
    "elbow": ("lowerarm", "forearm", "forearmbend", "loarm", "lowarm", "farm", "radius", "elbow"),
    "hand": ("wrist", "hand", "palm"),
    "hip": ("upperleg", "upleg", "thigh", "thighbend", "femur", "hip"),
    "knee": ("lowerleg", "leg", "shin", "calf", "tibia", "loleg", "lowleg", "knee"),
    "foot": ("ankle", "foot"),
}
_CENTRE_BASES: dict[str, tuple[str, ...]] = {
    "root": ("hips", "pelvis", "hip", "root", "spinebase"),
    "neck": ("neck", "lowerneck", "necklower", "neck1", "upperneck"),
    "head": ("head",),
}
_SPINE_BASES = (
    "chest", "upperchest", "chestupper", "spinechest", "spineshoulder", "spine3", "spine2",
    "thorax", "upperback", "spine1", "spine",
)  # fmt: skip
_PREFIXES = ("mixamorig", "bip01", "bip001", "character1", "character", "armature", "jbip")
_SEPARATORS = "_:| .-"


# MikuMikuDance's standard bone names (PMX), whole names only, 左/右 the side: read as the
# English names its community uses ("Leg" the thigh above "Knee"). IK targets (左足ＩＫ), twist
# (左腕捩) and deform (左足D) bones are other names and read as nothing.
_MMD_CENTRE = {"センター": "center", "下半身": "lowerbody", "上半身": "upperbody",
               "上半身2": "upperbody2", "上半身3": "upperbody3", "首": "neck", "頭": "head"}  # fmt: skip
_MMD_SIDED = {"肩": "shoulder", "腕": "arm", "ひじ": "elbow", "手首": "wrist", "足": "leg",
              "ひざ": "knee", "足首": "ankle", "つま先": "toe"}  # fmt: skip


def _mmd(name: str) -> str:
    """An MMD standard bone name in English (``左ひじ`` → ``leftelbow``), else the name."""
    if name in _MMD_CENTRE:
        return _MMD_CENTRE[name]
    side = {"左": "left", "右": "right"}.get(name[:1])
    if side and name[1:] in _MMD_SIDED:
        return side + _MMD_SIDED[name[1:]]
    return name


def _normalise(name: str) -> str:
    name = _mmd(name.rsplit(":", 1)[-1].rsplit("|", 1)[-1])
    key = re.sub(r"[^a-z0-9]", "", name.lower())
    for prefix in _PREFIXES:
        if key.startswith(prefix) and len(key) > len(prefix):
            return key[len(prefix) :]
    return key


def _shared_prefix(names: Sequence[str]) -> str:
    """What every name starts with up to a separator, as an asset name (``Skeleton1_Hip``,
    ``Char01 LeftArm``): read without it. Empty when a name would be nothing but it."""
    if len(names) < 2:
        return ""
    first, last = min(names), max(names)
    k = 0
    while k < min(len(first), len(last)) and first[k] == last[k]:
        k += 1
    cut = max((i for i in range(k) if first[i] in _SEPARATORS), default=-1) + 1
    prefix = first[:cut]
    return prefix if all(len(n) > cut for n in names) else ""


def _splits(name: str) -> list[tuple[str | None, str]]:
    """Possible (side, base) readings of a joint name; side is 'l', 'r' or None."""
    key = _normalise(name)
    out: list[tuple[str | None, str]] = [(None, key)]
    for word, side in (("left", "l"), ("right", "r")):
        if word in key:
            out.append((side, key.replace(word, "", 1)))
    raw = _mmd(name.rsplit(":", 1)[-1]).lower()
    # VRoid's centre marker: J_Bip_C_Hips
    if re.search(r"(^|[^a-z])c([^a-z]|$)", raw):
        out.append((None, _normalise(re.sub(r"(^|[^a-z])c([^a-z]|$)", r"\1\2", raw, count=1))))
    # separated one-letter sides: Hand_L, l_wrist, Bip01 L Thigh, hand.l
    for side in ("l", "r"):
        if re.search(rf"(^|[^a-z]){side}([^a-z]|$)", raw):
            base = re.sub(rf"(^|[^a-z]){side}([^a-z]|$)", r"\1\2", raw, count=1)
            base = _normalise(base)
            out.append((side, base))
    # glued one-letter sides: lhand, rfoot, LHipJoint, HandL
    if len(key) > 1 and key[0] in "lr":
        out.append((key[0], key[1:]))
    if len(key) > 1 and key[-1] in "lr":
        out.append((key[-1], key[:-1]))
    return out


@dataclass(frozen=True)
class SkeletonMap:
    """Which source joint stands for each model joint.

    ``indices[k]`` is the index, among the source joints (file order, end
    sites excluded), of model joint ``MODEL_JOINTS[k]``; ``source_names`` are
    all source joint names. With ``nodes`` (:func:`map_hierarchy`: the head read
    at an End Site) both count every node of the hierarchy, End Sites included
    (named ``<parent>_end``), and positions are those of every node
    (``forward_kinematics(..., end_sites=True)``).
    """

    indices: tuple[int, ...]
    source_names: tuple[str, ...]
    nodes: bool = False

    def __post_init__(self) -> None:
        if len(self.indices) != N_MODEL:
            raise ValueError(f"a SkeletonMap needs {N_MODEL} indices, got {len(self.indices)}")

    @property
    def mapping(self) -> dict[str, str]:
        """``{model joint: source joint name}``."""
        return {m: self.source_names[i] for m, i in zip(MODEL_JOINTS, self.indices, strict=True)}

    def model_positions(self, positions: np.ndarray) -> np.ndarray:
        """``(n_frames, 16, 3)`` model joint positions from ``(n_frames, n_source, 3)``."""
        return np.ascontiguousarray(positions[:, list(self.indices)])

    def with_sides_swapped(self) -> SkeletonMap:
        """The same joints with left and right exchanged (``l_hand`` takes ``r_hand``'s joint)."""
        return SkeletonMap(tuple(self.indices[k] for k in MIRROR), self.source_names, self.nodes)


def _ancestors(index: int, parents: np.ndarray) -> list[int]:
    chain = []
    while index >= 0:
        chain.append(index)
        index = int(parents[index])
    return chain


def _depth(index: int, parents: np.ndarray) -> int:
    return len(_ancestors(index, parents))


def _is_descendant(child: int, ancestor: int, parents: np.ndarray) -> bool:
    return ancestor in _ancestors(child, parents)[1:]


def _common_ancestor(indices: Sequence[int], parents: np.ndarray) -> int | None:
    chains = [_ancestors(i, parents) for i in indices]
    shared = set(chains[0]).intersection(*chains[1:])
    for node in chains[0]:
        if node in shared:
            return node
    return None


def _neck_and_head_by_structure(found: dict[str, int], parents: np.ndarray) -> None:
    """Neck and head where their names say nothing (Blender Rigify's ``DEF-spine.004`` …
    ``.006``): the chain leaving the joint where the arms meet that leads to neither arm
    nor leg, its first joint the neck and the end of its unbranched run the head (where a
    face rig branches off). Of several such chains (breast bones) the longest. Sets only
    what is missing, and nothing when there is no chain of two joints."""
    left, right = found.get("l_shoulder"), found.get("r_shoulder")
    if left is None or right is None:
        return
    chest = _common_ancestor([left, right], parents)
    if chest is None:
        return
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents.tolist()):
        children.setdefault(p, []).append(j)
    taken = [found[k] for k in ("l_shoulder", "r_shoulder", "l_hip", "r_hip") if k in found]

    def run(j: int) -> list[int]:
        chain = [j]
        while len(children.get(chain[-1], [])) == 1:
            chain.append(children[chain[-1]][0])
        return chain

    if "neck" in found:  # named, and the head not: the end of the neck's run
        chain = run(found["neck"])
        if len(chain) >= 2:
            found["head"] = chain[-1]
        return
    chains = [
        run(c)
        for c in children.get(chest, [])
        if not any(t == c or _is_descendant(t, c, parents) for t in taken)
    ]
    chains = [c for c in chains if len(c) >= 2]
    if chains:
        chain = max(chains, key=len)  # the first of the longest, in file order
        found["neck"], found["head"] = chain[0], chain[-1]


class _Names:
    """A source skeleton's joint names as read for the model: side and base per name."""

    def __init__(self, names: tuple[str, ...], parents: np.ndarray) -> None:
        self.names = names
        self.parents = parents
        prefix = _shared_prefix(names)
        self.readings = [_splits(n[len(prefix) :]) for n in names]

    def candidates(self, side: str | None, bases: tuple[str, ...]) -> list[int]:
        """Joints whose name reads as one of ``bases`` (best first, then nearest the root)."""
        ranked = []
        for j, options in enumerate(self.readings):
            ranks = [bases.index(base) for s, base in options if s == side and base in bases]
            if ranks:
                ranked.append((min(ranks), _depth(j, self.parents), j))
        return [j for _, _, j in sorted(ranked)]

    def reads_as(self, joint: int, side: str, base: str) -> bool:
        return (side, base) in self.readings[joint]


def _given(names: tuple[str, ...], mapping: Mapping[str, str] | None) -> dict[str, int]:
    """The joints a mapping file names, checked against the model and the skeleton."""
    if not mapping:
        return {}
    unknown = [m for m in mapping if m not in MODEL_INDEX]
    if unknown:
        raise SkeletonError(
            f"mapping names {unknown} which are not model joints; model joints are "
            f"{', '.join(MODEL_JOINTS)}"
        )
    found = {}
    for model, source in mapping.items():
        if source not in names:
            raise SkeletonError(
                f"mapping says {model} = {source!r}, but the skeleton has no such joint; "
                f"source joints: {', '.join(names)}"
            )
        found[model] = names.index(source)
    return found


#: a limb joint must sit below the joint before it in its chain
_BEFORE = {"elbow": "shoulder", "hand": "elbow", "knee": "hip", "foot": "knee"}


def _limbs_by_name(found: dict[str, int], read: _Names) -> None:
    """Arms and legs by name, each joint below the one before it in its chain where it can."""
    for part, bases in _SIDED_BASES.items():
        for side in ("l", "r"):
            model = f"{side}_{part}"
            if model in found:
                continue
            options = read.candidates(side, bases)
            before = _BEFORE.get(part)
            if before and f"{side}_{before}" in found:
                above = found[f"{side}_{before}"]
                options = [j for j in options if _is_descendant(j, above, read.parents)] or options
            if options:
                found[model] = options[0]


def _leg_as_thigh(found: dict[str, int], read: _Names, given: Mapping[str, str]) -> None:
    """Where 'leg' had to stand for the knee (no thigh name) but a joint below it is named
    knee (MikuMikuDance: Leg, Knee, Ankle), the leg is the thigh: its top the hip."""
    for side in ("l", "r"):
        k = found.get(f"{side}_knee")
        if k is None or f"{side}_hip" in found or not read.reads_as(k, side, "leg"):
            continue
        if f"{side}_knee" in given:
            continue
        below = [j for j in read.candidates(side, ("knee",)) if _is_descendant(j, k, read.parents)]
        foot = found.get(f"{side}_foot")
        below = [j for j in below if foot is None or _is_descendant(foot, j, read.parents)]
        if below:
            found[f"{side}_hip"], found[f"{side}_knee"] = k, below[0]


def _shoulder_as_clavicle(found: dict[str, int], read: _Names, given: Mapping[str, str]) -> None:
    """Where 'shoulder' had to stand for the shoulder joint but a child of it is the upper
    arm, the name meant the clavicle: the shoulder is the elbow's parent."""
    parents = read.parents
    for side in ("l", "r"):
        s, e = found.get(f"{side}_shoulder"), found.get(f"{side}_elbow")
        if f"{side}_shoulder" in given:
            continue
        if s is None or e is None or not read.reads_as(s, side, "shoulder"):
            continue
        if parents[e] >= 0 and parents[e] != s and _is_descendant(int(parents[e]), s, parents):
            found[f"{side}_shoulder"] = int(parents[e])


def _neck_and_head(found: dict[str, int], read: _Names, given: Mapping[str, str]) -> None:
    """Neck and head by name, else by the head's parent, else by the trunk's structure."""
    parents = read.parents
    for model in ("head", "neck"):
        if model not in found:
            options = read.candidates(None, _CENTRE_BASES[model])
            if options:
                found[model] = options[0]
    if "neck" not in found and "head" in found and parents[found["head"]] >= 0:
        found["neck"] = int(parents[found["head"]])
    if not ("neck" in found and "head" in found):
        _neck_and_head_by_structure(found, parents)
    neck = found.get("neck")
    if "head" not in found and neck is not None and parents[neck] >= 0 and "neck" not in given:
        # the neck ends its chain, the head only its End Site: the head read at the
        # neck's joint, the neck at the joint below (and the spine below that)
        found["head"], found["neck"] = neck, int(parents[neck])


def _root(found: dict[str, int], read: _Names) -> None:
    """The root: a joint named for it above both hips, else where the hips meet."""
    if "root" in found:
        return
    options = read.candidates(None, _CENTRE_BASES["root"])
    hips = [found[k] for k in ("l_hip", "r_hip") if k in found]
    if len(hips) == 2:
        meet = _common_ancestor(hips, read.parents)
        named = [j for j in options if all(_is_descendant(h, j, read.parents) for h in hips)]
        if named:
            found["root"] = named[0]
        elif meet is not None:
            found["root"] = meet
    elif options:
        found["root"] = options[0]


def _spine(found: dict[str, int], read: _Names) -> None:
    """The spine: where neck and shoulders meet, else a free joint named for it."""
    if "spine" in found:
        return
    upper = [found[k] for k in ("neck", "l_shoulder", "r_shoulder") if k in found]
    meet = _common_ancestor(upper, read.parents) if len(upper) == 3 else None
    if meet is not None and meet != found.get("root") and meet not in upper:
        found["spine"] = meet
        return
    # not a joint another model joint holds: where no neck joint is, the neck is the
    # head's parent (the chest), and the spine the joint named for it below that
    held = set(found.values())
    options = [j for j in read.candidates(None, _SPINE_BASES) if j not in held]
    if options:
        found["spine"] = options[0]


def _checked(found: dict[str, int], names: tuple[str, ...]) -> SkeletonMap:
    """Every model joint found, each at its own source joint; else what is wrong."""
    missing = [m for m in MODEL_JOINTS if m not in found]
    if missing:
        raise SkeletonError(
            f"cannot map the skeleton onto the 16-joint model: no joint found for "
            f"{', '.join(missing)}; source joints: {', '.join(names)} "
            f'(give a mapping file: {{"model joint": "source joint", ...}})'
        )
    dupes: dict[int, list[str]] = {}
    for m in MODEL_JOINTS:
        dupes.setdefault(found[m], []).append(m)
    clash = [v for v in dupes.values() if len(v) > 1]
    if clash:
        pairs = "; ".join(f"{' and '.join(v)} = {names[found[v[0]]]!r}" for v in clash)
        raise SkeletonError(
            f"cannot map the skeleton: one source joint stands for two model joints ({pairs})"
        )
    return SkeletonMap(tuple(found[m] for m in MODEL_JOINTS), names)


def map_skeleton(
    names: Sequence[str],
    parents: Sequence[int] | np.ndarray,
    mapping: Mapping[str, str] | None = None,
) -> SkeletonMap:
    """Map source joints (names in file order, parent indices, -1 for roots) onto the model.

    With ``mapping`` (``{model joint: source name}``) only the given names are
    used for those joints; missing model joints are still found by name.
    Raises :class:`SkeletonError` naming the model joints that could not be
    found and the source joints seen. The passes, in order: limbs by name, a
    'leg' that is the thigh, a 'shoulder' that is the clavicle, neck and head,
    root, spine; each fills only what the ones before left.
    """
    names = tuple(names)
    read = _Names(names, np.asarray(parents, dtype=np.int64))
    given = mapping or {}
    found = _given(names, mapping)
    _limbs_by_name(found, read)
    _leg_as_thigh(found, read, given)
    _shoulder_as_clavicle(found, read, given)
    _neck_and_head(found, read, given)
    _root(found, read)
    _spine(found, read)
    return _checked(found, names)


def map_hierarchy(
    names: Sequence[str],
    parents: Sequence[int] | np.ndarray,
    is_end_site: Sequence[bool] | np.ndarray,
    mapping: Mapping[str, str] | None = None,
) -> SkeletonMap:
    """:func:`map_skeleton` of a hierarchy's joints (``names``, ``parents`` and
    ``is_end_site`` per node, End Sites included, as :class:`mocaprec.engine.bvh.Hierarchy` has them).

    Where that finds no joint for the spine because the head and both arms hang from one
    trunk joint with no joint below it but the root's (no chest or neck joint, as in
    simplified and older mocap skeletons), and the head joint ends in an End Site: that
    joint is the spine, the head joint the neck, and the head is read at its End Site;
    the map then counts nodes (``SkeletonMap.nodes``). Not where a mapping names the
    spine, neck or head.
    """
    names = tuple(names)
    parents = np.asarray(parents, dtype=np.int64)
    end = np.asarray(is_end_site, dtype=bool)
    joints = np.flatnonzero(~end)
    as_joint = np.full(len(names), -1, dtype=np.int64)
    as_joint[joints] = np.arange(len(joints))
    joint_parents = np.where(parents[joints] >= 0, as_joint[np.maximum(parents[joints], 0)], -1)
    try:
        return map_skeleton([names[j] for j in joints], joint_parents, mapping)
    except SkeletonError as exc:
        failed = exc
    if mapping and {"spine", "neck", "head"} & set(mapping):
        raise failed
    prefix = _shared_prefix([names[j] for j in joints])
    heads = sorted(
        (_depth(int(j), parents), int(j))
        for j in joints
        if any(
            s is None and b in _CENTRE_BASES["head"] for s, b in _splits(names[j][len(prefix) :])
        )
    )
    if not heads:
        raise failed
    head = heads[0][1]
    children = np.flatnonzero(parents == head)
    trunk = int(parents[head])
    if len(children) != 1 or not end[children[0]] or trunk < 0 or parents[trunk] < 0:
        raise failed
    given = {**(mapping or {}), "spine": names[trunk], "neck": names[head]}
    given["head"] = names[int(children[0])]
    try:
        smap = map_skeleton(names, parents, given)
    except SkeletonError:
        raise failed from None
    shoulders = [smap.indices[MODEL_INDEX[k]] for k in ("l_shoulder", "r_shoulder")]
    if _common_ancestor(shoulders, parents) != trunk or any(end[i] for i in smap.indices[4:]):
        raise failed  # the arms meet elsewhere, or a limb was read at an End Site
    return SkeletonMap(smap.indices, smap.source_names, nodes=True)


def load_mapping(path: str | Path) -> dict[str, str]:
    """Read a JSON mapping file ``{model joint: source joint name}``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SkeletonError(f"{path}: cannot read the mapping file: {exc.strerror or exc}") from exc
    except json.JSONDecodeError as exc:
        raise SkeletonError(f"{path}:{exc.lineno}: expected a JSON object: {exc.msg}") from exc
    if not isinstance(data, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in data.items()
    ):
        raise SkeletonError(f"{path}: expected a JSON object of model joint -> source joint names")
    return data


# --- up axis and body scale ------------------------------------------------------------

AXES: dict[str, np.ndarray] = {
    f"{sign}{axis}": np.eye(3)[i] * (1.0 if sign == "+" else -1.0)
    for i, axis in enumerate("xyz")
    for sign in "+-"
}


def axis_vector(axis: str) -> np.ndarray:
    """Unit vector of an axis name: ``+y``, ``-z``, ``y`` (= ``+y``), case-insensitive."""
    key = axis.strip().lower()
    if len(key) == 1:
        key = "+" + key
    if key not in AXES:
        raise ValueError(f"expected an axis like +y, -z or x, got {axis!r}")
    return AXES[key].copy()


def detect_up_axis(model_positions: np.ndarray) -> str:
    """The capture's up axis, from posed frames: the mean root→head direction, snapped to ±x/±y/±z.

    A BVH rest pose need not be upright (the Bandai one lies along X), so the
    posed positions, not the offsets, decide.
    """
    pos = np.ascontiguousarray(model_positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (N_MODEL, 3) or pos.shape[0] == 0:
        raise ValueError(f"expected model positions of shape (n_frames>0, 16, 3), got {pos.shape}")
    total = _trunk_directions(pos, MODEL_INDEX["root"], MODEL_INDEX["head"])
    i = int(np.argmax(np.abs(total)))
    return ("+" if total[i] >= 0 else "-") + "xyz"[i]


@kernel
def _trunk_directions(pos, root, head):  # pragma: no cover
    """The sum over frames of the unit root→head directions (a live session's probe measures
    it as it starts: one compiled call, not a dozen numpy ones)."""
    total = np.zeros(3)
    for t in range(pos.shape[0]):
        x = pos[t, head, 0] - pos[t, root, 0]
        y = pos[t, head, 1] - pos[t, root, 1]
        z = pos[t, head, 2] - pos[t, root, 2]
        inv = 1.0 / max(math.sqrt(x * x + y * y + z * z), 1e-300)
        total[0] += x * inv
        total[1] += y * inv
        total[2] += z * inv
    return total


#: a knee this far off its hip–ankle line (leg lengths) is bent, not jitter
KNEE_BENT = 0.03
#: the share of bent-knee frames that must bend backwards before the sides are swapped
KNEE_BACKWARDS = 0.9


def knee_bends(model_positions: np.ndarray, up: ArrayLike, scale: float) -> tuple[int, int]:
    """How many (knee, frame)s are bent forward and how many backward in the body frame:
    the knee over ``KNEE_BENT`` leg lengths off its hip–ankle line, in front of it or behind."""
    pos = np.ascontiguousarray(model_positions, dtype=np.float64)
    forward, backward = _knee_bends(pos, np.asarray(up, dtype=np.float64), KNEE_BENT * scale)
    return int(forward), int(backward)


@kernel
def _flat(dx, dy, dz, up):  # pragma: no cover
    """The horizontal part of (dx, dy, dz), ``up`` a unit vector (every kernel that projects
    onto the ground takes it from here)."""
    d = dx * up[0] + dy * up[1] + dz * up[2]
    return dx - d * up[0], dy - d * up[1], dz - d * up[2]


@kernel
def _knee_bends(pos, up, limit):  # pragma: no cover
    """:func:`knee_bends` in one pass (a live session looks every second and a half, and
    32 of them at once must not hold up a tick); ``limit`` in capture units."""
    forward = 0
    backward = 0
    li, ri = _L_HIP, _R_HIP
    for t in range(pos.shape[0]):
        lx, ly, lz = _flat(
            pos[t, li, 0] - pos[t, ri, 0], pos[t, li, 1] - pos[t, ri, 1],
            pos[t, li, 2] - pos[t, ri, 2], up,
        )  # fmt: skip
        n = math.sqrt(lx * lx + ly * ly + lz * lz)
        if not n > 0.0:
            continue
        # forward = left × up
        fx = (ly * up[2] - lz * up[1]) / n
        fy = (lz * up[0] - lx * up[2]) / n
        fz = (lx * up[1] - ly * up[0]) / n
        for hip, knee, ankle in _LEGS:
            ax = pos[t, ankle, 0] - pos[t, hip, 0]
            ay = pos[t, ankle, 1] - pos[t, hip, 1]
            az = pos[t, ankle, 2] - pos[t, hip, 2]
            length = math.sqrt(ax * ax + ay * ay + az * az)
            if length > 0.0:
                ax, ay, az = ax / length, ay / length, az / length
            kx = pos[t, knee, 0] - pos[t, hip, 0]
            ky = pos[t, knee, 1] - pos[t, hip, 1]
            kz = pos[t, knee, 2] - pos[t, hip, 2]
            along = kx * ax + ky * ay + kz * az
            # the knee off the hip–ankle line, along forward
            ahead = (kx - along * ax) * fx + (ky - along * ay) * fy + (kz - along * az) * fz
            if ahead > limit:
                forward += 1
            elif ahead < -limit:
                backward += 1
    return forward, backward


_L_HIP, _R_HIP = MODEL_INDEX["l_hip"], MODEL_INDEX["r_hip"]
_LEGS = tuple(
    (MODEL_INDEX[f"{s}_hip"], MODEL_INDEX[f"{s}_knee"], MODEL_INDEX[f"{s}_foot"]) for s in "lr"
)


def sides_exchanged(forward: int, backward: int) -> bool | None:
    """From :func:`knee_bends` counts: True (sides exchanged), False (as named), or None while
    fewer than 10 knees were bent or neither way holds ``KNEE_BACKWARDS`` of them."""
    bent = forward + backward
    if bent < 10:
        return None
    if backward >= KNEE_BACKWARDS * bent:
        return True
    return False if forward >= KNEE_BACKWARDS * bent else None


def knees_bend_backwards(model_positions: np.ndarray, up: np.ndarray, scale: float) -> bool:
    """Whether the knees bend backwards in the body frame, i.e. left and right are exchanged.

    Forward is left × up with left from the hips, so a mirrored (left-handed)
    capture, or a skeleton whose sides are named from the viewer's side, reads
    forward as backward: walks would be backward walks. Knees only bend forward:
    no Bandai clip, as shipped or under 4 cm of jitter, has its knees over
    ``KNEE_BENT`` off the hip–ankle line behind it in ``KNEE_BACKWARDS`` of such
    frames (a test reads them all). A standing clip, or one of jitter only,
    decides nothing (:func:`sides_exchanged`) and is read as named.
    """
    return sides_exchanged(*knee_bends(model_positions, up, scale)) is True


def leg_length_from_offsets(offsets: np.ndarray, parents: np.ndarray, smap: SkeletonMap) -> float:
    """Body scale: hip→knee→foot bone length along the source chain, mean of both legs (file units).

    ``offsets`` and ``parents`` are per source joint (end sites excluded), or per node
    where ``smap.nodes``.
    """
    lengths = []
    for side in ("l", "r"):
        hip, foot = (
            smap.indices[MODEL_INDEX[f"{side}_hip"]],
            smap.indices[MODEL_INDEX[f"{side}_foot"]],
        )
        length, j = 0.0, foot
        while j != hip and j >= 0:
            length += float(np.linalg.norm(offsets[j]))
            j = int(parents[j])
        if j == hip:
            lengths.append(length)
    if not lengths:
        raise SkeletonError(
            "cannot measure the leg length: feet are not below the hips in the hierarchy"
        )
    if min(lengths) <= 0:
        raise SkeletonError("cannot measure the leg length: the leg bones' OFFSETs are zero")
    return float(np.mean(lengths))


def leg_length_of(hierarchy, smap: SkeletonMap) -> float:
    """:func:`leg_length_from_offsets` of an :class:`mocaprec.engine.bvh.Hierarchy` mapped by ``smap``:
    over its joints, or over every node where ``smap.nodes`` (the head at an End Site)."""
    if smap.nodes:
        return leg_length_from_offsets(hierarchy.offsets, hierarchy.parents, smap)
    return leg_length_from_offsets(hierarchy.joint_offsets(), hierarchy.joint_parents(), smap)


def leg_length_from_positions(model_positions: np.ndarray) -> float:
    """Body scale from positions alone (live input): median hip–knee plus knee–foot distance."""
    pos = np.ascontiguousarray(model_positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (N_MODEL, 3):
        raise ValueError(f"expected model positions of shape (n_frames, 16, 3), got {pos.shape}")
    value = _leg_median(pos, _LEG_ROWS)
    if not math.isfinite(value) or value <= 0:
        raise SkeletonError("cannot measure the leg length from the positions")
    return float(value)


#: hip, knee and foot of each leg (model indices), as the kernels take them
_LEG_ROWS = np.array(
    [[MODEL_INDEX[f"{s}_{j}"] for j in ("hip", "knee", "foot")] for s in "lr"], dtype=np.int64
)


@kernel
def _leg_median(pos, legs):  # pragma: no cover
    """The median over frames and both legs of hip–knee plus knee–foot; NaN without frames or
    with a coordinate that is not finite. One compiled call: a live session measures its
    first two frames as it starts, where numpy's indexing cost ten times the arithmetic."""
    n = pos.shape[0]
    if n == 0:
        return np.nan
    lengths = np.empty(2 * n)
    for t in range(n):
        for s in range(2):
            total = 0.0
            for b in range(2):
                a, c = legs[s, b], legs[s, b + 1]
                x = pos[t, c, 0] - pos[t, a, 0]
                y = pos[t, c, 1] - pos[t, a, 1]
                z = pos[t, c, 2] - pos[t, a, 2]
                total += math.sqrt(x * x + y * y + z * z)
            if not math.isfinite(total):
                return np.nan
            lengths[2 * t + s] = total
    return np.median(lengths)


def frame_leg_length(joints: np.ndarray) -> float:
    """The longer leg's hip–knee plus knee–foot of one frame of model positions ``(16, 3)``
    (NaN if a coordinate is not finite): 0 for a frame of joints all in one place, as an
    uncalibrated suit sends. One compiled call, cheap enough for every live frame."""
    return _longer_leg(joints, _LEG_ROWS)


@kernel
def _longer_leg(pos, legs):  # pragma: no cover
    longest = 0.0
    for s in range(2):
        total = 0.0
        for b in range(2):
            a, c = legs[s, b], legs[s, b + 1]
            x = pos[c, 0] - pos[a, 0]
            y = pos[c, 1] - pos[a, 1]
            z = pos[c, 2] - pos[a, 2]
            total += math.sqrt(x * x + y * y + z * z)
        if not math.isfinite(total):
            return np.nan
        longest = max(longest, total)
    return longest
