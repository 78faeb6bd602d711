"""Keyspaces, space speed and space noise (paper §3.2–3.3).

For the code sequence of one joint:

* **keyspaces** (paper's ``keyspace()``): runs of equal codes, each
  ``(code, start, length)`` in frames; a new run starts exactly where the code
  changes.
* **space speed** (paper's ``SpaceSpeed()``): the run lengths, in frames and in
  seconds.
* **space noise** (paper's ``SpaceNoise()``): runs shorter than ε frames
  (``PartitionScheme.noise_frames``) — odd transitions that cannot be matched.
* **absorbed keyspaces**, used for matching: the runs of at least ε frames
  ("kept"), each extended over the noise that follows it; noise before the
  first kept run goes to that run, and kept runs that meet with the same code
  merge. A trailing run shorter than ε is *pending*: on a live stream it may
  still grow into a keyspace, so it is neither noise nor a keyspace yet; it
  counts as noise once the clip is complete (``final=True``).

The online form (``mocaprec.engine.online``) keeps the same state frame by frame;
after every frame it equals :func:`joint_keyspaces` on the prefix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocaprec.engine.kernels import kernel
from mocaprec.engine.skeleton import MODEL_JOINTS, N_MODEL


def runs(codes: np.ndarray) -> np.ndarray:
    """Runs of equal values of a 1-D code sequence: ``(k, 3)`` int64 rows ``(code, start, length)``."""
    codes = np.asarray(codes)
    if codes.ndim != 1:
        raise ValueError(f"codes must be 1-D, got shape {codes.shape}")
    n = codes.shape[0]
    if n == 0:
        return np.zeros((0, 3), dtype=np.int64)
    starts = np.concatenate([[0], np.flatnonzero(codes[1:] != codes[:-1]) + 1])
    lengths = np.diff(np.concatenate([starts, [n]]))
    return np.stack([codes[starts].astype(np.int64), starts, lengths], axis=1)


def absorb(raw: np.ndarray, n_frames: int, min_frames: int) -> np.ndarray:
    """Noise-absorbed keyspaces ``(k, 3)`` from raw runs (see the module docstring)."""
    kept = raw[raw[:, 2] >= min_frames] if raw.shape[0] else raw
    if kept.shape[0] == 0:
        return np.zeros((0, 3), dtype=np.int64)
    codes = kept[:, 0]
    starts = kept[:, 1].copy()
    starts[0] = 0
    first = np.concatenate([[True], codes[1:] != codes[:-1]])
    codes, starts = codes[first], starts[first]
    lengths = np.diff(np.concatenate([starts, [n_frames]]))
    return np.stack([codes, starts, lengths], axis=1).astype(np.int64)


def noise(raw: np.ndarray, min_frames: int, final: bool) -> np.ndarray:
    """Space noise ``(k, 3)``: runs shorter than ``min_frames``; the last only when ``final``."""
    if raw.shape[0] == 0:
        return raw
    short = raw[:, 2] < min_frames
    if not final:
        short[-1] = False
    return raw[short]


@dataclass(frozen=True, eq=False)
class JointKeyspaces:
    """Keyspaces of one joint. Arrays are ``(k, 3)`` int64 rows ``(code, start, length)`` in frames."""

    raw: np.ndarray
    noise: np.ndarray
    absorbed: np.ndarray

    def speed(self, fps: float) -> tuple[np.ndarray, np.ndarray]:
        """Space speed (paper's SpaceSpeed): raw run lengths in frames and in seconds."""
        frames = self.raw[:, 2]
        return frames, frames / fps


@dataclass(frozen=True, eq=False)
class Keyspaces:
    """Keyspaces of the 16 model joints of one clip or stream prefix."""

    joints: tuple[JointKeyspaces, ...]
    n_frames: int
    fps: float
    min_frames: int

    def __getitem__(self, joint: str | int) -> JointKeyspaces:
        index = MODEL_JOINTS.index(joint) if isinstance(joint, str) else joint
        return self.joints[index]

    def packed(self) -> tuple[np.ndarray, np.ndarray]:
        """Absorbed keyspaces of all joints as one flat ``(total, 3)`` array plus 17 offsets."""
        parts = [j.absorbed for j in self.joints]
        offsets = np.concatenate([[0], np.cumsum([p.shape[0] for p in parts])]).astype(np.int64)
        return np.concatenate(parts, axis=0), offsets


def joint_keyspaces(codes: np.ndarray, min_frames: int, *, final: bool = True) -> JointKeyspaces:
    """Raw runs, noise and absorbed keyspaces of one joint's codes."""
    raw = runs(codes)
    return JointKeyspaces(raw, noise(raw, min_frames, final), absorb(raw, len(codes), min_frames))


def keyspaces(codes: np.ndarray, fps: float, min_frames: int, *, final: bool = True) -> Keyspaces:
    """Keyspaces of all 16 joints from codes ``(n_frames, 16)``."""
    codes = np.asarray(codes)
    if codes.ndim != 2 or codes.shape[1] != N_MODEL:
        raise ValueError(f"codes must have shape (n_frames, 16), got {codes.shape}")
    joints = tuple(joint_keyspaces(codes[:, j], min_frames, final=final) for j in range(N_MODEL))
    return Keyspaces(joints, int(codes.shape[0]), float(fps), int(min_frames))


@kernel
def _absorbed_kernel(codes, min_frames, out, offsets):  # pragma: no cover
    """:func:`absorb` of every joint's runs, in one pass per joint: rows into ``out``."""
    n = codes.shape[0]
    k = 0
    for j in range(codes.shape[1]):
        offsets[j] = k
        first = k
        i = 0
        while i < n:
            c = codes[i, j]
            e = i + 1
            while e < n and codes[e, j] == c:
                e += 1
            if e - i >= min_frames and (k == first or out[k - 1, 0] != c):
                if k > first:
                    out[k - 1, 2] = i - out[k - 1, 1]
                out[k, 0] = c
                out[k, 1] = 0 if k == first else i  # noise before the first kept run is its
                k += 1
            i = e
        if k > first:
            out[k - 1, 2] = n - out[k - 1, 1]
    offsets[codes.shape[1]] = k


def absorbed_packed(codes: np.ndarray, min_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """The absorbed keyspaces of all 16 joints of codes ``(n_frames, 16)``, as
    :meth:`Keyspaces.packed` gives them, in one compiled call (the live window queries'
    form: the per-joint numpy of :func:`keyspaces` was half of a query's time)."""
    codes = np.ascontiguousarray(codes)
    if codes.ndim != 2 or codes.shape[1] != N_MODEL:
        raise ValueError(f"codes must have shape (n_frames, 16), got {codes.shape}")
    out = np.empty((codes.shape[0] * N_MODEL, 3), dtype=np.int64)
    offsets = np.empty(N_MODEL + 1, dtype=np.int64)
    _absorbed_kernel(codes, int(min_frames), out, offsets)
    return out[: offsets[-1]], offsets
