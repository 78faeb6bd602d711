"""A clip as another capture system would write it: CMU-style names, 120 fps, metres,
three rotation channels in another order. Everything downstream must not notice."""

from __future__ import annotations

import csv
import dataclasses
import gzip
import json
import logging
import re

import numpy as np
import pytest
from test_kinematics import rewrite

from mocaprec.cli import main
from mocaprec.engine import load_bvh, load_clip
from mocaprec.engine.bvh import parse_bvh, parse_hierarchy
from mocaprec.engine.clip import clip_features
from mocaprec.engine.errors import SkeletonError
from mocaprec.engine.features import PartitionScheme, space_codes
from mocaprec.engine.library import clip_sequences
from mocaprec.engine.retrieval import query
from mocaprec.engine.root_motion import (
    MARGIN,
    PHASE_SECONDS,
    RootTravel,
    captured_in_place,
    ground_speeds,
    in_place_by_phases,
    phase_sums,
    root_still,
    with_root_motion,
)
from mocaprec.engine.semantics import clip_label
from mocaprec.engine.skeleton import KNEE_BENT, MODEL_INDEX, knee_bends, knees_bend_backwards

import naive
from conftest import DATA, manifest

CMU_NAMES = {
    "joint_Root": "Reference", "Hips": "Hips", "Spine": "LowerBack", "Chest": "Spine1", "Neck": "Neck",
    "Head": "Head", "Shoulder_L": "LeftShoulder", "UpperArm_L": "LeftArm", "LowerArm_L": "LeftForeArm",
    "Hand_L": "LeftHand", "Shoulder_R": "RightShoulder", "UpperArm_R": "RightArm",
    "LowerArm_R": "RightForeArm", "Hand_R": "RightHand", "UpperLeg_L": "LeftUpLeg", "LowerLeg_L": "LeftLeg",
    "Foot_L": "LeftFoot", "Toes_L": "LeftToeBase", "UpperLeg_R": "RightUpLeg", "LowerLeg_R": "RightLeg",
    "Foot_R": "RightFoot", "Toes_R": "RightToeBase",
}  # fmt: skip


def as_other_capture(path, tmp_path, factor=4, unit=0.01):
    """The clip at ``factor`` times its rate, in metres, with CMU names and ZYX rotations."""
    m = load_bvh(path)
    text = rewrite(m, dict.fromkeys(m.names, "ZYX"), m.n_frames)
    header, motion = text.split("MOTION\n")
    rows = np.array([[float(v) for v in line.split()] for line in motion.strip().split("\n")[2:]])
    for old, new in CMU_NAMES.items():
        header = header.replace(f"JOINT {old}\n", f"JOINT {new}\n").replace(
            f"ROOT {old}\n", f"ROOT {new}\n"
        )
    # positions to metres: OFFSET lines and the position channels of the top two joints (columns 0-2, 6-8)
    lines = []
    for line in header.split("\n"):
        if line.strip().startswith("OFFSET"):
            pad = line[: len(line) - len(line.lstrip())]
            line = pad + "OFFSET " + " ".join(f"{float(v) * unit:.9f}" for v in line.split()[1:])
        lines.append(line)
    header = "\n".join(lines)
    rows[:, [0, 1, 2, 6, 7, 8]] *= unit
    angles = [c for c in range(rows.shape[1]) if c not in (0, 1, 2, 6, 7, 8)]
    rows[:, angles] = np.degrees(np.unwrap(np.radians(rows[:, angles]), axis=0))
    t = np.arange((len(rows) - 1) * factor + 1) / factor
    fast = np.stack(
        [np.interp(t, np.arange(len(rows)), rows[:, c]) for c in range(rows.shape[1])], axis=1
    )
    out = tmp_path / (path.name.replace(".bvh.gz", "") + "_cmu120.bvh")
    out.write_text(
        header
        + f"MOTION\nFrames: {len(fast)}\nFrame Time: {m.frame_time / factor:.7f}\n"
        + "\n".join(" ".join(f"{v:.6f}" for v in r) for r in fast)
        + "\n"
    )
    return out


@pytest.mark.parametrize(
    ("name", "content"), [("walk_masculine_001", "walk"), ("run_masculine_002", "run")]
)
def test_other_capture_is_read_mapped_and_recognised(
    name, content, tmp_path, small_library, data_dir
):
    src = DATA / "dataset-2" / f"dataset-2_{name}.bvh.gz"
    other = as_other_capture(src, tmp_path)
    clip = load_clip(other)
    original = load_clip(src)
    assert clip.motion.fps == 120.0
    assert clip.smap.mapping["l_hip"] == "LeftUpLeg" and clip.smap.mapping["spine"] == "Spine1"
    assert clip.up_axis == "+y"
    assert clip.body.scale == pytest.approx(original.body.scale / 100, rel=1e-6)  # metres
    # the same motion: the same codes at the shared instants
    assert np.mean(clip.codes[::4] == original.codes) > 0.995
    assert clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames) == content
    _, lib = small_library
    res = query(lib, clip_sequences(clip), top=5, mode="cascade")
    assert res.label == content
    again = query(lib, clip_sequences(original), top=5, mode="cascade")
    # the same nearest clip, and nearly the same five (near-ties may swap places)
    assert res.matches[0].clip == again.matches[0].clip
    assert len({m.clip for m in res.matches} & {m.clip for m in again.matches}) >= 4


#: older root headings, each with a jitter (leg lengths: 0.025 is 2 cm on the Bandai clips)
#: under which it read another performer's straight walk as a turning one
OLD_HEADINGS = {
    "single frames of the hips": (
        PartitionScheme(root_turn_smooth=0.0, root_heading="hips"),
        0.025,
    ),
    "the hips alone": (PartitionScheme(root_heading="hips"), 0.05),
}


@pytest.mark.parametrize(
    ("name", "content"), [("walk_masculine_001", "walk"), ("run_masculine_002", "run")]
)
def test_a_skeleton_with_no_neck_joint_is_read_and_recognised(
    name, content, tmp_path, small_library, data_dir
):
    """The head hung straight from the chest, where the arms meet (the Bandai neck named
    Head, its head HeadTop): the chest is the neck, and the spine the joint below it."""
    src = DATA / "dataset-2" / f"dataset-2_{name}.bvh.gz"
    with gzip.open(src, "rt") as f:
        text = f.read()
    assert text.count("JOINT Head\n") == text.count("JOINT Neck\n") == 1
    text = text.replace("JOINT Head\n", "JOINT HeadTop\n").replace("JOINT Neck\n", "JOINT Head\n")
    other = tmp_path / f"{name}_no_neck.bvh"
    other.write_text(text)
    clip = load_clip(other)
    got = clip.smap.mapping
    assert (got["spine"], got["neck"], got["head"]) == ("Spine", "Chest", "Head")
    assert clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames) == content
    _, lib = small_library
    assert query(lib, clip_sequences(clip), top=5, mode="cascade").label == content


def without_head_joint(text: str) -> str:
    """The BVH text with its joint Head taken out: an End Site of the neck where it was,
    and its channels dropped from every motion row."""
    h, _ = parse_hierarchy(text)
    k = list(h.names).index("Head")
    first, count = int(h.channel_start[k]), len(h.channels[k])
    lines = text.split("\n")
    at = next(i for i, line in enumerate(lines) if line.strip() == "JOINT Head")
    depth, end = 0, at + 1
    for end in range(at + 1, len(lines)):  # the Head block's closing brace
        depth += lines[end].count("{") - lines[end].count("}")
        if depth == 0:
            break
    pad = lines[at][: len(lines[at]) - len(lines[at].lstrip())]
    site = [
        f"{pad}End Site",
        f"{pad}{{",
        f"{pad}\tOFFSET {' '.join(map(str, h.offsets[k]))}",
        f"{pad}}}",
    ]
    lines[at : end + 1] = site
    motion = next(i for i, line in enumerate(lines) if line.startswith("MOTION"))
    for i in range(motion + 3, len(lines)):
        values = lines[i].split()
        if values:
            lines[i] = " ".join(values[:first] + values[first + count :])
    return "\n".join(lines)


@pytest.mark.parametrize(
    ("name", "content"), [("walk_masculine_001", "walk"), ("run_masculine_002", "run")]
)
def test_a_skeleton_whose_neck_ends_in_an_end_site_is_read_and_recognised(
    name, content, tmp_path, small_library, data_dir
):
    """No head joint, the head only the neck's End Site: the head read at the neck's joint,
    the neck at the chest and the spine below it."""
    with gzip.open(DATA / "dataset-2" / f"dataset-2_{name}.bvh.gz", "rt") as f:
        text = without_head_joint(f.read())
    other = tmp_path / f"{name}_no_head.bvh"
    other.write_text(text)
    clip = load_clip(other)
    assert "Head" not in clip.motion.names
    got = clip.smap.mapping
    assert (got["spine"], got["neck"], got["head"]) == ("Spine", "Chest", "Neck")
    assert clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames) == content
    _, lib = small_library
    assert query(lib, clip_sequences(clip), top=5, mode="cascade").label == content


#: (new joint, its parent, the Bandai joint it stands at): one trunk joint where the head
#: and both arms hang (no chest or neck joint), as in simplified and older mocap skeletons
ONE_TRUNK = (
    ("Hips", None, "Hips"), ("Spine", "Hips", "Chest"), ("Head", "Spine", "Neck"),
    ("LeftShoulder", "Spine", "Shoulder_L"), ("LeftArm", "LeftShoulder", "UpperArm_L"),
    ("LeftForeArm", "LeftArm", "LowerArm_L"), ("LeftHand", "LeftForeArm", "Hand_L"),
    ("RightShoulder", "Spine", "Shoulder_R"), ("RightArm", "RightShoulder", "UpperArm_R"),
    ("RightForeArm", "RightArm", "LowerArm_R"), ("RightHand", "RightForeArm", "Hand_R"),
    ("LeftUpLeg", "Hips", "UpperLeg_L"), ("LeftLeg", "LeftUpLeg", "LowerLeg_L"),
    ("LeftFoot", "LeftLeg", "Foot_L"), ("RightUpLeg", "Hips", "UpperLeg_R"),
    ("RightLeg", "RightUpLeg", "LowerLeg_R"), ("RightFoot", "RightLeg", "Foot_R"),
)  # fmt: skip


def one_trunk_joint(path) -> str:
    """The clip's motion on a skeleton of one trunk joint (``ONE_TRUNK``): every joint with
    position channels giving its world position from its parent's, rotations zero; the
    head joint's End Site a fixed offset above it (the Bandai head's mean offset)."""
    m = load_bvh(path)
    pos = m.positions
    at = {new: m.names.index(old) for new, _, old in ONE_TRUNK}
    children: dict[str | None, list[str]] = {}
    for new, parent, _ in ONE_TRUNK:
        children.setdefault(parent, []).append(new)
    cols, lines = [], []

    def block(name: str, parent: str | None, depth: int) -> None:
        pad = "\t" * depth
        local = pos[:, at[name]] - (pos[:, at[parent]] if parent else 0.0)
        cols.append(local)
        lines.append(f"{pad}{'ROOT' if parent is None else 'JOINT'} {name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {' '.join(f'{v:.6f}' for v in local[0])}")
        lines.append(
            f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
        )
        for child in children.get(name, []):
            block(child, name, depth + 1)
        if name not in children:
            tip = pos[:, m.names.index("Head")] - pos[:, at[name]] if name == "Head" else local
            lines.append(f"{pad}\tEnd Site")
            lines.append(f"{pad}\t{{")
            lines.append(f"{pad}\t\tOFFSET {' '.join(f'{v:.6f}' for v in tip.mean(axis=0))}")
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    block("Hips", None, 0)
    rows = np.concatenate([np.concatenate([c, np.zeros_like(c)], axis=1) for c in cols], axis=1)
    motion = "\n".join(" ".join(f"{v:.6f}" for v in r) for r in rows)
    return (
        "HIERARCHY\n" + "\n".join(lines) + "\nMOTION\n"
        + f"Frames: {len(rows)}\nFrame Time: {m.frame_time:.7f}\n{motion}\n"
    )  # fmt: skip


@pytest.mark.parametrize(
    ("name", "content"), [("walk_masculine_001", "walk"), ("run_masculine_002", "run")]
)
def test_a_skeleton_of_one_trunk_joint_is_read_and_recognised(
    name, content, tmp_path, small_library, data_dir
):
    """Head and arms hung from one trunk joint, the head joint ending in an End Site: that
    joint is the spine, the head joint the neck, the head read at its End Site; in a file
    and live, from the channel rows of the announced hierarchy."""
    from mocaprec.engine.online import ChannelPositions
    from mocaprec.engine.skeleton import map_hierarchy

    src = DATA / "dataset-2" / f"dataset-2_{name}.bvh.gz"
    text = one_trunk_joint(src)
    other = tmp_path / f"{name}_one_trunk.bvh"
    other.write_text(text)
    clip = load_clip(other)
    got = clip.smap.mapping
    assert (got["root"], got["spine"], got["neck"], got["head"]) == (
        "Hips",
        "Spine",
        "Head",
        "Head_end",
    )
    assert clip.smap.nodes and clip.up_axis == "+y"
    original = load_clip(src)
    assert clip.body.scale == pytest.approx(original.body.scale, rel=1e-3)
    head = MODEL_INDEX["head"]
    others = [j for j in range(16) if j != head]
    assert np.mean(clip.codes[:, others] == original.codes[:, others]) > 0.999
    # the End Site above a head joint that does not nod: the head's codes nearly the same
    assert np.mean(clip.codes[:, head] == original.codes[:, head]) > 0.95
    assert clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames) == content
    _, lib = small_library
    assert query(lib, clip_sequences(clip), top=5, mode="cascade").label == content
    h, _ = parse_hierarchy(text)
    live = ChannelPositions(h, map_hierarchy(h.names, h.parents, h.is_end_site))  # as serve's
    assert live.smap == clip.smap
    for i in (0, len(clip.codes) // 2, len(clip.codes) - 1):
        np.testing.assert_allclose(live.positions(clip.motion.channels[i]), clip.model_positions[i])


def test_one_trunk_joint_needs_the_head_to_end_in_an_end_site():
    """Without the head's End Site (a joint beyond it) or with a mapping that names the
    spine, the one-trunk-joint reading does not apply, and the error is the joints' own."""
    from mocaprec.engine.skeleton import map_hierarchy

    h, _ = parse_hierarchy(one_trunk_joint(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz"))
    smap = map_hierarchy(h.names, h.parents, h.is_end_site)
    assert smap.nodes and smap.mapping["head"] == "Head_end"
    joints = list(np.flatnonzero(~h.is_end_site))
    names = [h.names[j] for j in joints]
    with pytest.raises(SkeletonError, match="no joint found for spine"):
        map_hierarchy(names, h.joint_parents(), [False] * len(names))  # no End Sites given
    with pytest.raises(SkeletonError, match="stands for two model joints"):
        map_hierarchy(h.names, h.parents, h.is_end_site, {"spine": "Spine"})
    # a skeleton that maps by its joints keeps its joint indices
    with gzip.open(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz", "rt") as f:
        b, _ = parse_hierarchy(f.read())
    plain = map_hierarchy(b.names, b.parents, b.is_end_site)
    assert not plain.nodes and plain.source_names == tuple(b.joint_names)


#: the Bandai joints under MikuMikuDance's standard bone names
MMD_NAMES = {
    "joint_Root": "センター", "Hips": "下半身", "Spine": "上半身", "Chest": "上半身2", "Neck": "首",
    "Head": "頭", "Shoulder_L": "左肩", "UpperArm_L": "左腕", "LowerArm_L": "左ひじ", "Hand_L": "左手首",
    "Shoulder_R": "右肩", "UpperArm_R": "右腕", "LowerArm_R": "右ひじ", "Hand_R": "右手首",
    "UpperLeg_L": "左足", "LowerLeg_L": "左ひざ", "Foot_L": "左足首", "Toes_L": "左つま先",
    "UpperLeg_R": "右足", "LowerLeg_R": "右ひざ", "Foot_R": "右足首", "Toes_R": "右つま先",
}  # fmt: skip


@pytest.mark.parametrize("encoding", ["utf-8", "cp932"])
def test_japanese_bone_names_in_utf8_or_shift_jis_are_read_and_mapped(encoding, tmp_path, data_dir):
    """MikuMikuDance's bone names (左ひじ, 左足 the thigh above 左ひざ), written by Japanese
    tools in UTF-8 or Shift-JIS: the same mapping and codes as the Bandai names."""
    src = DATA / "dataset-2" / "dataset-2_walk_masculine_001.bvh.gz"
    with gzip.open(src, "rt") as f:
        text = f.read()
    header, motion = text.split("MOTION\n", 1)
    for old, new in MMD_NAMES.items():
        assert header.count(f" {old}\n") == 1, old
        header = header.replace(f" {old}\n", f" {new}\n")
    other = tmp_path / f"mmd_{encoding}.bvh"
    other.write_bytes((header + "MOTION\n" + motion).encode(encoding))
    clip, original = load_clip(other), load_clip(src)
    names = {v: k for k, v in MMD_NAMES.items()}
    assert {m: names[s] for m, s in clip.smap.mapping.items()} == original.smap.mapping
    np.testing.assert_array_equal(clip.codes, original.codes)


@pytest.mark.parametrize(
    ("name", "old"),
    [
        ("walk_chimpira_001", "single frames of the hips"),
        ("walk_masculinity_002", "single frames of the hips"),
        ("walk_feminine_002", "the hips alone"),
        ("walk_giant_001", "the hips alone"),
    ],
)
def test_capture_jitter_does_not_turn_a_straight_walk(name, old, data_dir):
    """Camera-based capture jitters: Gaussian noise on each coordinate of every joint in every
    frame of another performer's straight walk. The older headings read it as a turning walk;
    the default (the hips' and shoulders' directions, averaged over ``root_turn_smooth``
    at each end of the window) keeps it a walk."""
    src = DATA / "dataset-1" / f"dataset-1_{name}.bvh.gz"
    old_scheme, jitter = OLD_HEADINGS[old]
    labels = {}
    for key, scheme in (("old", old_scheme), ("default", PartitionScheme())):
        clip = load_clip(src, scheme)
        assert clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames) == "walk"
        sigma = jitter * clip.body.scale
        noise = np.random.default_rng(0).normal(0, sigma, clip.model_positions.shape)
        codes = space_codes(clip.model_positions + noise, clip.body, scheme)
        labels[key] = clip_label(codes, clip.body.fps, clip.keyspaces.min_frames)
    assert labels == {"old": "walk-turn-right", "default": "walk"}


def _sides_renamed(src, tmp_path):
    """The clip with each joint's side named from the viewer's side (``Hand_L`` ↔ ``Hand_R``)."""
    text = gzip.decompress(src.read_bytes()).decode()
    text = re.sub(r"^(\s*(?:JOINT|ROOT) \S+_)([LR])$", lambda m: m[1] + "RL"[m[2] == "R"], text,
                  flags=re.M)  # fmt: skip
    out = tmp_path / src.name.replace(".bvh.gz", "_viewer_sides.bvh")
    out.write_text(text)
    return out


def test_sides_named_from_the_viewer_are_read_exchanged(tmp_path, data_dir, caplog, capsys):
    """Forward is left × up: with the sides exchanged a walk reads as a backward walk. The
    knees bend backwards then, which no knee does: the sides are read exchanged, with a warning."""
    src = DATA / "dataset-2" / "dataset-2_walk_masculine_001.bvh.gz"
    other = _sides_renamed(src, tmp_path)
    original = load_clip(src)
    with caplog.at_level(logging.WARNING, logger="mocaprec.clip"):
        clip = load_clip(other)
    assert clip.sides_swapped and not original.sides_swapped
    assert clip.smap.mapping["l_hand"] == "Hand_R" and clip.smap.mapping["r_foot"] == "Foot_L"
    assert np.array_equal(clip.codes, original.codes)
    assert any(other.name in r.getMessage() and "knees" in r.getMessage() for r in caplog.records)
    # and the command line says how it read the file
    assert main(["label", str(other), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["sides_swapped"] is True and doc["label"] == "walk"
    # a mapping file is the user's word: the names as they are, and the walk reads backwards
    as_named = load_clip(other, mapping=original.smap.mapping)
    assert not as_named.sides_swapped
    assert clip_label(as_named.codes, as_named.body.fps, as_named.keyspaces.min_frames) != "walk"


@pytest.mark.parametrize(
    ("name", "content"), [("walk_normal_001", "walk"), ("run_normal_001", "run")]
)
def test_a_mirrored_capture_reads_as_itself_mirrored(name, content, data_dir):
    """A left-handed capture (one horizontal axis the other way) is the mirror image of the
    motion: read with the sides exchanged it is a right-handed one, and a walk is a walk."""
    m = load_bvh(DATA / "dataset-2" / f"dataset-2_{name}.bvh.gz")
    mirrored = dataclasses.replace(m, positions=m.positions * np.array([1.0, 1.0, -1.0]))
    clip = clip_features(mirrored)
    assert clip.sides_swapped
    assert clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames) == content
    if content == "walk":  # read as named, it walks backwards: no walk (a run is fast either way)
        for as_named in (
            clip_features(mirrored, mapping=clip_features(m).smap.mapping),
            clip_features(mirrored, as_captured=True),
        ):
            assert not as_named.sides_swapped
            fps, mf = as_named.body.fps, as_named.keyspaces.min_frames
            assert clip_label(as_named.codes, fps, mf) != "walk"


@pytest.mark.parametrize("name", ["dataset-1_bow_normal_001", "dataset-1_call_normal_001"])
def test_standing_with_jitter_decides_nothing(name, data_dir):
    """Knees that hardly bend, under 4 cm of jitter: bent either way at random, not swapped."""
    clip = load_clip(DATA / "dataset-1" / f"{name}.bvh.gz")
    noise = np.random.default_rng(0).normal(0, 0.05 * clip.body.scale, clip.model_positions.shape)
    up = np.asarray(clip.body.up)
    assert not knees_bend_backwards(clip.model_positions + noise, up, clip.body.scale)


def test_support_phases_decide_only_beyond_the_jitter():
    """The phases' mean speeds say "in place" only where the foot moved well beyond what the
    jitter (from the root's second differences) moves a point by, and only over enough of them."""
    # 4 phases over 2 s: the foot moved 2 leg lengths, the root 0.2
    sums = np.array([2.0, 0.2, 2.0, 4.0, 0.0, 100.0])
    assert in_place_by_phases(sums) is True
    # the same under jitter whose σ alone moves a point 0.18 leg lengths a phase: chance
    sums[4] = 100 * 12 * (2.0 / (4 * 1.772 * 3.0)) ** 2 * 1.1
    assert in_place_by_phases(sums) is None
    # one phase decides nothing; nor do 0.5 s of phases
    assert in_place_by_phases(np.array([1.0, 0.0, 1.0, 1.0, 0.0, 10.0])) is None
    assert in_place_by_phases(np.array([1.0, 0.0, 0.5, 4.0, 0.0, 10.0])) is None
    # over the ground the root is what must have moved
    assert in_place_by_phases(np.array([0.1, 2.0, 2.0, 4.0, 0.0, 100.0])) is False


LOCOMOTION = {"walk", "walk-turn-left", "walk-turn-right", "run", "dash", "walk-back", "walk-left",
              "walk-right"}  # fmt: skip


@pytest.mark.slow
def test_every_bandai_clip_reads_as_captured_and_in_place_as_itself(data_dir):
    """Every clip of the dataset, as shipped and under 4 cm of jitter: no knee test may come
    out backwards (a false one would read every walk of the clip as a backward walk), and
    none may read as captured in place. Every walk, run and dash with its root's horizontal motion taken out
    is in place, and, given the root motion of its feet, all but a few keep their label.
    So under jitter (the support phases decide where the frame speeds cannot): with 2 cm
    nearly all are found and keep the label the jittered clip over the ground has, with
    4 cm most."""
    rng = np.random.default_rng(0)
    paths = sorted(DATA.glob("dataset-*/*.bvh.gz"))
    assert len(paths) == 2247
    with open(DATA / "manifest.csv", newline="") as fh:
        contents = {r["path"].split("/")[-1]: r["content"] for r in csv.DictReader(fh)}
    swapped, in_place, missed, labels = [], [], [], []
    jittered = {0.025: [0, []], 0.05: [0, []]}  # found in place, and kept labels
    for path in paths:
        clip = load_clip(path)
        pos, up, scale, fps = (
            clip.model_positions,
            np.asarray(clip.body.up),
            clip.body.scale,
            clip.body.fps,
        )
        noise = rng.normal(0, 0.05 * scale, pos.shape)
        if clip.sides_swapped or knees_bend_backwards(pos + noise, up, scale):
            swapped.append(path.name)
        if clip.in_place or captured_in_place(pos + noise, up, scale, fps):
            in_place.append(path.name)
        if contents[path.name] not in LOCOMOTION:
            continue
        flat = pos[:, :1] - (pos[:, :1] @ up)[..., None] * up
        still = pos - flat  # the root's horizontal motion taken out
        if not captured_in_place(still, up, scale, fps):
            missed.append(path.name)
        codes = space_codes(with_root_motion(still, up, scale), clip.body, clip.scheme)
        mf = clip.keyspaces.min_frames
        labels.append(clip_label(codes, fps, mf) == clip_label(clip.codes, fps, mf))
        for sigma, (found, kept) in jittered.items():
            shake = rng.normal(0, sigma * scale, pos.shape)
            if captured_in_place(still + shake, up, scale, fps):
                jittered[sigma][0] = found + 1
                moved = with_root_motion(still + shake, up, scale)
                want = clip_label(space_codes(pos + shake, clip.body, clip.scheme), fps, mf)
                kept.append(clip_label(space_codes(moved, clip.body, clip.scheme), fps, mf) == want)
    assert swapped == [] and in_place == [] and missed == []
    assert len(labels) == 787 and np.mean(labels) >= 0.97
    assert jittered[0.025][0] >= 0.99 * 787 and np.mean(jittered[0.025][1]) >= 0.95
    assert jittered[0.05][0] >= 0.85 * 787 and np.mean(jittered[0.05][1]) >= 0.9


@pytest.mark.parametrize(
    ("name", "content"), [("walk_normal_001", "walk"), ("run_normal_001", "run")]
)
def test_a_clip_captured_in_place_travels_as_its_feet_step(name, content, caplog, small_library):
    """A treadmill capture, or a game animation exported "in place": steps under a root that
    never moves. Read as it is, a walk is no walk; given the root motion of its feet, it is."""
    m = load_bvh(DATA / "dataset-2" / f"dataset-2_{name}.bvh.gz")
    original = clip_features(m)
    up = np.asarray(original.body.up)
    root = m.positions[:, original.smap.indices[0]][:, None, :]
    still = dataclasses.replace(m, positions=m.positions - (root - (root @ up)[..., None] * up))
    with caplog.at_level(logging.WARNING, logger="mocaprec.clip"):
        clip = clip_features(still)
    assert clip.in_place and not original.in_place
    assert not clip_features(still, as_captured=True).in_place
    assert any("in place" in r.getMessage() for r in caplog.records)
    fps, mf = clip.body.fps, clip.keyspaces.min_frames
    assert clip_label(clip.codes, fps, mf) == content
    # the body moves as a whole: every joint but the root keeps its codes
    np.testing.assert_array_equal(clip.codes[:, 1:], original.codes[:, 1:])
    _, lib = small_library
    assert query(lib, clip_sequences(clip), top=5, mode="cascade").label == content
    raw = space_codes(
        m.positions[:, list(clip.smap.indices)] - (root - (root @ up)[..., None] * up), clip.body
    )
    if content == "walk":  # as it is: steps, but the root never moves forward
        assert clip_label(raw, fps, mf) != "walk"


def test_root_travel_frame_by_frame_is_the_clips(data_dir):
    """The live form of the root motion from the feet gives the clip's, frame by frame
    (with the feet's heights too, as for frames centred on the root)."""
    clip = load_clip(DATA / "dataset-2" / "dataset-2_run_normal_001.bvh.gz")
    up = np.asarray(clip.body.up)
    root = clip.model_positions[:, :1]
    still = clip.model_positions - (root - (root @ up)[..., None] * up)
    for vertical in (True, False):
        travel = RootTravel(up, clip.body.scale, vertical)
        live = np.stack([travel.add(f) for f in still])
        np.testing.assert_allclose(
            live, with_root_motion(still, up, clip.body.scale, vertical), rtol=0, atol=1e-9
        )
    assert np.ptp(live[:, 0] @ up) == pytest.approx(np.ptp(still[:, 0] @ up))  # height kept
    assert np.ptp(live[:, 0] @ np.cross(up, [1.0, 0.0, 0.0])) > clip.body.scale  # it travels
    # a frame with a lost foot moves by the travel so far, and the step after it spans the gap
    lost = still[10].copy()
    lost[MODEL_INDEX["l_foot"]] = np.nan
    again = RootTravel(up, clip.body.scale)
    moved = [again.add(f) for f in still[:10]]
    held = again.add(lost)
    np.testing.assert_allclose(held[0], lost[0] + (moved[-1][0] - still[9][0]), atol=1e-12)
    after = again.add(still[11])
    steps = naive.support_steps(still[[9, 11]], up, MARGIN * clip.body.scale)
    want = moved[-1][0] - still[9][0] - steps[0]
    np.testing.assert_allclose(after[0], still[11][0] + want, atol=1e-9)


@pytest.mark.parametrize("name", ["walk_normal_001", "run_normal_001", "bow_normal_001"])
def test_the_capture_kernels_are_their_plain_references(name, data_dir):
    """The compiled knee and supporting-foot passes against plain Python, on a clip, its
    mirror image and the clip in place."""
    clip = load_clip(next(DATA.glob(f"dataset-*/dataset-*_{name}.bvh.gz")))
    up, scale = np.asarray(clip.body.up), clip.body.scale
    pos = clip.model_positions
    root = pos[:, :1]
    for p in (pos, pos * [1.0, 1.0, -1.0], pos - (root - (root @ up)[..., None] * up)):
        assert knee_bends(p, up, scale) == naive.knee_bends(p, up, KNEE_BENT * scale)
        for vertical in (False, True):
            whole = naive.support_steps(p, up, MARGIN * scale, vertical)
            travel = np.concatenate([np.zeros((1, 3)), -np.cumsum(whole, axis=0)])
            np.testing.assert_allclose(
                with_root_motion(p, up, scale, vertical), p + travel[:, None], rtol=0, atol=1e-9
            )
        steps = naive.support_steps(p, up, MARGIN * scale)
        feet = np.linalg.norm(steps, axis=1)
        flat = p[:, 0] - (p[:, 0] @ up)[:, None] * up
        roots = np.linalg.norm(np.diff(flat, axis=0), axis=1)
        want = (np.median(feet) * clip.body.fps / scale, np.median(roots) * clip.body.fps / scale)
        np.testing.assert_allclose(ground_speeds(p, up, scale, clip.body.fps), want, rtol=1e-9)
        # the support phases, also under jitter (the support passes between feet more often)
        for q in (p, p + np.random.default_rng(0).normal(0, 0.05 * scale, p.shape)):
            fps = clip.body.fps
            sums = naive.phase_sums(q, up, MARGIN * scale, round(PHASE_SECONDS * fps))
            want = np.array(sums) / [scale, scale, fps, 1, scale * scale, 1]
            np.testing.assert_allclose(phase_sums(q, up, scale, fps), want, rtol=1e-9)


def test_offsets_of_zero_take_the_legs_from_the_posed_frames(data_dir):
    """Some exporters write every joint with six channels and OFFSETs of zero: the bones are
    in the position channels, and the leg length comes from the posed frames instead."""
    m = load_bvh(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz")
    h = m.hierarchy
    zero = dataclasses.replace(
        m, hierarchy=dataclasses.replace(h, offsets=np.zeros_like(h.offsets))
    )
    original, clip = clip_features(m), clip_features(zero)
    assert clip.body.scale == pytest.approx(original.body.scale, rel=0.02)
    assert np.mean(clip.codes == original.codes) > 0.99
    assert clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames) == "walk"


def test_offsets_of_zero_and_no_frames_name_the_file(tmp_path, data_dir):
    """With nothing to measure the legs by, the error is one line naming the file and why."""
    text = gzip.decompress((DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz").read_bytes())
    head, motion = re.sub(r"OFFSET [^\n]*", "OFFSET 0 0 0", text.decode()).split("MOTION")
    frame_time = motion.strip().split("\n")[1]
    path = tmp_path / "zero.bvh"
    path.write_text(head + f"MOTION\nFrames: 0\n{frame_time}\n")
    with pytest.raises(
        SkeletonError, match=r"zero\.bvh: .*OFFSETs are zero, and no frame has legs"
    ):
        load_clip(path)


def test_frames_centred_on_the_root_get_its_height_from_the_feet(data_dir, caplog):
    """A pose estimator's world landmarks, or a 3D lifter's poses, are about the hips: the
    root has lost its rise and fall as well as its travel, and a run's rise is what the
    rules see of it. Such frames (here the runs' own joints about their root) read as
    captured in place and moved by the supporting foot's whole step: most runs say run
    again, where with the travel over the ground alone about half did."""
    from mocaprec.engine import keypoints, root_motion

    rows = [r for r in manifest() if r["dataset"] == "dataset-2" and r["content"] == "run"][::6]
    said = {}
    for r in rows:
        clip = load_clip(DATA / r["path"])
        m = clip.model_positions
        up, scale = np.asarray(clip.body.up), clip.body.scale
        centred = m - m[:, :1]
        assert root_still(centred, up, scale) and not root_still(m, up, scale)
        text = keypoints.model_bvh(centred, clip.body.fps)
        for still_height in (root_motion.STILL_HEIGHT, 0.0):  # 0: the height never from the feet
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(root_motion, "STILL_HEIGHT", still_height)
                with caplog.at_level(logging.WARNING):
                    c = clip_features(parse_bvh(text, r["path"]))
            assert c.in_place
            label = clip_label(c.codes, c.body.fps, c.keyspaces.min_frames)
            said.setdefault(still_height, []).append(label == "run")
    assert np.mean(said[root_motion.STILL_HEIGHT]) >= 0.75, said
    assert np.mean(said[0.0]) <= 0.6, said
    assert "whose height never changes either" in caplog.text


def test_a_capture_in_place_keeps_its_own_rise_and_fall(data_dir):
    """A treadmill's root moves up and down with every step: its frames are not centred on
    it, and the feet give it travel only. Every Bandai walk, run and dash (787) in place varies
    its root's height by more than 1.4 times ``STILL_HEIGHT``; the same clips as keypoints
    about their hips' centre, with 2 cm across and 6 cm in depth of jitter, by under half."""
    from mocaprec.engine.keypoints import about_hips, keypoints_of, model_positions
    from mocaprec.engine.root_motion import STILL_HEIGHT

    rows = [r for r in manifest() if r["content"] in LOCOMOTION]
    assert len(rows) == 787
    rng = np.random.default_rng(0)
    lowest, highest = np.inf, 0.0
    for k, r in enumerate(rows):
        clip = load_clip(DATA / r["path"])
        m, up, scale = clip.model_positions, np.asarray(clip.body.up), clip.body.scale
        root = m[:, :1]
        in_place = m - (root - (root @ up)[..., None] * up)
        lowest = min(lowest, np.std(in_place[:, 0] @ up) / scale)
        assert not root_still(in_place, up, scale), r
        if k % 5 == 0:
            points = keypoints_of(m, "mediapipe33", up, scale)
            points = (
                points + rng.normal(0, 1, points.shape) * np.array([0.025, 0.025, 0.075]) * scale
            )
            centred = model_positions(about_hips(points, "mediapipe33"), "mediapipe33")
            highest = max(highest, np.std(centred[:, 0] @ up) / scale)
            assert root_still(centred, up, scale), r
    assert lowest > 1.4 * STILL_HEIGHT and highest < 0.5 * STILL_HEIGHT, (lowest, highest)
    assert not root_still(np.zeros((1, 16, 3)), up, 1.0)  # one frame says nothing
    nan = np.zeros((5, 16, 3))
    nan[2] = np.nan
    assert root_still(nan, up, 1.0)  # lost frames are left out
