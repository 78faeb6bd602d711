"""``mocaprec eval``: how well a library labels takes it has not seen, whose labels you know.

Each query file is queried whole (as ``mocaprec query``) or, with ``--windows``, window by
window as ``serve`` would (each window counts as a query of the file's label). A file
that is one of the library's clips (the same path, or the same file name) is left out:
it would find itself. A query whose label the library does not have can only be right by
``unknown``; those are counted apart from the scores.

JSON (stable; keys may be added, never renamed or removed)::

    {"library": path, "mode": str, "top": int, "windows": {"seconds", "hop"} | null,
     "shift": str | null (--shift),
     "files": int (queried), "queries": int (files or windows of a label the library has),
     "accuracy": float, "vote_accuracy": float (the nearest clips' vote alone),
     "labels": {label: {"precision", "recall", "queries"}}, "vote": {the same, of the vote},
     "rules": {rule activity: {the same, of the semantic rules alone, over the queries of
               the labels whose library clips the rules call that activity}},
     "groups": {value: {"queries", "accuracy", "vote_accuracy"}} | null (--group-column),
     "confusion": {true label: {predicted label: count}},
     "unknown_to_library": {"queries": int, "said_unknown": int, "confusion": {...}},
     "skipped": [path] (clips of the library),
     "unreadable": [{"file", "error"}] (files that could not be queried, left out),
     "too_long": int (queries more than twice as long as the library's longest clip),
     "wrong": [{"file", "window": [start, end] s | null, "label" (true), "said", "vote",
                "rule", "nearest": {"clip", "label", "distance"} | null}] (the queries of a
              label the library has that were labelled otherwise, in file order),
     "relabelled": {old: new},
     "ms_per_query": {"median", "p90"}}
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

from mocaprec.cli.library import label_options, labelled_files
from mocaprec.cli.options import LIB_HELP, as_captured, json_line, mode_option, top_option
from mocaprec.cli.plots import plot_eval
from mocaprec.cli.progress import progress
from mocaprec.cli.query import window_hop, window_options
from mocaprec.engine.evaluation import evaluate
from mocaprec.engine.index import open_library
from mocaprec.engine.library import labels_from_csv
from mocaprec.engine.samples import resolve
from mocaprec.engine.shifts import SHIFTS


def relabelling(pairs: list[str] | None) -> dict[str, str]:
    """``--relabel OLD=NEW`` options as a mapping (a query labelled OLD counts as NEW)."""
    out = {}
    for pair in pairs or []:
        old, sep, new = pair.partition("=")
        if not sep or not old.strip() or not new.strip():
            raise ValueError(f"--relabel takes OLD=NEW (a label for another), got {pair!r}")
        out[old.strip()] = new.strip()
    return out


def _count(n: int, one: str, many: str | None = None) -> str:
    return f"{n} {one if n == 1 else many or one + 's'}"


def format_eval(doc: dict) -> str:
    w = doc["windows"]
    what = "files whole" if w is None else f"windows of {w['seconds']:g} s every {w['hop']:g} s"
    lines = [
        f"{doc['library']}: {doc['files']} files ({what}), {doc['mode']}, top {doc['top']}; "
        f"{doc['queries']} queries of labels it has"
    ]
    if doc["skipped"]:
        lines.append(
            f"  left out {_count(len(doc['skipped']), 'file')} of the library's clips "
            "(a clip finds itself)"
        )
    if doc["too_long"]:
        lines.append(
            f"  {_count(doc['too_long'], 'query', 'queries')} more than twice as long as the "
            "library's clips, whose nearest clips say little: evaluate with --windows"
        )
    for bad in doc["unreadable"]:
        lines.append(f"  could not query: {bad['error']}")
    if doc["relabelled"]:
        lines.append(
            "  counted as: " + ", ".join(f"{a} as {b}" for a, b in doc["relabelled"].items())
        )
    if doc["queries"]:
        lines.append(
            f"  {'label':<24} {'queries':>7} {'precision':>9} {'recall':>6}   vote alone P / R"
        )
        for label, s in doc["labels"].items():
            v = doc["vote"][label]
            lines.append(
                f"  {label:<24} {s['queries']:>7} {s['precision']:>9.2f} {s['recall']:>6.2f}"
                f"   {v['precision']:.2f} / {v['recall']:.2f}"
            )
        lines.append(
            f"  accuracy {doc['accuracy']:.3f} (the vote alone {doc['vote_accuracy']:.3f}); "
            f"{doc['ms_per_query']['median']:.1f} ms a query (median), "
            f"{doc['ms_per_query']['p90']:.1f} ms (p90)"
        )
        if doc["rules"]:
            lines.append("  the rules alone: " + ", ".join(
                f"{a} P {s['precision']:.2f} R {s['recall']:.2f} ({s['queries']})"
                for a, s in doc["rules"].items()
            ))  # fmt: skip
        if doc["groups"]:
            lines.append(f"  {'group':<24} {'queries':>7} {'accuracy':>9}   vote alone")
            for g, s in doc["groups"].items():
                lines.append(
                    f"  {g:<24} {s['queries']:>7} {s['accuracy']:>9.3f}   {s['vote_accuracy']:.3f}"
                )
        wrong = Counter(
            {(t, p): n for t, row in doc["confusion"].items() for p, n in row.items() if t != p}
        ).most_common(8)
        if wrong:
            lines.append("  taken for: " + ", ".join(f"{t} as {p} {n}" for (t, p), n in wrong))
        lines.extend(_wrong_lines(doc["wrong"]))
    other = doc["unknown_to_library"]
    if other["queries"]:
        labels = ", ".join(sorted(other["confusion"]))
        lines.append(
            f"  {_count(other['queries'], 'query', 'queries')} of labels the library has not ({labels}): "
            f"{other['said_unknown']} said unknown"
        )
    return "\n".join(lines)


#: the wrongly labelled queries the text output names (``--json`` lists every one)
SHOWN_WRONG = 10


def _wrong_lines(wrong: list[dict]) -> list[str]:
    """A line per wrongly labelled query (the first :data:`SHOWN_WRONG`): the take, the
    window, what it was taken for, by the vote and by the rules, and its nearest clip."""
    lines = []
    for w in wrong[:SHOWN_WRONG]:
        at = "" if w["window"] is None else f" {w['window'][0]:.2f}-{w['window'][1]:.2f} s"
        near = w["nearest"]
        nearest = "no nearest clip" if near is None else (
            f"nearest {near['clip']} ({near['label']}, {near['distance']:.2f})"
        )  # fmt: skip
        lines.append(
            f"    {Path(w['file']).name}{at}: {w['label']} taken for {w['said']} "
            f"(vote {w['vote']}, rules {w['rule']}; {nearest})"
        )
    if len(wrong) > SHOWN_WRONG:
        lines.append(f"    and {len(wrong) - SHOWN_WRONG} more (--json lists them all)")
    return lines


def _cmd_eval(args: argparse.Namespace) -> int:
    hop = window_hop(args)  # before any file is read
    relabel = relabelling(args.relabel)
    if args.group_column and not args.labels:
        raise ValueError("--group-column reads the --labels CSV: give one")
    groups = labels_from_csv(args.labels, args.group_column) if args.group_column else None
    lib = open_library(resolve(args.library, "library"))
    items = labelled_files(args)
    evaluation = evaluate(
        lib,
        args.library,
        items,
        top=args.top,
        mode=args.mode,
        windows=args.windows,
        hop=hop,
        as_captured=args.as_captured,
        relabel=relabel,
        groups=groups,
        shift=args.shift,
        wrap=lambda xs: progress(xs, label="queries"),
    )
    doc = evaluation.to_dict()
    print(json_line(doc) if args.json else format_eval(doc))
    if args.plot:
        plot_eval(doc, args.plot)
        if not args.json:
            print(f"scores drawn in {args.plot}")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser(
        "eval", help="precision and recall of a library's labels on labelled takes it has not seen"
    )
    p.add_argument("library", metavar="LIB", help=LIB_HELP)
    p.add_argument(
        "paths", nargs="+", metavar="PATHS", help="BVH files or folders (searched recursively)"
    )
    label_options(p)
    p.add_argument("--group-column", metavar="COL",
                   help="accuracy per value of this column of the --labels CSV too (a performer, a style)")  # fmt: skip
    p.add_argument("--relabel", action="append", metavar="OLD=NEW",
                   help="count queries labelled OLD as NEW (e.g. dash=run); repeatable")  # fmt: skip
    top_option(p)
    mode_option(p)
    window_options(p, "each a query of its file's label")
    as_captured(p)
    p.add_argument("--shift", choices=SHIFTS,
                   help="each query under this synthetic shift (a cell of benchmarks/eval_generalization.py); mirrored swaps left and right labels")  # fmt: skip
    p.add_argument("--json", action="store_true", help="one JSON document")
    p.add_argument("--plot", metavar="OUT.png", help="draw precision, recall and the confusions")
    p.set_defaults(func=_cmd_eval)
