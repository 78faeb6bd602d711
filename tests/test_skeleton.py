"""The 16-joint model: mapping by names and structure, mapping files, up axis, body scale."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mocaprec.engine import (
    MODEL_JOINTS,
    SkeletonError,
    clip_features,
    detect_up_axis,
    load_bvh,
    map_skeleton,
)
from mocaprec.engine.skeleton import leg_length_from_positions

import naive
from conftest import DATA

BANDAI = {
    "root": "Hips", "spine": "Chest", "neck": "Neck", "head": "Head",
    "l_shoulder": "UpperArm_L", "l_elbow": "LowerArm_L", "l_hand": "Hand_L",
    "r_shoulder": "UpperArm_R", "r_elbow": "LowerArm_R", "r_hand": "Hand_R",
    "l_hip": "UpperLeg_L", "l_knee": "LowerLeg_L", "l_foot": "Foot_L",
    "r_hip": "UpperLeg_R", "r_knee": "LowerLeg_R", "r_foot": "Foot_R",
}  # fmt: skip


def test_bandai_skeleton(data_dir):
    m = load_bvh(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz")
    smap = map_skeleton(m.names, m.hierarchy.joint_parents())
    assert smap.mapping == BANDAI
    assert list(smap.mapping) == list(MODEL_JOINTS)


def tree(spec: list[tuple[str, str | None]]) -> tuple[list[str], list[int]]:
    names = [n for n, _ in spec]
    return names, [names.index(p) if p else -1 for _, p in spec]


def limbs(side_word: str, parts: list[str], parent: str) -> list[tuple[str, str | None]]:
    out, prev = [], parent
    for p in parts:
        name = p.format(s=side_word)
        out.append((name, prev))
        prev = name
    return out


MIXAMO = (
    [("mixamorig:Hips", None), ("mixamorig:Spine", "mixamorig:Hips"), ("mixamorig:Spine1", "mixamorig:Spine"),
     ("mixamorig:Spine2", "mixamorig:Spine1"), ("mixamorig:Neck", "mixamorig:Spine2"),
     ("mixamorig:Head", "mixamorig:Neck"), ("mixamorig:HeadTop_End", "mixamorig:Head")]
    + limbs("Left", ["mixamorig:{s}Shoulder", "mixamorig:{s}Arm", "mixamorig:{s}ForeArm", "mixamorig:{s}Hand",
                     "mixamorig:{s}HandIndex1"], "mixamorig:Spine2")
    + limbs("Right", ["mixamorig:{s}Shoulder", "mixamorig:{s}Arm", "mixamorig:{s}ForeArm", "mixamorig:{s}Hand"],
            "mixamorig:Spine2")
    + limbs("Left", ["mixamorig:{s}UpLeg", "mixamorig:{s}Leg", "mixamorig:{s}Foot", "mixamorig:{s}ToeBase"],
            "mixamorig:Hips")
    + limbs("Right", ["mixamorig:{s}UpLeg", "mixamorig:{s}Leg", "mixamorig:{s}Foot", "mixamorig:{s}ToeBase"],
            "mixamorig:Hips")
)  # fmt: skip
CMU = (
    [("Hips", None), ("LowerBack", "Hips"), ("Spine", "LowerBack"), ("Spine1", "Spine"), ("Neck", "Spine1"),
     ("Neck1", "Neck"), ("Head", "Neck1")]
    + limbs("Left", ["LHipJoint", "{s}UpLeg", "{s}Leg", "{s}Foot", "{s}ToeBase"], "Hips")
    + limbs("Right", ["RHipJoint", "{s}UpLeg", "{s}Leg", "{s}Foot", "{s}ToeBase"], "Hips")
    + limbs("Left", ["{s}Shoulder", "{s}Arm", "{s}ForeArm", "{s}Hand", "{s}FingerBase", "{s}HandIndex1"], "Spine1")
    + [("LThumb", "LeftHand")]
    + limbs("Right", ["{s}Shoulder", "{s}Arm", "{s}ForeArm", "{s}Hand", "{s}FingerBase", "{s}HandIndex1"], "Spine1")
    + [("RThumb", "RightHand")]
)  # fmt: skip
CMU_ASF = (
    [("root", None), ("lowerback", "root"), ("upperback", "lowerback"), ("thorax", "upperback"),
     ("lowerneck", "thorax"), ("upperneck", "lowerneck"), ("head", "upperneck")]
    + limbs("l", ["{s}hipjoint", "{s}femur", "{s}tibia", "{s}foot", "{s}toes"], "root")
    + limbs("r", ["{s}hipjoint", "{s}femur", "{s}tibia", "{s}foot", "{s}toes"], "root")
    + limbs("l", ["{s}clavicle", "{s}humerus", "{s}radius", "{s}wrist", "{s}hand", "{s}fingers"], "thorax")
    + limbs("r", ["{s}clavicle", "{s}humerus", "{s}radius", "{s}wrist", "{s}hand", "{s}fingers"], "thorax")
)  # fmt: skip
XSENS = (  # MVN
    [("Pelvis", None), ("L5", "Pelvis"), ("L3", "L5"), ("T12", "L3"), ("T8", "T12"), ("Neck", "T8"), ("Head", "Neck")]
    + limbs("Right", ["{s}Shoulder", "{s}UpperArm", "{s}ForeArm", "{s}Hand"], "T8")
    + limbs("Left", ["{s}Shoulder", "{s}UpperArm", "{s}ForeArm", "{s}Hand"], "T8")
    + limbs("Right", ["{s}UpperLeg", "{s}LowerLeg", "{s}Foot", "{s}Toe"], "Pelvis")
    + limbs("Left", ["{s}UpperLeg", "{s}LowerLeg", "{s}Foot", "{s}Toe"], "Pelvis")
)  # fmt: skip
SMPL = (  # AMASS and SMPL exports: L_Foot is the toes, L_Hand the palm
    [("Pelvis", None), ("Spine1", "Pelvis"), ("Spine2", "Spine1"), ("Spine3", "Spine2"), ("Neck", "Spine3"),
     ("Head", "Neck")]
    + limbs("L", ["{s}_Hip", "{s}_Knee", "{s}_Ankle", "{s}_Foot"], "Pelvis")
    + limbs("R", ["{s}_Hip", "{s}_Knee", "{s}_Ankle", "{s}_Foot"], "Pelvis")
    + limbs("L", ["{s}_Collar", "{s}_Shoulder", "{s}_Elbow", "{s}_Wrist", "{s}_Hand"], "Spine3")
    + limbs("R", ["{s}_Collar", "{s}_Shoulder", "{s}_Elbow", "{s}_Wrist", "{s}_Hand"], "Spine3")
)  # fmt: skip
KINECT_V2 = (
    [("SpineBase", None), ("SpineMid", "SpineBase"), ("SpineShoulder", "SpineMid"), ("Neck", "SpineShoulder"),
     ("Head", "Neck")]
    + limbs("Left", ["Shoulder{s}", "Elbow{s}", "Wrist{s}", "Hand{s}", "HandTip{s}"], "SpineShoulder")
    + limbs("Right", ["Shoulder{s}", "Elbow{s}", "Wrist{s}", "Hand{s}", "HandTip{s}"], "SpineShoulder")
    + limbs("Left", ["Hip{s}", "Knee{s}", "Ankle{s}", "Foot{s}"], "SpineBase")
    + limbs("Right", ["Hip{s}", "Knee{s}", "Ankle{s}", "Foot{s}"], "SpineBase")
)  # fmt: skip
AZURE_KINECT = (
    [("PELVIS", None), ("SPINE_NAVAL", "PELVIS"), ("SPINE_CHEST", "SPINE_NAVAL"), ("NECK", "SPINE_CHEST"),
     ("HEAD", "NECK"), ("NOSE", "HEAD"), ("EYE_LEFT", "HEAD"), ("EYE_RIGHT", "HEAD")]
    + limbs("LEFT", ["CLAVICLE_{s}", "SHOULDER_{s}", "ELBOW_{s}", "WRIST_{s}", "HAND_{s}", "HANDTIP_{s}"],
            "SPINE_CHEST")
    + limbs("RIGHT", ["CLAVICLE_{s}", "SHOULDER_{s}", "ELBOW_{s}", "WRIST_{s}", "HAND_{s}", "HANDTIP_{s}"],
            "SPINE_CHEST")
    + limbs("LEFT", ["HIP_{s}", "KNEE_{s}", "ANKLE_{s}", "FOOT_{s}"], "PELVIS")
    + limbs("RIGHT", ["HIP_{s}", "KNEE_{s}", "ANKLE_{s}", "FOOT_{s}"], "PELVIS")
)  # fmt: skip
DAZ = (  # Genesis: bend and twist joints per limb segment
    [("hip", None), ("pelvis", "hip"), ("abdomenLower", "hip"), ("abdomenUpper", "abdomenLower"),
     ("chestLower", "abdomenUpper"), ("chestUpper", "chestLower"), ("neckLower", "chestUpper"),
     ("neckUpper", "neckLower"), ("head", "neckUpper")]
    + limbs("l", ["{s}ThighBend", "{s}ThighTwist", "{s}Shin", "{s}Foot", "{s}Toe"], "pelvis")
    + limbs("r", ["{s}ThighBend", "{s}ThighTwist", "{s}Shin", "{s}Foot", "{s}Toe"], "pelvis")
    + limbs("l", ["{s}Collar", "{s}ShldrBend", "{s}ShldrTwist", "{s}ForearmBend", "{s}ForearmTwist", "{s}Hand"],
            "chestUpper")
    + limbs("r", ["{s}Collar", "{s}ShldrBend", "{s}ShldrTwist", "{s}ForearmBend", "{s}ForearmTwist", "{s}Hand"],
            "chestUpper")
)  # fmt: skip
ROKOKO = (
    [("Hips", None), ("Spine1", "Hips"), ("Spine2", "Spine1"), ("Spine3", "Spine2"), ("Spine4", "Spine3"),
     ("Neck", "Spine4"), ("Head", "Neck")]
    + limbs("Left", ["{s}Thigh", "{s}Shin", "{s}Foot", "{s}Toe"], "Hips")
    + limbs("Right", ["{s}Thigh", "{s}Shin", "{s}Foot", "{s}Toe"], "Hips")
    + limbs("Left", ["{s}Shoulder", "{s}Arm", "{s}ForeArm", "{s}Hand"], "Spine4")
    + limbs("Right", ["{s}Shoulder", "{s}Arm", "{s}ForeArm", "{s}Hand"], "Spine4")
)  # fmt: skip
VMC = (
    [("Hips", None), ("Spine", "Hips"), ("Chest", "Spine"), ("UpperChest", "Chest"), ("Neck", "UpperChest"),
     ("Head", "Neck")]
    + limbs("Left", ["{s}UpperLeg", "{s}LowerLeg", "{s}Foot", "{s}Toes"], "Hips")
    + limbs("Right", ["{s}UpperLeg", "{s}LowerLeg", "{s}Foot", "{s}Toes"], "Hips")
    + limbs("Left", ["{s}Shoulder", "{s}UpperArm", "{s}LowerArm", "{s}Hand"], "UpperChest")
    + limbs("Right", ["{s}Shoulder", "{s}UpperArm", "{s}LowerArm", "{s}Hand"], "UpperChest")
)  # fmt: skip
BIPED = (
    [("Bip01 Pelvis", None), ("Bip01 Spine", "Bip01 Pelvis"), ("Bip01 Spine1", "Bip01 Spine"),
     ("Bip01 Neck", "Bip01 Spine1"), ("Bip01 Head", "Bip01 Neck")]
    + limbs("L", ["Bip01 {s} Clavicle", "Bip01 {s} UpperArm", "Bip01 {s} Forearm", "Bip01 {s} Hand"], "Bip01 Neck")
    + limbs("R", ["Bip01 {s} Clavicle", "Bip01 {s} UpperArm", "Bip01 {s} Forearm", "Bip01 {s} Hand"], "Bip01 Neck")
    + limbs("L", ["Bip01 {s} Thigh", "Bip01 {s} Calf", "Bip01 {s} Foot"], "Bip01 Pelvis")
    + limbs("R", ["Bip01 {s} Thigh", "Bip01 {s} Calf", "Bip01 {s} Foot"], "Bip01 Pelvis")
)  # fmt: skip
UNREAL = (  # the UE4 mannequin
    [("root", None), ("pelvis", "root"), ("spine_01", "pelvis"), ("spine_02", "spine_01"), ("spine_03", "spine_02"),
     ("neck_01", "spine_03"), ("head", "neck_01")]
    + limbs("l", ["clavicle_{s}", "upperarm_{s}", "lowerarm_{s}", "hand_{s}"], "spine_03")
    + limbs("r", ["clavicle_{s}", "upperarm_{s}", "lowerarm_{s}", "hand_{s}"], "spine_03")
    + limbs("l", ["thigh_{s}", "calf_{s}", "foot_{s}", "ball_{s}"], "pelvis")
    + limbs("r", ["thigh_{s}", "calf_{s}", "foot_{s}", "ball_{s}"], "pelvis")
)  # fmt: skip
MOTIVE = (  # OptiTrack Motive, its asset name before every joint: LShoulder is the clavicle
    [("Skeleton1_Hip", None), ("Skeleton1_Ab", "Skeleton1_Hip"), ("Skeleton1_Chest", "Skeleton1_Ab"),
     ("Skeleton1_Neck", "Skeleton1_Chest"), ("Skeleton1_Head", "Skeleton1_Neck")]
    + limbs("L", ["Skeleton1_{s}Shoulder", "Skeleton1_{s}UArm", "Skeleton1_{s}FArm", "Skeleton1_{s}Hand"], "Skeleton1_Chest")
    + limbs("R", ["Skeleton1_{s}Shoulder", "Skeleton1_{s}UArm", "Skeleton1_{s}FArm", "Skeleton1_{s}Hand"], "Skeleton1_Chest")
    + limbs("L", ["Skeleton1_{s}Thigh", "Skeleton1_{s}Shin", "Skeleton1_{s}Foot", "Skeleton1_{s}Toe"], "Skeleton1_Hip")
    + limbs("R", ["Skeleton1_{s}Thigh", "Skeleton1_{s}Shin", "Skeleton1_{s}Foot", "Skeleton1_{s}Toe"], "Skeleton1_Hip")
)  # fmt: skip
VROID = (  # VRoid / VRM models over VMC: J_Bip_ and a side or centre letter
    [("Root", None), ("J_Bip_C_Hips", "Root"), ("J_Bip_C_Spine", "J_Bip_C_Hips"), ("J_Bip_C_Chest", "J_Bip_C_Spine"),
     ("J_Bip_C_UpperChest", "J_Bip_C_Chest"), ("J_Bip_C_Neck", "J_Bip_C_UpperChest"), ("J_Bip_C_Head", "J_Bip_C_Neck"),
     ("J_Adj_L_FaceEye", "J_Bip_C_Head"), ("J_Adj_R_FaceEye", "J_Bip_C_Head")]
    + limbs("L", ["J_Bip_{s}_Shoulder", "J_Bip_{s}_UpperArm", "J_Bip_{s}_LowerArm", "J_Bip_{s}_Hand"], "J_Bip_C_UpperChest")
    + limbs("R", ["J_Bip_{s}_Shoulder", "J_Bip_{s}_UpperArm", "J_Bip_{s}_LowerArm", "J_Bip_{s}_Hand"], "J_Bip_C_UpperChest")
    + limbs("L", ["J_Bip_{s}_UpperLeg", "J_Bip_{s}_LowerLeg", "J_Bip_{s}_Foot", "J_Bip_{s}_ToeBase"], "J_Bip_C_Hips")
    + limbs("R", ["J_Bip_{s}_UpperLeg", "J_Bip_{s}_LowerLeg", "J_Bip_{s}_Foot", "J_Bip_{s}_ToeBase"], "J_Bip_C_Hips")
)  # fmt: skip

RIGIFY = (  # Blender Rigify's deform bones: spine.004 is the neck, .006 the head (its face rig below)
    [("DEF-spine", None), ("DEF-spine.001", "DEF-spine"), ("DEF-spine.002", "DEF-spine.001"),
     ("DEF-spine.003", "DEF-spine.002"), ("DEF-spine.004", "DEF-spine.003"), ("DEF-spine.005", "DEF-spine.004"),
     ("DEF-spine.006", "DEF-spine.005"), ("DEF-jaw", "DEF-spine.006"), ("DEF-ear.L", "DEF-spine.006"),
     ("DEF-ear.R", "DEF-spine.006"), ("DEF-breast.L", "DEF-spine.003"), ("DEF-breast.R", "DEF-spine.003"),
     ("DEF-pelvis.L", "DEF-spine"), ("DEF-pelvis.R", "DEF-spine")]
    + limbs("L", ["DEF-thigh.{s}", "DEF-thigh.{s}.001", "DEF-shin.{s}", "DEF-shin.{s}.001", "DEF-foot.{s}",
                  "DEF-toe.{s}"], "DEF-spine")
    + limbs("R", ["DEF-thigh.{s}", "DEF-thigh.{s}.001", "DEF-shin.{s}", "DEF-shin.{s}.001", "DEF-foot.{s}",
                  "DEF-toe.{s}"], "DEF-spine")
    + limbs("L", ["DEF-shoulder.{s}", "DEF-upper_arm.{s}", "DEF-upper_arm.{s}.001", "DEF-forearm.{s}",
                  "DEF-forearm.{s}.001", "DEF-hand.{s}", "DEF-f_index.01.{s}"], "DEF-spine.003")
    + [("DEF-thumb.01.L", "DEF-hand.L")]
    + limbs("R", ["DEF-shoulder.{s}", "DEF-upper_arm.{s}", "DEF-upper_arm.{s}.001", "DEF-forearm.{s}",
                  "DEF-forearm.{s}.001", "DEF-hand.{s}", "DEF-f_index.01.{s}"], "DEF-spine.003")
    + [("DEF-thumb.01.R", "DEF-hand.R")]
)  # fmt: skip

MVN_BVH = (  # Xsens MVN's own BVH export: Right/LeftShoulder is the shoulder joint, Collar the clavicle
    [("Hips", None), ("Chest", "Hips"), ("Chest2", "Chest"), ("Chest3", "Chest2"), ("Chest4", "Chest3"),
     ("Neck", "Chest4"), ("Head", "Neck")]
    + limbs("Right", ["{s}Collar", "{s}Shoulder", "{s}Elbow", "{s}Wrist"], "Chest4")
    + limbs("Left", ["{s}Collar", "{s}Shoulder", "{s}Elbow", "{s}Wrist"], "Chest4")
    + limbs("Right", ["{s}Hip", "{s}Knee", "{s}Ankle", "{s}Toe"], "Hips")
    + limbs("Left", ["{s}Hip", "{s}Knee", "{s}Ankle", "{s}Toe"], "Hips")
)  # fmt: skip
IPI = (  # iPi Soft: LShoulder is the shoulder joint below LClavicle
    [("Hip", None), ("LowerSpine", "Hip"), ("MiddleSpine", "LowerSpine"), ("Chest", "MiddleSpine"),
     ("Neck", "Chest"), ("Head", "Neck")]
    + limbs("L", ["{s}Clavicle", "{s}Shoulder", "{s}Forearm", "{s}Hand"], "Chest")
    + limbs("R", ["{s}Clavicle", "{s}Shoulder", "{s}Forearm", "{s}Hand"], "Chest")
    + limbs("L", ["{s}Thigh", "{s}Shin", "{s}Foot", "{s}Toe"], "Hip")
    + limbs("R", ["{s}Thigh", "{s}Shin", "{s}Foot", "{s}Toe"], "Hip")
)  # fmt: skip
CAT = (  # 3ds Max CAT rigs: the hand is the palm
    [("Pelvis", None), ("Spine1", "Pelvis"), ("Spine2", "Spine1"), ("Ribcage", "Spine2"), ("Neck1", "Ribcage"),
     ("Head", "Neck1")]
    + limbs("L", ["{s}Collarbone", "{s}UpperArm", "{s}ForeArm", "{s}Palm", "{s}Digit11"], "Ribcage")
    + limbs("R", ["{s}Collarbone", "{s}UpperArm", "{s}ForeArm", "{s}Palm", "{s}Digit11"], "Ribcage")
    + limbs("L", ["{s}Thigh", "{s}Calf", "{s}Ankle", "{s}Digit11Foot"], "Pelvis")
    + limbs("R", ["{s}Thigh", "{s}Calf", "{s}Ankle", "{s}Digit11Foot"], "Pelvis")
)  # fmt: skip
BIOVISION = (  # the BVH format description's sample skeleton, as older files name their joints
    [("Hips", None), ("Chest", "Hips"), ("Neck", "Chest"), ("Head", "Neck")]
    + limbs("Left", ["{s}Collar", "{s}UpArm", "{s}LowArm", "{s}Hand"], "Chest")
    + limbs("Right", ["{s}Collar", "{s}UpArm", "{s}LowArm", "{s}Hand"], "Chest")
    + limbs("Left", ["{s}UpLeg", "{s}LowLeg", "{s}Foot"], "Hips")
    + limbs("Right", ["{s}UpLeg", "{s}LowLeg", "{s}Foot"], "Hips")
)  # fmt: skip

MMD = (  # MikuMikuDance's standard bones, with its IK chains, twist bones and eyes
    [("全ての親", None), ("センター", "全ての親"), ("グルーブ", "センター"), ("腰", "グルーブ"), ("下半身", "腰"),
     ("上半身", "腰"), ("上半身2", "上半身"), ("首", "上半身2"), ("頭", "首"), ("両目", "頭")]
    + limbs("左", ["{s}肩", "{s}腕", "{s}腕捩", "{s}ひじ", "{s}手捩", "{s}手首"], "上半身2")
    + limbs("右", ["{s}肩", "{s}腕", "{s}腕捩", "{s}ひじ", "{s}手捩", "{s}手首"], "上半身2")
    + limbs("左", ["{s}足", "{s}ひざ", "{s}足首", "{s}つま先"], "下半身")
    + limbs("右", ["{s}足", "{s}ひざ", "{s}足首", "{s}つま先"], "下半身")
    + limbs("左", ["{s}足ＩＫ親", "{s}足ＩＫ", "{s}つま先ＩＫ"], "全ての親")
    + limbs("右", ["{s}足ＩＫ親", "{s}足ＩＫ", "{s}つま先ＩＫ"], "全ての親")
)  # fmt: skip
MMD_ENGLISH = (  # the same in the English names of its community: Leg is the thigh, above Knee
    [("Center", None), ("LowerBody", "Center"), ("UpperBody", "Center"), ("UpperBody2", "UpperBody"),
     ("Neck", "UpperBody2"), ("Head", "Neck"), ("LeftLegIK", "Center"), ("RightLegIK", "Center")]
    + limbs("Left", ["{s}Shoulder", "{s}Arm", "{s}Elbow", "{s}Wrist"], "UpperBody2")
    + limbs("Right", ["{s}Shoulder", "{s}Arm", "{s}Elbow", "{s}Wrist"], "UpperBody2")
    + limbs("Left", ["{s}Leg", "{s}Knee", "{s}Ankle", "{s}Toe"], "LowerBody")
    + limbs("Right", ["{s}Leg", "{s}Knee", "{s}Ankle", "{s}Toe"], "LowerBody")
)  # fmt: skip


def expected(prefix, root, spine, neck, head, sh, el, ha, hip, kn, ft, left="Left", right="Right"):
    out = {
        "root": prefix + root,
        "spine": prefix + spine,
        "neck": prefix + neck,
        "head": prefix + head,
    }
    for side, word in (("l", left), ("r", right)):
        for model, pat in (
            ("shoulder", sh),
            ("elbow", el),
            ("hand", ha),
            ("hip", hip),
            ("knee", kn),
            ("foot", ft),
        ):
            out[f"{side}_{model}"] = prefix + pat.format(s=word)
    return out


@pytest.mark.parametrize(
    ("spec", "want"),
    [
        (MIXAMO, expected("mixamorig:", "Hips", "Spine2", "Neck", "Head", "{s}Arm", "{s}ForeArm", "{s}Hand",
                          "{s}UpLeg", "{s}Leg", "{s}Foot")),
        (CMU, expected("", "Hips", "Spine1", "Neck", "Head", "{s}Arm", "{s}ForeArm", "{s}Hand", "{s}UpLeg",
                       "{s}Leg", "{s}Foot")),
        (CMU_ASF, expected("", "root", "thorax", "lowerneck", "head", "{s}humerus", "{s}radius", "{s}wrist",
                           "{s}femur", "{s}tibia", "{s}foot", "l", "r")),
        (XSENS, expected("", "Pelvis", "T8", "Neck", "Head", "{s}UpperArm", "{s}ForeArm", "{s}Hand",
                         "{s}UpperLeg", "{s}LowerLeg", "{s}Foot")),
        (SMPL, expected("", "Pelvis", "Spine3", "Neck", "Head", "{s}_Shoulder", "{s}_Elbow", "{s}_Wrist",
                        "{s}_Hip", "{s}_Knee", "{s}_Ankle", "L", "R")),
        (KINECT_V2, expected("", "SpineBase", "SpineShoulder", "Neck", "Head", "Shoulder{s}", "Elbow{s}",
                             "Wrist{s}", "Hip{s}", "Knee{s}", "Ankle{s}")),
        (AZURE_KINECT, expected("", "PELVIS", "SPINE_CHEST", "NECK", "HEAD", "SHOULDER_{s}", "ELBOW_{s}",
                                "WRIST_{s}", "HIP_{s}", "KNEE_{s}", "ANKLE_{s}", "LEFT", "RIGHT")),
        (DAZ, expected("", "pelvis", "chestUpper", "neckLower", "head", "{s}ShldrBend", "{s}ForearmBend", "{s}Hand",
                       "{s}ThighBend", "{s}Shin", "{s}Foot", "l", "r")),
        (ROKOKO, expected("", "Hips", "Spine4", "Neck", "Head", "{s}Arm", "{s}ForeArm", "{s}Hand", "{s}Thigh",
                          "{s}Shin", "{s}Foot")),
        (VMC, expected("", "Hips", "UpperChest", "Neck", "Head", "{s}UpperArm", "{s}LowerArm", "{s}Hand",
                       "{s}UpperLeg", "{s}LowerLeg", "{s}Foot")),
        (BIPED, expected("Bip01 ", "Pelvis", "Spine1", "Neck", "Head", "{s} UpperArm", "{s} Forearm", "{s} Hand",
                         "{s} Thigh", "{s} Calf", "{s} Foot", "L", "R")),
        (UNREAL, expected("", "pelvis", "spine_03", "neck_01", "head", "upperarm_{s}", "lowerarm_{s}", "hand_{s}",
                          "thigh_{s}", "calf_{s}", "foot_{s}", "l", "r")),
        (MOTIVE, expected("Skeleton1_", "Hip", "Chest", "Neck", "Head", "{s}UArm", "{s}FArm", "{s}Hand", "{s}Thigh",
                          "{s}Shin", "{s}Foot", "L", "R")),
        (VROID, expected("J_Bip_", "C_Hips", "C_UpperChest", "C_Neck", "C_Head", "{s}_UpperArm", "{s}_LowerArm",
                         "{s}_Hand", "{s}_UpperLeg", "{s}_LowerLeg", "{s}_Foot", "L", "R")),
        (MVN_BVH, expected("", "Hips", "Chest4", "Neck", "Head", "{s}Shoulder", "{s}Elbow", "{s}Wrist", "{s}Hip",
                           "{s}Knee", "{s}Ankle")),
        (IPI, expected("", "Hip", "Chest", "Neck", "Head", "{s}Shoulder", "{s}Forearm", "{s}Hand", "{s}Thigh",
                       "{s}Shin", "{s}Foot", "L", "R")),
        (CAT, expected("", "Pelvis", "Ribcage", "Neck1", "Head", "{s}UpperArm", "{s}ForeArm", "{s}Palm", "{s}Thigh",
                       "{s}Calf", "{s}Ankle", "L", "R")),
        (RIGIFY, expected("DEF-", "spine", "spine.003", "spine.004", "spine.006", "upper_arm.{s}", "forearm.{s}",
                          "hand.{s}", "thigh.{s}", "shin.{s}", "foot.{s}", "L", "R")),
        (BIOVISION, expected("", "Hips", "Chest", "Neck", "Head", "{s}UpArm", "{s}LowArm", "{s}Hand", "{s}UpLeg",
                             "{s}LowLeg", "{s}Foot")),
        (MMD, expected("", "下半身", "上半身2", "首", "頭", "{s}腕", "{s}ひじ", "{s}手首", "{s}足", "{s}ひざ", "{s}足首",
                       "左", "右")),
        (MMD_ENGLISH, expected("", "LowerBody", "UpperBody2", "Neck", "Head", "{s}Arm", "{s}Elbow", "{s}Wrist",
                               "{s}Leg", "{s}Knee", "{s}Ankle")),
    ],
    ids=["mixamo", "cmu-bvh", "cmu-asf", "xsens", "smpl", "kinect-v2", "azure-kinect", "daz", "rokoko",
         "vmc", "biped", "unreal", "motive", "vroid", "mvn-bvh", "ipi", "cat", "rigify", "biovision", "mmd",
         "mmd-english"],
)  # fmt: skip
def test_common_skeleton_conventions(spec, want):
    names, parents = tree(spec)
    assert map_skeleton(names, parents).mapping == want


def test_shoulder_named_joint_is_the_joint_when_there_is_no_upper_arm():
    names, parents = tree(
        [("pelvis", None), ("chest", "pelvis"), ("neck", "chest"), ("head", "neck")]
        + limbs("l", ["{s}_shoulder", "{s}_elbow", "{s}_wrist"], "chest")
        + limbs("r", ["{s}_shoulder", "{s}_elbow", "{s}_wrist"], "chest")
        + limbs("l", ["{s}_hip", "{s}_knee", "{s}_ankle"], "pelvis")
        + limbs("r", ["{s}_hip", "{s}_knee", "{s}_ankle"], "pelvis")
    )
    got = map_skeleton(names, parents).mapping
    assert got["l_shoulder"] == "l_shoulder"
    assert got["r_hand"] == "r_wrist"
    assert got["l_foot"] == "l_ankle"
    assert got["spine"] == "chest"


def test_head_by_structure_at_the_end_of_the_neck():
    # a neck by name, a head by no known name: the end of the neck's unbranched run
    names, parents = tree(
        [("pelvis", None), ("chest", "pelvis"), ("neck", "chest"), ("neck2", "neck"), ("cranium", "neck2"),
         ("jaw", "cranium"), ("brow", "cranium")]
        + limbs("l", ["{s}_upperarm", "{s}_forearm", "{s}_hand"], "chest")
        + limbs("r", ["{s}_upperarm", "{s}_forearm", "{s}_hand"], "chest")
        + limbs("l", ["{s}_thigh", "{s}_shin", "{s}_foot"], "pelvis")
        + limbs("r", ["{s}_thigh", "{s}_shin", "{s}_foot"], "pelvis")
    )  # fmt: skip
    got = map_skeleton(names, parents).mapping
    assert (got["neck"], got["head"], got["spine"]) == ("neck", "cranium", "chest")


def test_no_neck_or_no_head_joint_the_trunk_read_one_joint_lower():
    arms_and_legs = (
        limbs("Left", ["{s}Arm", "{s}ForeArm", "{s}Hand"], "Chest")
        + limbs("Right", ["{s}Arm", "{s}ForeArm", "{s}Hand"], "Chest")
        + limbs("Left", ["{s}UpLeg", "{s}Leg", "{s}Foot"], "Hips")
        + limbs("Right", ["{s}UpLeg", "{s}Leg", "{s}Foot"], "Hips")
    )
    trunk = [("Hips", None), ("Spine", "Hips"), ("Chest", "Spine"), ("Head", "Chest")]
    got = map_skeleton(*tree(trunk + arms_and_legs)).mapping
    assert (got["root"], got["spine"], got["neck"], got["head"]) == (
        "Hips",
        "Spine",
        "Chest",
        "Head",
    )
    # with no joint between the hips and the chest there is none for the spine: said so
    with pytest.raises(SkeletonError, match="no joint found for spine"):
        map_skeleton(*tree([("Hips", None), ("Chest", "Hips"), ("Head", "Chest")] + arms_and_legs))
    # the neck ends the chain (the head only its End Site): the head read at the neck
    trunk = [("Hips", None), ("Spine", "Hips"), ("Chest", "Spine"), ("Neck", "Chest")]
    got = map_skeleton(*tree(trunk + arms_and_legs)).mapping
    assert (got["spine"], got["neck"], got["head"]) == ("Spine", "Chest", "Neck")
    # unless a mapping file says which the neck is: then there is no head
    with pytest.raises(SkeletonError, match="no joint found for head"):
        map_skeleton(*tree(trunk + arms_and_legs), mapping={"neck": "Neck"})


def test_unmappable_skeleton_lists_missing_and_seen():
    names, parents = tree([("body", None), ("arm_thing", "body"), ("Head", "body")])
    with pytest.raises(SkeletonError) as info:
        map_skeleton(names, parents)
    text = str(info.value)
    assert "l_hand" in text and "r_foot" in text and "root" in text
    assert "head," not in text.split("source joints")[0]  # head was found
    assert "body, arm_thing, Head" in text


def test_mapping_file_overrides_names(tmp_path, data_dir):
    m = load_bvh(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz")
    path = tmp_path / "map.json"
    path.write_text(
        json.dumps({"spine": "Spine", "l_shoulder": "Shoulder_L", "r_shoulder": "Shoulder_R"})
    )
    clip = clip_features(m, mapping=path)
    assert clip.smap.mapping["spine"] == "Spine"
    assert clip.smap.mapping["l_shoulder"] == "Shoulder_L"
    assert clip.smap.mapping["l_elbow"] == "LowerArm_L"  # the rest still by name
    path.write_text(json.dumps({"spine": "NoSuchJoint"}))
    with pytest.raises(SkeletonError, match="NoSuchJoint"):
        clip_features(m, mapping=path)
    path.write_text(json.dumps({"torso": "Chest"}))
    with pytest.raises(SkeletonError, match="torso"):
        clip_features(m, mapping=path)
    path.write_text("{not json")
    with pytest.raises(SkeletonError, match=r"map\.json:1"):
        clip_features(m, mapping=path)


def test_up_axis_from_posed_frames_not_the_rest_pose(data_dir):
    m = load_bvh(DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz")
    clip = clip_features(m)
    assert clip.up_axis == "+y"
    # the rest pose lies along X: the offsets alone would say x
    h = m.hierarchy
    chain = h.joint_offsets()[[m.names.index(n) for n in ("Spine", "Chest", "Neck", "Head")]]
    assert np.argmax(np.abs(chain.sum(axis=0))) == 0
    # the same motion captured Z-up, or upside down, is detected as such
    pos = clip.model_positions
    z_up = pos[..., [0, 2, 1]] * [1, -1, 1]
    assert detect_up_axis(z_up) == "+z"
    assert detect_up_axis(-pos) == "-y"
    assert clip_features(m, up="-z").up_axis == "-z"  # overridable


def test_body_scale_is_leg_length(data_dir):
    clip = clip_features(load_bvh(DATA / "dataset-2" / "dataset-2_run_normal_001.bvh.gz"))
    # UpperLeg->LowerLeg 39.0811 and LowerLeg->Foot 40.9854 cm in the Bandai skeleton
    assert clip.body.scale == pytest.approx(39.0811 + 40.9854, abs=1e-3)
    # from positions alone (live input) the same within a millimetre
    assert leg_length_from_positions(clip.model_positions) == pytest.approx(
        clip.body.scale, abs=0.1
    )


def test_leg_length_and_up_axis_kernels_equal_plain_python(data_dir):
    rng = np.random.default_rng(3)
    clip = clip_features(load_bvh(DATA / "dataset-1" / "dataset-1_walk_normal_001.bvh.gz"))
    cases = [clip.model_positions[:k] for k in (1, 2, 7, 8)] + [clip.model_positions]
    cases += [rng.normal(size=(k, 16, 3)) * 50 for k in (1, 2, 5, 6)]
    for pos in cases:
        ref = naive.leg_length(pos.tolist())
        assert leg_length_from_positions(pos) == pytest.approx(ref, rel=1e-12)
        assert detect_up_axis(pos) == naive.up_axis(pos.tolist())
    z_up = clip.model_positions[:8, :, [0, 2, 1]] * [1, -1, 1]
    assert detect_up_axis(z_up) == naive.up_axis(z_up.tolist()) == "+z"


@pytest.mark.parametrize("bad", ["nan", "empty", "collapsed"])
def test_leg_length_refuses_what_it_cannot_measure(bad):
    pos = np.random.default_rng(0).normal(size=(4, 16, 3))
    if bad == "nan":
        pos[2, 12, 1] = np.nan
    elif bad == "empty":
        pos = pos[:0]
    else:
        pos[:] = 1.0  # every joint at one point: legs of length 0
    with pytest.raises(SkeletonError, match="cannot measure the leg length"):
        leg_length_from_positions(pos)
    with pytest.raises(ValueError, match="16, 3"):
        leg_length_from_positions(pos[:, :15])


def _passes_tree(legs, arms):
    return tree(
        [("pelvis", None), ("spine", "pelvis"), ("chest", "spine"), ("neck", "chest"), ("head", "neck")]
        + limbs("l", arms, "chest") + limbs("r", arms, "chest")
        + limbs("l", legs, "pelvis") + limbs("r", legs, "pelvis")
    )  # fmt: skip


def test_each_mapping_pass_fills_only_what_it_is_for():
    from mocaprec.engine.skeleton import (
        _leg_as_thigh,
        _limbs_by_name,
        _Names,
        _root,
        _shoulder_as_clavicle,
        _spine,
    )

    # MikuMikuDance's Leg, Knee, Ankle: by name the leg is the knee; the thigh pass moves it up
    names, parents = _passes_tree(
        ["{s}_leg", "{s}_knee", "{s}_ankle"], ["{s}_upperarm", "{s}_forearm", "{s}_hand"]
    )
    read = _Names(tuple(names), np.asarray(parents))
    found: dict[str, int] = {}
    _limbs_by_name(found, read)
    assert names[found["l_knee"]] == "l_leg" and "l_hip" not in found
    _leg_as_thigh(found, read, {})
    assert (names[found["l_hip"]], names[found["l_knee"]]) == ("l_leg", "l_knee")
    held = dict(found)
    _leg_as_thigh(found, read, {"l_knee": "l_leg"})  # nothing left for it to do
    assert found == held
    # a 'shoulder' above an unnamed upper arm is the clavicle: the shoulder is the elbow's parent
    names, parents = _passes_tree(
        ["{s}_thigh", "{s}_shin", "{s}_foot"],
        ["{s}_shoulder", "{s}_bone", "{s}_elbow", "{s}_hand"],
    )
    read = _Names(tuple(names), np.asarray(parents))
    found = {}
    _limbs_by_name(found, read)
    assert names[found["r_shoulder"]] == "r_shoulder"
    kept = dict(found)
    _shoulder_as_clavicle(kept, read, {"r_shoulder": "r_shoulder", "l_shoulder": "l_shoulder"})
    assert names[kept["r_shoulder"]] == "r_shoulder"  # a mapping file's word stands
    _shoulder_as_clavicle(found, read, {})
    assert names[found["r_shoulder"]] == "r_bone"
    # root where the hips meet, spine where neck and shoulders meet, each only when missing
    found["neck"] = names.index("neck")
    _root(found, read)
    _spine(found, read)
    assert (names[found["root"]], names[found["spine"]]) == ("pelvis", "chest")
    found["spine"] = names.index("spine")
    _spine(found, read)
    assert names[found["spine"]] == "spine"
