"""The paper's tables on the Bandai clips: retrieval quality (Table 3) and query time (Table 2).

Run from the project root::

    python benchmarks/eval_retrieval.py      # prints the tables, writes benchmarks/results/eval_retrieval.json
                                             # and draws precision/recall to eval_retrieval.png

Split (never the same clip, never the same capture session): the Hips OFFSET of
the dataset-2 clips falls into two groups of styles, {active, elderly,
exhausted} and {masculine, normal} — most likely two sessions or performers.
The library is built (and its tree learned) on one group and queried with the
clips of the other, in both directions.

* Table 3 analogue: precision and recall per content of the kNN label (top 5)
  for ``cascade``, ``exact`` and ``all``, and for the baseline a Python user
  would pick instead: kNN-DTW with dtaidistance on root-relative joint
  positions in the body frame (leg lengths), on a subset of the queries (it
  is slow); the cascade on the same subset beside it. Also the semantic
  rules' precision and recall for walk and run. Also other performers: the
  dataset-1 walks (walk-left and walk-right too), runs and dashes (13 other
  styles) against a library of
  every second dataset-2 clip, as captured and with camera-like jitter
  (``JITTERS`` leg lengths of Gaussian noise on every coordinate). Every mode is given the
  query's rule label (an activity the rules see overrules a kNN label of another
  activity, :func:`mocaprec.engine.retrieval.with_rule`); ``cascade_knn_only`` is the
  cascade's label without it, ``cascade_rules_within_top_k`` the label when
  the rules may only choose among the top K (no second search over the
  clips of their activity).
* Table 2 analogue: query time for N = 200 and N = 800 library clips and query
  windows of 40, 90, 150 and 240 frames, ``all`` vs ``cascade`` vs ``exact``
  side by side in one run, with DTW cells, and the agreement of the modes.
  The windows are cut from the start of every session-B take of at least 240
  frames (``--timing-queries`` draws fewer); each mode's median over them,
  and the quartiles of the all / cascade ratio query by query.
  Also where the cascade's time goes: the walk of the tree alone (the same
  tree with every leaf "different", so that nothing is ranked) against the
  whole query, how many node tests the walk made and how many of them a
  bound decided without a DTW, how many clips it admitted to the ranking, how
  many of those it ranked (the rest passed over by their lower bounds) and the
  joint DTWs the ranking ran.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import platform
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine import load_clip  # noqa: E402
from mocaprec.engine.features import PartitionScheme, space_codes  # noqa: E402
from mocaprec.engine.library import build_library, clip_sequences, element_sequences  # noqa: E402
from mocaprec.engine.retrieval import Match, knn_label, query, with_rule  # noqa: E402
from mocaprec.engine.scores import precision_recall  # noqa: E402
from mocaprec.engine.semantics import clip_label, query_rule  # noqa: E402
from mocaprec.engine.skeleton import MODEL_INDEX  # noqa: E402
from mocaprec.engine.training import TrainSettings, train  # noqa: E402
from mocaprec.engine.tree import depth_order  # noqa: E402

DATA = Path(os.environ.get("MOCAPREC_DATA", ROOT.parent / "shared" / "data" / "bandai-namco"))
GROUPS = {"A": ("active", "elderly", "exhausted"), "B": ("masculine", "normal")}
MODES = ("cascade", "exact", "all")


def rows_of(group: str) -> list[dict]:
    with open(DATA / "manifest.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["dataset"] == "dataset-2"]
    return [r for r in rows if r["style"] in GROUPS[group]]


def stratified(rows: list[dict], per_content: int, rng: np.random.Generator) -> list[dict]:
    by: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by[r["content"]].append(r)
    out = []
    for content in sorted(by):
        group = by[content]
        pick = rng.choice(len(group), size=min(per_content, len(group)), replace=False)
        out.extend(group[i] for i in sorted(pick))
    return out


def body_frame_positions(clip) -> np.ndarray:
    """Root-relative model joints in each frame's body frame, in leg lengths, flattened (n, 45)."""
    p = clip.model_positions / clip.body.scale
    up = np.asarray(clip.body.up)
    rel = p[:, 1:] - p[:, :1]
    d = p[:, MODEL_INDEX["l_hip"]] - p[:, MODEL_INDEX["r_hip"]]
    left = d - (d @ up)[:, None] * up
    left /= np.linalg.norm(left, axis=1, keepdims=True)
    fwd = np.cross(left, up)
    frame = np.stack([left, np.broadcast_to(up, left.shape), fwd], axis=1)  # (n, 3, 3)
    return np.einsum("nij,nkj->nki", frame, rel).reshape(len(p), -1)


def baseline_query(lib_series: list[np.ndarray], labels: list[str], series: np.ndarray, top: int):
    from dtaidistance import dtw_ndim

    started = time.perf_counter()
    block = ((0, 1), (1, len(lib_series) + 1))
    d = np.asarray(
        dtw_ndim.distance_matrix_fast(
            [series, *lib_series], block=block, parallel=False, compact=True
        )
    )
    seconds = time.perf_counter() - started
    order = np.argsort(d, kind="stable")[:top]
    matches = [Match(int(i), str(i), labels[i], float(d[i]), {}) for i in order]
    label, _ = knn_label(matches, None)
    return label, seconds


def train_settings(args) -> TrainSettings:
    """The libraries' training settings: the defaults, but for what the command line sets."""
    extra = {} if args.same_recall is None else {"same_recall": args.same_recall}
    return TrainSettings(uniform_mix=args.uniform_mix, **extra)


def baseline(
    lib, queries: list[dict], train_rows: list[dict], clips_cache: dict, args, rng
) -> dict:
    """dtaidistance's kNN-DTW on a subset of the queries, the cascade on the same beside it."""
    base_rows = stratified(queries, args.baseline_queries, rng)
    lib_series = [body_frame_positions(load_clip(DATA / r["path"])) for r in train_rows]
    labels = [r["content"] for r in train_rows]
    b_truth, b_pred, c_pred, b_sec, c_sec = [], [], [], [], []
    for r in progress(base_rows, label="dtaidistance"):
        clip = clips_cache[r["path"]]
        label, sec = baseline_query(lib_series, labels, body_frame_positions(clip), args.top)
        rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
        res = query(lib, clip_sequences(clip), top=args.top, mode="cascade", rule=rule)
        b_truth.append(r["content"])
        b_pred.append(label)
        b_sec.append(sec)
        c_pred.append(res.label)
        c_sec.append(res.stats.seconds)
    return {
        "method": "dtaidistance dtw_ndim kNN (top 5, distance-weighted), root-relative body-frame positions",
        "queries": len(base_rows),
        "dtaidistance": precision_recall(b_truth, b_pred),
        "cascade_same_queries": precision_recall(b_truth, c_pred),
        "median_ms": {
            "dtaidistance": 1000 * float(np.median(b_sec)),
            "cascade": 1000 * float(np.median(c_sec)),
        },
        "speedup": float(np.median(b_sec) / np.median(c_sec)),
    }


def direction(train_group: str, query_group: str, args, rng) -> dict:
    train_rows = rows_of(train_group)
    lib = build_library(
        [(DATA / r["path"], r["content"]) for r in train_rows],
        wrap=lambda xs: progress(xs, label=f"library {train_group}"),
    )
    lib = train(lib, train_settings(args))
    queries = stratified(rows_of(query_group), args.queries, rng)
    truth, predicted, knn_only, top_k_only = [], {m: [] for m in MODES}, [], []
    rules_truth, rules_pred = [], []
    agree_clip = agree_label = exact_same = 0
    seconds = {m: [] for m in MODES}
    clips_cache = {}
    for r in progress(queries, label=f"queries {query_group}"):
        clip = load_clip(DATA / r["path"], lib.scheme)
        clips_cache[r["path"]] = clip
        seqs = clip_sequences(clip)
        rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
        results = {m: query(lib, seqs, top=args.top, mode=m, rule=rule) for m in MODES}
        truth.append(r["content"])
        for m in MODES:
            predicted[m].append(results[m].label)
            seconds[m].append(results[m].stats.seconds)
        c = results["cascade"]
        knn_only.append(c.stats.knn_label)
        # the rules choosing among the top K only, without the second search
        top_k_only.append(with_rule(lib, c.matches, c.stats.knn_label, 0.0, rule)[0])
        a, c = results["all"], results["cascade"]
        agree_clip += bool(c.matches) and c.matches[0].clip == a.matches[0].clip
        agree_label += bool(c.matches) and c.matches[0].label == a.matches[0].label
        exact_same += [x.clip for x in results["exact"].matches] == [x.clip for x in a.matches]
        rules_truth.append(r["content"])
        rules_pred.append(clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames))
    n = len(queries)
    out = {
        "library": {"group": train_group, "styles": GROUPS[train_group], "clips": len(lib)},
        "queries": {"group": query_group, "styles": GROUPS[query_group], "clips": n},
        "tree_order": depth_order(lib.model.tree),
        "library_rule_labels": lib.rule_labels,
        "table3": {m: precision_recall(truth, predicted[m]) for m in MODES},
        "cascade_knn_only": precision_recall(truth, knn_only),
        "cascade_rules_within_top_k": precision_recall(truth, top_k_only),
        "median_ms": {m: 1000 * float(np.median(seconds[m])) for m in MODES},
        "cascade_top1_clip_agreement": agree_clip / n,
        "cascade_top1_label_agreement": agree_label / n,
        "exact_equals_all_topk": exact_same / n,
        "rules": {
            c: v
            for c, v in precision_recall(rules_truth, rules_pred).items()
            if c in ("walk", "run")
        },
    }
    # walk-turn-left/right are walks too: report the rules' walk both ways
    lenient_truth = ["walk" if t.startswith("walk") else t for t in rules_truth]
    lenient_pred = ["walk" if p.startswith("walk") else p for p in rules_pred]
    out["rules_walk_including_turns"] = precision_recall(lenient_truth, lenient_pred).get("walk")
    out["queries_each"] = [
        {"path": r["path"], "truth": t, "cascade": c, "knn_only": k, "rule": u}
        for r, t, c, k, u in zip(
            queries, truth, predicted["cascade"], knn_only, rules_pred, strict=True
        )
    ]
    out["baseline"] = baseline(lib, queries, train_rows, clips_cache, args, rng)
    return out


def walk_only(lib):
    """The library with every leaf of its tree made "different": its cascade walks the tree
    as the real one does and ranks nothing, so its time is the walk's share."""

    def relabel(node: dict) -> dict:
        if "leaf" in node:
            return {**node, "leaf": "different"}
        return {**node, "branches": {k: relabel(v) for k, v in node["branches"].items()}}

    return lib.with_model(dataclasses.replace(lib.model, tree=relabel(lib.model.tree)))


def timing_table(args, rng) -> dict:
    """Table 2: N = 200 and 800 library clips, query windows of 40/90/150/240 frames."""
    train_rows = rows_of("A")
    long_rows = [r for r in rows_of("B") if int(r["frames"]) >= 240]
    if 0 < args.timing_queries < len(long_rows):
        query_rows = [
            long_rows[i]
            for i in rng.choice(len(long_rows), size=args.timing_queries, replace=False)
        ]
    else:  # every one: a median over a few draws moved by more than a ratio's margin
        query_rows = long_rows
    query_clips = [load_clip(DATA / r["path"]) for r in query_rows]
    table = {}
    full = build_library([(DATA / r["path"], r["content"]) for r in train_rows])
    for n in (200, 800):
        pick = np.sort(rng.choice(len(full), size=n, replace=False))
        lib = train(full.subset(pick), train_settings(args))
        walker = walk_only(lib)
        for length in (40, 90, 150, 240):
            per_mode = {m: {"ms": [], "cells": [], "joint_distances": []} for m in MODES}
            extra = ("walk_cells", "node_tests", "node_tests_by_bound", "admitted", "ranked",
                     "ranking_dtws", "walk_ms")  # fmt: skip
            per_mode["cascade"].update({k: [] for k in extra})
            for clip in query_clips:
                seqs = clip_sequences(clip, 0, length)
                for m in MODES:
                    query(lib, seqs, top=args.top, mode=m)  # warm
                # the modes in turn within each repeat, so that a slower spell of this
                # shared machine slows them alike; the best of the repeats kept
                runs = {m: [] for m in MODES}
                for _ in range(args.repeats):
                    for m in MODES:
                        runs[m].append(query(lib, seqs, top=args.top, mode=m))
                for m in MODES:
                    best = min(runs[m], key=lambda r: r.stats.seconds)
                    per_mode[m]["ms"].append(1000 * best.stats.seconds)
                    per_mode[m]["cells"].append(best.stats.dtw_cells)
                    per_mode[m]["joint_distances"].append(best.stats.joint_distances)
                    if m == "cascade":
                        for k in extra[:-1]:
                            per_mode[m][k].append(best.stats.search[k])
                walk = min(query(walker, seqs, top=args.top, mode="cascade").stats.seconds
                           for _ in range(args.repeats + 1))  # fmt: skip
                per_mode["cascade"]["walk_ms"].append(1000 * walk)
            row = {m: {k: float(np.median(v)) for k, v in per_mode[m].items()} for m in MODES}
            row["queries"] = len(query_clips)
            row["all_over_cascade"] = row["all"]["ms"] / row["cascade"]["ms"]
            # the ratio query by query: how far one query's speed-up is from the medians'
            each = np.divide(per_mode["all"]["ms"], per_mode["cascade"]["ms"])
            row["all_over_cascade_quartiles"] = [float(q) for q in np.quantile(each, [0.25, 0.75])]
            row["all_over_exact"] = row["all"]["ms"] / row["exact"]["ms"]
            c = row["cascade"]
            row["cascade_walk_share"] = c["walk_ms"] / c["ms"]
            row["node_tests_by_bound_share"] = c["node_tests_by_bound"] / max(c["node_tests"], 1)
            table[f"N={n} A({length})"] = row
    return table


#: dataset-1 contents that are a dataset-2 content under another name: walk-left and
#: walk-right are walks facing 45-81 degrees left or right of the same style's walk in the
#: room, forward in the body frame (docs/commands.md: `mocaprec eval`)
OTHER_PERFORMERS = {"walk": "walk", "walk-left": "walk", "walk-right": "walk", "run": "run",
                    "dash": "run"}  # fmt: skip
#: the capture jitters put on the other performers' clips, leg lengths (each coordinate of
#: every joint in every frame, Gaussian): 2 and 4 cm on the Bandai clips' 80-cm legs
JITTERS = (0.025, 0.05)
#: the root headings the default one (the hips' and shoulders' directions, each end of the
#: window averaged over ``root_turn_smooth``) is set beside, each in a library of its own
HEADINGS = {
    "hips_headings": PartitionScheme(root_heading="hips"),
    "single_frame_headings": PartitionScheme(root_turn_smooth=0.0),
}


def other_performers(args) -> dict:
    """Dataset-1 (other performers, 13 other styles) walks, runs and dashes (``OTHER_PERFORMERS``)
    against a library of every second dataset-2 clip: the label, and the vote alone; also with
    ``JITTERS``, and the same with a library and codes of each of ``HEADINGS`` (the root
    heading from the hips alone, from single frames), on the same noise."""
    with open(DATA / "manifest.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    lib_items = [(DATA / r["path"], r["content"]) for r in rows if r["dataset"] == "dataset-2"][::2]
    libs = {}
    for name, scheme in (("averaged", None), *HEADINGS.items()):
        lib = build_library(
            lib_items, scheme, wrap=lambda xs, n=name: progress(xs, label=f"library {n}")
        )
        libs[name] = train(lib, train_settings(args))
    queries = [r for r in rows if r["dataset"] == "dataset-1" and r["content"] in OTHER_PERFORMERS]
    out: dict = {"library_clips": len(libs["averaged"]), "jitter_leg_lengths": list(JITTERS),
                 "contents": {}, **{name: {} for name in HEADINGS}}  # fmt: skip
    rng = np.random.default_rng(args.seed)
    for r in progress(queries, label="dataset-1"):
        clip = load_clip(DATA / r["path"], libs["averaged"].scheme)
        want = OTHER_PERFORMERS[r["content"]]
        noises = [rng.normal(0.0, j * clip.body.scale, clip.model_positions.shape) for j in JITTERS]
        fps, eps = clip.body.fps, clip.keyspaces.min_frames
        for name, lib in libs.items():
            table = out["contents"] if name == "averaged" else out[name]
            row = table.setdefault(
                r["content"],
                {"as": want, "queries": 0, "label": 0, "vote": 0,
                 "jittered": {str(j): {"label": 0, "wrong": {}} for j in JITTERS}},
            )  # fmt: skip
            row["queries"] += 1
            versions = [(space_codes(clip.model_positions, clip.body, lib.scheme), None)]
            for j, noise in zip(JITTERS, noises, strict=True):
                versions.append(
                    (space_codes(clip.model_positions + noise, clip.body, lib.scheme), j)
                )
            for codes, j in versions:
                rule = query_rule(codes, fps, eps)
                res = query(
                    lib, element_sequences(codes, fps, eps), top=args.top, mode="cascade", rule=rule
                )
                if j is None:
                    row["label"] += res.label == want
                    row["vote"] += res.stats.knn_label == want
                    continue
                cell = row["jittered"][str(j)]
                cell["label"] += res.label == want
                if res.label != want:
                    cell["wrong"][res.label] = cell["wrong"].get(res.label, 0) + 1
    return out


def targets(report: dict) -> list[dict]:
    """The issue's targets, what was reached, and by how much a missed one was missed."""
    out = []

    def add(name, reached, target, higher_is_better=True):
        met = reached >= target if higher_is_better else reached <= target
        out.append({"target": name, "reached": round(reached, 4), "goal": target, "met": bool(met),
                    "short_by": 0.0 if met else round(abs(target - reached), 4)})  # fmt: skip

    for key in ("A->B", "B->A"):
        d = report[key]
        for c in ("walk", "run"):
            for what in ("precision", "recall"):
                add(f"{key} cascade {c} {what}", d["table3"]["cascade"][c][what], 0.95)
        add(
            f"{key} cascade top-1 label agreement with all", d["cascade_top1_label_agreement"], 0.99
        )
        add(f"{key} exact returns all's top-K", d["exact_equals_all_topk"], 1.0)
        b = d["baseline"]
        add(f"{key} cascade speed-up over dtaidistance", b["speedup"], 50.0)
        for c in ("walk", "run"):
            add(f"{key} cascade {c} precision minus dtaidistance's (same queries)",
                b["cascade_same_queries"][c]["precision"] - b["dtaidistance"][c]["precision"], 0.0)  # fmt: skip
    for key, row in report["table2"].items():
        if key.startswith("N=800"):
            add(f"{key} all / cascade time", row["all_over_cascade"], 10.0)
    return out


def markdown_table(doc: dict) -> str:
    """The docs' timing table (table 2) and the targets missed, rendered from the JSON by
    the docs hook."""
    lines = [
        "| query | N | all | cascade | exact | all / cascade (per query) | all / exact | "
        "DTW cells all / cascade / exact | cascade walk ms | node tests (by bound) | admitted | "
        "ranked (their DTWs) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for key, row in doc["table2"].items():
        n, length = key.split(" ")
        c = row["cascade"]
        low, high = row["all_over_cascade_quartiles"]
        cells = " / ".join(f"{row[m]['cells']:,.0f}" for m in ("all", "cascade", "exact"))
        lines.append(
            f"| {length} | {n.removeprefix('N=')} | {row['all']['ms']:.2f} | {c['ms']:.2f} | "
            f"{row['exact']['ms']:.2f} | {row['all_over_cascade']:.1f}x ({low:.1f}–{high:.1f}) | "
            f"{row['all_over_exact']:.1f}x | {cells} | {c['walk_ms']:.2f} "
            f"({row['cascade_walk_share']:.0%}) | {c['node_tests']:,.0f} "
            f"({row['node_tests_by_bound_share']:.0%}) | {c['admitted']:,.0f} | "
            f"{c['ranked']:,.0f} ({c['ranking_dtws']:,.0f}) |"
        )
    met = sum(t["met"] for t in doc["targets"])
    missed = [t for t in doc["targets"] if not t["met"]]
    lines += ["", f"Against the targets set for this work, {met} of {len(doc['targets'])} are met"
              + ("; missed:" if missed else "."), ""]  # fmt: skip
    lines += [
        f"- {t['target']}: {t['reached']:.2f} (goal {t['goal']:g}, short by {t['short_by']:.2f})"
        for t in missed
    ]
    return "\n".join(lines)


DIRECTIONS = ("A->B", "B->A")


def _pr(cell: dict) -> str:
    return f"{cell['precision']:.2f} / {cell['recall']:.2f}"


def quality_table(doc: dict) -> str:
    """The docs' table of labels across sessions (``<!-- table: eval_retrieval.quality -->``)."""
    ds = [doc[key] for key in DIRECTIONS]

    def row(name: str, cell) -> str:
        return f"| {name} | " + " | ".join(cell(d) for d in ds) + " |"

    def base(d: dict, key: str) -> dict:
        return d["baseline"][key]

    lines = [
        "| | " + " | ".join(k.replace("->", " → ") for k in DIRECTIONS) + " |",
        "| --- | --- | --- |",
        row("accuracy over the 10 contents, cascade / all", lambda d: (
            f"{d['table3']['cascade']['_accuracy']:.3f} / {d['table3']['all']['_accuracy']:.3f}")),
        row("walk precision / recall (cascade)", lambda d: _pr(d["table3"]["cascade"]["walk"])),
        row("run precision / recall (cascade)", lambda d: _pr(d["table3"]["cascade"]["run"])),
        row("the same without the rules: accuracy, walk P / R, run P / R", lambda d: (
            f"{d['cascade_knn_only']['_accuracy']:.3f}, {_pr(d['cascade_knn_only']['walk'])}, "
            f"{_pr(d['cascade_knn_only']['run'])}")),
        row("accuracy when the rules may only choose among the top 5 (no second search)",
            lambda d: f"{d['cascade_rules_within_top_k']['_accuracy']:.3f}"),
        row("cascade top-1 label = all's", lambda d: f"{d['cascade_top1_label_agreement']:.1%}"),
        row("exact top-5 = all's", lambda d: f"{d['exact_equals_all_topk']:.0%}"),
        row(f"dtaidistance kNN-DTW on positions ({ds[0]['baseline']['queries']} queries): "
            "accuracy, ms per query", lambda d: (
            f"{base(d, 'dtaidistance')['_accuracy']:.3f}, "
            f"{base(d, 'median_ms')['dtaidistance']:.0f} ms")),
        row(f"cascade on the same {ds[0]['baseline']['queries']}: accuracy, ms per query",
            lambda d: (
            f"{base(d, 'cascade_same_queries')['_accuracy']:.3f}, "
            f"{base(d, 'median_ms')['cascade']:.2f} ms ({d['baseline']['speedup']:.0f}x faster)")),
        row(f"walk precision on those {ds[0]['baseline']['queries']}: dtaidistance / cascade",
            lambda d: (f"{base(d, 'dtaidistance')['walk']['precision']:.2f} / "
                       f"{base(d, 'cascade_same_queries')['walk']['precision']:.2f}")),
        row("semantic rules alone: walk (straight) P / R, run P / R",
            lambda d: f"{_pr(d['rules']['walk'])}, {_pr(d['rules']['run'])}"),
    ]  # fmt: skip
    return "\n".join(lines)


def _right(cell: dict, lengths: list[float]) -> str:
    """Right labels of one content, clean and at each jitter."""
    return " / ".join(
        [str(cell["label"])] + [str(cell["jittered"][str(j)]["label"]) for j in lengths]
    )


def other_performers_table(doc: dict) -> str:
    """The docs' table of dataset-1's performers against dataset-2's library
    (``<!-- table: eval_retrieval.other_performers -->``)."""
    other = doc["other_performers"]
    lengths = other["jitter_leg_lengths"]
    jitters = " / ".join(f"{j:g}" for j in lengths)
    lines = [
        f"| content (as) | queries | by the vote alone | right: clean / jitter {jitters} | "
        "its wrong labels under jitter | hips-only heading | single-frame heading |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for content, cell in other["contents"].items():
        wrong: dict[str, int] = {}
        for j in lengths:
            for label, n in cell["jittered"][str(j)]["wrong"].items():
                wrong[label] = wrong.get(label, 0) + n
        said = ", ".join(f"{label} {n}" for label, n in sorted(wrong.items())) or "none"
        lines.append(
            f"| {content} ({cell['as']}) | {cell['queries']} | {cell['vote']} | "
            f"{_right(cell, lengths)} | {said} | "
            f"{_right(other['hips_headings'][content], lengths)} | "
            f"{_right(other['single_frame_headings'][content], lengths)} |"
        )
    lines.append(f"\nLibrary: {other['library_clips']:,} clips.")
    return "\n".join(lines)


def _ratios(doc: dict, n: int) -> str:
    return ", ".join(f"{r['all_over_cascade']:.1f}x" for k, r in doc["table2"].items()
                     if k.startswith(f"N={n} "))  # fmt: skip


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``eval_retrieval.json`` (``{{eval_retrieval:NAME}}``):
    where the cascade's time goes at N = 800, and the run with ``--same-recall 0.8``."""
    doc = load("eval_retrieval")
    rows = {k: r for k, r in doc["table2"].items() if k.startswith("N=800 ")}
    by_length = {k.split("(")[1].rstrip(")"): r for k, r in rows.items()}
    short, long = by_length[min(by_length, key=int)], by_length[max(by_length, key=int)]
    small = next(r for k, r in doc["table2"].items() if k.startswith("N=200 ") and k.endswith(
        f"({max(by_length, key=int)})"))  # fmt: skip
    admitted = [r["cascade"]["admitted"] for r in rows.values()]
    per_ranked = [r["cascade"]["ranking_dtws"] / r["cascade"]["ranked"] for r in rows.values()]
    clips = 800  # the library of those rows (their keys' N)
    strict = load("eval_retrieval_same_recall_0.8")
    ratios = [r["all_over_cascade"] for r in rows.values()]
    return {
        "n800_ratios": f"{min(ratios):.1f}–{max(ratios):.1f}",
        "upper_quartiles": ", ".join(
            f"{r['all_over_cascade_quartiles'][1]:.1f}" for r in rows.values()
        ),
        "short_walk_ms": f"{short['cascade']['walk_ms']:.2f}",
        "short_node_tests": f"{short['cascade']['node_tests']:,.0f}",
        "short_all_ms": f"{short['all']['ms']:.2f}",
        "short_all_over_walk": f"{short['all']['ms'] / short['cascade']['walk_ms']:.0f}",
        "short_admitted": f"{short['cascade']['admitted']:.0f}",
        "admitted_share": f"{min(admitted) / clips:.0%}–{max(admitted) / clips:.0%}",
        "admitted_range": f"{min(admitted):.0f} to {max(admitted):.0f}",
        "ranking_share_150": f"{1 - by_length['150']['cascade_walk_share']:.0%}",
        "ranking_share_240": f"{1 - long['cascade_walk_share']:.0%}",
        "dtws_per_ranked": f"{min(per_ranked):.1f} to {max(per_ranked):.1f}",
        "exact_long_ms": f"{long['exact']['ms']:.2f}",
        "cascade_long_ms": f"{long['cascade']['ms']:.2f}",
        "exact_long_small_ms": f"{small['exact']['ms']:.2f}",
        "cascade_long_small_ms": f"{small['cascade']['ms']:.2f}",
        "strict_top1": " / ".join(
            f"{strict[k]['cascade_top1_label_agreement']:.1%}" for k in DIRECTIONS
        ),
        "strict_accuracy": " / ".join(
            f"{strict[k]['table3']['cascade']['_accuracy']:.3f}" for k in DIRECTIONS
        ),
        "strict_vote": " / ".join(
            f"{strict[k]['cascade_knn_only']['_accuracy']:.3f}" for k in DIRECTIONS
        ),
        "strict_ratios": _ratios(strict, 800),
    }


def print_report(report: dict) -> None:
    for key in ("A->B", "B->A"):
        d = report[key]
        print(f"\n== library {d['library']['group']} {d['library']['styles']} ({d['library']['clips']} clips), "
              f"queries {d['queries']['group']} {d['queries']['styles']} ({d['queries']['clips']} clips)")  # fmt: skip
        print(f"tree order: {d['tree_order']}")
        contents = [c for c in d["table3"]["all"] if not c.startswith("_")]
        print(f"{'content':<22}" + "".join(f"{m + ' P':>10}{m + ' R':>10}" for m in MODES))
        for c in contents:
            print(f"{c:<22}" + "".join(
                f"{d['table3'][m][c]['precision']:>10.2f}{d['table3'][m][c]['recall']:>10.2f}" for m in MODES))  # fmt: skip
        print(f"{'accuracy':<22}" + "".join(f"{d['table3'][m]['_accuracy']:>20.3f}" for m in MODES))
        k = d["cascade_knn_only"]
        print(f"cascade without the rules: accuracy {k['_accuracy']:.3f}, "
              + ", ".join(f"{c} P {k[c]['precision']:.2f} R {k[c]['recall']:.2f}" for c in ("walk", "run")))  # fmt: skip
        k = d["cascade_rules_within_top_k"]
        print(f"cascade, the rules choosing within the top K only: accuracy {k['_accuracy']:.3f}")
        print(f"median ms per query: {d['median_ms']}")
        print(f"cascade top-1 label agreement with all {d['cascade_top1_label_agreement']:.3f} "
              f"(clip {d['cascade_top1_clip_agreement']:.3f}); exact = all top-K {d['exact_equals_all_topk']:.3f}")  # fmt: skip
        b = d["baseline"]
        print(f"baseline ({b['queries']} queries): dtaidistance accuracy {b['dtaidistance']['_accuracy']:.3f} "
              f"at {b['median_ms']['dtaidistance']:.0f} ms, cascade {b['cascade_same_queries']['_accuracy']:.3f} "
              f"at {b['median_ms']['cascade']:.2f} ms ({b['speedup']:.0f}x)")  # fmt: skip
        for c in ("walk", "run"):
            print(f"  {c:<5} dtaidistance P {b['dtaidistance'][c]['precision']:.2f} R {b['dtaidistance'][c]['recall']:.2f}"
                  f"  cascade P {b['cascade_same_queries'][c]['precision']:.2f} R {b['cascade_same_queries'][c]['recall']:.2f}")  # fmt: skip
        r = d["rules"]
        print(f"semantic rules (walk: straight walks only): walk P {r['walk']['precision']:.2f} R {r['walk']['recall']:.2f}, "
              f"run P {r['run']['precision']:.2f} R {r['run']['recall']:.2f}; walk incl. turns "
              f"P {d['rules_walk_including_turns']['precision']:.2f} R {d['rules_walk_including_turns']['recall']:.2f}")  # fmt: skip
    print("\n== targets")
    for t in report["targets"]:
        mark = "met " if t["met"] else f"MISSED by {t['short_by']}"
        print(f"  {mark:<18} {t['target']}: {t['reached']} (goal {t['goal']})")
    o = report["other_performers"]
    print(
        f"\n== other performers: dataset-1 clips against {o['library_clips']} dataset-2 clips (cascade)"
    )
    for content, row in o["contents"].items():
        jit = "; ".join(f"with {j} leg lengths of jitter {c['label']} (wrong: {c['wrong']})"
                        for j, c in row["jittered"].items())  # fmt: skip
        print(f"  {content:<6} as {row['as']:<5} {row['queries']:>3} clips: label right {row['label']:>3}, "
              f"the vote alone {row['vote']:>3}; {jit}")  # fmt: skip
        for name in HEADINGS:
            old = o[name][content]
            jit = "; ".join(f"{j}: {c['label']}" for j, c in old["jittered"].items())
            print(f"{'':>10} {name.replace('_', ' ')}: label right {old['label']:>3}; with jitter {jit}")  # fmt: skip
    print("\n== query time (Table 2 analogue), median ms, DTW cells")
    for key, row in report["table2"].items():
        print(f"{key:<14}" + "".join(f"{m} {row[m]['ms']:7.2f} ms {row[m]['cells']:>9,.0f} cells   " for m in MODES)
              + f"all/cascade {row['all_over_cascade']:.1f}x (per query "
              + "{:.1f}-{:.1f}x)  ".format(*row["all_over_cascade_quartiles"])
              + f"all/exact {row['all_over_exact']:.1f}x"
              + f"  cascade: walk {row['cascade']['walk_ms']:.2f} ms ({row['cascade_walk_share']:.0%}), "
              f"node tests {row['cascade']['node_tests']:.0f} ({row['node_tests_by_bound_share']:.0%} by "
              f"bound), admitted {row['cascade']['admitted']:.0f}, ranked {row['cascade']['ranked']:.0f} "
              f"({row['cascade']['ranking_dtws']:.0f} DTWs)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--queries", type=int, default=20, help="query clips per content and direction"
    )
    parser.add_argument(
        "--baseline-queries", type=int, default=4, help="of those, per content, for dtaidistance"
    )
    parser.add_argument(
        "--timing-queries",
        type=int,
        default=0,
        help="clips cut into the Table 2 windows, drawn from session B's takes of at least "
        "240 frames (default 0: every one of them)",
    )
    parser.add_argument("--repeats", type=int, default=5, help="timings per query (best kept)")
    parser.add_argument("--top", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--uniform-mix", type=float, default=0.0, help="TrainSettings.uniform_mix of the libraries"
    )
    parser.add_argument(
        "--same-recall",
        type=float,
        default=None,
        help=f"TrainSettings.same_recall of the libraries (default {TrainSettings.same_recall})",
    )
    parser.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "eval_retrieval.json"
    )
    parser.add_argument(
        "--plot",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "eval_retrieval.png",
        help="precision and recall per content, drawn (needs matplotlib)",
    )
    parser.add_argument(
        "--time-plot",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "eval_retrieval_time.png",
        help="Table 2 (query time per mode and window length), drawn",
    )
    args = parser.parse_args(argv)
    try:
        train_settings(args)
    except ValueError as exc:
        parser.error(str(exc))
    if args.timing_queries < 0:
        parser.error(f"--timing-queries must be >= 0 (0: every take), got {args.timing_queries}")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rng = np.random.default_rng(args.seed)
    report = {
        "machine": platform.platform(),
        "python": platform.python_version(),
        "command": "python benchmarks/eval_retrieval.py " + " ".join(argv or sys.argv[1:]),
        "train_settings": dataclasses.asdict(train_settings(args)),
        "A->B": direction("A", "B", args, rng),
        "B->A": direction("B", "A", args, rng),
        "table2": timing_table(args, rng),
        "other_performers": other_performers(args),
    }
    report["targets"] = targets(report)
    print_report(report)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print(f"\nwritten to {args.out}")
    from mocaprec.cli.plots import plot_precision_recall, plot_query_times

    print(f"drawn to {plot_precision_recall(report, args.plot)}")
    print(f"drawn to {plot_query_times(report, args.time_plot)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
