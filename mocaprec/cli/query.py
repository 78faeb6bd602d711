"""``mocaprec query`` and ``mocaprec label``: nearest library clips, and the rules' labels.

JSON (stable; keys may be added, never renamed or removed):

``query --json``, one object per line per query file (with ``--windows``, one per window in
time order, each the object ``--start``/``--end`` of that window gives)::

    {"query": path, "label": str, "confidence": float, "mode": str,
     "knn_label": str (the nearest clips' vote), "rule": str (the semantic rules'
     label of the same frames; an activity there overrules knn_label to give label),
     "window": [start s, end s] | null,
     "matches": [{"clip", "label", "distance", "code_distance", "source", "start" (s: where
                  the clip or segment starts in its source), "joints": {joint: D}}]
     (distance: the motion distance where the library has motion features, else the codes'
     ranked distance; code_distance: the codes' ranked distance where their search computed
     it, absent otherwise; D null where it is ∞: no alignment within the boundary threshold),
     "stats": {"candidates", "dtw_cells", "seconds", "joint_distances", "kernel_calls",
               "admitted" / "skipped_at_level" / "walk_cells" / "node_tests" /
               "node_tests_by_bound" (cascade; walk_cells: the dtw_cells of its tree's
               node tests and of the upper bounds of the clips it admits; by_bound: the
               tests decided without a DTW), "pruned_by_lower_bound" (exact),
               "reranked" / "motion_dtws" (the motion stage: entries it ranked, DTWs run
               to the end; mocaprec.engine.rerank),
               "rule_matches": [{"clip", "label", "distance"}] (the nearest clips of the rules'
               activity, when none of the matches is one and the rules overrule),
               "lacks": "raised hand" | "forward motion" (what the nearest clips' activity
               needs and the query has not: no hand above its shoulder, the root never
               moving forward; label "unknown"),
               "confidence": {"kind": "vote" | "agreed" | "overruled", "vote_share",
                              "separation", "rival_distance"} (the raw confidence before
               calibration: separation 1 - own / rival of the label's nearest motion
               distance and the nearest of any other label, rival_distance null if none;
               both absent where no motion ranked),
               "no_keyspaces": true (a window shorter than ε: no matches)},
     "sides_swapped": bool, "in_place": bool (how the file was read: see ``inspect``),
     "note": str (only for a query more than twice as long as the library's longest
     clip: why its nearest clips say little, and what to do)}

``label --json``::

    {"file", "label" (whole clip), "timeline": [{"t": s, "label", "confidence"}],
     "sides_swapped": bool, "in_place": bool (how the file was read: see ``inspect``)}
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter

from mocaprec.cli.options import (
    FILE_HELP,
    LIB_HELP,
    as_captured,
    json_line,
    mode_option,
    seconds,
    top_option,
)
from mocaprec.cli.plots import plot_timeline, plot_windows
from mocaprec.engine.clip import load_clip
from mocaprec.engine.errors import MocapError
from mocaprec.engine.evaluation import positive_seconds, query_documents
from mocaprec.engine.index import open_library
from mocaprec.engine.library import motion_hint, window_hint
from mocaprec.engine.retrieval import default_mode
from mocaprec.engine.samples import resolve
from mocaprec.engine.semantics import RuleSettings, clip_label, label_timeline
from mocaprec.engine.windows import WINDOW_HOP, WINDOW_SECONDS


def window_seconds(text: str) -> float:
    """--windows's optional value; a file name there gets a hint (it takes the next word)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected seconds, got {text!r}: put --windows after the files, or give its "
            f"seconds (--windows {WINDOW_SECONDS:g})"
        ) from None
    return seconds(0.25, 60)(str(value))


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
    lib = open_library(resolve(args.library, "library"))
    mode = args.mode or default_mode(lib)
    if args.mode is None and mode != "cascade":
        print(f"mocaprec: {args.library} has no learned tree: {mode} search", file=sys.stderr)
    if args.windows is not None and (hint := window_hint(lib, args.windows, longer=False)):
        print(f"mocaprec: {args.library}: {hint}", file=sys.stderr)
    if hint := motion_hint(lib):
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
    doc: dict = {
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
        title = f"{args.file}: the rules' labels over time (whole clip: {doc['label']})"
        plot_timeline([("rules", timeline)], clip.motion.n_frames / fps, title, args.plot)
        if not args.json:
            print(f"labels over time drawn in {args.plot}")
    return 0


def window_options(p: argparse.ArgumentParser, what: str) -> None:
    """--windows [S] and --hop S (:func:`window_hop` reads them)."""
    p.add_argument("--windows", type=window_seconds, nargs="?", const=WINDOW_SECONDS, metavar="S",
                   help=f"query windows of S seconds (default {WINDOW_SECONDS:g}) as `serve` does, {what}")  # fmt: skip
    p.add_argument("--hop", type=seconds(0.01, 60), metavar="S",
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


def add_commands(sub) -> None:
    """query and label."""
    p = sub.add_parser("query", help="nearest library clips of each query file")
    p.add_argument("library", metavar="LIB", help=LIB_HELP)
    p.add_argument("files", nargs="+", metavar="FILES", help="BVH files or sample:NAME")
    top_option(p)
    mode_option(p)
    p.add_argument("--start", type=seconds(), metavar="S", help="window start, seconds")
    p.add_argument("--end", type=seconds(), metavar="S", help="window end, seconds")
    window_options(p, "a line each (within --start/--end)")
    p.add_argument("--plot", metavar="OUT.png",
                   help="with --windows and one file: draw the windows' and the rules' labels over time")  # fmt: skip
    as_captured(p)
    p.add_argument("--json", action="store_true",
                   help="one JSON object per line per query file (per window with --windows)")  # fmt: skip
    p.set_defaults(func=_cmd_query)

    p = sub.add_parser("label", help="semantic rule labels (walk, run, idle, raise-…) over time")
    p.add_argument("file", metavar="FILE", help=FILE_HELP)
    p.add_argument(
        "--window",
        type=seconds(0.25, 60),
        default=WINDOW_SECONDS,
        metavar="S",
        help=f"seconds the rules look back (default {WINDOW_SECONDS:g}, as serve's windows)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.add_argument("--plot", metavar="OUT.png", help="draw the labels over time")
    as_captured(p)
    p.set_defaults(func=_cmd_label)
