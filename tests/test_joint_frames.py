"""The per-joint OSC form assembled into frames: any order, lost joints, bounded waiting."""

from __future__ import annotations

import numpy as np

from mocaprec.engine.skeleton import MODEL_JOINTS
from mocaprec.stream import wire
from mocaprec.stream.joint_frames import JointFrames


def positions(index: int) -> np.ndarray:
    return np.arange(48, dtype=np.float64).reshape(16, 3) + 100.0 * index


def joint_packets(performer: str, index: int, skip: tuple[int, ...] = ()) -> list:
    rows = positions(index)
    return [
        wire.JointPosition(performer, index / 30, index, k, tuple(rows[k].tolist()))
        for k in range(16)
        if k not in skip
    ]


def feed(frames: JointFrames, packets: list) -> tuple[list, list]:
    done, dropped = [], []
    for p in packets:
        frame, lost = frames.add(p)
        dropped += lost
        if frame is not None:
            done.append(frame)
    return done, dropped


def test_a_frame_is_whole_once_its_sixteen_joints_came_in_any_order():
    rng = np.random.default_rng(3)
    a, b = joint_packets("p", 0), joint_packets("p", 1)
    # two frames interleaved and shuffled, as joints spread over datagrams may arrive
    mixed = [a[k] for k in rng.permutation(16)[:10]]
    rest = [a[k] for k in range(16) if a[k] not in mixed] + b
    order = mixed + [rest[k] for k in rng.permutation(len(rest))]
    got, dropped = feed(JointFrames(), order)
    assert dropped == []
    assert sorted(f.index for f in got) == [0, 1]
    for f in got:
        assert f.performer == "p" and f.t == f.index / 30 and f.checked
        np.testing.assert_array_equal(f.joints, positions(f.index))


def test_a_frame_missing_a_joint_is_given_up_when_a_later_one_is_whole():
    frames = JointFrames()
    got, dropped = feed(frames, joint_packets("p", 5, skip=(3, 12)) + joint_packets("p", 6))
    assert [f.index for f in got] == [6]
    assert [(d.performer, d.index, d.missing) for d in dropped] == [
        ("p", 5, (MODEL_JOINTS[3], MODEL_JOINTS[12]))
    ]
    # a late joint of the given-up frame starts it again, and it waits, bounded
    got, dropped = feed(frames, joint_packets("p", 5)[3:4])
    assert got == [] and dropped == []


def test_waiting_is_bounded_per_performer_and_in_performers():
    frames = JointFrames(pending=3, performers=2)
    # frames that never complete: at most 3 wait, the oldest gives way
    got, dropped = feed(frames, [p for i in range(6) for p in joint_packets("p", i, skip=(0,))])
    assert got == [] and [d.index for d in dropped] == [0, 1, 2]
    # a third performer with joints waiting pushes out the one waiting longest
    feed(frames, joint_packets("q", 0, skip=(0,)))
    got, dropped = feed(frames, joint_packets("r", 0, skip=(0,)))
    assert {d.performer for d in dropped} == {"p"} and len(dropped) == 3
    got, dropped = feed(frames, joint_packets("q", 0)[:1])  # q's frame completes
    assert [f.performer for f in got] == ["q"] and dropped == []


def test_other_performers_frames_do_not_mix():
    got, dropped = feed(
        JointFrames(),
        [
            x
            for pair in zip(joint_packets("a", 0), joint_packets("b", 0), strict=True)
            for x in pair
        ],
    )
    assert [f.performer for f in got] == ["a", "b"] and dropped == []
    for f in got:
        np.testing.assert_array_equal(f.joints, positions(0))
