"""Online temporal-spatial features: push one frame, get that frame's keyspace events.

After every pushed frame, :meth:`OnlineKeyspaces.state` equals the batch
:func:`mocaprec.engine.keyspaces.keyspaces` of the prefix (``final=False``), and
:attr:`OnlineKeyspaces.codes` equals :func:`mocaprec.engine.features.space_codes` of the
prefix: the same kernel computes the codes, and the run bookkeeping below is
the incremental form of :func:`mocaprec.engine.keyspaces.absorb`.

Events of a frame, per joint:

* ``enter``: the code changed; a new raw run starts (tentative).
* ``keyspace``: the run lasted ε (``noise_seconds``) and is now a keyspace
  (the first keyspace of a stream starts at frame 0, absorbing what came before).
* ``resume``: the run lasted ε with the same code as the keyspace before it,
  so the noise in between is absorbed and that keyspace continues.
* ``noise``: a run ended shorter than ε; it is space noise, absorbed into the
  keyspace before it (``start``/``length`` give the withdrawn frames).

Noise can be withdrawn only within ε of its start, so a consumer that waits ε
after an ``enter`` never sees a keyspace disappear.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocaprec.engine.bvh import LARGEST, Hierarchy
from mocaprec.engine.features import (
    BodyParams,
    CodeComputer,
    PartitionScheme,
    _codes_kernel,
    _heading_left,
)
from mocaprec.engine.kernels import kernel
from mocaprec.engine.keyspaces import JointKeyspaces, Keyspaces
from mocaprec.engine.kinematics import forward_kinematics, layout_of
from mocaprec.engine.skeleton import MODEL_JOINTS, N_MODEL, SkeletonMap


@dataclass(frozen=True)
class KeyspaceEvent:
    """One change in one joint's keyspaces.

    ``kind`` is enter, keyspace, resume or noise (module docstring); ``start``
    and ``length`` are frames since the stream's first frame; ``time`` is
    ``start`` in seconds.
    """

    kind: str
    joint: str
    code: int
    start: int
    length: int
    time: float


class RunTracker:
    """The run bookkeeping of :func:`mocaprec.engine.keyspaces.keyspaces`, one frame of codes at a time.

    ``min_frames`` is ε in frames; ``fps`` only converts frames to seconds in events.
    """

    def __init__(self, min_frames: int, fps: float, n_joints: int = N_MODEL) -> None:
        if min_frames < 1:
            raise ValueError(f"min_frames must be >= 1, got {min_frames}")
        self.min_frames = int(min_frames)
        self.fps = float(fps)
        self.n_frames = 0
        self._raw: list[list[list[int]]] = [[] for _ in range(n_joints)]  # [code, start, length]
        self._kept: list[list[list[int]]] = [[] for _ in range(n_joints)]  # [code, start]

    def advance(self, codes: np.ndarray) -> list[KeyspaceEvent]:
        """Take the codes of the next frame (one per joint); return the events of that frame."""
        t = self.n_frames
        self.n_frames = t + 1
        events: list[KeyspaceEvent] = []
        m = self.min_frames
        fps = self.fps
        for j, raw in enumerate(self._raw):
            c = int(codes[j])
            name = MODEL_JOINTS[j] if len(self._raw) == N_MODEL else str(j)
            if raw and raw[-1][0] == c:
                run = raw[-1]
                run[2] += 1
            else:
                if raw and raw[-1][2] < m:
                    old = raw[-1]
                    events.append(
                        KeyspaceEvent("noise", name, old[0], old[1], old[2], old[1] / fps)
                    )
                run = [c, t, 1]
                raw.append(run)
                events.append(KeyspaceEvent("enter", name, c, t, 1, t / fps))
            if run[2] == m:
                kept = self._kept[j]
                if not kept:
                    kept.append([c, 0])
                    events.append(KeyspaceEvent("keyspace", name, c, 0, t + 1, 0.0))
                elif kept[-1][0] == c:
                    start = kept[-1][1]
                    events.append(
                        KeyspaceEvent("resume", name, c, start, t + 1 - start, start / fps)
                    )
                else:
                    kept.append([c, run[1]])
                    events.append(KeyspaceEvent("keyspace", name, c, run[1], m, run[1] / fps))
        return events

    @property
    def runs_held(self) -> int:
        """The most runs held for one joint (1 after :meth:`forget`: memory stays flat)."""
        return max((len(r) for r in self._raw), default=0)

    def forget(self) -> None:
        """Drop all but the latest run and keyspace of each joint (all :meth:`advance` reads)."""
        for runs in (self._raw, self._kept):
            for r in runs:
                if len(r) > 1:
                    del r[:-1]

    def joint_state(self, j: int) -> JointKeyspaces:
        """Keyspaces of joint ``j`` so far (the batch result with ``final=False``)."""
        n = self.n_frames
        raw = np.array(self._raw[j], dtype=np.int64).reshape(-1, 3)
        short = raw[:, 2] < self.min_frames
        if short.size:
            short[-1] = False
        kept = np.array(self._kept[j], dtype=np.int64).reshape(-1, 2)
        lengths = np.diff(np.concatenate([kept[:, 1], [n]])) if kept.size else np.zeros(0, np.int64)
        absorbed = np.column_stack([kept, lengths]).astype(np.int64).reshape(-1, 3)
        return JointKeyspaces(raw, raw[short], absorbed)


@kernel
def _push_kernel(ring, lefts, t, frame, ints, reals, out, row, out2, row2):  # pragma: no cover
    """One frame into the ring and its running sum of the heading's left into ``lefts``
    (each twice once they wrap), its codes into ``out[row]`` and ``out2[row2]``.

    ``ints`` and ``reals`` are the arguments of :func:`_codes_kernel` packed
    (:meth:`OnlineCodes.__init__`): a live frame's call costs about 60 ns an argument
    to dispatch, and these were 13 of them.
    """
    window, turn_window, turn_span, shoulders, h = ints[0], ints[1], ints[2], ints[3], ints[4]
    high_ref, far_ref = ints[5 : 5 + N_MODEL], ints[5 + N_MODEL : 5 + 2 * N_MODEL]
    up, scale, fps, thresholds = reals[0:3], reals[3], reals[4], reals[5:9]
    far_lam, margin = reals[9 : 9 + N_MODEL], reals[9 + N_MODEL : 9 + 2 * N_MODEL]
    k = t % h
    at = k if t >= h else t
    for j in range(frame.shape[0]):
        for a in range(3):
            ring[at, j, a] = frame[j, a]
            if t >= h:
                ring[k + h, j, a] = frame[j, a]
    lx, ly, lz = _heading_left(ring, at, up, shoulders)
    if t > 0:  # the previous frame's sum: the slot before, in the copy that is contiguous
        p = (k - 1 + h) if t >= h else t - 1
        lx += lefts[p, 0]
        ly += lefts[p, 1]
        lz += lefts[p, 2]
    lefts[at, 0], lefts[at, 1], lefts[at, 2] = lx, ly, lz
    if t >= h:
        lefts[k + h, 0], lefts[k + h, 1], lefts[k + h, 2] = lx, ly, lz
    pos = ring[k + 1 : k + h + 1] if t >= h else ring[: t + 1]
    sums = lefts[k + 1 : k + h + 1] if t >= h else lefts[: t + 1]
    _codes_kernel(pos, sums, pos.shape[0] - 1, window, turn_window, turn_span, up, scale, fps, high_ref, far_ref, far_lam, margin, thresholds, out[row : row + 1])  # fmt: skip
    for j in range(out.shape[1]):
        out2[row2, j] = out[row, j]


@kernel
def _keyspace_step(codes, t, min_frames, state, out):  # pragma: no cover
    """Frame ``t``'s codes into the per-joint ``state`` (rows: run code, run start, run length,
    keyspace code or -1, keyspace start); the joints whose new keyspace frame ``t``
    confirmed go into ``out`` rows ``(joint, code, start)``. Returns how many."""
    k = 0
    for j in range(codes.shape[0]):
        c = codes[j]
        if state[j, 2] > 0 and state[j, 0] == c:
            state[j, 2] += 1
        else:
            state[j, 0] = c
            state[j, 1] = t
            state[j, 2] = 1
        # a run that lasts ε is a keyspace, unless it has the code of the keyspace before
        # it: then the noise in between is absorbed and that keyspace resumes (no change)
        if state[j, 2] == min_frames and state[j, 3] != c:
            state[j, 4] = state[j, 1] if state[j, 3] >= 0 else 0  # the first starts at 0
            state[j, 3] = c
            out[k, 0] = j
            out[k, 1] = c
            out[k, 2] = state[j, 4]
            k += 1
    return k


class KeyspaceChanges:
    """The ``keyspace`` events of :class:`RunTracker` (a joint's new keyspace, once it has
    lasted ε) in one compiled call per frame and constant memory: the live session's form,
    0.6 µs a frame where the tracker takes 5.4 (``benchmarks/bench_load.py``)."""

    def __init__(self, min_frames: int, n_joints: int = N_MODEL) -> None:
        if min_frames < 1:
            raise ValueError(f"min_frames must be >= 1, got {min_frames}")
        self.min_frames = int(min_frames)
        self.n_frames = 0
        self._state = np.zeros((n_joints, 5), dtype=np.int64)
        self._state[:, 3] = -1
        self._out = np.zeros((n_joints, 3), dtype=np.int64)

    def push(self, codes: np.ndarray) -> np.ndarray:
        """The next frame's codes (one per joint); rows ``(joint, code, start frame)`` of the
        keyspaces it confirmed (a view, valid until the next push)."""
        k = _keyspace_step(codes, self.n_frames, self.min_frames, self._state, self._out)
        self.n_frames += 1
        return self._out[:k]


class OnlineCodes:
    """Frame-by-frame space codes of one performer (what :class:`OnlineKeyspaces` builds on).

    The root's rules look back over a few frames of history; that history is
    a ring written twice (at ``k`` and ``k + h``), so the last ``h`` frames are
    always one contiguous slice and a push copies one frame, not the window.
    Beside it, a ring of the running sums of the body's left since the first
    frame, as the batch path sums them over a clip.
    """

    def __init__(self, scheme: PartitionScheme, body: BodyParams) -> None:
        self._computer = CodeComputer(scheme, body)
        self.history = self._computer.history + 1  # frames a code depends on, itself included
        # never read before written (a push reads only the frames pushed): not zeroed, as a
        # session start in a tick of many is no place to clear 140 kB at 120 fps
        self._ring = np.empty((2 * self.history, N_MODEL, 3), dtype=np.float64)
        self._lefts = np.empty((2 * self.history, 3), dtype=np.float64)
        self._one = np.zeros((1, N_MODEL), dtype=np.uint8)
        c = self._computer
        window, turn_window, turn_span, up, scale, fps, high, far, lam, margin, thresholds = c._args
        self._ints = np.concatenate(
            [[window, turn_window, turn_span, c.shoulders, self.history], high, far]
        ).astype(np.int64)
        self._reals = np.concatenate([up, [scale, fps], thresholds, lam, margin])
        self.n_frames = 0

    def push(self, frame: np.ndarray, *, check: bool = True) -> np.ndarray:
        """Codes ``(16,)`` uint8 of one more frame of model positions ``(16, 3)``.

        The codes are valid until the next push. ``check=False`` skips the
        shape and finiteness checks, for callers that made them already (the
        wire decoder does).
        """
        if check:
            frame = np.asarray(frame, dtype=np.float64)
            if frame.shape != (N_MODEL, 3):
                raise ValueError(f"a frame must have shape (16, 3), got {frame.shape}")
            if not np.isfinite(frame).all():
                raise ValueError(f"frame {self.n_frames} has a NaN or infinite coordinate")
        self.push_into(frame, self._one, 0, self._one, 0)
        return self._one[0]

    def last_frame(self) -> np.ndarray:
        """The positions ``(16, 3)`` of the last frame pushed (a view; needs one)."""
        t = self.n_frames - 1
        return self._ring[t % self.history if t >= self.history else t]

    def recent(self) -> np.ndarray:
        """The last ``min(n_frames, history)`` frames pushed ``(k, 16, 3)``, oldest first (a view)."""
        t, h = self.n_frames - 1, self.history
        if t >= h:
            k = t % h
            return self._ring[k + 1 : k + 1 + h]
        return self._ring[: t + 1]

    def push_into(
        self, frame: np.ndarray, out: np.ndarray, row: int, out2: np.ndarray, row2: int
    ) -> None:
        """:meth:`push` (unchecked) writing the codes into ``out[row]`` and ``out2[row2]``.

        The live session's form: one compiled call per frame for the ring,
        the codes and both places that keep them (its window and the rules').
        """
        _push_kernel(
            self._ring, self._lefts, self.n_frames, frame, self._ints, self._reals,
            out, row, out2, row2,
        )  # fmt: skip
        self.n_frames += 1


class OnlineKeyspaces:
    """Frame-by-frame codes and keyspaces of one performer.

    Args:
        scheme: the partition rules.
        body: up axis, leg length (capture units) and frame rate.
        keep_codes: keep every frame's codes (16 bytes a frame) for
            :attr:`codes`; :attr:`last_codes` holds the latest frame's either way.
        keep_runs: keep every run for :meth:`state`; a long-lived live session
            passes False so that memory stays flat (events are the same).
    """

    def __init__(
        self,
        scheme: PartitionScheme,
        body: BodyParams,
        *,
        keep_codes: bool = True,
        keep_runs: bool = True,
    ) -> None:
        self.scheme = scheme
        self.body = body
        self._online_codes = OnlineCodes(scheme, body)
        self.min_frames = scheme.noise_frames(body.fps)
        self._keep_codes = keep_codes
        self._codes = np.zeros((256 if keep_codes else 0, N_MODEL), dtype=np.uint8)
        self._runs = RunTracker(self.min_frames, body.fps)
        self._keep_runs = keep_runs
        #: codes of the latest pushed frame, ``(16,)`` uint8
        self.last_codes = np.zeros(N_MODEL, dtype=np.uint8)

    @property
    def n_frames(self) -> int:
        return self._runs.n_frames

    @property
    def history(self) -> int:
        """Frames a frame's codes depend on, itself included (the features' ring)."""
        return self._online_codes.history

    @property
    def runs_held(self) -> int:
        """The most runs held for one joint (1 with ``keep_runs=False``)."""
        return self._runs.runs_held

    @property
    def codes(self) -> np.ndarray:
        """Codes of every frame so far, ``(n_frames, 16)`` uint8."""
        if not self._keep_codes:
            raise RuntimeError("this OnlineKeyspaces was made with keep_codes=False")
        return self._codes[: self.n_frames]

    def push(self, frame: np.ndarray) -> list[KeyspaceEvent]:
        """Add one frame of 16 model joint positions ``(16, 3)``; return its events."""
        t = self.n_frames
        codes = self._online_codes.push(frame)
        if self._keep_codes:
            if t == self._codes.shape[0]:
                self._codes = np.concatenate([self._codes, np.zeros_like(self._codes)])
            self._codes[t] = codes
        self.last_codes = codes.copy()
        events = self._runs.advance(codes)
        if not self._keep_runs:
            self._runs.forget()
        return events

    def state(self) -> Keyspaces:
        """Keyspaces of the prefix so far (equal to the batch result with ``final=False``)."""
        if not self._keep_runs:
            raise RuntimeError("this OnlineKeyspaces was made with keep_runs=False")
        joints = tuple(self._runs.joint_state(j) for j in range(N_MODEL))
        return Keyspaces(joints, self.n_frames, float(self.body.fps), self.min_frames)


class ChannelPositions:
    """One row of BVH channel values (a MOTION line, or a live ``channels`` message) as the
    16 model joints' positions: forward kinematics of only the nodes the model takes.

    ``hierarchy`` is the announced skeleton and ``smap`` its mapping onto the model
    (:func:`mocaprec.engine.skeleton.map_hierarchy`). The live service runs this for every
    channel frame; :class:`OnlineChannels` (whose online-equals-batch test covers it)
    runs it too.
    """

    def __init__(self, hierarchy: Hierarchy, smap: SkeletonMap) -> None:
        self.hierarchy = hierarchy
        self.smap = smap
        self.layout = layout_of(hierarchy)
        self._model = np.asarray(smap.indices, dtype=np.int64)

    def positions(self, row: np.ndarray) -> np.ndarray:
        """The model joints ``(16, 3)`` of one row; ``ValueError`` for a row of another
        length, or values that put a joint beyond ±:data:`mocaprec.engine.bvh.LARGEST`."""
        row = np.asarray(row, dtype=np.float64).reshape(1, -1)
        if row.shape[1] != self.layout.n_channels:
            raise ValueError(
                f"a channel row of this hierarchy has {self.layout.n_channels} values, "
                f"got {row.shape[1]}"
            )
        with np.errstate(over="ignore", invalid="ignore"):  # checked just below
            pos = forward_kinematics(
                self.hierarchy, row, end_sites=self.smap.nodes, layout=self.layout
            )
            model = pos[0, self._model]
            if not (np.abs(model) <= LARGEST).all():
                raise ValueError(f"these channel values put a joint beyond ±{LARGEST:g}")
        return model


class OnlineChannels:
    """Online features from BVH channel rows: :class:`ChannelPositions`, then keyspaces.

    ``hierarchy`` is the announced skeleton and ``smap`` its mapping onto the model
    (:func:`mocaprec.engine.skeleton.map_hierarchy`).
    """

    def __init__(
        self,
        hierarchy: Hierarchy,
        smap: SkeletonMap,
        scheme: PartitionScheme,
        body: BodyParams,
        **kwargs,
    ) -> None:
        self.channels = ChannelPositions(hierarchy, smap)
        self.keyspaces = OnlineKeyspaces(scheme, body, **kwargs)

    def push_channels(self, row: np.ndarray) -> list[KeyspaceEvent]:
        """Add one row of channel values (as in a BVH MOTION line); return its events."""
        return self.keyspaces.push(self.channels.positions(row))
