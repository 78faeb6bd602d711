"""A library's clip records in columns: what each clip is, without an object per clip.

A million segments as a million :class:`ClipInfo` took 14 s to read and check and half a
gigabyte to hold (``benchmarks/bench_scale.py --profile-load``). :class:`ClipTable` holds
the same records as arrays — frames, fps and start as numbers, the ids as one UTF-8 text
with the end of each, the sources, labels and rule labels as tables of the distinct
strings with an index per clip — checked with array operations, and makes a
:class:`ClipInfo` only for the clip asked for.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np

#: the string columns: (name in the file, ClipInfo field)
TEXTS = (("sources", "source"), ("labels", "label"), ("rules", "rule"), ("groups", "group"))
#: string columns a file written before them may lack (every clip's is then "")
OPTIONAL_TEXTS = ("groups",)


@dataclass(frozen=True)
class ClipInfo:
    """A library clip: ``id`` (file stem), ``source`` (path as given), ``label``, ``frames``, ``fps``.

    A library of segments (``build_library(segment=...)``) holds windows of
    clips: ``start`` is the window's first frame in its source clip and the
    id is ``<file stem>@<start seconds>``. ``rule`` is what the semantic rules
    call the clip or segment, as a query of the same frames gets it
    (:func:`mocaprec.engine.semantics.query_rule`; "" in libraries built before). ``group`` is
    who or what the clip was captured of, where the library was told (a performer, a
    session: ``library build --group-column``): the calibration is then fitted on
    queries of one group against the others (:func:`mocaprec.engine.training.calibrate`).
    """

    id: str
    source: str
    label: str
    frames: int
    fps: float
    start: int = 0
    rule: str = ""
    group: str = ""

    def __post_init__(self) -> None:
        for name in ("id", "source", "label", "rule", "group"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"clip {self.id!r}: {name} must be a str")
        for name in ("frames", "start"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"clip {self.id!r}: {name} must be a whole number >= 0")
        if isinstance(self.fps, bool) or not isinstance(self.fps, int | float):
            raise ValueError(f"clip {self.id!r}: fps must be a number")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"clip {self.id!r}: fps must be > 0, got {self.fps}")


def encode_texts(strings: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Strings as one UTF-8 text ``uint8`` and the end of each in it ``int64``."""
    encoded = [s.encode("utf-8") for s in strings]
    ends = np.cumsum([len(b) for b in encoded], dtype=np.int64)
    return np.frombuffer(b"".join(encoded), dtype=np.uint8), ends


def check_texts(text: np.ndarray, ends: np.ndarray, what: str) -> None:
    """``ValueError`` unless ``ends`` cut ``text`` into UTF-8 strings, rising from 0 to its end."""
    if text.dtype != np.uint8 or text.ndim != 1 or ends.ndim != 1 or ends.dtype.kind not in "iu":
        raise ValueError(f"{what}: a text of bytes and integer ends expected")
    if len(ends) and (ends[-1] != len(text) or ends[0] < 0 or np.any(np.diff(ends) < 0)):
        raise ValueError(f"{what}: the ends do not rise to the text's length {len(text)}")
    if not len(ends) and len(text):
        raise ValueError(f"{what}: a text with no strings")
    try:
        text.tobytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what}: not UTF-8 ({exc.reason} at byte {exc.start})") from None
    inside = ends[ends < len(text)]
    if np.any((text[inside] & 0xC0) == 0x80):  # an end inside a character
        raise ValueError(f"{what}: an end cuts a character in two")


def runs(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The indices of the runs ``starts[k] : starts[k] + lengths[k]``, one after another
    (what a subset of clips takes of an array laid out clip by clip, without a Python
    loop over a million clips)."""
    starts = np.asarray(starts, dtype=np.int64)
    lengths = np.asarray(lengths, dtype=np.int64)
    ends = np.cumsum(lengths)
    total = int(ends[-1]) if len(ends) else 0
    return np.repeat(starts - (ends - lengths), lengths) + np.arange(total, dtype=np.int64)


def decode_texts(text: np.ndarray, ends: np.ndarray) -> list[str]:
    raw = text.tobytes()
    starts = [0, *ends[:-1].tolist()]
    return [raw[a:b].decode("utf-8") for a, b in zip(starts, ends.tolist(), strict=True)]


class ClipTable(Sequence[ClipInfo]):
    """The clip records of a library, in columns; indexing makes a :class:`ClipInfo`.

    Columns: ``frames``, ``start`` (int64), ``fps`` (float64); the ids as ``id_text``
    (UTF-8) cut at ``id_ends``; per string field (source, label, rule, group) the distinct
    ``names`` and each clip's index into them in ``refs`` (int32).
    """

    def __init__(
        self,
        frames: np.ndarray,
        fps: np.ndarray,
        start: np.ndarray,
        id_text: np.ndarray,
        id_ends: np.ndarray,
        names: dict[str, list[str]],
        refs: dict[str, np.ndarray],
    ) -> None:
        self.frames, self.fps, self.start = frames, fps, start
        self.id_text, self.id_ends = id_text, id_ends
        self.names, self.refs = names, refs

    @classmethod
    def of(cls, infos: Iterable[ClipInfo]) -> ClipTable:
        """The table of these records (checked as each ClipInfo was made)."""
        if isinstance(infos, ClipTable):
            return infos
        infos = list(infos)
        names: dict[str, list[str]] = {}
        index: dict[str, np.ndarray] = {}
        for column, name in TEXTS:
            values = [getattr(c, name) for c in infos]
            table = sorted(set(values))
            where = {s: k for k, s in enumerate(table)}
            names[column] = table
            index[column] = np.array([where[s] for s in values], dtype=np.int32)
        id_text, id_ends = encode_texts([c.id for c in infos])
        return cls(
            np.array([c.frames for c in infos], dtype=np.int64),
            np.array([c.fps for c in infos], dtype=np.float64),
            np.array([c.start for c in infos], dtype=np.int64),
            id_text,
            id_ends,
            names,
            index,
        )

    def columns(self) -> dict[str, np.ndarray]:
        """The arrays of the library file (:func:`from_columns` reads them back)."""
        out = {
            "clip_frames": self.frames,
            "clip_fps": self.fps,
            "clip_start": self.start,
            "id_text": self.id_text,
            "id_ends": self.id_ends,
        }
        for column, _ in TEXTS:
            out[f"{column}_text"], out[f"{column}_ends"] = encode_texts(self.names[column])
            out[f"clip_{column}"] = self.refs[column]
        return out

    @classmethod
    def from_columns(cls, arrays: dict[str, np.ndarray], n: int) -> ClipTable:
        """The table of ``n`` clips from a file's arrays; ``ValueError`` (or ``KeyError``)
        says which column is wrong."""
        frames, fps, start = arrays["clip_frames"], arrays["clip_fps"], arrays["clip_start"]
        for name, a, kind in (("frames", frames, "i"), ("start", start, "i"), ("fps", fps, "f")):
            if a.shape != (n,) or a.dtype.kind != kind:
                raise ValueError(f"clip {name}: {a.dtype} of shape {a.shape}, expected ({n},)")
        if np.any(frames < 0) or np.any(start < 0):
            raise ValueError("clip frames and start must be whole numbers >= 0")
        if not (np.isfinite(fps) & (fps > 0)).all():
            raise ValueError("clip fps must be > 0")
        id_text, id_ends = arrays["id_text"], arrays["id_ends"]
        if id_ends.shape != (n,):
            raise ValueError(f"clip ids: {id_ends.shape[0]} ends for {n} clips")
        check_texts(id_text, id_ends, "clip ids")
        names, index = {}, {}
        for column, _ in TEXTS:
            if column in OPTIONAL_TEXTS and f"{column}_text" not in arrays:
                names[column], index[column] = [""], np.zeros(n, dtype=np.int32)
                continue
            text, ends, idx = (
                arrays[f"{column}_text"],
                arrays[f"{column}_ends"],
                arrays[f"clip_{column}"],
            )
            check_texts(text, ends, f"clip {column}")
            names[column] = decode_texts(text, ends)
            if idx.shape != (n,) or idx.dtype.kind not in "iu":
                raise ValueError(
                    f"clip {column}: {idx.dtype} of shape {idx.shape}, expected ({n},)"
                )
            if n and (idx.min() < 0 or idx.max() >= len(names[column])):
                raise ValueError(f"clip {column}: an index past the {len(names[column])} names")
            index[column] = idx
        return cls(frames, fps, start, id_text, id_ends, names, index)

    def __len__(self) -> int:
        return len(self.frames)

    def id(self, k: int) -> str:
        a = int(self.id_ends[k - 1]) if k else 0
        return self.id_text[a : int(self.id_ends[k])].tobytes().decode("utf-8")

    def text(self, column: str, k: int) -> str:
        """Clip ``k``'s source, label, rule or group (``column`` "sources", "labels", "rules",
        "groups")."""
        return self.names[column][int(self.refs[column][k])]

    @overload
    def __getitem__(self, k: int) -> ClipInfo: ...
    @overload
    def __getitem__(self, k: slice) -> ClipTable: ...
    def __getitem__(self, k: int | slice) -> ClipInfo | ClipTable:
        if isinstance(k, slice):
            return self.take(range(len(self))[k])
        k = int(k)
        if not -len(self) <= k < len(self):
            raise IndexError(f"clip {k} of {len(self)}")
        k %= len(self)
        return ClipInfo(
            self.id(k),
            self.text("sources", k),
            self.text("labels", k),
            int(self.frames[k]),
            float(self.fps[k]),
            int(self.start[k]),
            self.text("rules", k),
            self.text("groups", k),
        )

    def __iter__(self) -> Iterator[ClipInfo]:
        return (self[k] for k in range(len(self)))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Sequence) or isinstance(other, str):
            return NotImplemented
        return len(self) == len(other) and all(a == b for a, b in zip(self, other, strict=True))

    __hash__ = None  # type: ignore[assignment]  # a table of arrays, compared by content

    def __repr__(self) -> str:
        return f"ClipTable({len(self)} clips)"

    def __add__(self, other: ClipTable | Sequence[ClipInfo]) -> ClipTable:
        """These records, then ``other``'s, column by column (a million-clip table's
        records are not made one by one)."""
        other = ClipTable.of(other)
        names, refs = {}, {}
        for column, _ in TEXTS:
            table = sorted(set(self.names[column]) | set(other.names[column]))
            where = {s: k for k, s in enumerate(table)}
            names[column] = table
            refs[column] = np.concatenate([
                np.array([where[s] for s in part.names[column]], dtype=np.int32)[part.refs[column]]
                for part in (self, other)
            ]).astype(np.int32)  # fmt: skip
        return ClipTable(
            np.concatenate([self.frames, other.frames]),
            np.concatenate([self.fps, other.fps]),
            np.concatenate([self.start, other.start]),
            np.concatenate([self.id_text, other.id_text]).astype(np.uint8),
            np.concatenate([self.id_ends, other.id_ends + (self.id_ends[-1] if len(self) else 0)]),
            names,
            refs,
        )

    def take(self, indices: Sequence[int] | np.ndarray) -> ClipTable:
        """The records of ``indices``, in that order."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        starts = np.concatenate([[0], self.id_ends[:-1]]) if len(self) else self.id_ends
        lengths = self.id_ends[idx] - starts[idx]
        id_text = self.id_text[runs(starts[idx], lengths)]
        id_ends = np.cumsum(lengths, dtype=np.int64)
        return ClipTable(
            self.frames[idx],
            self.fps[idx],
            self.start[idx],
            id_text.astype(np.uint8),
            id_ends,
            self.names,
            {c: a[idx] for c, a in self.refs.items()},
        )

    def ids(self) -> list[str]:
        """Every clip's id (decoded at once: for a library's own work, not a query's)."""
        return decode_texts(self.id_text, self.id_ends)

    def column(self, column: str) -> list[str]:
        """Every clip's source, label, rule or group (``column`` "sources", "labels", "rules",
        "groups")."""
        table = self.names[column]
        return [table[k] for k in self.refs[column].tolist()]

    @property
    def seconds(self) -> np.ndarray:
        """Each clip's length (s)."""
        return self.frames / self.fps
