"""A pose to look at: the 16 model joints as a stick figure draws them.

:func:`pose_view` turns model positions (a live frame, or a library clip's frames) into
the figure's frame: about the root, the up axis as ``y``, the hips' right-to-left as
``x`` (heading-aligned: the figure faces the viewer however the performer turns), and
one leg length as the unit, so that every body and capture system draws at one size.
:data:`BONES` are the lines between them.
"""

from __future__ import annotations

import math

import numpy as np

from mocaprec.engine.skeleton import MODEL_INDEX

#: the stick figure's lines, pairs of model joint indices (parent first)
BONES: tuple[tuple[int, int], ...] = tuple(
    (MODEL_INDEX[a], MODEL_INDEX[b])
    for a, b in (
        ("root", "spine"), ("spine", "neck"), ("neck", "head"),
        ("neck", "l_shoulder"), ("l_shoulder", "l_elbow"), ("l_elbow", "l_hand"),
        ("neck", "r_shoulder"), ("r_shoulder", "r_elbow"), ("r_elbow", "r_hand"),
        ("root", "l_hip"), ("l_hip", "l_knee"), ("l_knee", "l_foot"),
        ("root", "r_hip"), ("r_hip", "r_knee"), ("r_knee", "r_foot"),
    )
)  # fmt: skip
_L_HIP, _R_HIP, _ROOT = MODEL_INDEX["l_hip"], MODEL_INDEX["r_hip"], MODEL_INDEX["root"]


def pose_view(positions: np.ndarray, up: tuple[float, float, float], scale: float) -> np.ndarray:
    """``positions`` ``(..., 16, 3)`` in capture units (``up`` the capture's up axis,
    ``scale`` its leg length) as the figure's ``(..., 16, 3)`` float32: root at the origin,
    ``y`` up, ``x`` from the right hip to the left, ``z`` the way the body faces, in leg
    lengths. A frame whose hips lie one above the other keeps the capture's axes."""
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim == 2:
        return _one_view(p, up, scale)
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    rel = p - p[..., _ROOT : _ROOT + 1, :]
    across = rel[..., _L_HIP, :] - rel[..., _R_HIP, :]
    across = across - (across @ u)[..., None] * u  # on the floor
    norm = np.linalg.norm(across, axis=-1, keepdims=True)
    # hips one above the other (a fall, a cartwheel): any floor axis keeps the figure drawn
    fallback = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    x = np.where(norm > 1e-9, across / np.maximum(norm, 1e-12), fallback / np.linalg.norm(fallback))
    z = np.cross(x, u)  # x, up, z: right-handed, z the way the body faces
    axes = np.stack([x, np.broadcast_to(u, x.shape), z], axis=-2)  # (..., 3, 3)
    view = np.einsum("...jc,...kc->...jk", rel, axes) / float(scale)
    return view.astype(np.float32)


def _one_view(p: np.ndarray, up: tuple[float, float, float], scale: float) -> np.ndarray:
    """:func:`pose_view` of one frame ``(16, 3)``: the axes in plain floats (a live pose a
    performer 30 times a second: numpy's broadcasting costs more than the arithmetic)."""
    ux, uy, uz = (float(c) for c in up)
    n = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / n, uy / n, uz / n
    rel = p - p[_ROOT]
    ax, ay, az = (float(c) for c in rel[_L_HIP] - rel[_R_HIP])
    d = ax * ux + ay * uy + az * uz
    ax, ay, az = ax - d * ux, ay - d * uy, az - d * uz  # on the floor
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n > 1e-9:
        ax, ay, az = ax / n, ay / n, az / n
    else:  # hips one above the other: a floor axis keeps the figure drawn
        fx, fy, fz = (0.0, 0.0, 1.0) if abs(uz) < 0.9 else (1.0, 0.0, 0.0)
        ax, ay, az = uy * fz - uz * fy, uz * fx - ux * fz, ux * fy - uy * fx
        n = math.sqrt(ax * ax + ay * ay + az * az)
        ax, ay, az = ax / n, ay / n, az / n
    zx, zy, zz = ay * uz - az * uy, az * ux - ax * uz, ax * uy - ay * ux  # x cross up
    axes = np.array([[ax, ux, zx], [ay, uy, zy], [az, uz, zz]]) / float(scale)
    return (rel @ axes).astype(np.float32)
