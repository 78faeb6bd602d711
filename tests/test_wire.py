"""Wire format v1: our encoder against python-osc's decoder and back, bundles, MQTT payloads, bad packets."""

from __future__ import annotations

import contextlib
import json
import math
import random
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc import osc_bundle_builder
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder

from mocaprec.engine.clip import load_clip
from mocaprec.engine.samples import sample_path
from mocaprec.engine.skeleton import MODEL_JOINTS
from mocaprec.stream import wire
from mocaprec.stream.joint_frames import JointFrames
from mocaprec.stream.vmc import PARENTS, VmcAssembler, multiply, rotate


@pytest.fixture(scope="module")
def walk():
    return load_clip(sample_path("walk"))


def joints_of(walk, t: int) -> np.ndarray:
    return walk.model_positions[t] * 0.01


def python_osc_frame(performer: str, t: float, index: int, joints: np.ndarray) -> bytes:
    b = OscMessageBuilder(f"/mocap/v1/{performer}/frame")
    b.add_arg(t, "d")
    b.add_arg(index, "i")
    for x in joints.reshape(-1):
        b.add_arg(float(x), "f")
    return b.build().dgram


def test_our_frame_is_what_python_osc_reads_and_writes(walk):
    joints = joints_of(walk, 40)
    ours = wire.encode_frame("alice", 1.25, 40, joints)
    theirs = python_osc_frame("alice", 1.25, 40, joints)
    assert ours == theirs  # byte for byte: an independent client can be written against it
    msg = OscMessage(ours)
    assert msg.address == "/mocap/v1/alice/frame" and len(msg.params) == 50
    assert msg.params[0] == 1.25 and msg.params[1] == 40
    frame = wire.decode_osc_message(theirs)
    assert (frame.performer, frame.t, frame.index) == ("alice", 1.25, 40)
    np.testing.assert_array_equal(frame.joints, joints.astype(np.float32).astype(np.float64))


def test_generic_path_agrees_with_the_fast_path(walk):
    joints = joints_of(walk, 3)
    data = wire.encode_frame("p1", 0.5, 3, joints)
    fast = wire.decode_osc_message(data)
    address, tags, args = wire.parse_message(data)
    assert address == "/mocap/v1/p1/frame" and tags == "di" + "f" * 48
    np.testing.assert_array_equal(np.array(args[2:]).reshape(16, 3), fast.joints)


def test_bundles_nested_and_truncated(walk):
    frames = [wire.encode_frame("bob", i / 30, i, joints_of(walk, i)) for i in range(5)]
    b = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)
    for f in frames[:3]:
        b.add_content(OscMessage(f))
    inner = b.build()
    outer = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)
    outer.add_content(inner)
    outer.add_content(OscMessage(frames[3]))
    data = outer.build().dgram
    messages, errors = wire.split_packet(data)
    assert errors == [] and [wire.decode_osc_message(m).index for m in messages] == [0, 1, 2, 3]
    ours = wire.osc_bundle(frames)
    assert OscBundle(ours).num_contents == 5
    cut = ours[:-100]  # the last element loses its end
    messages, errors = wire.split_packet(cut)
    assert len(messages) == 4 and errors == ["truncated"]
    assert wire.split_packet(b"#bundle\0" + b"\0" * 4) == ([], ["truncated"])


def design_frame(performer: str, index: int, joints: np.ndarray, kind: str = "f") -> bytes:
    """DESIGN's frame message, built by python-osc: the index and 48 numbers, no time."""
    b = OscMessageBuilder(f"/mocap/v1/{performer}/frame")
    b.add_arg(index, "i")
    for x in joints.reshape(-1):
        b.add_arg(float(x), kind)
    return b.build().dgram


def timed_bundle(unix_seconds, *contents) -> bytes:
    b = osc_bundle_builder.OscBundleBuilder(unix_seconds)
    for c in contents:
        b.add_content(OscBundle(c) if c.startswith(b"#bundle") else OscMessage(c))
    return b.build().dgram


def test_a_frame_timed_by_its_bundle_as_design_puts_it(walk):
    """DESIGN's form: one bundle per frame, its time tag the capture time, the message the
    frame index and 48 floats. python-osc writes the time tag from Unix seconds; we read it
    back to within a microsecond, and the frame is the one our own form carries."""
    joints = joints_of(walk, 21)
    t = 1_797_000_000.25
    messages, errors = wire.split_timed(timed_bundle(t, design_frame("erin", 21, joints)))
    assert errors == [] and len(messages) == 1
    data, timetag = messages[0]
    assert abs(timetag - t) < 1e-6
    frame = wire.decode_osc_message(data, timetag=timetag)
    ours = wire.decode_osc_message(wire.encode_frame("erin", timetag, 21, joints))
    assert (frame.performer, frame.t, frame.index) == ("erin", timetag, 21)
    np.testing.assert_array_equal(frame.joints, ours.joints)
    # 48 doubles and a 64-bit index are read too; the capture time as an argument wins
    doubles = wire.decode_osc_message(design_frame("erin", 21, joints, "d"), timetag=5.0)
    np.testing.assert_array_equal(doubles.joints, joints)
    assert doubles.t == 5.0
    for index in (7, 2**40):
        b = OscMessageBuilder("/mocap/v1/erin/frame")
        b.add_arg(0.5, "d")
        b.add_arg(index, "h")
        for x in joints.reshape(-1):
            b.add_arg(float(x), "d")
        if index < 2**31:
            frame = wire.decode_osc_message(b.build().dgram, timetag=5.0)
            assert (frame.t, frame.index) == (0.5, 7)
        else:  # the outputs carry frame indices as int32
            with pytest.raises(wire.WireError, match="does not fit in 32 bits"):
                wire.decode_osc_message(b.build().dgram, timetag=5.0)
    with pytest.raises(wire.WireError) as err:
        wire.decode_osc_message(data)  # nothing says when it was captured
    assert err.value.reason == "timetag" and "time tag" in str(err.value)
    # the fixed layout is read by one unpack, as ours is: the same checks on that path
    bad = joints.copy()
    bad[4, 1] = math.nan  # a joint the sender lost: the frame comes, marked
    lost = wire.decode_osc_message(design_frame("erin", 21, bad), timetag=t)
    assert lost.lost and np.isnan(lost.joints[4, 1]) and not frame.lost
    bad[4, 1] = math.inf
    with pytest.raises(wire.WireError) as err:
        wire.decode_osc_message(design_frame("erin", 21, bad), timetag=t)
    assert err.value.reason == "nan"
    with pytest.raises(wire.WireError) as err:
        wire.decode_osc_message(design_frame("a b", 21, joints), timetag=t)
    assert err.value.reason == "performer"


def test_the_innermost_time_tag_times_a_message(walk):
    frames = [design_frame("fay", i, joints_of(walk, i)) for i in range(3)]
    inner_timed = timed_bundle(100.5, frames[0])
    inner_now = timed_bundle(osc_bundle_builder.IMMEDIATELY, frames[1])
    data = timed_bundle(200.25, inner_timed, inner_now, frames[2])
    messages, errors = wire.split_timed(data)
    assert errors == []
    assert [round(t, 6) for _, t in messages] == [100.5, 200.25, 200.25]
    assert [wire.decode_osc_message(m, timetag=t).index for m, t in messages] == [0, 1, 2]
    assert wire.split_timed(wire.osc_bundle(frames))[0] == [(f, None) for f in frames]
    assert wire.timetag_seconds(1) is None and wire.timetag_seconds(0) is None
    assert wire.timetag_seconds((wire.NTP_UNIX + 3) << 32 | 1 << 31) == 3.5


def test_per_joint_and_channel_rows_may_be_timed_by_their_bundle(walk):
    joints = joints_of(walk, 4)
    b = OscMessageBuilder("/mocap/v1/gus/joint/l_hand")
    b.add_arg(4, "i")
    for x in joints[6]:
        b.add_arg(float(x), "f")
    p = wire.decode_osc_message(b.build().dgram, timetag=12.5)
    assert (p.t, p.index, p.joint) == (12.5, 4, 6)
    np.testing.assert_array_equal(p.position, joints[6].astype(np.float32))
    row = wire.osc_message("/mocap/v1/gus/channels", "i" + "f" * 6, 4, *range(6))
    c = wire.decode_osc_message(row, timetag=12.5)
    assert (c.t, c.index, c.values.tolist()) == (12.5, 4, [0, 1, 2, 3, 4, 5])
    with pytest.raises(wire.WireError) as err:
        wire.decode_osc_message(row)
    assert err.value.reason == "timetag"


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"garbage", "address"),
        (wire.osc_message("/other/thing", "i", 1), "address"),
        (wire.osc_message("/mocap/v1/al/frame", "di", 0.0, 1), "arguments"),
        (wire.osc_message("/mocap/v1/al/frame", "i" + "f" * 47, 1, *([0.0] * 47)), "timetag"),
        (wire.osc_message("/mocap/v1/al/frame", "di" + "s" * 48, 0.0, 1, *"a" * 48), "arguments"),
        (wire.osc_message("/mocap/v1/al/channels", "di", 0.0, 1), "arguments"),
        (wire.osc_message("/mocap/v1/al/frame", "d" + "f" * 49, *([0.0] * 50)), "arguments"),
        (
            wire.osc_message("/mocap/v1/al/frame", "di" + "f" * 47, 0.0, 1, *([0.0] * 47)),
            "arguments",
        ),
        (
            wire.osc_message("/mocap/v1/al/frame", "di" + "f" * 48, math.nan, 1, *([0.0] * 48)),
            "nan",
        ),
        (
            wire.osc_message(
                "/mocap/v1/al/frame", "di" + "f" * 48, 0.0, 1, math.inf, *([0.0] * 47)
            ),
            "nan",
        ),
        (
            wire.osc_message("/mocap/v1/a b/frame", "di" + "f" * 48, 0.0, 1, *([0.0] * 48)),
            "performer",
        ),
        (wire.osc_message("/mocap/v1/al/dance", "i", 1), "address"),
        (wire.osc_message("/mocap/v1/al/hierarchy", "i", 1), "arguments"),
        (wire.osc_message("/VMC/Ext/Bone/Pos", "sff", "Hips", 0.0, 0.0), "arguments"),
        (wire.encode_frame("al", 0.0, 1, np.zeros(48))[:-9], "truncated"),
        (b"/mocap/v1/al/frame\0\0", "type_tags"),
        (wire.osc_message("/mocap/v1/al/joint/l_toe", "difff", 0.0, 1, 0, 0, 0), "joint"),
        (wire.osc_message("/mocap/v1/al/joint/l_foot", "dfff", 0.0, 0, 0, 0), "arguments"),
        (wire.osc_message("/mocap/v1/al/joint/l_foot", "difff", 0.0, 1, 0, math.inf, 0), "nan"),
        (wire.osc_message("/mocap/v1/al/joint/l_foot", "difff", math.nan, 1, 0, 0, 0), "nan"),
        (wire.osc_message("/mocap/v1/al/joint/l_foot", "difff", math.inf, 1, 0, 0, 0), "nan"),
        (wire.osc_message("/mocap/v1/a/b/joint/root", "difff", 0.0, 1, 0, 0, 0), "performer"),
        # a blob whose length is negative or runs past the message
        (b"/mocap/v1/al/frame\0\0,b\0\0" + struct.pack(">i", -9) + b"\0" * 8, "truncated"),
        (b"/mocap/v1/al/frame\0\0,b\0\0" + struct.pack(">i", 99) + b"\0" * 8, "truncated"),
    ],
)
def test_bad_messages_name_their_reason(data, reason):
    with pytest.raises(wire.WireError) as err:
        wire.decode_osc_message(data)
    assert err.value.reason == reason


def test_the_per_joint_form_is_what_python_osc_writes(walk):
    """A frame as 16 ``/joint/<joint>`` messages in one bundle: each is python-osc's
    message byte for byte, and the joints come back in model order, float32 on the wire."""
    joints = joints_of(walk, 12)
    data = wire.encode_joints("carol", 0.4, 12, joints)
    messages, errors = wire.split_packet(data)
    assert errors == [] and len(messages) == 16
    for k, (m, name) in enumerate(zip(messages, MODEL_JOINTS, strict=True)):
        b = OscMessageBuilder(f"/mocap/v1/carol/joint/{name}")
        b.add_arg(0.4, "d")
        b.add_arg(12, "i")
        for x in joints[k]:
            b.add_arg(float(x), "f")
        assert m == b.build().dgram
        p = wire.decode_osc_message(m)
        assert (p.performer, p.t, p.index, p.joint) == ("carol", 0.4, 12, k)
        np.testing.assert_array_equal(p.position, joints[k].astype(np.float32))


def test_osc_addresses_under_another_prefix(walk):
    joints = joints_of(walk, 7)
    data = wire.encode_frame("dan", 0.2, 7, joints, prefix="site-a/mocap/v1")
    assert OscMessage(data).address == "/site-a/mocap/v1/dan/frame"
    frame = wire.decode_osc_message(data, "site-a/mocap/v1")  # the fast path
    assert (frame.performer, frame.index) == ("dan", 7)
    with pytest.raises(wire.WireError) as err:
        wire.decode_osc_message(data)  # not under the default prefix
    assert err.value.reason == "address"
    for m in wire.split_packet(wire.encode_joints("dan", 0.2, 7, joints, "site-a/mocap/v1"))[0]:
        assert wire.decode_osc_message(m, "site-a/mocap/v1").performer == "dan"
    hier = wire.encode_hierarchy("dan", "HIERARCHY", "site-a/mocap/v1")
    assert wire.decode_osc_message(hier, "site-a/mocap/v1").text == "HIERARCHY"
    out = wire.osc_bundle(
        [
            wire.osc_label("dan", "walk", 0.9, "site-a/recog"),
            wire.osc_state("dan", "lost", "site-a/recog"),
        ]
    )
    assert [(p, k) for p, k, _ in wire.decode_output(out, "site-a/recog")] == [
        ("dan", "label"),
        ("dan", "state"),
    ]
    with pytest.raises(wire.WireError, match="/recog/v1"):
        wire.decode_output(out)


def test_channels_and_hierarchy_messages(walk):
    text = walk.motion.hierarchy.text
    h = wire.decode_osc_message(wire.encode_hierarchy("carol", text))
    assert h == wire.Hierarchy("carol", text)
    row = walk.motion.channels[10]
    ch = wire.decode_osc_message(wire.encode_channels("carol", 0.3, 10, row))
    assert ch.index == 10 and ch.values.shape == row.shape
    np.testing.assert_array_equal(ch.values, row.astype(np.float32))
    assert len(OscMessage(wire.encode_channels("carol", 0.3, 10, row)).params) == 2 + row.size


def test_mqtt_payloads_json_exact_and_binary_float32(walk):
    joints = joints_of(walk, 7)
    f = wire.decode_mqtt("mocap/v1/dan/frame", wire.encode_json_frame(0.2, 7, joints))
    assert f.performer == "dan" and f.index == 7
    np.testing.assert_array_equal(f.joints, joints)  # JSON keeps float64 exactly
    payload = wire.encode_binary(0.2, 7, joints)
    assert len(payload) == 20 + 48 * 4 and payload[:4] == b"MOCP"
    g = wire.decode_mqtt("mocap/v1/dan/frame", payload)
    assert g.t == 0.2 and g.index == 7
    np.testing.assert_array_equal(g.joints, joints.astype("<f4"))
    row = walk.motion.channels[7]
    c = wire.decode_mqtt(
        "mocap/v1/dan/channels", wire.encode_binary(0.2, 7, row, wire.KIND_CHANNELS)
    )
    np.testing.assert_array_equal(c.values, row.astype("<f4"))
    c = wire.decode_mqtt("mocap/v1/dan/channels", wire.encode_json_channels(0.2, 7, row))
    np.testing.assert_array_equal(c.values, row)
    h = wire.decode_mqtt("mocap/v1/dan/hierarchy", walk.motion.hierarchy.text.encode())
    assert h.text == walk.motion.hierarchy.text


@pytest.mark.parametrize(
    ("topic", "payload", "reason"),
    [
        ("other/dan/frame", b"{}", "address"),
        ("mocap/v1/dan/dance", b"{}", "address"),
        ("mocap/v1/dan/frame", b"{not json", "payload"),
        ("mocap/v1/dan/frame", json.dumps({"t": 0, "frame": 1}).encode(), "payload"),
        (
            "mocap/v1/dan/frame",
            json.dumps({"t": 0, "frame": 1, "joints": [[0, 0, 0]]}).encode(),
            "arguments",
        ),
        ("mocap/v1/dan/frame", b'{"t": NaN, "frame": 1, "joints": []}', "nan"),
        ("mocap/v1/dan/frame", b"MOCP\x01", "truncated"),
        ("mocap/v1/dan/frame", wire.encode_binary(0, 1, np.zeros(48))[:-4], "truncated"),
        (
            "mocap/v1/dan/frame",
            wire.encode_binary(0, 1, np.zeros(48), wire.KIND_CHANNELS),
            "payload",
        ),
        ("mocap/v1/dan/frame", b"XXXX" + wire.encode_binary(0, 1, np.zeros(48))[4:], "payload"),
        ("mocap/v1/dan/frame", b'{"t": 0, "frame": 1e999, "joints": []}', "payload"),
        ("mocap/v1/dan/frame", b'{"t": 0, "frame": 2.5, "joints": []}', "payload"),
        ("mocap/v1/dan/frame", b'{"t": 0, "frame": 4294967296, "joints": []}', "arguments"),
        # a signalling NaN (float32 0x7fa00000) widens with a warning; in channel values
        # (all of them are there, or the row is bad) it is one bad row
        (
            "mocap/v1/dan/channels",
            wire.encode_binary(0, 1, np.zeros(48), wire.KIND_CHANNELS)[:-4] + b"\x00\x00\xa0\x7f",
            "nan",
        ),
        ("mocap/v1/dan/frame", wire.encode_binary(0, 1, np.full(48, np.inf)), "nan"),
    ],
)
def test_bad_mqtt_payloads_name_their_reason(topic, payload, reason):
    with pytest.raises(wire.WireError) as err:
        wire.decode_mqtt(topic, payload)
    assert err.value.reason == reason


def test_output_messages_read_by_python_osc():
    doc = {
        "t": 3.5,
        "window": {"frames": 60},
        "knn": {"label": "walk", "confidence": 0.75},
        "matches": [{"clip": "a@1.00", "label": "walk", "distance": 0.25}],
        "stats": {"candidates": 300, "joint_distances": 900, "dtw_cells": 4000, "seconds": 0.002},
    }
    # python-osc builds the output; the project's own parser (the input path's) reads it as
    # the wire format says, byte for byte what the hand-written encoder sent before
    bundle = wire.osc_match("eve", doc)
    messages, errors = wire.split_packet(bundle)
    msgs = [wire.parse_message(m) for m in messages]
    assert errors == [] and [(a, t) for a, t, _ in msgs] == [
        ("/recog/v1/eve/knn", "sf"),
        ("/recog/v1/eve/match", "isfs"),
        ("/recog/v1/eve/stats", "iiiifd"),
    ]
    assert msgs[0][2] == ["walk", 0.75]
    assert msgs[1][2] == [0, "a@1.00", 0.25, "walk"]
    assert msgs[2][2] == [300, 900, 4000, 60, pytest.approx(0.002), 3.5]
    assert bundle == wire.osc_bundle([
        wire.osc_message("/recog/v1/eve/knn", "sf", "walk", 0.75),
        wire.osc_message("/recog/v1/eve/match", "isfs", 0, "a@1.00", 0.25, "walk"),
        wire.osc_message("/recog/v1/eve/stats", "iiiifd", 300, 900, 4000, 60, 0.002, 3.5),
    ])  # fmt: skip
    assert wire.parse_message(wire.osc_label("eve", "run", 0.5)) == (
        "/recog/v1/eve/label",
        "sf",
        ["run", 0.5],
    )
    assert wire.decode_output(wire.osc_state("eve", "lost")) == [("eve", "state", ["lost"])]
    space = wire.parse_message(wire.osc_keyspace("eve", "l_foot", 9, 12.25, 367))
    assert space == ("/recog/v1/eve/keyspace", "sidi", ["l_foot", 9, 12.25, 367])
    assert wire.decode_output(bundle)[1] == ("eve", "match", [0, "a@1.00", 0.25, "walk"])
    assert json.loads(wire.json_keyspace("l_foot", 9, 12.25, 367)) == {
        "joint": "l_foot", "code": 9, "t": 12.25, "frame": 367,
    }  # fmt: skip


# --- VMC --------------------------------------------------------------------------------

VMC_OF_MODEL = {
    "root": "Hips",
    "spine": "Chest",
    "neck": "Neck",
    "head": "Head",
    "l_shoulder": "LeftUpperArm",
    "l_elbow": "LeftLowerArm",
    "l_hand": "LeftHand",
    "r_shoulder": "RightUpperArm",
    "r_elbow": "RightLowerArm",
    "r_hand": "RightHand",
    "l_hip": "LeftUpperLeg",
    "l_knee": "LeftLowerLeg",
    "l_foot": "LeftFoot",
    "r_hip": "RightUpperLeg",
    "r_knee": "RightLowerLeg",
    "r_foot": "RightFoot",
}


def conjugate(q):
    return np.array([-q[0], -q[1], -q[2], q[3]])


def vmc_bundle(joints: np.ndarray, rng, t: float) -> bytes:
    """A VMC sender's bundle for model positions (metres, right-handed): random local rotations."""
    from mocaprec.engine.skeleton import MODEL_JOINTS

    unity = joints.copy()
    unity[:, 2] *= -1  # right-handed → Unity's left-handed
    world = {VMC_OF_MODEL[m]: unity[k] for k, m in enumerate(MODEL_JOINTS)}
    world["LeftShoulder"] = world["LeftUpperArm"]  # a zero-length clavicle
    world["RightShoulder"] = world["RightUpperArm"]
    world["Spine"] = (world["Hips"] + world["Chest"]) / 2
    rot = {"": np.array([0.0, 0.0, 0.0, 1.0])}
    pos = {"": np.zeros(3)}
    msgs = [wire.osc_message("/VMC/Ext/Root/Pos", "sfffffff", "root", 0, 0, 0, 0, 0, 0, 1)]
    for name, parent in PARENTS.items():
        if name not in world:
            continue  # a sender without UpperChest
        parent = parent if parent in world or parent == "" else PARENTS[parent]
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        local_pos = rotate(conjugate(rot[parent]), world[name] - pos[parent])
        rot[name] = multiply(rot[parent], q)
        pos[name] = world[name]
        msgs.append(wire.osc_message("/VMC/Ext/Bone/Pos", "sfffffff", name, *local_pos, *q))
    msgs.append(wire.osc_message("/VMC/Ext/T", "f", t))
    return wire.osc_bundle(msgs)


def test_vmc_bones_become_model_frames(walk):
    rng = np.random.default_rng(3)
    asm = VmcAssembler("vtuber")
    for t in (0, 50, 120):
        joints = joints_of(walk, t)
        messages, errors = wire.split_packet(vmc_bundle(joints, rng, t / 30))
        assert not errors
        for m in messages:
            asm.add(wire.decode_osc_message(m))
        frame = asm.frame(now=99.0)
        assert frame.performer == "vtuber" and frame.t == pytest.approx(t / 30)
        np.testing.assert_allclose(frame.joints, joints, atol=2e-6)  # float32 on the wire
    assert asm.frame(now=100.0) is None  # nothing new
    # finite values far out of range: one bad frame (counted as vmc), no overflow warnings
    asm.add(wire.VmcBone("Hips", (1e300, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    with pytest.raises(ValueError, match="beyond"):
        asm.frame(now=101.0)


def test_mqtt_topic_prefixes():
    for good in ("mocap/v1", "site-a/mocap/v1", "x"):
        assert wire.check_prefix(good) == good
    for bad in ("", "/mocap/v1", "mocap/v1/", "a//b", "a/+/b", "a/#", "my prefix"):
        with pytest.raises(ValueError, match="topic or address prefix"):
            wire.check_prefix(bad)
    assert wire.mqtt_topic("frame", "ann", "site-a/mocap/v1") == "site-a/mocap/v1/ann/frame"


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_mangled_datagrams_and_payloads_raise_only_wire_errors(seed):
    """Valid messages with bytes flipped, cut or inserted: whatever comes out, a bad packet
    is a WireError (counted by reason), never another exception that would lose the rest
    of its datagram."""
    rng = random.Random(seed)
    joints = np.random.default_rng(seed).normal(size=(16, 3))
    points = np.random.default_rng(seed).normal(size=(17, 3))
    osc = [
        wire.encode_frame("al", 1.0, 3, joints),
        wire.encode_joints("al", 1.0, 3, joints),
        wire.encode_channels("al", 1.0, 3, np.arange(12.0)),
        wire.osc_bundle([wire.encode_frame("al", 1.0, 3, joints)], (wire.NTP_UNIX + 5) << 32),
        wire.osc_message("/VMC/Ext/Bone/Pos", "sfffffff", "Hips", 0, 0, 0, 0, 0, 0, 1),
        b"/mocap/v1/al/frame\0\0,b\0\0" + struct.pack(">i", 4) + b"blob",
        wire.encode_keypoints("al", 1.0, 3, points, "coco17"),
        wire.osc_bundle(
            [wire.osc_message("/mocap/v1/al/keypoints/coco17", "i" + "f" * 51, 3, *points.ravel())],
            (wire.NTP_UNIX + 5) << 32,
        ),
    ]
    mqtt = [wire.encode_binary(1.0, 3, joints.reshape(-1)), wire.encode_json_frame(1.0, 3, joints)]
    keypoints = [
        wire.encode_json_keypoints(1.0, 3, points),
        wire.encode_binary(1.0, 3, points.reshape(-1), wire.KIND_KEYPOINTS),
    ]

    def mangle(data: bytes) -> bytes:
        d = bytearray(data)
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(len(d) + 1)
            op = rng.randrange(3)
            if op == 0 and i < len(d):
                d[i] = rng.randrange(256)
            elif op == 1:
                del d[i:]
            else:
                d[i:i] = rng.choice(
                    [b",", b"\0", b"b", b"#bundle\0", b"\xff\xff\xff\xf0", b"1e999"]
                )
        return bytes(d)

    messages, _ = wire.split_timed(mangle(rng.choice(osc)))
    for m, t in messages:
        with contextlib.suppress(wire.WireError):
            wire.decode_osc_message(m, timetag=t)
    with contextlib.suppress(wire.WireError):
        wire.decode_mqtt("mocap/v1/al/frame", mangle(rng.choice(mqtt)))
    with contextlib.suppress(wire.WireError):
        wire.decode_mqtt("mocap/v1/al/keypoints/coco17", mangle(rng.choice(keypoints)))
    with contextlib.suppress(wire.WireError):
        wire.decode_output(mangle(wire.osc_label("al", "walk", 0.5)))


def test_a_lost_joint_is_nan_in_every_frame_form_and_the_frame_comes_marked():
    """Camera-based capture loses joints (occlusion, out of view): a sender writes NaN
    (null in JSON). The frame is not malformed; ``lost`` marks it for the session."""
    joints = np.arange(48, dtype=np.float64).reshape(16, 3)
    gone = joints.copy()
    gone[9] = math.nan  # the right hand
    rows = gone.tolist()
    rows[9] = [None, None, None]
    forms = [
        wire.decode_osc_message(wire.encode_frame("al", 1.0, 7, gone)),
        wire.decode_osc_message(wire.osc_message("/mocap/v1/al/frame", "di" + "d" * 48, 1.0, 7, *gone.ravel())),
        wire.decode_mqtt("mocap/v1/al/frame", wire.encode_binary(1.0, 7, gone)),
        wire.decode_mqtt("mocap/v1/al/frame", json.dumps({"t": 1.0, "frame": 7, "joints": rows}).encode()),
        wire.validated(wire.Frame("al", 1.0, 7, gone)),
    ]  # fmt: skip
    for f in forms:
        assert f.lost and np.isnan(f.joints[9]).all() and (f.joints[:9] == joints[:9]).all()
    assert not wire.decode_osc_message(wire.encode_frame("al", 1.0, 7, joints)).lost
    # the per-joint form: the lost joint's message with NaN, and the frame is whole, marked
    frames = JointFrames()
    for j in range(16):
        part = wire.osc_message(f"/mocap/v1/al/joint/{MODEL_JOINTS[j]}", "difff", 1.0, 7, *gone[j])
        whole, _ = frames.add(wire.decode_osc_message(part))
    assert whole.lost and np.isnan(whole.joints[9]).all() and (whole.joints[:9] == joints[:9]).all()
    # channel values and a capture time have no "lost": NaN there is a bad packet
    for bad in (
        lambda: wire.decode_mqtt("mocap/v1/al/channels", wire.encode_json_channels(1.0, 7, [0.0, math.nan])),
        lambda: wire.validated(wire.Channels("al", 1.0, 7, np.array([0.0, math.nan]))),
        lambda: wire.decode_osc_message(wire.encode_frame("al", math.nan, 7, joints)),
    ):  # fmt: skip
        with pytest.raises(wire.WireError) as err:
            bad()
        assert err.value.reason == "nan"


@pytest.mark.parametrize("layout", ["coco17", "body25", "mediapipe33", "h36m17"])
def test_keypoints_arrive_as_the_model_joints_they_make_in_every_form(layout, walk):
    """A camera pose estimator's keypoints, sent as they come (OSC, timed by the message or
    its bundle, MQTT JSON or binary): the frame of model joints mocaprec.engine.keypoints makes."""
    from mocaprec.engine.keypoints import LAYOUTS, keypoints_of, model_positions

    points = keypoints_of(walk.model_positions[40:41], layout, np.asarray(walk.body.up), 1.0)[0]
    want = model_positions(points, layout)
    timed = wire.osc_message(
        f"/mocap/v1/cam/keypoints/{layout}", "i" + "f" * points.size, 7, *points.ravel()
    )
    doubles = wire.osc_message(  # not the one-unpack layout: read argument by argument
        f"/mocap/v1/cam/keypoints/{layout}", "di" + "d" * points.size, 1.5, 7, *points.ravel()
    )
    forms = [
        wire.decode_osc_message(wire.encode_keypoints("cam", 1.5, 7, points, layout)),
        wire.decode_osc_message(doubles),
        wire.decode_osc_message(timed, timetag=1.5),
        wire.decode_mqtt(f"mocap/v1/cam/keypoints/{layout}", wire.encode_json_keypoints(1.5, 7, points)),
        wire.decode_mqtt(f"mocap/v1/cam/keypoints/{layout}",
                         wire.encode_binary(1.5, 7, points, wire.KIND_KEYPOINTS)),
    ]  # fmt: skip
    for f in forms:
        assert isinstance(f, wire.Frame) and (f.performer, f.t, f.index) == ("cam", 1.5, 7)
        assert f.checked and not f.lost
        np.testing.assert_allclose(f.joints, want, rtol=1e-6, atol=1e-6)  # float32 on the wire
    # a lost ear loses the head (and neck); a lost nose nothing the model has
    names = LAYOUTS[layout]
    ear = names.index("left_ear" if "left_ear" in names else "head")
    gone = points.copy()
    gone[ear] = np.nan
    for payload in (wire.encode_json_keypoints(1.5, 7, gone), wire.encode_binary(1.5, 7, gone, 3)):
        f = wire.decode_mqtt(f"mocap/v1/cam/keypoints/{layout}", payload)
        assert f.lost and np.isnan(f.joints[3]).all() and np.isfinite(f.joints[4:]).all()
    if "nose" in names:
        gone = points.copy()
        gone[names.index("nose")] = np.nan
        assert not wire.decode_osc_message(wire.encode_keypoints("cam", 1.5, 7, gone, layout)).lost
    # a bridge passing an OpenPose or YOLO frame on as it comes: (0, 0, 0) is a point not found
    gone = points.copy()
    gone[ear] = 0.0
    f = wire.decode_osc_message(wire.encode_keypoints("cam", 1.5, 7, gone, layout))
    assert f.lost and np.isnan(f.joints[3]).all() and np.isfinite(f.joints[4:]).all()


def test_bad_keypoint_messages_name_what_is_wrong():
    points = np.zeros((17, 3))
    cases = [
        (lambda: wire.decode_osc_message(wire.encode_keypoints("cam", 1.0, 1, points, "coco")),
         "layout", "unknown keypoint layout 'coco'"),
        (lambda: wire.decode_osc_message(wire.encode_keypoints("cam", 1.0, 1, points[:16], "coco17")),
         "arguments", "coco17 has 17 keypoints, 51 numbers; got 48"),
        (lambda: wire.decode_osc_message(wire.encode_keypoints("cam", 1.0, 1, points + np.inf, "coco17")),
         "nan", "infinite"),
        (lambda: wire.decode_osc_message(wire.encode_keypoints("c/m", 1.0, 1, points, "coco17")),
         "performer", "performer"),
        (lambda: wire.decode_mqtt("mocap/v1/cam/keypoints/coco17", b'{"t": 1, "frame": 1}'),
         "payload", "needs t, frame, points"),
        (lambda: wire.decode_mqtt("mocap/v1/cam/keypoints/coco17", wire.encode_binary(1.0, 1, points)),
         "payload", "of kind 1, expected 3"),
        (lambda: wire.decode_osc_message(wire.osc_message("/mocap/v1/cam/keypoints/coco17", "i" + "f" * 51, 1, *points.ravel())),
         "timetag", "no capture time"),
    ]  # fmt: skip
    for call, reason, says in cases:
        with pytest.raises(wire.WireError) as err:
            call()
        assert err.value.reason == reason and says in str(err.value), str(err.value)


def test_a_unix_capture_time_as_a_32_bit_float_is_refused_and_says_how_to_send_it():
    """python-osc sends a Python float as 'f': ``send_message(addr, [time.time(), i, ...])``
    puts the capture time in steps of 128 s, every frame a duplicate of the one before. That
    is a bad packet named for what to do; a time from the start of the capture as 'f', or a
    Unix time as 'd', is read."""
    from pythonosc.osc_message_builder import OscMessageBuilder

    def built(address: str, t: float, tag: str | None, n: int) -> bytes:
        b = OscMessageBuilder(address)
        b.add_arg(t, tag)
        b.add_arg(7)
        for v in np.linspace(0.1, 1.0, n):
            b.add_arg(float(v))
        return b.build().dgram

    unix = 1_797_000_000.25
    for address, n in (("/mocap/v1/al/frame", 48), ("/mocap/v1/al/joint/head", 3),
                       ("/mocap/v1/al/keypoints/coco17", 51), ("/mocap/v1/al/channels", 12)):  # fmt: skip
        with pytest.raises(wire.WireError, match=r"32-bit float \('f'\).*add_arg\(t, 'd'\)") as e:
            wire.decode_osc_message(built(address, unix, None, n))
        assert e.value.reason == "time"
        assert wire.decode_osc_message(built(address, unix, "d", n)).t == unix
        assert wire.decode_osc_message(built(address, 3600.125, None, n)).t == 3600.125
    # a float32 just under 2^24 s is still a time; at it, refused
    assert wire.decode_osc_message(built("/mocap/v1/al/frame", 2.0**24 - 1, "f", 48)).t == 2**24 - 1
    with pytest.raises(wire.WireError):
        wire.decode_osc_message(built("/mocap/v1/al/frame", 2.0**24, "f", 48))
