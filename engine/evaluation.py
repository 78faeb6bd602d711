"""Querying files and scoring a library on takes whose labels you know: what
``mocaprec query`` and ``mocaprec eval`` compute, as documents (their stable JSON,
described at the top of :mod:`mocaprec.cli.query` and :mod:`mocaprec.cli.evaluate`).

:func:`query_documents` queries a file whole, or window by window as the live service
would (:func:`mocaprec.engine.windows.window_ranges`); :func:`evaluate` scores the labels
of many files against their true labels (an :class:`Evaluation`).
"""

from __future__ import annotations

import math
import statistics
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mocaprec.engine.clip import ClipFeatures, clip_features, load_clip
from mocaprec.engine.errors import LibraryError, MocapError
from mocaprec.engine.library import Library, clip_id, clip_motion, clip_sequences
from mocaprec.engine.retrieval import UNKNOWN, QueryResult, default_mode, query
from mocaprec.engine.samples import resolve
from mocaprec.engine.scores import confusion, precision_recall
from mocaprec.engine.semantics import hand_rises, query_rule
from mocaprec.engine.shifts import shift_clip, shifted_label
from mocaprec.engine.windows import WINDOW_HOP, window_ranges


def _query_clip(
    lib, file: str, start: float | None, end: float | None, as_captured: bool, shift=None
):
    """The clip of a query file (under ``shift``) and the frames ``first..last`` (None: to
    the end) to query."""
    for name, value in (("--start", start), ("--end", end)):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{file}: {name} must be a time >= 0 s, got {value}")
    if start is not None and end is not None and end <= start:
        raise ValueError(f"{file}: --end must come after --start")
    clip = load_clip(resolve(file), lib.scheme, as_captured=as_captured)
    if shift is not None:
        motion = shift_clip(clip, shift, seed=zlib.crc32(str(file).encode()))
        clip = clip_features(motion, lib.scheme, as_captured=as_captured)
    fps = clip.body.fps
    first = 0 if start is None else round(start * fps)
    last = None if end is None else round(end * fps)
    if last is not None and last <= first:
        raise ValueError(
            f"{file}: the window {start or 0:g}-{end:g} s holds no frame at {fps:g} fps"
        )
    if clip.motion.n_frames == 0:
        raise ValueError(f"{file}: the clip has no frames to query with")
    if first >= clip.motion.n_frames:
        raise ValueError(
            f"{file}: --start {start} s is past the end of the clip ({clip.motion.duration:.2f} s)"
        )
    return clip, first, last


def query_frames(
    lib: Library,
    clip: ClipFeatures,
    start: int = 0,
    end: int | None = None,
    *,
    top: int = 5,
    mode: str | None = None,
) -> QueryResult:
    """The nearest clips of frames ``start..end`` of a clip and their label, as the live
    service queries a window of the same frames: the codes' search, the motion stage, the
    rules' label over the vote (:func:`mocaprec.engine.retrieval.query` given all it takes)."""
    fps = clip.body.fps
    rule = query_rule(clip.codes[start:end], fps, clip.keyspaces.min_frames)
    rise = hand_rises(clip.model_positions[start:end], clip.body.up, clip.body.scale)
    return query(lib, clip_sequences(clip, start, end), top=top, mode=mode or default_mode(lib),
                 rule=rule, hand_rises=rise, motion=clip_motion(clip, start, end))  # fmt: skip


def _frames_document(
    lib, clip, file: str, first: int, last: int | None, top: int, mode: str, window: bool
) -> dict:
    """The query document of frames ``first..last`` of a clip (``window``: say which)."""
    fps = clip.body.fps
    result = query_frames(lib, clip, first, last, top=top, mode=mode)
    rule = result.stats.rule
    end = min(last or clip.motion.n_frames, clip.motion.n_frames)
    doc = {
        "query": str(file),
        "label": result.label,
        "confidence": result.confidence,
        "knn_label": result.stats.knn_label,
        "rule": rule,
        "mode": mode,
        "window": [first / fps, end / fps] if window else None,
        "matches": [
            {"clip": m.id, "label": m.label, "distance": m.distance}
            | ({"code_distance": m.code_distance} if m.code_distance is not None else {})
            | lib.where(m.clip)
            | {"joints": m.joints}
            for m in result.matches
        ],
        "stats": result.stats.to_dict(),
        "sides_swapped": clip.sides_swapped,
        "in_place": clip.in_place,
    }
    seconds = (end - first) / fps
    longest = max((c.frames / c.fps for c in lib.clips), default=0.0)
    if longest and seconds > LONGER * longest:
        # a sequence spans at most 2n − 1 elements of the other (mocaprec.engine.dtw): no clip is near
        doc["note"] = (
            f"the query is {seconds:.1f} s, the library's clips at most {longest:.1f} s: the DTW "
            f"does not match sequences much longer than each other, so the nearest clips say "
            f"little; query windows of about their length (--windows, or --start/--end), or "
            f"replay the file into `mocaprec serve`, which queries the last seconds as they come"
        )
    return doc


def positive_seconds(name: str, value: float) -> None:
    """Refuse a number of seconds that is not finite and > 0, naming the option."""
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be > 0 seconds, got {value}")


def query_documents(
    lib,
    file: str,
    top: int,
    mode: str,
    start: float | None,
    end: float | None,
    as_captured: bool = False,
    windows: float | None = None,
    hop: float = WINDOW_HOP,
    shift: str | None = None,
) -> tuple[ClipFeatures, list[dict]]:
    """The clip, and its query documents: one of frames ``start..end`` (the whole clip
    without them), or with ``windows`` one per window of that many seconds every ``hop``
    seconds of those frames, the windows the live service would query (:func:`window_ranges`).
    ``shift``: the clip under a synthetic shift first (:func:`mocaprec.engine.shifts.shift_clip`)."""
    if windows is not None:
        positive_seconds("--windows", windows)
        positive_seconds("--hop", hop)
    clip, first, last = _query_clip(lib, file, start, end, as_captured, shift)
    if windows is None:
        window = start is not None or end is not None
        return clip, [_frames_document(lib, clip, file, first, last, top, mode, window)]
    last = min(last or clip.motion.n_frames, clip.motion.n_frames)
    ranges = window_ranges(last - first, clip.body.fps, windows, hop)
    docs = [
        _frames_document(lib, clip, file, first + a, first + b, top, mode, True) for a, b in ranges
    ]
    return clip, docs


#: a query this many times longer than the library's longest clip gets a note
LONGER = 2.0


def _in_library(lib) -> tuple[set[Path], set[str]]:
    """The library clips' files: resolved paths, and names (a path written relative to
    another folder does not resolve here; a name says the same take as well)."""
    paths, names = set(), set()
    for c in lib.clips:
        paths.add(Path(c.source).resolve())
        names.add(clip_id(c.source))
    return paths, names


@dataclass(frozen=True)
class Evaluation:
    """How a library labelled takes whose labels are known; :meth:`to_dict` is the JSON
    of ``mocaprec eval --json`` (described at the top of :mod:`mocaprec.cli.evaluate`)."""

    library: str
    mode: str
    top: int
    windows: dict | None  #: ``{"seconds", "hop"}`` of window-by-window queries
    shift: str | None
    files: int
    queries: int  #: of labels the library knows
    accuracy: float
    vote_accuracy: float  #: the nearest clips' vote alone, without the rules
    labels: dict  #: per label: precision, recall, support
    vote: dict
    rules: dict  #: the rules alone, on the labels they have an activity for
    groups: dict | None
    confusion: dict
    unknown_to_library: dict  #: queries of labels the library lacks, and how many said unknown
    skipped: list[str]  #: query files that are clips of the library
    unreadable: list[dict]
    too_long: int  #: queries far longer than the library's clips
    wrong: list[dict]  #: which take (and window) was taken for what
    relabelled: dict[str, str]
    ms_per_query: dict

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class _Tally:
    """The documents' labels against the truth, gathered query by query."""

    known: set[str]
    groups: dict[Path, str] | None
    truth: list[str] = field(default_factory=list)
    said: list[str] = field(default_factory=list)
    vote: list[str] = field(default_factory=list)
    rules: list[str] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    grouped: dict[str, list[tuple[bool, bool]]] = field(default_factory=dict)
    other_truth: list[str] = field(default_factory=list)
    other_said: list[str] = field(default_factory=list)
    wrong: list[dict] = field(default_factory=list)
    too_long: int = 0

    def add(self, path: Path, label: str, doc: dict) -> None:
        self.seconds.append(doc["stats"]["seconds"])
        self.too_long += "note" in doc
        if label not in self.known:
            self.other_truth.append(label)
            self.other_said.append(doc["label"])
            return
        self.truth.append(label)
        self.said.append(doc["label"])
        self.vote.append(doc["knn_label"])
        self.rules.append(doc["rule"])
        if doc["label"] != label:
            near = doc["matches"][0] if doc["matches"] else None
            self.wrong.append({
                "file": str(path), "window": doc["window"], "label": label,
                "said": doc["label"], "vote": doc["knn_label"], "rule": doc["rule"],
                "nearest": None if near is None else
                {k: near[k] for k in ("clip", "label", "distance")},
            })  # fmt: skip
        if self.groups is not None:
            group = self.groups.get(Path(path).resolve(), "?")
            self.grouped.setdefault(group, []).append(
                (doc["label"] == label, doc["knn_label"] == label)
            )

    def by_group(self) -> dict | None:
        if self.groups is None:
            return None
        return {
            g: {
                "queries": len(rows),
                "accuracy": sum(a for a, _ in rows) / len(rows),
                "vote_accuracy": sum(v for _, v in rows) / len(rows),
            }
            for g, rows in sorted(self.grouped.items())
        }

    def by_rules(self, activity: dict[str, str]) -> dict:
        """The rules alone, on the queries of a label the rules have an activity for."""
        ruled = [
            (activity[t], r) for t, r in zip(self.truth, self.rules, strict=True) if t in activity
        ]
        scores = precision_recall([t for t, _ in ruled], [r for _, r in ruled])
        scores.pop("_accuracy")
        return scores

    def ms_per_query(self) -> dict:
        ms = sorted(1000 * s for s in self.seconds)
        return {"median": statistics.median(ms), "p90": ms[min(len(ms) - 1, int(0.9 * len(ms)))]}


def _to_query(
    lib, library: str, items: list[tuple[Path, str]], relabel: dict[str, str], shift: str | None
) -> tuple[list[tuple[Path, str]], list[str]]:
    """The items to query with their (relabelled, shifted) labels, and the files skipped
    because they are clips of the library."""
    paths, names = _in_library(lib)
    inside = [Path(p).resolve() in paths or clip_id(p) in names for p, _ in items]
    skipped = [str(p) for (p, _), i in zip(items, inside, strict=True) if i]
    todo = [(p, relabel.get(t, t)) for (p, t), i in zip(items, inside, strict=True) if not i]
    if shift is not None:
        todo = [(p, shifted_label(t, shift)) for p, t in todo]
    if not todo:
        raise LibraryError(
            f"every one of the {len(items)} query files is a clip of {library}: "
            "evaluate with takes the library was not built from"
        )
    return todo, skipped


def evaluate(
    lib,
    library: str,
    items: list[tuple[Path, str]],
    *,
    top: int = 5,
    mode: str | None = None,
    windows: float | None = None,
    hop: float = WINDOW_HOP,
    as_captured: bool = False,
    relabel: dict[str, str] | None = None,
    groups: dict[Path, str] | None = None,
    shift: str | None = None,
    wrap=iter,
) -> Evaluation:
    """Query ``items`` (path, true label) against ``lib`` and score the labels (see the module);
    ``shift``: each query under that synthetic shift (:mod:`mocaprec.engine.shifts`), its label with it.
    A take that cannot be read is listed in ``unreadable`` and the rest go on."""
    mode = mode or default_mode(lib)
    relabel = relabel or {}
    todo, skipped = _to_query(lib, library, items, relabel, shift)
    tally = _Tally(set(lib.labels), groups)
    unreadable = []
    for path, label in wrap(todo):
        try:
            _, docs = query_documents(
                lib, str(path), top, mode, None, None, as_captured, windows, hop, shift
            )
        except (MocapError, ValueError) as exc:  # one broken take does not end the evaluation
            unreadable.append({"file": str(path), "error": str(exc)})
            continue
        for doc in docs:
            tally.add(path, label, doc)
    if len(unreadable) == len(todo):
        raise MocapError(
            f"none of the {len(todo)} query files could be queried: {unreadable[0]['error']}"
        )
    labels = precision_recall(tally.truth, tally.said)
    votes = precision_recall(tally.truth, tally.vote)
    return Evaluation(
        library=library,
        mode=mode,
        top=top,
        windows=None if windows is None else {"seconds": windows, "hop": hop},
        shift=shift,
        files=len(todo) - len(unreadable),
        queries=len(tally.truth),
        accuracy=labels.pop("_accuracy"),
        vote_accuracy=votes.pop("_accuracy"),
        labels=labels,
        vote=votes,
        rules=tally.by_rules(lib.rule_labels),
        groups=tally.by_group(),
        confusion=confusion(tally.truth, tally.said),
        unknown_to_library={
            "queries": len(tally.other_truth),
            "said_unknown": tally.other_said.count(UNKNOWN),
            "confusion": confusion(tally.other_truth, tally.other_said),
        },
        skipped=skipped,
        unreadable=unreadable,
        too_long=tally.too_long,
        wrong=tally.wrong,
        relabelled=relabel,
        ms_per_query=tally.ms_per_query(),
    )
