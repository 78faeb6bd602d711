"""The clip library: labelled clips as 16 packed index lists of keyspace elements (paper §3.3).

One file, written atomically (temp file + rename), read memory-mapped and without pickle:
an array file (:mod:`mocaprec.engine.arrayfile`) of a JSON header and these arrays::

    codes         uint8   (T,)  each element's space code, clip after clip, a clip's
                          joint 0 first (mocaprec.engine.packed)
    durations     float32 (T,)  each element's log duration (s), alike
    element_starts int64  (n + 1,) clip c's elements are rows starts[c]:starts[c + 1]
    element_counts int32  (n, 16)  of them, how many are each joint's
    clip_frames, clip_start int64 (n,); clip_fps float64 (n,)
    id_text, id_ends      the clip ids: UTF-8 bytes, and where each ends
    sources_text/_ends, labels_text/_ends, rules_text/_ends: the distinct sources, labels
                          and rule labels; clip_sources, clip_labels, clip_rules int32 (n,)
                          each clip's index into them
    motion        int8    (R, 51) each entry's motion features, entry after entry
                          (mocaprec.engine.motion: 10 frames a second, 16 joints' body-frame
                          positions in 1/64 leg lengths, the root's travel and turn)
    motion_starts int64   (n + 1,) entry c's rows are motion_starts[c]:motion_starts[c + 1]

Header: ``{"format": "mocaprec-library", "version": 4, "scheme": {...}, "dtw": {...},
"model": {...} | null, "build": {...} | null, "motion": {...} | null, "clips": n}``;
``motion`` the settings the features were made with (:data:`mocaprec.engine.motion.MOTION_HEADER`); ``model`` holds the learned
per-joint thresholds τ, the ID3 tree, the joint weights and the rejection distance;
``build`` how the clips were cut and the tree trained (:attr:`Library.build`; absent
before it was kept). Version 2 files (an ``.npz``: the clips in the JSON header, float64
elements) and version 3 files (no motion features: :func:`motion_hint`) are read too;
saving writes version 4.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import zipfile
import zlib
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mocaprec.engine.arrayfile import ArrayFileError, is_array_file, read_arrays, write_arrays
from mocaprec.engine.calibration import Calibration
from mocaprec.engine.clip import ClipFeatures, load_clip
from mocaprec.engine.cliptable import ClipInfo, ClipTable, runs
from mocaprec.engine.dtw import N_FEATURES, DtwSettings, element_features
from mocaprec.engine.errors import LibraryError, MocapError
from mocaprec.engine.features import PartitionScheme
from mocaprec.engine.files import write_atomically
from mocaprec.engine.keyspaces import absorbed_packed
from mocaprec.engine.motion import MOTION_HEADER, MotionTable, stored_motion
from mocaprec.engine.packed import Packed, Unpacked
from mocaprec.engine.printable import printable
from mocaprec.engine.semantics import ACTIVITIES, query_rule
from mocaprec.engine.skeleton import MODEL_JOINTS, N_MODEL
from mocaprec.engine.tree import check_tree

#: cache entries derived from the model or the whole library, not shared with a subset
MODEL_CACHE = ("plan", "rule_subsets", "index", "label_codes", "file")

FORMAT = "mocaprec-library"
#: 2: the root's high bit is "turning right" and rising joined far; clips carry their rule
#: label. 3: an array file (:mod:`mocaprec.engine.arrayfile`), clip records in columns, elements as a
#: code byte and a float32 log duration (version 2 files are read too). 4: each entry's
#: motion features (:mod:`mocaprec.engine.motion`), arrays ``motion`` and ``motion_starts`` (version 3
#: files are read too, without them)
VERSION = 4


@dataclass(frozen=True)
class LibraryFile:
    """The file a library was read from, with its size and modification time then: another
    process opens it there (its mapped pages shared) instead of receiving a copy, while
    the file is still the one read (:meth:`current`)."""

    path: str
    size: int
    mtime_ns: int

    @classmethod
    def stamp(cls, path: str | Path) -> LibraryFile:
        st = os.stat(path)
        return cls(str(Path(path).resolve()), st.st_size, st.st_mtime_ns)

    def current(self) -> bool:
        """Whether the file is still the one read (not rewritten since, not gone)."""
        try:
            return LibraryFile.stamp(self.path) == self
        except OSError:
            return False


@dataclass(frozen=True)
class TreeModel:
    """What training learned: τ per joint (distance units), the ID3 tree, weights, rejection.

    ``weights`` rank admitted clips by Σ_j w_j · min(D_j, cap); ``reject`` is
    the ranked distance beyond which a nearest clip says "unknown"; ``calibration``
    maps a label's vote share to a probability (:mod:`mocaprec.engine.calibration`; None in
    libraries built before it, whose confidence is the vote share).
    """

    taus: tuple[float, ...]
    tree: dict
    weights: tuple[float, ...]
    reject: float
    pairs: int
    calibration: Calibration | None = None

    def to_dict(self) -> dict:
        out = {
            "taus": dict(zip(MODEL_JOINTS, self.taus, strict=True)),
            "tree": self.tree,
            "weights": dict(zip(MODEL_JOINTS, self.weights, strict=True)),
            "reject": self.reject,
            "pairs": self.pairs,
        }
        if self.calibration is not None:
            out["calibration"] = self.calibration.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict) -> TreeModel:
        """The stored model; ``ValueError`` (or KeyError, TypeError) says what is wrong."""
        check_tree(data["tree"])
        model = cls(
            taus=tuple(float(data["taus"][j]) for j in MODEL_JOINTS),
            tree=data["tree"],
            weights=tuple(float(data["weights"][j]) for j in MODEL_JOINTS),
            reject=float(data["reject"]),
            pairs=int(data["pairs"]),
            calibration=(
                Calibration.from_dict(data["calibration"]) if data.get("calibration") else None
            ),
        )
        for name in ("taus", "weights"):
            if not all(math.isfinite(v) and v >= 0 for v in getattr(model, name)):
                raise ValueError(f"model {name} must be finite numbers >= 0")
        if math.isnan(model.reject):
            raise ValueError("model reject is not a number")
        return model


@dataclass(frozen=True, eq=False)
class Library:
    """Labelled clips as 16 packed index lists; see the module docstring for the file.

    ``clips`` may be given as any sequence of :class:`ClipInfo`; it is kept as a
    :class:`~mocaprec.engine.cliptable.ClipTable`. ``elements`` are float32: four bits and a log
    duration (s), which float32 holds as :func:`mocaprec.engine.dtw.element_features` makes it;
    a loaded library's are unpacked from :meth:`packed` when first used.
    """

    clips: ClipTable
    scheme: PartitionScheme
    dtw: DtwSettings
    elements: Sequence[np.ndarray]
    offsets: np.ndarray
    model: TreeModel | None = None
    #: how it was built, for ``library add`` to build more clips alike: {"segment",
    #: "segment_hop" (s or null), "as_captured", "no_train", "train" (TrainSettings or null)};
    #: None in libraries written before it was kept, and in subsets
    build: dict | None = None
    #: every entry's continuous features (:mod:`mocaprec.engine.motion`), which re-rank the clips the
    #: codes propose; None in libraries written before version 4
    motion: MotionTable | None = None
    cache: dict = field(default_factory=dict, repr=False, compare=False)  # derived arrays

    def __post_init__(self) -> None:
        if not isinstance(self.clips, ClipTable):
            object.__setattr__(self, "clips", ClipTable.of(self.clips))

    def __len__(self) -> int:
        return len(self.clips)

    @property
    def labels(self) -> list[str]:
        return self.clips.column("labels")

    @property
    def rule_labels(self) -> dict[str, str]:
        """``{library label: rule activity}`` for each label whose clips the semantic rules
        most often call one activity (walk, a turning walk, run, a raised hand; clips the
        rules call "unknown" not counted: a short segment is often too short for them)."""
        cached = self.cache.get("rule_labels")
        if cached is None:
            clips = self.clips
            label_names, rule_names = clips.names["labels"], clips.names["rules"]
            # clips of each (label, rule) pair, counted in one pass (np.unique of the
            # pairs took 1.5 s of a million clips, on a live service's first window)
            pair = clips.refs["labels"].astype(np.int64) * len(rule_names) + clips.refs["rules"]
            counts = np.bincount(pair, minlength=len(label_names) * len(rule_names))
            votes: dict[str, Counter] = {}
            for lab, rule in zip(*np.nonzero(counts.reshape(len(label_names), -1)), strict=True):
                if rule_names[rule] not in ("", "unknown"):
                    k = int(counts[lab * len(rule_names) + rule])
                    votes.setdefault(label_names[lab], Counter())[rule_names[rule]] += k
            cached = {}
            for label, tally in votes.items():
                (rule, k), *rest = tally.most_common(2)
                if rule in ACTIVITIES and not (rest and rest[0][1] == k):
                    cached[label] = rule
            self.cache["rule_labels"] = cached
        return cached

    def label_codes(self) -> tuple[np.ndarray, dict[str, int]]:
        """Each clip's label as a number, and the numbers by label (cached)."""
        cached = self.cache.get("label_codes")
        if cached is None:
            index, table = self.clips.refs["labels"], self.clips.names["labels"]
            used = np.unique(index).tolist()
            order = sorted(used, key=lambda k: table[k])
            remap = np.zeros(len(table), dtype=np.int64)
            remap[order] = np.arange(len(order))
            names = {table[k]: i for i, k in enumerate(order)}
            cached = self.cache["label_codes"] = (remap[index], names)
        return cached

    def where(self, clip: int) -> dict:
        """Where clip ``clip`` comes from: its ``source`` file and the ``start`` (s) of its
        first frame there (0 for a whole clip; a segment's offset), for a tool to open it."""
        clips = self.clips
        return {
            "source": clips.text("sources", clip),
            "start": float(clips.start[clip] / clips.fps[clip]),
        }

    def sequence(self, joint: int, clip: int) -> np.ndarray:
        """Element vectors ``(k, 5)`` of one clip and joint (unscaled)."""
        if isinstance(self.elements, Unpacked) and not self.elements.ready:
            return self.packed().sequence(joint, clip)  # not worth unpacking them all
        o = self.offsets[joint]
        return self.elements[joint][o[clip] : o[clip + 1]]

    def packed(self) -> Packed:
        """The elements packed clip by clip (:mod:`mocaprec.engine.packed`; made once, or the file's)."""
        cached = self.cache.get("packed")
        if cached is None:
            cached = self.cache["packed"] = Packed.of(self.elements, self.offsets)
        return cached

    def scaled(self, joint: int) -> np.ndarray:
        """Joint's flat element array scaled by the DTW weights, float64 (computed once)."""
        if "scaled" not in self.cache:
            scale = self.dtw.scale()
            self.cache["scaled"] = [np.ascontiguousarray(e * scale) for e in self.elements]
        return self.cache["scaled"][joint]

    def subset(self, indices: Sequence[int] | np.ndarray) -> Library:
        """A library of some of the clips, in that order (same scheme and settings, no
        model). A loaded library's subset takes its packed elements, not unpacking them."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        clips = self.clips.take(idx)
        if isinstance(self.elements, Unpacked) and not self.elements.ready:
            packed = self.packed().take(idx)
            offsets = packed.offsets()
            motion = self.motion.take(idx) if self.motion is not None else None
            out = Library(clips, self.scheme, self.dtw, Unpacked(packed, offsets), offsets,
                          motion=motion)  # fmt: skip
            out.cache["packed"] = packed
            return out
        elements, offsets = [], np.zeros((N_MODEL, len(idx) + 1), dtype=np.int64)
        for j in range(N_MODEL):
            o = self.offsets[j]
            lengths = o[idx + 1] - o[idx]
            np.cumsum(lengths, out=offsets[j, 1:])
            elements.append(np.asarray(self.elements[j][runs(o[idx], lengths)]))
        motion = self.motion.take(idx) if self.motion is not None else None
        return Library(clips, self.scheme, self.dtw, tuple(elements), offsets, motion=motion)

    def with_model(self, model: TreeModel | None) -> Library:
        """The same clips with another model; derived arrays of the clips are shared, those
        of the model (the cascade's tree arrays) are not."""
        shared = {k: v for k, v in self.cache.items() if k not in MODEL_CACHE}
        return replace(self, model=model, cache=shared)

    def header(self) -> dict:
        """The file's header: all but the arrays (the clips are arrays since version 3)."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "scheme": self.scheme.to_dict(),
            "dtw": self.dtw.to_dict(),
            "model": self.model.to_dict() if self.model else None,
            "build": self.build,
            "motion": MOTION_HEADER if self.motion is not None else None,
            "clips": len(self.clips),
        }


def empty_elements() -> np.ndarray:
    return np.zeros((0, N_FEATURES), dtype=np.float32)


# --- from clips to elements ----------------------------------------------------------------


def element_sequences(codes: np.ndarray, fps: float, min_frames: int) -> list[np.ndarray]:
    """The 16 element sequences (absorbed keyspaces as DTW elements) of codes ``(n, 16)``."""
    absorbed, offsets = absorbed_packed(codes, min_frames)
    elements = element_features(absorbed, fps)
    o = offsets.tolist()
    return [elements[o[j] : o[j + 1]] for j in range(N_MODEL)]


def clip_motion(clip: ClipFeatures, start: int = 0, end: int | None = None) -> np.ndarray:
    """The motion features of frames ``start..end`` of a clip (:func:`mocaprec.engine.motion.stored_motion`):
    what a query gives beside its sequences for the library's motion stage."""
    body = clip.body
    return stored_motion(clip.model_positions[start:end], body.up, body.scale, body.fps)


def clip_sequences(clip: ClipFeatures, start: int = 0, end: int | None = None) -> list[np.ndarray]:
    """The 16 element sequences of frames ``start..end`` of a clip (codes use the frames before)."""
    fps = clip.body.fps
    return element_sequences(clip.codes[start:end], fps, clip.scheme.noise_frames(fps))


def pack(sequences: Sequence[Sequence[np.ndarray]]) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Per-clip lists of 16 sequences → 16 flat arrays and ``(16, n + 1)`` offsets."""
    n = len(sequences)
    offsets = np.zeros((N_MODEL, n + 1), dtype=np.int64)
    elements = []
    for j in range(N_MODEL):
        parts = [s[j] for s in sequences]
        offsets[j, 1:] = np.cumsum([len(p) for p in parts])
        elements.append(np.concatenate(parts).astype(np.float32) if parts else empty_elements())
    return tuple(elements), offsets


def clip_id(path: str | Path) -> str:
    name = Path(path).name
    for suffix in (".gz", ".bvh"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    return name


def ranking_weights(library: Library) -> np.ndarray:
    """The 16 weights a query's joint distances are summed with: the model's, else uniform."""
    if library.model is None:
        return np.full(N_MODEL, 1.0 / N_MODEL)
    return np.asarray(library.model.weights, dtype=np.float64)


def clip_entries(
    codes: np.ndarray,
    fps: float,
    ident: str,
    source: str,
    label: str,
    segment: float | None = None,
    hop: float | None = None,
    scheme: PartitionScheme | None = None,
) -> Iterator[tuple[ClipInfo, list[np.ndarray]]]:
    """A clip's library entries, from its space codes ``(n, 16)``: itself whole, or with
    ``segment`` (seconds) its windows of that length every ``hop`` seconds (the clip's end
    a window too; a clip shorter than a segment stays whole), each with its rule label
    and 16 element sequences, ids ``ident`` or ``ident@<start seconds>``."""
    scheme = scheme or PartitionScheme()
    n = len(codes)
    min_frames = scheme.noise_frames(fps)
    if segment is None or n <= round(segment * fps):
        rule = query_rule(codes, fps, min_frames)
        yield (
            ClipInfo(ident, source, label, n, fps, 0, rule),
            element_sequences(codes, fps, min_frames),
        )
        return
    w = round(segment * fps)
    step = max(1, round((hop or segment / 2) * fps))
    starts = list(range(0, n - w + 1, step))
    if starts[-1] != n - w:
        starts.append(n - w)  # the clip's end is a window too
    for first in starts:
        part = codes[first : first + w]
        info = ClipInfo(
            f"{ident}@{first / fps:.2f}",
            source,
            label,
            w,
            fps,
            first,
            query_rule(part, fps, min_frames),
        )
        yield info, element_sequences(part, fps, min_frames)


#: a clip label: 1 to :data:`MAX_LABEL` letters (of any script), digits, ``_``, ``-``, ``.``
#: and ``+``, with single spaces between words; no control characters, which would reach
#: terminals and logs with it
LABEL = re.compile(r"[\w.+\-]+(?: [\w.+\-]+)*")
MAX_LABEL = 64


def check_label(label: str, where: str) -> str:
    """``label`` if it is a valid clip label (:data:`LABEL`), else ``LibraryError`` naming
    ``where`` (a file, or a CSV's file and line) and the label, escaped."""
    if not isinstance(label, str) or len(label) > MAX_LABEL or not LABEL.fullmatch(label):
        raise LibraryError(
            f"{where}: the label {printable(label)!s} must be 1-{MAX_LABEL} letters, digits, "
            "'_', '-', '.' or '+', words parted by single spaces"
        )
    return label


def build_library(
    items: Iterable[tuple[Path, str] | tuple[Path, str, str]],
    scheme: PartitionScheme | None = None,
    dtw: DtwSettings | None = None,
    *,
    wrap: Callable[[list], Iterable] = lambda xs: xs,
    on_error: Callable[[Path, Exception], None] | None = None,
    segment: float | None = None,
    segment_hop: float | None = None,
    as_captured: bool = False,
) -> Library:
    """A library (without a model) of ``(path, label)`` or ``(path, label, group)`` items
    (a group: who or what the clip was captured of, :class:`ClipInfo`). ``wrap`` may draw
    progress.

    A clip that does not load is reported to ``on_error`` and left out; without
    ``on_error`` the error is raised.

    With ``segment`` (seconds) every clip is cut into windows of that length
    every ``segment_hop`` seconds (default: half a segment), each an entry:
    live queries are windows of a stream, and a window is nearer to a window
    of the same motion than to a whole clip with its start and end. A clip
    shorter than a segment stays whole. ``as_captured`` reads the clips' frames as they
    are (:func:`mocaprec.engine.clip.clip_features`).
    """
    scheme = scheme or PartitionScheme()
    dtw = dtw or DtwSettings()
    if segment is not None and not segment > 0:
        raise ValueError(f"segment must be > 0 seconds, got {segment}")
    hop = segment_hop or (segment / 2 if segment else None)
    if hop is not None and not hop > 0:
        raise ValueError(f"segment_hop must be > 0 seconds, got {hop}")
    items = _checked_items(items)
    infos, seqs, moves = [], [], []
    for path, label, group in wrap(items):
        try:
            clip = load_clip(path, scheme, as_captured=as_captured)
        except MocapError as exc:
            if on_error is None:
                raise
            on_error(path, exc)
            continue
        for info, sequences in clip_entries(
            clip.codes, clip.body.fps, clip_id(path), str(path), label, segment, hop, clip.scheme
        ):
            infos.append(replace(info, group=group) if group else info)
            seqs.append(sequences)
            moves.append(clip_motion(clip, info.start, info.start + info.frames))
    if not infos:
        raise LibraryError("no clip could be loaded: the library would be empty")
    elements, offsets = pack(seqs)
    build = {"segment": segment, "segment_hop": hop, "as_captured": as_captured,
             "no_train": False, "train": None}  # fmt: skip
    return Library(ClipTable.of(_unique_ids(infos)), scheme, dtw, elements, offsets,
                   build=build, motion=MotionTable.of(moves))  # fmt: skip


def _checked_items(items: Iterable[tuple]) -> list[tuple[Path, str, str]]:
    """``(path, label, group)`` of each item, its label and group checked before any clip is
    read: the user's to fix."""
    items = [(item[0], item[1], item[2] if len(item) > 2 else "") for item in items]
    for path, label, group in items:
        check_label(label, str(path))
        if not isinstance(group, str) or len(group) > MAX_LABEL or not group.isprintable():
            raise LibraryError(
                f"{path}: the group {printable(group)!s} must be printable text of at most "
                f"{MAX_LABEL} characters"
            )
    return items


def _unique_ids(infos: list[ClipInfo]) -> list[ClipInfo]:
    """The same file name in two folders: those clips' ids made unique by the folder."""
    ids = Counter(c.id for c in infos)
    if max(ids.values()) == 1:
        return infos
    return [
        replace(c, id=f"{Path(c.source).parent.name}/{c.id}") if ids[c.id] > 1 else c for c in infos
    ]


def merged(first: Library, more: Library) -> Library:
    """The clips of ``first`` then those of ``more`` in one library (no model; ``first``'s
    build). Both must share the scheme and DTW settings, and no clip id."""
    if first.scheme != more.scheme or first.dtw != more.dtw:
        raise ValueError("libraries of different schemes or DTW settings cannot be merged")
    ids = set(first.clips.ids())
    again = [c for c in more.clips.ids() if c in ids]
    if again:
        raise LibraryError(f"clips already in the library: {', '.join(again[:5])}")
    elements = tuple(
        np.concatenate([a, b]) for a, b in zip(first.elements, more.elements, strict=True)
    )
    offsets = np.concatenate([first.offsets, more.offsets[:, 1:] + first.offsets[:, -1:]], axis=1)
    both = first.motion is not None and more.motion is not None
    motion = first.motion + more.motion if both else None  # type: ignore[operator]
    return Library(first.clips + more.clips, first.scheme, first.dtw, elements, offsets,
                   build=first.build, motion=motion)  # fmt: skip


# --- labels ---------------------------------------------------------------------------------

BVH_SUFFIXES = (".bvh", ".bvh.gz")


def find_clips(paths: Iterable[str | Path]) -> list[Path]:
    """BVH files among ``paths``: files as given, folders searched recursively (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(q for q in p.rglob("*") if q.name.lower().endswith(BVH_SUFFIXES)))
        elif p.exists():
            out.append(p)
        else:
            raise LibraryError(f"{p}: no such file or folder")
    return out


def labels_from_csv(csv_path: str | Path, column: str) -> dict[Path, str]:
    """``{resolved path: label}`` from a CSV with a ``path`` column (relative to the CSV's folder)."""
    csv_path = Path(csv_path)
    out: dict[Path, str] = {}
    try:
        # utf-8-sig: a spreadsheet's CSV often starts with a byte order mark
        with open(csv_path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            fields = reader.fieldnames or []
            if "path" not in fields or column not in fields:
                raise LibraryError(
                    f"{csv_path}: expected columns 'path' and {column!r}, found {fields}"
                )
            for row in reader:
                where = f"{csv_path}:{reader.line_num}"
                path, label = (row["path"] or "").strip(), (row[column] or "").strip()
                if not path or not label:
                    raise LibraryError(
                        f"{where}: expected a path and a {column!r}, found {printable(row, 200)}"
                    )
                check_label(label, where)
                key = (csv_path.parent / path).resolve()
                if out.get(key, label) != label:
                    raise LibraryError(
                        f"{where}: {path} listed again, as {label!r} after {out[key]!r}"
                    )
                out[key] = label
    except OSError as exc:
        raise LibraryError(f"{csv_path}: cannot read the labels: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise LibraryError(
            f"{csv_path}: not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from exc
    return out


def label_from_json(path: Path) -> str:
    """Bandai sidecar: ``<clip>.json`` ``{"content": i}`` indexing ``content_label.txt`` beside it
    (whose names carry the dataset as a prefix, ``dataset-2_walk``: the label is ``walk``)."""
    sidecar = path.with_name(clip_id(path) + ".json")
    names = path.parent / "content_label.txt"
    try:
        index = int(json.loads(sidecar.read_text())["content"])
        labels = [ln.strip() for ln in names.read_text().splitlines() if ln.strip()]
        if not 0 <= index < len(labels):  # a negative index would name another content
            raise IndexError(f"content {index} is not one of the {len(labels)} in {names.name}")
        return re.sub(r"^dataset-\d+_", "", labels[index])
    except (OSError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise LibraryError(f"{sidecar}: no content label ({exc})") from exc


NAME_PATTERN = r"^(?:dataset-\d+_)?(?P<label>[^_]+)"


def label_from_name(path: Path, pattern: str = NAME_PATTERN) -> str:
    """Label from the file name: the ``label`` group of ``pattern`` (default: the part before '_')."""
    try:
        m = re.search(pattern, clip_id(path))
    except re.error as exc:
        raise ValueError(
            f"the name pattern {pattern!r} is not a regular expression: {exc}"
        ) from None
    if not m:
        raise LibraryError(f"{path}: the name does not match {pattern!r}")
    label = m.group("label") if "label" in m.groupdict() else m.group(0)
    if not label:
        raise LibraryError(f"{path}: {pattern!r} matches the name but gives an empty label")
    return label


# --- the file -------------------------------------------------------------------------------


def save_library(library: Library, path: str | Path) -> Path:
    """Write atomically: a temp file in the same folder, flushed, then renamed over ``path``."""
    arrays = {**library.packed().arrays(), **library.clips.columns()}
    if library.motion is not None:
        arrays |= library.motion.arrays()
    return write_atomically(
        path, lambda fh: write_arrays(fh, library.header(), arrays), "the library", LibraryError
    )


def _check_offsets(offsets: np.ndarray, n: int) -> None:
    if offsets.shape != (N_MODEL, n + 1) or offsets.dtype.kind not in "iu":
        raise ValueError(
            f"offsets are {offsets.dtype} of shape {offsets.shape}, expected integers of "
            f"shape ({N_MODEL}, {n + 1})"
        )
    for j in range(N_MODEL):
        if offsets[j, 0] != 0 or np.any(np.diff(offsets[j]) < 0):
            raise ValueError(f"offsets of joint {j} do not rise from 0")


def _read_file(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The library file's header and arrays: version 3 mapped, version 2 (an .npz) read."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
        if is_array_file(head) or head[:2] != b"PK":
            try:
                return read_arrays(path)
            except ArrayFileError as exc:
                if not is_array_file(head):
                    raise LibraryError(
                        f"{path}: not a mocaprec library (a library is a mocaprec array file "
                        "or, before version 3, an .npz archive; this file is neither)"
                    ) from None
                raise LibraryError(f"{path}: the library file is {exc}") from None
            except RecursionError:
                raise LibraryError(f"{path}: corrupt library header: nested too deeply") from None
        arrays = _read_npz(path)
    except OSError as exc:
        raise LibraryError(f"{path}: cannot read the library: {exc.strerror or exc}") from exc
    return _npz_header(path, arrays), arrays


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    """A version 2 library's arrays, read without pickle."""
    raw = path.read_bytes()
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (
        zipfile.BadZipFile,
        zlib.error,
        EOFError,
        OSError,
        ValueError,
        NotImplementedError,
    ) as exc:
        raise LibraryError(f"{path}: the library file is truncated or corrupt: {exc}") from exc


def _npz_header(path: Path, arrays: dict[str, np.ndarray]) -> dict:
    if "header" not in arrays:
        raise LibraryError(f"{path}: corrupt library: no header")
    try:
        header = json.loads(arrays["header"].tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LibraryError(f"{path}: corrupt library header: {exc}") from exc
    except RecursionError:
        raise LibraryError(f"{path}: corrupt library header: nested too deeply") from None
    if not isinstance(header, dict):
        raise LibraryError(
            f"{path}: corrupt library header: a JSON {type(header).__name__}, not an object"
        )
    return header


def _check_version(path: Path, header: dict) -> int:
    """The header's version, checked to be one this mocaprec reads (2 or 3)."""
    if header.get("format") != FORMAT:
        raise LibraryError(f"{path}: not a mocaprec library (format {header.get('format')!r})")
    version = header.get("version")
    if not isinstance(version, int) or version > VERSION:
        raise LibraryError(
            f"{path}: library format version {version} is newer than this mocaprec reads ({VERSION}); "
            "upgrade mocaprec or rebuild the library"
        )
    if version < 2:
        raise LibraryError(
            f"{path}: library format version {version} was written by an older mocaprec, whose root "
            f"codes differ (no right turns); rebuild it with `mocaprec library build` (version {VERSION})"
        )
    return version


def _v2_contents(arrays: dict[str, np.ndarray], header: dict) -> tuple:
    """Clips, elements and offsets of a version 2 file (an .npz of float64 elements and the
    clips in its JSON): as version 3 holds them, the durations rounded to float32."""
    clips = ClipTable.of(ClipInfo(**c) for c in header["clips"])
    offsets = arrays["offsets"]
    _check_offsets(offsets, len(clips))
    elements = []
    for j in range(N_MODEL):
        e = arrays[f"elements_{j:02d}"]
        if e.ndim != 2 or e.shape[1] != N_FEATURES or offsets[j, -1] != e.shape[0]:
            raise ValueError(
                f"elements_{j:02d} has shape {e.shape}, offsets say {offsets[j, -1]} rows"
            )
        bits = e[:, :4]
        if e.dtype != np.float64 or not (
            ((bits == 0.0) | (bits == 1.0)).all() and np.isfinite(e[:, 4]).all()
        ):
            raise ValueError(
                f"elements_{j:02d} holds values that are not keyspace elements "
                "(float64: four bits of 0 or 1, a finite log duration)"
            )
        elements.append(e.astype(np.float32))
    return clips, tuple(elements), offsets


def load_library(path: str | Path) -> Library:
    """Read a library; :class:`LibraryError` says whether it is missing, truncated, corrupt or newer.

    A version 3 file's clip columns and packed elements stay mapped from the file (the
    indexed search reads its candidates' there); the joint-major elements are unpacked the
    first time another search needs them (:class:`mocaprec.engine.packed.Unpacked`)."""
    path = Path(path)
    try:
        before = LibraryFile.stamp(path)
    except OSError:
        before = None  # _read_file says why
    header, arrays = _read_file(path)
    version = _check_version(path, header)
    elements: Sequence[np.ndarray]
    try:
        if version == 2:
            clips, elements, offsets = _v2_contents(arrays, header)
        else:
            n = header["clips"]
            if isinstance(n, bool) or not isinstance(n, int) or n < 0:
                raise ValueError(f"clips is {n!r}, not a count")
            packed = Packed.checked(arrays, n)
            offsets = packed.offsets()
            elements = Unpacked(packed, offsets)
            clips = ClipTable.from_columns(arrays, n)
        scheme = PartitionScheme.from_dict(header["scheme"])
        dtw = DtwSettings.from_dict(header["dtw"])
        model = TreeModel.from_dict(header["model"]) if header.get("model") else None
        build = header.get("build")
        if build is not None and not isinstance(build, dict):
            raise ValueError(f"build is a JSON {type(build).__name__}, not an object")
    except (KeyError, TypeError, ValueError) as exc:
        raise LibraryError(f"{path}: corrupt library: {exc}") from exc
    except RecursionError:
        raise LibraryError(f"{path}: corrupt library: its tree is nested too deeply") from None
    library = Library(clips, scheme, dtw, elements, offsets.astype(np.int64), model, build,
                      _motion_of(path, header, arrays, len(clips)) if version >= 4 else None)  # fmt: skip
    if version >= 3:
        library.cache["packed"] = packed  # mapped from the file: the indexed search reads it
        if before is not None and before.current():  # not rewritten while it was read
            library.cache["file"] = before
    return library


def _motion_of(
    path: Path, header: dict, arrays: dict[str, np.ndarray], n: int
) -> MotionTable | None:
    """The file's motion features, checked (:meth:`MotionTable.checked`); None where the
    file has none (before version 4) or has them made otherwise than this mocaprec makes
    them (its queries' would not compare): :func:`motion_hint` says to rebuild."""
    said = header.get("motion")
    if said is None or said != MOTION_HEADER:
        return None
    try:
        return MotionTable.checked(arrays, n)
    except (KeyError, ValueError) as exc:
        raise LibraryError(f"{path}: corrupt library: {exc}") from None


# --- diagnostics: what a library's user should know of it ---------------------------------


MOTION_MISSING = (
    "this library has no motion features (written before library format 4): its nearest "
    "clips are the space codes' alone, coarser on new performers; rebuild it with "
    "`mocaprec library build` to have them re-ranked by the joints' trajectories"
)


def motion_hint(library: Library) -> str | None:
    """Where a library has no motion features (written before version 4, or with other
    settings of them), that its nearest clips are the codes' alone and how to fix it."""
    return MOTION_MISSING if library.motion is None else None


def heading_hint(scheme: PartitionScheme | dict) -> str | None:
    """A note when a library's scheme takes an older heading: single frames (built before
    ``root_turn_smooth``, or with it 0) or the hips alone (built before ``root_heading``):
    its codes, and so the live codes, are so."""
    if isinstance(scheme, PartitionScheme):
        scheme = scheme.to_dict()
    if not scheme.get("root_turn_smooth"):
        return (
            "built with single-frame headings, so its codes and a query's are too (a jittery "
            "capture reads as turning); rebuild it to average them"
        )
    if scheme.get("root_heading", "hips") == "hips":
        return (
            "built with headings from the hips alone, so its codes and a query's are too (a "
            "jittery capture turns more); rebuild it to take the shoulders too"
        )
    return None


def window_hint(library: Library, window: float, *, longer: bool = True) -> str | None:
    """A note when the library's clips are too long, or too short, for windows of ``window``
    seconds to match: the DTW's steps let a sequence span at most about twice its own
    length of the other. Both sides are named; ``longer=False`` leaves out windows longer
    than the clips (``query`` notes that beside each result already)."""
    seconds = np.sort(library.clips.seconds)
    median = float(seconds[len(seconds) // 2])
    if longer and window > 2 * median:
        cut = (library.build or {}).get("segment")
        built = f"{cut:g}-s segments" if cut else f"clips of {median:.1f} s (median)"
        return (
            f"its {built} are less than half as long as the {window:g} s windows, which "
            f"seldom match them (a sequence spans at most about twice its own length of the "
            f"other): query windows of about {median:.1f} s (serve --window, query --windows), "
            f"or build the library of {window:g}-s segments"
        )
    if median <= 2 * window:
        return None
    return (
        f"its clips last {median:.1f} s (median), more than twice the {window:g} s windows, "
        f"which seldom match them (a sequence spans at most about twice its own length of "
        f"the other); for queries of such windows (serve, query --windows) build it of "
        f"windows: mocaprec library build ... --segment {window:g}"
    )
