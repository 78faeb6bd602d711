"""A library's elements packed clip by clip: what the indexed search reads of its candidates.

The cascade's and the exact search's kernels read one joint's elements of every clip in
one array (:attr:`mocaprec.engine.library.Library.elements`, joint after joint). The indexed search
reads the elements of a few hundred clips scattered over the library, and laid out joint
after joint each clip costs 16 cache misses for its offsets and 16 for its rows: 3.9 ms of
a 9.7 ms query at a million segments. Packed clip by clip — a code byte and a float32 log
duration an element, a clip's 16 joints one after another — a candidate is one run of
memory, a fifth the size. The library file holds the elements so (format 3) and they are
searched mapped from it; the joint-major float32 arrays are unpacked from them only when
a search other than the indexed one needs them.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from mocaprec.engine.cliptable import runs
from mocaprec.engine.dtw import N_FEATURES
from mocaprec.engine.kernels import kernel
from mocaprec.engine.skeleton import N_MODEL

#: the four bits of each space code, as elements hold them
BITS = np.array([[(c >> s) & 1 for s in (3, 2, 1, 0)] for c in range(16)], dtype=np.float32)


@kernel
def _pack(every, joint_base, offsets, starts, codes, durations):  # pragma: no cover
    """Joint-major ``every`` (joint j's rows from ``joint_base[j]``) into clip-major arrays."""
    n = offsets.shape[1] - 1
    for c in range(n):
        at = starts[c]
        for j in range(offsets.shape[0]):
            for r in range(joint_base[j] + offsets[j, c], joint_base[j] + offsets[j, c + 1]):
                codes[at] = np.uint8(
                    8 * round(every[r, 0]) + 4 * round(every[r, 1])
                    + 2 * round(every[r, 2]) + round(every[r, 3])
                )  # fmt: skip
                durations[at] = every[r, 4]
                at += 1


@kernel
def _unpack(codes, durations, starts, counts, offsets, joint_base, bits, out):  # pragma: no cover
    """Clip-major into joint-major ``out`` (joint j's rows from ``joint_base[j]``)."""
    for c in range(counts.shape[0]):
        r = starts[c]
        for j in range(counts.shape[1]):
            at = joint_base[j] + offsets[j, c]
            for _ in range(counts[c, j]):
                for f in range(4):
                    out[at, f] = bits[codes[r], f]
                out[at, 4] = durations[r]
                at += 1
                r += 1


@dataclass(frozen=True, eq=False)
class Packed:
    """Elements clip by clip: clip c's rows ``starts[c]:starts[c + 1]`` of ``codes``
    (uint8) and ``durations`` (float32 log seconds), joint 0's ``counts[c, 0]`` first."""

    codes: np.ndarray
    durations: np.ndarray
    starts: np.ndarray  #: int64 (n + 1,)
    counts: np.ndarray  #: int32 (n, 16)

    def __len__(self) -> int:
        return len(self.counts)

    @classmethod
    def of(cls, elements: Sequence[np.ndarray], offsets: np.ndarray) -> Packed:
        """The packed form of joint-major ``elements`` and their ``(16, n + 1)`` offsets."""
        counts = np.diff(offsets, axis=1).T.astype(np.int32)
        starts = np.zeros(len(counts) + 1, dtype=np.int64)
        np.cumsum(counts.sum(axis=1, dtype=np.int64), out=starts[1:])
        every = np.concatenate(list(elements)) if len(elements) else np.zeros((0, N_FEATURES))
        base = np.cumsum([0, *(len(e) for e in elements)])[:N_MODEL].astype(np.int64)
        codes = np.empty(int(starts[-1]), dtype=np.uint8)
        durations = np.empty(int(starts[-1]), dtype=np.float32)
        offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        _pack(every.astype(np.float32, copy=False), base, offsets, starts, codes, durations)
        return cls(codes, durations, starts, counts)

    def arrays(self) -> dict[str, np.ndarray]:
        """The library file's arrays (:meth:`checked` reads them back)."""
        return {"codes": self.codes, "durations": self.durations,
                "element_starts": self.starts, "element_counts": self.counts}  # fmt: skip

    @classmethod
    def checked(cls, arrays: dict[str, np.ndarray], n: int) -> Packed:
        """The packed elements of ``n`` clips from a file's arrays; ``ValueError`` (or
        ``KeyError``) unless they are elements their starts and counts cover exactly: the
        compiled kernels index with these without bounds checks."""
        codes, durations = arrays["codes"], arrays["durations"]
        starts, counts = arrays["element_starts"], arrays["element_counts"]
        if (
            codes.dtype != np.uint8
            or durations.dtype != np.float32
            or codes.shape != durations.shape
        ):
            raise ValueError(
                f"elements: codes {codes.dtype} {codes.shape} and durations {durations.dtype} "
                f"{durations.shape}, expected uint8 and float32 of one length"
            )
        if counts.shape != (n, N_MODEL) or counts.dtype != np.int32:
            raise ValueError(f"element counts are {counts.dtype} {counts.shape}, expected "
                             f"int32 ({n}, {N_MODEL})")  # fmt: skip
        if starts.shape != (n + 1,) or starts.dtype != np.int64:
            raise ValueError(f"element starts are {starts.dtype} {starts.shape}, expected "
                             f"int64 ({n + 1},)")  # fmt: skip
        if (counts < 0).any():
            raise ValueError("a clip's joint has a negative count of elements")
        if starts[0] != 0 or (np.diff(starts) != counts.sum(axis=1, dtype=np.int64)).any():
            raise ValueError("element starts do not rise from 0 by each clip's count")
        if starts[-1] != len(codes):
            raise ValueError(f"element starts end at {starts[-1]}, the file holds {len(codes)}")
        if codes.size and int(codes.max()) > 15:
            raise ValueError("elements hold a space code beyond 0..15")
        if not np.isfinite(durations).all():
            raise ValueError("elements hold a log duration that is not a finite number")
        return cls(codes, durations, starts, counts)

    def take(self, clips: np.ndarray) -> Packed:
        """The packed elements of ``clips``, in that order."""
        clips = np.asarray(clips, dtype=np.int64).reshape(-1)
        lengths = np.diff(self.starts)[clips]
        starts = np.zeros(len(clips) + 1, dtype=np.int64)
        np.cumsum(lengths, out=starts[1:])
        rows = runs(self.starts[clips], lengths)
        return Packed(self.codes[rows], self.durations[rows], starts,
                      np.ascontiguousarray(self.counts[clips]))  # fmt: skip

    def offsets(self) -> np.ndarray:
        """The joint-major ``(16, n + 1)`` offsets (:attr:`mocaprec.engine.library.Library.offsets`)."""
        out = np.zeros((N_MODEL, len(self) + 1), dtype=np.int64)
        np.cumsum(self.counts.T, axis=1, out=out[:, 1:])
        return out

    def sequence(self, joint: int, clip: int) -> np.ndarray:
        """Element vectors ``(k, 5)`` float32 of one clip and joint."""
        a = int(self.starts[clip]) + int(self.counts[clip, :joint].sum())
        b = a + int(self.counts[clip, joint])
        out = np.empty((b - a, N_FEATURES), dtype=np.float32)
        out[:, :4] = BITS[self.codes[a:b]]
        out[:, 4] = self.durations[a:b]
        return out

    def unpacked(self, offsets: np.ndarray) -> tuple[np.ndarray, ...]:
        """The 16 joint-major element arrays ``(T_j, 5)`` float32 (views of one array)."""
        rows = offsets[:, -1]
        base = np.concatenate([[0], np.cumsum(rows)]).astype(np.int64)
        every = np.empty((int(base[-1]), N_FEATURES), dtype=np.float32)
        _unpack(self.codes, self.durations, self.starts, self.counts, offsets, base[:-1], BITS,
                every)  # fmt: skip
        return tuple(every[base[j] : base[j + 1]] for j in range(N_MODEL))


class Unpacked(Sequence[np.ndarray]):
    """A loaded library's joint-major elements: unpacked from its :class:`Packed` the first
    time a search other than the indexed one asks for them (a million segments' take
    0.85 GB and most of a second)."""

    def __init__(self, packed: Packed, offsets: np.ndarray) -> None:
        self.packed, self._offsets = packed, offsets
        self._arrays: tuple[np.ndarray, ...] | None = None

    @property
    def ready(self) -> bool:
        """Whether they are unpacked."""
        return self._arrays is not None

    def _all(self) -> tuple[np.ndarray, ...]:
        if self._arrays is None:
            self._arrays = self.packed.unpacked(self._offsets)
        return self._arrays

    def __len__(self) -> int:
        return N_MODEL

    def __getitem__(self, j):  # int or slice, as a tuple's
        return self._all()[j]

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter(self._all())
