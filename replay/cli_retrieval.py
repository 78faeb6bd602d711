"""``mocaprec library build|info|curve``, ``mocaprec query`` and ``mocaprec label``.

JSON (stable; keys may be added, never renamed or removed):

``query --json``, one object per line per query file (with ``--windows``, one per window in
time order, each the object ``--start``/``--end`` of that window gives)::

    {"query": path, "label": str, "confidence": float, "mode": str,
     "knn_label": str (the nearest clips' vote), "rule": str (the semantic rules'
     label of the same frames; an activity there overrules knn_label to give label),
     "window": [start s, end s] | null,
     "matches": [{"clip", "label", "distance", "source", "start" (s: where the clip or
                  segment starts in its source), "joints": {joint: D}}]
     (D null where it is ∞: no alignment within the boundary threshold),
     "stats": {"candidates", "dtw_cells", "seconds", "joint_distances", "kernel_calls",
               "admitted" / "skipped_at_level" / "walk_cells" / "node_tests" /
               "node_tests_by_bound" (cascade; walk_cells: the dtw_cells of its tree's
               node tests and of the upper bounds of the clips it admits; by_bound: the
               tests decided without a DTW), "pruned_by_lower_bound" (exact),
               "rule_matches": [{"clip", "label", "distance"}] (the nearest clips of the rules'
               activity, when none of the matches is one and the rules overrule),
               "lacks": "raised hand" | "forward motion" (what the nearest clips' activity
               needs and the query has not: no hand above its shoulder, the root never
               moving forward; label "unknown"),
               "no_keyspaces": true (a window shorter than ε: no matches)},
     "sides_swapped": bool, "in_place": bool (how the file was read: see ``inspect``),
     "note": str (only for a query more than twice as long as the library's longest
     clip: why its nearest clips say little, and what to do)}

``label --json``::

    {"file", "label" (whole clip), "timeline": [{"t": s, "label", "confidence"}],
     "sides_swapped": bool, "in_place": bool (how the file was read: see ``inspect``)}

``library info --json``::

    {"file", "clips", "labels": {label: count}, "rule_labels": {label: rule activity},
     "elements": {joint: count}, "bytes", "build": {"segment", "segment_hop", "as_captured",
     "no_train", "train": {TrainSettings}} | null (how it was built: what ``library add`` repeats),
     "scheme", "dtw", "model": {"taus", "weights", "reject", "pairs", "tree", "order", "nodes", "depth"} | null}
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import sys
import zlib
from collections import Counter
from dataclasses import asdict, replace
from pathlib import Path

from engine.clip import ClipFeatures, clip_features, load_clip
from engine.errors import LibraryError, MocapError
from engine.features import PartitionScheme
from engine.library import (
    build_library,
    clip_id,
    clip_sequences,
    find_clips,
    label_from_json,
    label_from_name,
    labels_from_csv,
    load_library,
    merged,
    save_library,
    window_ranges,
)
from engine.progress import progress
from engine.retrieval import MODES, default_mode, query
from engine.samples import resolve
from engine.semantics import RuleSettings, clip_label, hand_rises, label_timeline, query_rule
from engine.shifts import shift_clip
from engine.skeleton import MODEL_JOINTS
from engine.training import TrainSettings, learning_curve, train, untrainable
from engine.tree import depth_order, format_tree, tree_size
from replay.cli import as_captured, json_line, top_option
from stream.session import SessionSettings

#: the windows of ``query --windows``: the live service's, read from its settings' defaults
WINDOW_SECONDS = SessionSettings.window
WINDOW_HOP = SessionSettings.hop


def labelled_files(args: argparse.Namespace) -> list[tuple[Path, str]]:
    """The BVH files under ``args.paths`` with their labels, as :func:`label_options` asks."""
    files = find_clips(resolve(p) for p in args.paths)
    if not files:
        raise LibraryError(f"no .bvh or .bvh.gz files in {', '.join(args.paths)}")
    if args.labels:
        table = labels_from_csv(args.labels, args.label_column)
        out = []
        for f in files:
            label = table.get(f.resolve())
            if label is None:
                raise LibraryError(f"{f}: not listed in {args.labels}")
            out.append((f, label))
        return out
    if args.label_from == "json":
        return [(f, label_from_json(f)) for f in files]
    return [(f, label_from_name(f, args.name_pattern)) for f in files]


@contextlib.contextmanager
def _gathered(logger: logging.Logger):
    """The logger's records while the block runs, kept instead of printed (one line per
    clip would break the progress bar; the build sums them up)."""
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    logger.addHandler(handler)
    before, logger.propagate = logger.propagate, False
    try:
        yield records
    finally:
        logger.removeHandler(handler)
        logger.propagate = before


def _writable(output: str | Path) -> None:
    """Refuse a library path that cannot be written, before the clips are read, not after."""
    path = Path(output)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise LibraryError(f"{output}: cannot write the library: no folder {folder}")
    if path.is_dir():
        raise LibraryError(f"{output}: cannot write the library: a folder of that name is there")
    if not os.access(folder, os.W_OK):
        raise LibraryError(f"{output}: cannot write the library: the folder {folder} is read-only")


def _cmd_build(args: argparse.Namespace) -> int:
    _writable(args.output)
    items = labelled_files(args)
    skipped: list[str] = []
    with _gathered(logging.getLogger("mocaprec.clip")) as adjusted:
        lib = build_library(
            items,
            wrap=lambda xs: progress(xs, label="clips  "),
            on_error=lambda path, exc: skipped.append(str(exc)),
            segment=args.segment,
            segment_hop=args.segment_hop,
            as_captured=args.as_captured,
        )
    uniform = args.uniform_mix if args.uniform_mix is not None else (0.5 if args.segment else 0.0)
    settings = TrainSettings(pairs=args.pairs, max_depth=args.max_depth, uniform_mix=uniform)
    # kept even when no tree can be learned yet: `library add` may make it learnable
    lib = replace(lib, build={**lib.build, "no_train": args.no_train, "train": asdict(settings)})
    lib, reason = _trained(lib, settings)
    save_library(lib, args.output)
    _built_summary(args.output, lib, reason, skipped, adjusted)
    return 0


def _trained(lib, settings: TrainSettings):
    """(the library with its tree, None), or (as it is, why no tree was learned)."""
    reason = "--no-train" if lib.build and lib.build["no_train"] else untrainable(lib)
    return (lib, reason) if reason else (train(lib, settings), None)


def _built_summary(output: str, lib, reason: str | None, skipped: list, adjusted: list) -> None:
    for line in skipped:
        print(f"skipped: {line}")
    for what, key in (("read with left and right exchanged (knees bent backwards)", "knees"),
                      ("captured in place (given the root motion of their feet)", "in place")):  # fmt: skip
        files = [Path(str(r.args[0])).name for r in adjusted if key in r.getMessage()]
        if files:
            more = f" and {len(files) - 3} more" if len(files) > 3 else ""
            print(
                f"{len(files)} clips {what}: {', '.join(files[:3])}{more} (--as-captured: as they are)"
            )
    counts = Counter(lib.labels)
    print(
        f"{output}: {len(lib)} clips, {len(counts)} labels"
        + (", tree learned" if lib.model else f", no tree ({reason}): queries search exactly")
    )


def _as_built(library: str):
    """(the library, its TrainSettings, how its clips were cut) for add and remove."""
    lib = load_library(resolve(library, "library"))
    if lib.build is None:
        raise LibraryError(
            f"{library}: it does not say how it was built (written before libraries kept "
            "that): build it again with `mocaprec library build`, which keeps it"
        )
    b = lib.build
    try:
        settings = (
            TrainSettings(**b["train"])
            if b.get("train")
            else TrainSettings(uniform_mix=0.5 if b["segment"] else 0.0)
        )
        cut = {
            "segment": b["segment"],
            "segment_hop": b["segment_hop"],
            "as_captured": b["as_captured"],
        }
    except (KeyError, TypeError, ValueError) as exc:
        raise LibraryError(f"{library}: corrupt build settings: {exc}") from exc
    return lib, settings, cut


def _cmd_add(args: argparse.Namespace) -> int:
    lib, settings, cut = _as_built(args.library)
    output = args.output or args.library
    _writable(output)
    items = labelled_files(args)
    known = {clip_id(c.source) for c in lib.clips}
    fresh = [(p, label) for p, label in items if clip_id(p) not in known]
    if not fresh:
        raise LibraryError(f"every one of the {len(items)} files is in {args.library} already")
    skipped: list[str] = []
    with _gathered(logging.getLogger("mocaprec.clip")) as adjusted:
        more = build_library(
            fresh,
            lib.scheme,
            lib.dtw,
            wrap=lambda xs: progress(xs, label="clips  "),
            on_error=lambda path, exc: skipped.append(str(exc)),
            **cut,
        )
    both, reason = _trained(merged(lib, more), settings)
    save_library(both, output)
    if len(fresh) < len(items):
        n = len(items) - len(fresh)
        print(f"already in the library, not added: {n} file{'s' if n != 1 else ''}")
    _built_summary(output, both, reason, skipped, adjusted)
    return 0


def _cmd_remove(args: argparse.Namespace) -> int:
    lib, settings, _ = _as_built(args.library)
    output = args.output or args.library
    _writable(output)
    takes = {clip_id(t) for t in args.takes}
    labels = set(args.label or [])
    if not takes and not labels:
        raise ValueError("name the takes to remove (file names, paths or clip ids) or --label")
    found = {clip_id(c.source) for c in lib.clips} | {c.id for c in lib.clips}
    missing = sorted(takes - found) + sorted(labels - set(lib.labels))
    if missing:
        raise LibraryError(f"{args.library}: no such take or label: {', '.join(missing[:5])}")
    keep = [
        k
        for k, c in enumerate(lib.clips)
        if clip_id(c.source) not in takes and c.id not in takes and c.label not in labels
    ]
    if not keep:
        raise LibraryError(f"{args.library}: that would remove every clip")
    rest, reason = _trained(replace(lib.subset(keep), build=lib.build), settings)
    save_library(rest, output)
    print(f"removed {len(lib) - len(keep)} of {len(lib)} clips")
    _built_summary(output, rest, reason, [], [])
    return 0


def info_document(path: str) -> dict:
    lib = load_library(resolve(path, "library"))
    model = None
    if lib.model:
        m = lib.model
        nodes, depth = tree_size(m.tree)
        model = m.to_dict() | {"order": depth_order(m.tree), "nodes": nodes, "depth": depth}
    return {
        "file": str(path),
        "clips": len(lib),
        "labels": dict(sorted(Counter(lib.labels).items())),
        "rule_labels": dict(sorted(lib.rule_labels.items())),
        "elements": {j: int(lib.offsets[k, -1]) for k, j in enumerate(MODEL_JOINTS)},
        "bytes": resolve(path, "library").stat().st_size,
        "scheme": lib.scheme.to_dict(),
        "dtw": lib.dtw.to_dict(),
        "model": model,
        "build": lib.build,
    }


def build_line(build: dict | None) -> str:
    """How a library was built, in words (what `library add` repeats)."""
    if build is None:
        return "built before libraries kept how (`library add` needs it: build it again)"
    cut = (
        f"{build['segment']:g}-s segments every {build['segment_hop']:g} s"
        if build.get("segment")
        else "whole clips"
    )
    t = build.get("train")
    how = ""
    if t:
        levels = f"at most {t['max_depth']} levels" if t["max_depth"] else "no level limit"
        how = f", tree from {t['pairs']} pairs, {levels}, uniform mix {t['uniform_mix']:g}"
    return (
        f"built of {cut}"
        + (", as captured" if build.get("as_captured") else "")
        + (", no tree (--no-train)" if build.get("no_train") else how)
    )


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


def window_hint(library, window: float) -> str | None:
    """A note when the library's clips are too long for the live windows to match: the
    DTW's steps let a sequence span at most about twice its own length of the other."""
    seconds = sorted(c.frames / c.fps for c in library.clips)
    median = seconds[len(seconds) // 2]
    if median <= 2 * window:
        return None
    return (
        f"its clips last {median:.1f} s (median), more than twice the {window:g} s windows, "
        f"which seldom match them (a sequence spans at most about twice its own length of "
        f"the other); for queries of such windows (serve, query --windows) build it of "
        f"windows: mocaprec library build ... --segment {window:g}"
    )


def format_info(doc: dict) -> str:
    lines = [f"{doc['file']}: {doc['clips']} clips, {doc['bytes'] / 1024:.0f} KiB"]
    if hint := heading_hint(doc["scheme"]):
        lines.append(f"  {hint}")
    lines.append(f"  {build_line(doc['build'])}")
    for label, n in doc["labels"].items():
        rule = doc["rule_labels"].get(label)
        lines.append(f"  {label:<24} {n:>5}" + (f"   the rules: {rule}" if rule else ""))
    m = doc["model"]
    if m is None:
        lines.append(
            "no tree learned (the cascade needs one: two labels, one of them with clips of "
            "two files); queries search exactly"
        )
        return "\n".join(lines)
    lines.append(
        f"tree: {m['nodes']} nodes, {m['depth']} levels, from {m['pairs']} pairs; "
        f"query order {', '.join(m['order'])}; unknown beyond {m['reject']:.3f}"
    )
    lines.append("  τ and weight per joint: " + ", ".join(
        f"{j} {m['taus'][j]:.2f}/{m['weights'][j]:.2f}" for j in MODEL_JOINTS if m["weights"][j] > 0
    ))  # fmt: skip
    cal = m.get("calibration")
    lines.append(
        f"  confidence: calibrated on {cal['queries']} of its clips queried without their "
        f"source file's fold ({cal['accuracy']:.0%} right)"
        if cal
        else "  confidence: the vote share (built before calibration: rebuild it to calibrate)"
    )
    lines.append(format_tree(m["tree"], "  "))
    return "\n".join(lines)


def _cmd_info(args: argparse.Namespace) -> int:
    doc = info_document(args.library)
    if args.plot:
        if doc["model"] is None:
            raise LibraryError(f"{args.library}: no tree to draw")
        from replay.plots import plot_tree

        plot_tree(doc["model"]["tree"], args.plot)
    print(json_line(doc) if args.json else format_info(doc))
    return 0


def _cmd_curve(args: argparse.Namespace) -> int:
    lib = load_library(resolve(args.library, "library"))
    try:
        sizes = [int(s) for s in args.sizes.split(",")]
    except ValueError:
        raise ValueError(
            f"--sizes: expected whole numbers separated by commas, got {args.sizes!r}"
        ) from None
    rows = learning_curve(
        lib, sizes, repeats=args.repeats, settings=TrainSettings(max_depth=args.max_depth)
    )
    if args.plot:
        from replay.plots import plot_learning_curve

        plot_learning_curve(rows, args.plot)
    if args.json:
        print(json_line({"library": args.library, "curve": rows}))
    else:
        print(
            f"{'training pairs':>15} {'accuracy':>9} {'± std':>7}   (held-apart pairs: {rows[0]['test_pairs']})"
        )
        for r in rows:
            print(f"{r['train_pairs']:>15} {r['accuracy']:>9.3f} {r['std']:>7.3f}")
    return 0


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


def _frames_document(
    lib, clip, file: str, first: int, last: int | None, top: int, mode: str, window: bool
) -> dict:
    """The query document of frames ``first..last`` of a clip (``window``: say which)."""
    fps = clip.body.fps
    rule = query_rule(clip.codes[first:last], fps, clip.keyspaces.min_frames)
    rise = hand_rises(clip.model_positions[first:last], clip.body.up, clip.body.scale)
    result = query(
        lib, clip_sequences(clip, first, last), top=top, mode=mode, rule=rule, hand_rises=rise
    )
    end = min(last or clip.motion.n_frames, clip.motion.n_frames)
    doc = {
        "query": str(file),
        "label": result.label,
        "confidence": result.confidence,
        "knn_label": result.stats["knn_label"],
        "rule": rule,
        "mode": mode,
        "window": [first / fps, end / fps] if window else None,
        "matches": [
            {"clip": m.id, "label": m.label, "distance": m.distance}
            | lib.where(m.clip)
            | {"joints": m.joints}
            for m in result.matches
        ],
        "stats": result.stats,
        "sides_swapped": clip.sides_swapped,
        "in_place": clip.in_place,
    }
    seconds = (end - first) / fps
    longest = max((c.frames / c.fps for c in lib.clips), default=0.0)
    if longest and seconds > LONGER * longest:
        # a sequence spans at most 2n − 1 elements of the other (engine.dtw): no clip is near
        doc["note"] = (
            f"the query is {seconds:.1f} s, the library's clips at most {longest:.1f} s: the DTW "
            f"does not match sequences much longer than each other, so the nearest clips say "
            f"little; query windows of about their length (--windows, or --start/--end), or "
            f"replay the file into `mocaprec serve`, which queries the last seconds as they come"
        )
    return doc


def window_seconds(text: str) -> float:
    """--windows's optional value; a file name there gets a hint (it takes the next word)."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected seconds, got {text!r}: put --windows after the files, or give its "
            f"seconds (--windows {WINDOW_SECONDS:g})"
        ) from None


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
    ``shift``: the clip under a synthetic shift first (:func:`engine.shifts.shift_clip`)."""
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


def format_query(doc: dict) -> str:
    s = doc["stats"]
    lines = [
        f"{doc['query']}: {doc['label']} (confidence {doc['confidence']:.2f}) — {doc['mode']}, "
        f"{s['candidates']} candidates, {s['joint_distances']} joint distances, "
        f"{s['dtw_cells']:,} DTW cells, {1000 * s['seconds']:.1f} ms"
    ]
    if s.get("no_keyspaces"):
        lines.append("  no keyspaces: the window is shorter than the noise threshold ε")
    if "note" in doc:
        lines.append(f"  note: {doc['note']}")
    if "lacks" in s:
        lines.append(f"  no {s['lacks']} in it: nearest clips said {doc['knn_label']}")
    elif doc["label"] != doc["knn_label"]:
        lines.append(f"  the rules see {doc['rule']}: nearest clips said {doc['knn_label']}")
    if "rule_matches" in s:
        near = ", ".join(f"{m['clip']} {m['distance']:.4f}" for m in s["rule_matches"][:3])
        lines.append(f"  nearest clips of {doc['rule']}: {near}")
    if "skipped_at_level" in s:
        lines.append(
            f"  skipped at tree level: {s['skipped_at_level']}, admitted {s['admitted']}, "
            f"ranked {s['ranked']} ({s['ranking_dtws']} DTWs)"
        )
    for rank, m in enumerate(doc["matches"]):
        lines.append(f"  {rank}. {m['clip']:<44} {m['label']:<22} {m['distance']:.4f}")
    return "\n".join(lines)


def format_windows(docs: list[dict], seconds: float, hop: float) -> str:
    """A query file's windows (:func:`query_documents`), one line each."""
    first = docs[0]
    shares = Counter(d["label"] for d in docs).most_common()
    ms = 1000 * sum(d["stats"]["seconds"] for d in docs)
    span = first["window"][1] - first["window"][0]
    what = (
        f"{len(docs)} window{'s' if len(docs) > 1 else ''} of {seconds:g} s every {hop:g} s"
        if len(docs) > 1 or span >= seconds - 1e-9
        else f"shorter than a window of {seconds:g} s: one query of its {span:.2f} s"
    )
    lines = [
        f"{first['query']}: {what} ({first['mode']}, {ms:.1f} ms): "
        + ", ".join(f"{label} {n}" for label, n in shares)
    ]
    notes = {d["note"] for d in docs if "note" in d}
    lines += [f"  note: {n}" for n in sorted(notes)]
    lines.append(f"  {'from':>7} {'to':>7}  {'label':<22} {'conf':>5}  {'rules':<18} nearest clip")
    for d in docs:
        near = d["matches"][0] if d["matches"] else None
        nearest = f"{near['clip']} {near['distance']:.4f}" if near else "-"
        lines.append(
            f"  {d['window'][0]:7.2f} {d['window'][1]:7.2f}  {d['label']:<22} "
            f"{d['confidence']:5.2f}  {d['rule']:<18} {nearest}"
        )
    return "\n".join(lines)


def _cmd_query(args: argparse.Namespace) -> int:
    hop = window_hop(args)  # before the library is read or hinted at
    if args.plot and (args.windows is None or len(args.files) != 1):
        raise ValueError("--plot draws the windows of one file: give --windows and one file")
    lib = load_library(resolve(args.library, "library"))
    mode = args.mode or default_mode(lib)
    if args.mode is None and mode != "cascade":
        print(f"mocaprec: {args.library} has no learned tree: {mode} search", file=sys.stderr)
    if args.windows is not None and (hint := window_hint(lib, args.windows)):
        print(f"mocaprec: {args.library}: {hint}", file=sys.stderr)
    failed = 0
    for f in args.files:
        try:
            _query_file(lib, f, mode, hop, args)
        except (MocapError, ValueError) as exc:  # the other files are still queried
            if len(args.files) == 1:
                raise
            print(f"mocaprec: error: {exc}", file=sys.stderr)
            failed += 1
    if failed:
        print(
            f"mocaprec: {failed} of {len(args.files)} files could not be queried", file=sys.stderr
        )
    return 1 if failed else 0


def _query_file(lib, f: str, mode: str, hop: float, args: argparse.Namespace) -> None:
    """Print one file's answer (or its windows' answers) as ``query`` asks."""
    clip, docs = query_documents(
        lib, f, args.top, mode, args.start, args.end, args.as_captured, args.windows, hop
    )
    if args.windows is None:
        print(json_line(docs[0]) if args.json else format_query(docs[0]))
        return
    if args.json:
        for doc in docs:
            print(json_line(doc))
    else:
        print(format_windows(docs, args.windows, hop))
    if args.plot:
        from replay.plots import plot_windows

        fps = clip.body.fps
        rules = label_timeline(clip.codes, fps, clip.keyspaces.min_frames)
        plot_windows(docs, rules, clip.motion.n_frames / fps, args.plot)
        if not args.json:
            print(f"labels over time drawn in {args.plot}")


def _cmd_label(args: argparse.Namespace) -> int:
    clip = load_clip(resolve(args.file), as_captured=args.as_captured)
    rules = RuleSettings(window=args.window)
    fps, m = clip.body.fps, clip.keyspaces.min_frames
    timeline = label_timeline(clip.codes, fps, m, rules)
    doc = {
        "file": str(args.file),
        "label": clip_label(clip.codes, fps, m, rules),
        "timeline": [{"t": t, "label": lab, "confidence": c} for t, lab, c in timeline],
        "sides_swapped": clip.sides_swapped,
        "in_place": clip.in_place,
    }
    if args.json:
        print(json_line(doc))
    else:
        print(f"{doc['file']}: {doc['label']}")
        for row in doc["timeline"]:
            print(f"  {row['t']:7.2f} s  {row['label']:<18} {row['confidence']:.2f}")
    if args.plot:
        from replay.plots import plot_timeline

        title = f"{args.file}: the rules' labels over time (whole clip: {doc['label']})"
        plot_timeline([("rules", timeline)], clip.motion.n_frames / fps, title, args.plot)
        if not args.json:
            print(f"labels over time drawn in {args.plot}")
    return 0


def window_options(p: argparse.ArgumentParser, what: str) -> None:
    """--windows [S] and --hop S (:func:`window_hop` reads them)."""
    p.add_argument("--windows", type=window_seconds, nargs="?", const=WINDOW_SECONDS, metavar="S",
                   help=f"query windows of S seconds (default {WINDOW_SECONDS:g}) as `serve` does, {what}")  # fmt: skip
    p.add_argument("--hop", type=float, metavar="S",
                   help=f"with --windows: seconds between windows (default {WINDOW_HOP:g})")  # fmt: skip


def window_hop(args: argparse.Namespace) -> float:
    """The seconds between windows, --windows and --hop checked."""
    if args.hop is not None and args.windows is None:
        raise ValueError("--hop goes with --windows (the seconds between two windows)")
    hop = WINDOW_HOP if args.hop is None else args.hop
    if args.windows is not None:
        positive_seconds("--windows", args.windows)
        positive_seconds("--hop", hop)
    return hop


def label_options(p: argparse.ArgumentParser) -> None:
    """Where the clips' labels come from (:func:`labelled_files`)."""
    p.add_argument(
        "--labels", metavar="CSV", help="CSV with a 'path' column (relative to the CSV) and labels"
    )
    p.add_argument(
        "--label-column", default="content", metavar="COL", help="label column of the CSV"
    )
    p.add_argument("--label-from", choices=("name", "json"), default="name",
                   help="without --labels: from the file name (default) or the Bandai JSON sidecars")  # fmt: skip
    p.add_argument("--name-pattern", default=r"^(?:dataset-\d+_)?(?P<label>[^_]+)",
                   help="regex with a 'label' group, for --label-from name")  # fmt: skip


def add_commands(sub) -> None:
    lib = sub.add_parser(
        "library", help="build, grow, trim and describe clip libraries; the tree's learning curve"
    )
    lsub = lib.add_subparsers(dest="library_command", required=True, metavar="SUBCOMMAND")

    p = lsub.add_parser("build", help="build a library of labelled clips (and learn its tree)")
    p.add_argument(
        "paths", nargs="+", metavar="PATHS", help="BVH files or folders (searched recursively)"
    )
    p.add_argument("-o", "--output", required=True, metavar="LIB", help="library file to write")
    as_captured(p)
    label_options(p)
    p.add_argument("--pairs", type=int, default=4000, help="training pairs for the tree")
    p.add_argument("--max-depth", type=lambda v: None if v == "none" else int(v), default=3,
                   help="tree levels, or 'none' for the paper's full ID3")  # fmt: skip
    p.add_argument("--no-train", action="store_true", help="do not learn a tree")
    p.add_argument("--segment", type=float, metavar="S",
                   help="store windows of S seconds instead of whole clips (for live queries of that window)")  # fmt: skip
    p.add_argument("--uniform-mix", type=float, metavar="F",
                   help="share of ranking weight spread evenly over the joints (default 0; 0.5 with --segment)")  # fmt: skip
    p.add_argument("--segment-hop", type=float, metavar="S",
                   help="seconds between segment starts (default: half a segment)")  # fmt: skip
    p.set_defaults(func=_cmd_build)

    p = lsub.add_parser("add", help="add clips to a library, cut and trained as it was built")
    p.add_argument("library", metavar="LIB")
    p.add_argument(
        "paths", nargs="+", metavar="PATHS", help="BVH files or folders (searched recursively)"
    )
    p.add_argument(
        "-o", "--output", metavar="OUT", help="write here (default: over LIB, atomically)"
    )
    label_options(p)
    p.set_defaults(func=_cmd_add)

    p = lsub.add_parser("remove", help="remove takes or labels from a library, trained again alike")
    p.add_argument("library", metavar="LIB")
    p.add_argument("takes", nargs="*", metavar="TAKES",
                   help="file names, paths or clip ids (every segment of a take goes with it)")  # fmt: skip
    p.add_argument(
        "--label", action="append", metavar="L", help="remove every clip of L; repeatable"
    )
    p.add_argument(
        "-o", "--output", metavar="OUT", help="write here (default: over LIB, atomically)"
    )
    p.set_defaults(func=_cmd_remove)

    p = lsub.add_parser("info", help="clips per label, sizes, the learned tree")
    p.add_argument("library", metavar="LIB")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", metavar="OUT.png", help="draw the tree")
    p.set_defaults(func=_cmd_info)

    p = lsub.add_parser("curve", help="the tree's learning curve (paper fig. 4)")
    p.add_argument("library", metavar="LIB")
    p.add_argument(
        "--sizes", default="10,20,40,70,100,200,400,1000", help="training-set sizes (pairs)"
    )
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--max-depth", type=lambda v: None if v == "none" else int(v), default=3)
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", metavar="OUT.png")
    p.set_defaults(func=_cmd_curve)

    p = sub.add_parser("query", help="nearest library clips of each query file")
    p.add_argument("library", metavar="LIB")
    p.add_argument("files", nargs="+", metavar="FILES", help="BVH files or sample:NAME")
    top_option(p)
    p.add_argument(
        "--mode", choices=MODES, help="default: cascade, or exact for a library without a tree"
    )
    p.add_argument("--start", type=float, metavar="S", help="window start, seconds")
    p.add_argument("--end", type=float, metavar="S", help="window end, seconds")
    window_options(p, "a line each (within --start/--end)")
    p.add_argument("--plot", metavar="OUT.png",
                   help="with --windows and one file: draw the windows' and the rules' labels over time")  # fmt: skip
    as_captured(p)
    p.add_argument("--json", action="store_true",
                   help="one JSON object per line per query file (per window with --windows)")  # fmt: skip
    p.set_defaults(func=_cmd_query)

    p = sub.add_parser("label", help="semantic rule labels (walk, run, idle, raise-…) over time")
    p.add_argument("file", metavar="FILE")
    p.add_argument(
        "--window", type=float, default=2.0, metavar="S", help="seconds the rules look back"
    )
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", metavar="OUT.png", help="draw the labels over time")
    as_captured(p)
    p.set_defaults(func=_cmd_label)
