"""VMC (Virtual Motion Capture protocol) bones → the 16-joint model.

VMC senders (VSeeFace, Virtual Motion Capture, many VTuber tools) send, per
frame, an OSC bundle of ``/VMC/Ext/Root/Pos`` and one ``/VMC/Ext/Bone/Pos``
per Unity humanoid bone: the bone's *local* position (metres) and rotation
(quaternion x, y, z, w) in its parent's space, in Unity's left-handed
coordinates (x right, y up, z forward), and often ``/VMC/Ext/T`` (seconds).
Forward kinematics along Unity's humanoid hierarchy gives world positions;
z is then negated, which makes the coordinates right-handed with y up, as
the wire format wants. Bones that a sender leaves out (UpperChest, Chest)
are skipped: a bone's parent is its nearest sent ancestor.

The last value of every bone is kept, so a sender that spreads a frame over
several datagrams still gives whole frames (one per datagram that had bones).
"""

from __future__ import annotations

import numpy as np

from mocaprec.engine.bvh import LARGEST
from mocaprec.engine.skeleton import MODEL_JOINTS
from mocaprec.stream.wire import Frame, VmcBone, VmcTime

# Unity humanoid bones and their parents (the ones the model needs, and those between).
PARENTS: dict[str, str] = {
    "Hips": "",
    "Spine": "Hips",
    "Chest": "Spine",
    "UpperChest": "Chest",
    "Neck": "UpperChest",
    "Head": "Neck",
    "LeftShoulder": "UpperChest",
    "LeftUpperArm": "LeftShoulder",
    "LeftLowerArm": "LeftUpperArm",
    "LeftHand": "LeftLowerArm",
    "RightShoulder": "UpperChest",
    "RightUpperArm": "RightShoulder",
    "RightLowerArm": "RightUpperArm",
    "RightHand": "RightLowerArm",
    "LeftUpperLeg": "Hips",
    "LeftLowerLeg": "LeftUpperLeg",
    "LeftFoot": "LeftLowerLeg",
    "RightUpperLeg": "Hips",
    "RightLowerLeg": "RightUpperLeg",
    "RightFoot": "RightLowerLeg",
}
MODEL_BONES: dict[str, tuple[str, ...]] = {
    "root": ("Hips",),
    "spine": ("UpperChest", "Chest", "Spine"),  # the model's spine is the chest
    "neck": ("Neck",),
    "head": ("Head",),
    "l_shoulder": ("LeftUpperArm",),
    "l_elbow": ("LeftLowerArm",),
    "l_hand": ("LeftHand",),
    "r_shoulder": ("RightUpperArm",),
    "r_elbow": ("RightLowerArm",),
    "r_hand": ("RightHand",),
    "l_hip": ("LeftUpperLeg",),
    "l_knee": ("LeftLowerLeg",),
    "l_foot": ("LeftFoot",),
    "r_hip": ("RightUpperLeg",),
    "r_knee": ("RightLowerLeg",),
    "r_foot": ("RightFoot",),
}
ORDER = tuple(PARENTS)  # parents before children


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vector ``v`` by unit quaternion ``q`` = (x, y, z, w)."""
    u, w = q[:3], q[3]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Quaternion product ``a · b`` (x, y, z, w): rotate by b, then by a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def world_positions(bones: dict[str, tuple], root: tuple | None = None) -> dict[str, np.ndarray]:
    """World positions (Unity coordinates) of the sent bones; ``bones[name] = (position, rotation)``."""
    if root is None:
        root = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    world: dict[str, tuple[np.ndarray, np.ndarray]] = {
        "": (np.asarray(root[0], dtype=np.float64), np.asarray(root[1], dtype=np.float64))
    }
    for name in ORDER:
        if name not in bones:
            continue
        parent = PARENTS[name]
        while parent and parent not in world:
            parent = PARENTS[parent]
        p_pos, p_rot = world[parent]
        pos, rot = (np.asarray(x, dtype=np.float64) for x in bones[name])
        norm = np.linalg.norm(rot)
        rot = rot / norm if norm > 0 else np.array([0.0, 0.0, 0.0, 1.0])
        world[name] = (p_pos + rotate(p_rot, pos), multiply(p_rot, rot))
    return {k: v[0] for k, v in world.items() if k}


class VmcAssembler:
    """Collects VMC bones and turns them into model frames of one performer."""

    def __init__(self, performer: str = "vmc") -> None:
        self.performer = performer
        self.bones: dict[str, tuple] = {}
        self.root: tuple | None = None
        self._t: float | None = None
        self._index = 0
        self._dirty = False

    def add(self, packet: VmcBone | VmcTime) -> None:
        if isinstance(packet, VmcTime):
            self._t = packet.t
            return
        if packet.bone == "":
            self.root = (packet.position, packet.rotation)
        elif packet.bone in PARENTS:
            self.bones[packet.bone] = (packet.position, packet.rotation)
            self._dirty = True

    def frame(self, now: float) -> Frame | None:
        """The model frame of the bones so far (``now`` when the sender gave no time), or None."""
        if not self._dirty:
            return None
        self._dirty = False
        missing = [m for m, names in MODEL_BONES.items() if not any(n in self.bones for n in names)]
        if missing:
            if len(self.bones) < len(PARENTS) // 2:
                return None  # a sender that spreads a frame over datagrams: wait for the rest
            raise ValueError(f"VMC bones missing for model joints {', '.join(missing)}")
        with np.errstate(over="ignore", invalid="ignore"):  # checked just below
            world = world_positions(self.bones, self.root)
            joints = np.empty((len(MODEL_JOINTS), 3))
            for k, m in enumerate(MODEL_JOINTS):
                name = next(n for n in MODEL_BONES[m] if n in world)
                joints[k] = world[name]
            if not (np.abs(joints) <= LARGEST).all():
                raise ValueError(f"these VMC bones put a joint beyond ±{LARGEST:g} m")
        joints[:, 2] *= -1.0  # left-handed Unity → right-handed, y up
        t = self._t if self._t is not None else now  # once a sender gives times, only its times
        frame = Frame(self.performer, t, self._index, joints, True)  # from checked bones
        self._index += 1
        return frame
