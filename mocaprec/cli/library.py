"""``mocaprec library build|add|remove|index|info|curve``.

JSON (stable; keys may be added, never renamed or removed):

``library info --json``::

    {"file", "clips", "labels": {label: count}, "rule_labels": {label: rule activity},
     "elements": {joint: count}, "bytes", "build": {"segment", "segment_hop", "as_captured",
     "no_train", "train": {TrainSettings}} | null (how it was built: what ``library add`` repeats),
     "scheme", "dtw", "model": {"taus", "weights", "reject", "pairs", "tree", "order", "nodes", "depth"} | null,
     "motion": {the settings of its motion features (mocaprec.engine.motion.MOTION_HEADER), "frames"} | null
     (null: a library written before format 4, whose nearest clips are the codes' alone),
     "groups": {group: clips} (``--group-column``; {} without)}
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import NamedTuple

from mocaprec.cli.options import LIB_HELP, Number, as_captured, count, json_line, seconds
from mocaprec.cli.plots import plot_learning_curve, plot_tree
from mocaprec.cli.progress import progress
from mocaprec.engine.embedding import DIM
from mocaprec.engine.errors import LibraryError
from mocaprec.engine.files import one_writer
from mocaprec.engine.index import (
    CANDIDATE_SHARE,
    CODECS,
    FEWEST_CANDIDATES,
    MOST_CANDIDATES,
    MOST_LISTS,
    MOST_RANKED,
    ClipIndex,
    IndexSettings,
    build_index,
    index_files,
    index_path,
    load_index,
)
from mocaprec.engine.library import (
    MOTION_MISSING,
    Library,
    build_library,
    clip_id,
    find_clips,
    heading_hint,
    label_from_json,
    label_from_name,
    labels_from_csv,
    load_library,
    merged,
    save_library,
)
from mocaprec.engine.motion import MOTION_HEADER
from mocaprec.engine.printable import printable
from mocaprec.engine.retrieval import INDEXED_FROM
from mocaprec.engine.samples import resolve
from mocaprec.engine.skeleton import MODEL_JOINTS
from mocaprec.engine.training import TrainSettings, learning_curve, train, untrainable
from mocaprec.engine.tree import depth_order, format_tree, tree_size


class _Change(NamedTuple):
    """A library before a change, and what the change does to its index."""

    before: Library
    apply: Callable[[ClipIndex], ClipIndex]


def labelled_files(args: argparse.Namespace) -> list[tuple[Path, str]]:
    """The BVH files under ``args.paths`` with their labels, as :func:`label_options` asks."""
    files = find_clips(resolve(p) for p in args.paths)
    if not files:
        raise LibraryError(f"no .bvh or .bvh.gz files in {', '.join(args.paths)}")
    return _labelled(files, args)


def grouped_files(args: argparse.Namespace) -> list[tuple[Path, str, str]]:
    """:func:`labelled_files` with each file's group from ``--group-column`` ("" without)."""
    items = labelled_files(args)
    if not args.group_column:
        return [(f, label, "") for f, label in items]
    if not args.labels:
        raise LibraryError("--group-column reads the --labels CSV: give one")
    groups = labels_from_csv(args.labels, args.group_column)
    return [(f, label, groups[f.resolve()]) for f, label in items]


def group_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--group-column", metavar="COL",
                   help="column of the --labels CSV naming who or what each clip was captured "
                        "of (a performer, a session): the confidence is then calibrated on "
                        "queries of one group against the others")  # fmt: skip


def _labelled(files: list[Path], args: argparse.Namespace) -> list[tuple[Path, str]]:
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
    handler.emit = records.append  # type: ignore[method-assign,assignment]  # keep, not print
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
    items = grouped_files(args)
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
    lib = replace(
        lib, build={**(lib.build or {}), "no_train": args.no_train, "train": asdict(settings)}
    )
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
        files = [printable(Path(str(r.args[0])).name) for r in adjusted if key in r.getMessage()]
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
            "that, or saved from Python without it): build it again with `mocaprec library "
            "build`, which keeps it"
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


def _cmd_index(args: argparse.Namespace) -> int:
    with _one_writer(args.library, args.library):
        return _index(args)


def _index(args: argparse.Namespace) -> int:
    path = resolve(args.library, "library")
    lib = load_library(path)
    settings = IndexSettings(dim=args.dim, codec=args.codec, lists=args.lists,
                             probes=args.probes, candidates=args.candidates)  # fmt: skip
    started = time.perf_counter()
    index = build_index(lib, settings, wrap=lambda xs: progress(xs, label="vectors"))
    index.save(path)
    seconds = time.perf_counter() - started
    size = sum(f.stat().st_size for f in index_files(path))
    print(f"indexed {len(index):,} clips of {args.library} in {seconds:.1f} s: "
          f"{index_path(path)} (+ .faiss), {size / 1e6:.1f} MB")  # fmt: skip
    if len(lib) < INDEXED_FROM:
        print(f"(queries take it with --mode indexed; by default from {INDEXED_FROM:,} clips)")
    return 0


def _index_kept(source: str | Path, output: str | Path, change: _Change) -> None:
    """Keep the index beside ``source`` current through ``change`` of its library, written
    beside ``output``; where there is none, nothing."""
    if not index_path(source).exists():
        return
    try:
        index = load_index(source, change.before)
    except LibraryError as exc:
        print(f"mocaprec: {exc}: not kept current (rebuild it with `mocaprec library index`)")
        return
    change.apply(index).save(output)
    print(f"index kept current: {index_path(output)} ({len(index):,} clips)")


def _one_writer(library: str, output: str):
    """The write lock of ``output`` (the library itself, by default): a second `library add`
    or `remove` of it waits, then reads the first's result."""
    target = resolve(output, "library") if output == library else Path(output)
    return one_writer(
        target, lambda line: print(f"mocaprec: {line}", file=sys.stderr, flush=True), LibraryError
    )


def _cmd_add(args: argparse.Namespace) -> int:
    with _one_writer(args.library, args.output or args.library):
        return _add(args)


def _cmd_remove(args: argparse.Namespace) -> int:
    with _one_writer(args.library, args.output or args.library):
        return _remove(args)


def _add(args: argparse.Namespace) -> int:
    lib, settings, cut = _as_built(args.library)
    output = args.output or args.library
    _writable(output)
    items = grouped_files(args)
    known = {clip_id(s) for s in lib.clips.names["sources"]}
    fresh = [item for item in items if clip_id(item[0]) not in known]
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
    _index_kept(args.library, output, _Change(lib, lambda ix: ix.added(both, len(lib))))
    if len(fresh) < len(items):
        n = len(items) - len(fresh)
        print(f"already in the library, not added: {n} file{'s' if n != 1 else ''}")
    _built_summary(output, both, reason, skipped, adjusted)
    return 0


def _remove(args: argparse.Namespace) -> int:
    lib, settings, _ = _as_built(args.library)
    output = args.output or args.library
    _writable(output)
    takes = {clip_id(t) for t in args.takes}
    labels = set(args.label or [])
    if not takes and not labels:
        raise ValueError("name the takes to remove (file names, paths or clip ids) or --label")
    ids, sources = lib.clips.ids(), [clip_id(s) for s in lib.clips.column("sources")]
    found = set(sources) | set(ids)
    missing = sorted(takes - found) + sorted(labels - set(lib.labels))
    if missing:
        raise LibraryError(f"{args.library}: no such take or label: {', '.join(missing[:5])}")
    keep = [
        k
        for k, (ident, source, label) in enumerate(zip(ids, sources, lib.labels, strict=True))
        if source not in takes and ident not in takes and label not in labels
    ]
    if not keep:
        raise LibraryError(f"{args.library}: that would remove every clip")
    rest, reason = _trained(replace(lib.subset(keep), build=lib.build), settings)
    save_library(rest, output)
    _index_kept(args.library, output, _Change(lib, lambda ix: ix.removed(rest, keep)))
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
        "groups": dict(sorted(Counter(g for g in lib.clips.column("groups") if g).items())),
        "rule_labels": dict(sorted(lib.rule_labels.items())),
        "elements": {j: int(lib.offsets[k, -1]) for k, j in enumerate(MODEL_JOINTS)},
        "bytes": resolve(path, "library").stat().st_size,
        "scheme": lib.scheme.to_dict(),
        "dtw": lib.dtw.to_dict(),
        "model": model,
        "build": lib.build,
        "motion": None if lib.motion is None else {
            **MOTION_HEADER, "frames": len(lib.motion.frames)},
    }  # fmt: skip


def build_line(build: dict | None) -> str:
    """How a library was built, in words (what `library add` repeats)."""
    if build is None:
        return (
            "built before libraries kept how, or saved from Python without it (`library add`"
            " needs it: build it again)"
        )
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


def format_info(doc: dict) -> str:
    lines = [f"{doc['file']}: {doc['clips']} clips, {doc['bytes'] / 1024:.0f} KiB"]
    if hint := heading_hint(doc["scheme"]):
        lines.append(f"  {hint}")
    if doc["motion"] is None:
        lines.append(f"  {MOTION_MISSING}")
    lines.append(f"  {build_line(doc['build'])}")
    for label, n in doc["labels"].items():
        rule = doc["rule_labels"].get(label)
        shown = printable(label)  # a library written elsewhere may hold any text
        lines.append(f"  {shown:<24} {n:>5}" + (f"   the rules: {rule}" if rule else ""))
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
    if cal:
        apart = (
            f"the other groups' ({len(doc['groups'])} groups)"
            if len(doc["groups"]) >= 2
            else "their source file's fold"
        )
        raw = "separation" if cal.get("score") == "separation" else "vote share"
        lines.append(
            f"  confidence: its {raw}, calibrated on {cal['queries']} of its clips queried "
            f"without {apart} ({cal['accuracy']:.0%} right)"
        )
    else:
        lines.append(
            "  confidence: the vote share (built before calibration: rebuild it to calibrate)"
        )
    lines.append(format_tree(m["tree"], "  "))
    return "\n".join(lines)


def _cmd_info(args: argparse.Namespace) -> int:
    doc = info_document(args.library)
    if args.plot:
        if doc["model"] is None:
            raise LibraryError(f"{args.library}: no tree to draw")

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
    _build_parser(lsub)
    _add_parser(lsub)
    _remove_parser(lsub)
    _index_parser(lsub)
    _info_parser(lsub)
    _curve_parser(lsub)


def _build_parser(lsub) -> None:
    p = lsub.add_parser("build", help="build a library of labelled clips (and learn its tree)")
    p.add_argument(
        "paths", nargs="+", metavar="PATHS", help="BVH files or folders (searched recursively)"
    )
    p.add_argument("-o", "--output", required=True, metavar="LIB", help="library file to write")
    as_captured(p)
    label_options(p)
    group_option(p)
    p.add_argument(
        "--pairs", type=count(1, 10_000_000), default=4000, help="training pairs for the tree"
    )
    p.add_argument("--max-depth", type=lambda v: None if v == "none" else int(v), default=3,
                   help="tree levels, or 'none' for the paper's full ID3")  # fmt: skip
    p.add_argument("--no-train", action="store_true", help="do not learn a tree")
    p.add_argument("--segment", type=seconds(0.1, 600), metavar="S",
                   help="store windows of S seconds instead of whole clips (for live queries of that window)")  # fmt: skip
    p.add_argument("--uniform-mix", type=Number(0, 1), metavar="F",
                   help="share of ranking weight spread evenly over the joints (default 0; 0.5 with --segment)")  # fmt: skip
    p.add_argument("--segment-hop", type=seconds(0.01, 600), metavar="S",
                   help="seconds between segment starts (default: half a segment)")  # fmt: skip
    p.set_defaults(func=_cmd_build)


def _add_parser(lsub) -> None:
    p = lsub.add_parser("add", help="add clips to a library, cut and trained as it was built")
    p.add_argument("library", metavar="LIB", help=LIB_HELP)
    p.add_argument(
        "paths", nargs="+", metavar="PATHS", help="BVH files or folders (searched recursively)"
    )
    p.add_argument(
        "-o", "--output", metavar="OUT", help="write here (default: over LIB, atomically)"
    )
    label_options(p)
    group_option(p)
    p.set_defaults(func=_cmd_add)


def _remove_parser(lsub) -> None:
    p = lsub.add_parser("remove", help="remove takes or labels from a library, trained again alike")
    p.add_argument("library", metavar="LIB", help=LIB_HELP)
    p.add_argument("takes", nargs="*", metavar="TAKES",
                   help="file names, paths or clip ids (every segment of a take goes with it)")  # fmt: skip
    p.add_argument(
        "--label", action="append", metavar="L", help="remove every clip of L; repeatable"
    )
    p.add_argument(
        "-o", "--output", metavar="OUT", help="write here (default: over LIB, atomically)"
    )
    p.set_defaults(func=_cmd_remove)


def _index_parser(lsub) -> None:
    p = lsub.add_parser("index", help="index a library for the indexed search (large libraries)")
    p.add_argument("library", metavar="LIB", help=LIB_HELP)
    d = IndexSettings()
    p.add_argument("--candidates", type=count(0, MOST_RANKED), default=d.candidates, metavar="K",
                   help=f"clips a query ranks by DTW (default 0: a {CANDIDATE_SHARE}th of the library, "
                        f"{FEWEST_CANDIDATES} to {MOST_CANDIDATES:,})")  # fmt: skip
    p.add_argument(
        "--dim", type=count(1, DIM), default=d.dim, help=f"projected dimensions (default {d.dim})"
    )
    p.add_argument("--codec", choices=CODECS, default=d.codec,
                   help=f"each number kept in a byte (sq8) or a float (flat) (default {d.codec})")  # fmt: skip
    p.add_argument("--lists", type=count(0, MOST_LISTS), default=d.lists,
                   help="clusters the clips are sorted into (default about 4 x the square root "
                   "of the clips)")  # fmt: skip
    p.add_argument("--probes", type=count(1, MOST_LISTS), default=d.probes,
                   help=f"clusters a query scans, nearest first (default {d.probes})")  # fmt: skip
    p.set_defaults(func=_cmd_index)


def _info_parser(lsub) -> None:
    p = lsub.add_parser("info", help="clips per label, sizes, the learned tree")
    p.add_argument("library", metavar="LIB", help=LIB_HELP)
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.add_argument("--plot", metavar="OUT.png", help="draw the tree")
    p.set_defaults(func=_cmd_info)


def _curve_parser(lsub) -> None:
    p = lsub.add_parser("curve", help="the tree's learning curve (paper fig. 4)")
    p.add_argument("library", metavar="LIB", help=LIB_HELP)
    p.add_argument(
        "--sizes", default="10,20,40,70,100,200,400,1000", help="training-set sizes (pairs)"
    )
    p.add_argument(
        "--repeats", type=count(1, 1000), default=5, help="times each query is timed (default 5)"
    )
    p.add_argument("--max-depth", type=lambda v: None if v == "none" else int(v), default=3,
                   help="the trees' depth at most ('none': unbounded)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.add_argument("--plot", metavar="OUT.png", help="draw the curve")
    p.set_defaults(func=_cmd_curve)
