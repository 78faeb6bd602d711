"""A BVH skeleton as data: nodes, parents, offsets and channels (:func:`mocaprec.engine.bvh.parse_hierarchy`
reads one; :func:`mocaprec.engine.kinematics.forward_kinematics` poses it)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Channel names, lower-cased, mapped to (kind, axis): kind 0 = position, 1 = rotation.
CHANNEL_KINDS = {
    "xposition": (0, 0),
    "yposition": (0, 1),
    "zposition": (0, 2),
    "xrotation": (1, 0),
    "yrotation": (1, 1),
    "zrotation": (1, 2),
}


@dataclass(frozen=True, eq=False)
class Hierarchy:
    """A parsed BVH skeleton, nodes in file order (end sites included).

    ``names[i]`` is the node name (end sites are called ``<parent>_end``),
    ``parents[i]`` the parent index (-1 for a root), ``offsets[i]`` the OFFSET
    in the file's units, ``channels[i]`` the node's channel names as written,
    ``channel_start[i]`` the index of its first channel in a motion row, and
    ``is_end_site[i]`` marks End Site nodes.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    channel_start: np.ndarray
    is_end_site: np.ndarray
    text: str = field(repr=False, default="")

    @property
    def n_channels(self) -> int:
        """Values in one motion row."""
        return int(sum(len(c) for c in self.channels))

    @property
    def joint_indices(self) -> np.ndarray:
        """Node indices of the joints (end sites excluded), in file order."""
        return np.flatnonzero(~self.is_end_site)

    @property
    def joint_names(self) -> list[str]:
        """Joint names in file order, end sites excluded."""
        return [self.names[i] for i in self.joint_indices]

    def joint_parents(self) -> np.ndarray:
        """Parent of each joint as an index into :attr:`joint_names` (-1 for roots)."""
        node_to_joint = np.full(len(self.names), -1, dtype=np.int64)
        node_to_joint[self.joint_indices] = np.arange(len(self.joint_indices))
        parents = self.parents[self.joint_indices]
        return np.where(parents >= 0, node_to_joint[np.maximum(parents, 0)], -1)

    def joint_offsets(self) -> np.ndarray:
        """OFFSET of each joint (end sites excluded), ``(n_joints, 3)``."""
        return self.offsets[self.joint_indices]
