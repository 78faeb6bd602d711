"""Forward kinematics (paper §3.1, eq. 1): BVH channels to world positions.

For node j with parent p at frame i::

    R_world(j) = R_world(p) · R_local(j)
    p_world(j) = p_world(p) + R_world(p) · t_local(j)

``t_local`` is the node's OFFSET, with each component replaced by its position
channel where it has one (the BVH convention, which is also bvhio's; the
Bandai clips carry position channels on every joint, equal to their OFFSETs).
``R_local`` is the product of the node's rotation channels in the order they
are written: ``Zrotation Xrotation Yrotation`` is ``Rz · Rx · Ry`` (intrinsic),
angles in degrees.

One numba kernel serves a whole clip (a loop over frames) and a single live
frame alike, so the online and batch paths share every operation.
"""

from __future__ import annotations

import weakref

import numpy as np

from mocaprec.engine.hierarchy import CHANNEL_KINDS, Hierarchy
from mocaprec.engine.kernels import kernel


@kernel
def _fk_kernel(values, parents, offsets, pos_cols, rot_axes, rot_cols, out):  # pragma: no cover
    n_frames = values.shape[0]
    n_nodes = parents.shape[0]
    world_r = np.empty((n_nodes, 3, 3))
    local = np.empty((3, 3))
    tmp = np.empty((3, 3))
    elem = np.empty((3, 3))
    deg = np.pi / 180.0
    for f in range(n_frames):
        for j in range(n_nodes):
            # local rotation: product of elementary rotations in channel order
            for a in range(3):
                for b in range(3):
                    local[a, b] = 1.0 if a == b else 0.0
            for k in range(3):
                axis = rot_axes[j, k]
                if axis < 0:
                    break
                angle = values[f, rot_cols[j, k]] * deg
                c = np.cos(angle)
                s = np.sin(angle)
                for a in range(3):
                    for b in range(3):
                        elem[a, b] = 0.0
                if axis == 0:
                    elem[0, 0] = 1.0
                    elem[1, 1] = c
                    elem[1, 2] = -s
                    elem[2, 1] = s
                    elem[2, 2] = c
                elif axis == 1:
                    elem[0, 0] = c
                    elem[0, 2] = s
                    elem[1, 1] = 1.0
                    elem[2, 0] = -s
                    elem[2, 2] = c
                else:
                    elem[0, 0] = c
                    elem[0, 1] = -s
                    elem[1, 0] = s
                    elem[1, 1] = c
                    elem[2, 2] = 1.0
                for a in range(3):
                    for b in range(3):
                        tmp[a, b] = (
                            local[a, 0] * elem[0, b]
                            + local[a, 1] * elem[1, b]
                            + local[a, 2] * elem[2, b]
                        )
                for a in range(3):
                    for b in range(3):
                        local[a, b] = tmp[a, b]
            t0 = offsets[j, 0] if pos_cols[j, 0] < 0 else values[f, pos_cols[j, 0]]
            t1 = offsets[j, 1] if pos_cols[j, 1] < 0 else values[f, pos_cols[j, 1]]
            t2 = offsets[j, 2] if pos_cols[j, 2] < 0 else values[f, pos_cols[j, 2]]
            p = parents[j]
            if p < 0:
                for a in range(3):
                    for b in range(3):
                        world_r[j, a, b] = local[a, b]
                out[f, j, 0] = t0
                out[f, j, 1] = t1
                out[f, j, 2] = t2
            else:
                for a in range(3):
                    for b in range(3):
                        world_r[j, a, b] = (
                            world_r[p, a, 0] * local[0, b]
                            + world_r[p, a, 1] * local[1, b]
                            + world_r[p, a, 2] * local[2, b]
                        )
                for a in range(3):
                    out[f, j, a] = out[f, p, a] + (
                        world_r[p, a, 0] * t0 + world_r[p, a, 1] * t1 + world_r[p, a, 2] * t2
                    )


class ChannelLayout:
    """Where each node's translation and rotation live in a motion row (for the kernel)."""

    def __init__(self, hierarchy: Hierarchy) -> None:
        n = len(hierarchy.names)
        self.parents = np.ascontiguousarray(hierarchy.parents, dtype=np.int64)
        self.offsets = np.ascontiguousarray(hierarchy.offsets, dtype=np.float64)
        self.pos_cols = np.full((n, 3), -1, dtype=np.int64)
        self.rot_axes = np.full((n, 3), -1, dtype=np.int64)
        self.rot_cols = np.zeros((n, 3), dtype=np.int64)
        for j, names in enumerate(hierarchy.channels):
            start = int(hierarchy.channel_start[j])
            n_rot = 0
            for k, ch in enumerate(names):
                kind, axis = CHANNEL_KINDS[ch.lower()]
                if kind == 0:
                    self.pos_cols[j, axis] = start + k
                else:
                    self.rot_axes[j, n_rot] = axis
                    self.rot_cols[j, n_rot] = start + k
                    n_rot += 1
        self.n_channels = hierarchy.n_channels
        self.joint_indices = hierarchy.joint_indices


_LAYOUTS: weakref.WeakKeyDictionary[Hierarchy, ChannelLayout] = weakref.WeakKeyDictionary()


def layout_of(hierarchy: Hierarchy) -> ChannelLayout:
    """The kernel layout of ``hierarchy``, built once per hierarchy object."""
    layout = _LAYOUTS.get(hierarchy)
    if layout is None:
        layout = _LAYOUTS[hierarchy] = ChannelLayout(hierarchy)
    return layout


def forward_kinematics(
    hierarchy: Hierarchy,
    channels: np.ndarray,
    *,
    end_sites: bool = False,
    layout: ChannelLayout | None = None,
) -> np.ndarray:
    """World positions ``(n_frames, n, 3)`` float64 for ``channels`` ``(n_frames, n_channels)``.

    ``n`` counts the joints in file order, or every node (end sites included)
    when ``end_sites`` is true. Units are the file's.
    """
    layout = layout or layout_of(hierarchy)
    values = np.ascontiguousarray(channels, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != layout.n_channels:
        raise ValueError(
            f"channels must have shape (n_frames, {layout.n_channels}), got {values.shape}"
        )
    out = np.empty((values.shape[0], len(layout.parents), 3), dtype=np.float64)
    _fk_kernel(
        values,
        layout.parents,
        layout.offsets,
        layout.pos_cols,
        layout.rot_axes,
        layout.rot_cols,
        out,
    )
    return out if end_sites else out[:, layout.joint_indices]
