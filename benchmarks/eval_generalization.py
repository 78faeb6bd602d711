"""Leave one performer group out, and synthetic shifts of the group held apart, in one run.

Run from the project root (``pip install -e '.[peers]'`` for the peers)::

    python benchmarks/eval_generalization.py   # table, results/eval_generalization.json and .png

Groups of performers in ``../shared/``: dataset-2's {active, elderly, exhausted},
dataset-2's {masculine, normal}, and dataset-1's performers for the contents
they share with dataset-2 (walk, walk-left and walk-right as walk, run, dash as
run). Each group is held apart: the library is every clip of the other
dataset-2 group (for dataset-1: of both), and every ``--every``-th clip of
the group held apart is a whole-clip query, as ``mocaprec query`` queries a
file. Each query is also shifted (:mod:`mocaprec.engine.shifts`): arm gestures at 0.8
and 0.6 of their amplitude (raises and waves only), tempo ×0.7 and ×1.4, body
proportions ±15 % (arms one way, legs the other), mirrored (left and right
labels swapped), jittered (``mocaprec.engine.shifts.JITTER`` leg lengths), and at 120 fps with
CMU's joint names (``mocaprec.engine.shifts.SHIFTS``; ``mocaprec eval --shift NAME`` runs a cell). The real CMU takes (``../shared/data/cmu-sample``: walks on
uneven terrain, queried as walks; playground motions, which the library has
nothing for, where ``unknown`` is right) are a cell of their own against the
whole dataset-2 library.

Each cell reports, for the label ``mocaprec query`` gives (rules over vote),
the nearest clips' vote alone and the semantic rules alone: accuracy over the
contents, per-content precision and recall, and the unknown rate; beside them,
on the same queries of every cell, the peers a user would pick instead
(``pip install -e '.[peers]'``; each skipped when its package is missing): a
plain 1-NN DTW (dtaidistance, on body-frame joint positions at 10 fps, the
whole library) and aeon's MiniRocket and MultiRocket (ridge on their features,
seed 0; the same joint positions resampled to ``PEER_FRAMES`` frames a clip,
since they need one length).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import logging
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_results  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine import shifts  # noqa: E402
from mocaprec.engine.bvh import load_bvh  # noqa: E402
from mocaprec.engine.clip import clip_features  # noqa: E402
from mocaprec.engine.library import build_library, clip_motion, clip_sequences  # noqa: E402
from mocaprec.engine.retrieval import UNKNOWN, query  # noqa: E402
from mocaprec.engine.scores import precision_recall  # noqa: E402
from mocaprec.engine.semantics import hand_rises, query_rule  # noqa: E402
from mocaprec.engine.skeleton import MODEL_INDEX  # noqa: E402
from mocaprec.engine.training import TrainSettings, train  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "bandai-namco"
CMU = ROOT.parent / "shared" / "data" / "cmu-sample"
#: the held-apart group whose library measures the open set (its queries are the known)
OPEN_SET_GROUP = "dataset-2 masculine, normal"
GROUPS = {
    "dataset-2 active, elderly, exhausted": ("dataset-2", {"active", "elderly", "exhausted"}),
    "dataset-2 masculine, normal": ("dataset-2", {"masculine", "normal"}),
    "dataset-1 performers": ("dataset-1", None),
}
#: dataset-1's contents that dataset-2 has, as dataset-2 names them
SHARED = {"walk": "walk", "walk-left": "walk", "walk-right": "walk", "run": "run", "dash": "run"}
ARMS = ("raise", "wave")  # contents whose gestures the gesture shifts make smaller
SHIFTS = ("as captured", *shifts.SHIFTS)
#: the peers' keys in a cell, as the docs' table names them
PEERS = {"dtw": "1-NN DTW", "minirocket": "MiniRocket", "multirocket": "MultiRocket"}


def rows_of() -> list[dict]:
    with open(DATA / "manifest.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def in_group(row: dict, group: str) -> bool:
    dataset, styles = GROUPS[group]
    if row["dataset"] != dataset:
        return False
    return row["content"] in SHARED if styles is None else row["style"] in styles


def body_frame(clip, fps: float = 10.0) -> np.ndarray:
    """The baseline's features: joints about the root, turned to face +z (the hips' line
    across), in leg lengths, at ``fps``: (frames, 48)."""
    model = shifts.resampled(clip.model_positions, clip.body.fps, fps)
    up = np.asarray(clip.body.up)
    rel = model - model[:, MODEL_INDEX["root"] : MODEL_INDEX["root"] + 1]
    across = model[:, MODEL_INDEX["l_hip"]] - model[:, MODEL_INDEX["r_hip"]]
    across = across - (across @ up)[:, None] * up
    across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), 1e-9)
    forward = np.cross(across, up)
    frame = np.stack([across, np.broadcast_to(up, across.shape), forward], axis=1)  # rows: axes
    local = np.einsum("fjc,fac->fja", rel, frame) / clip.body.scale
    return np.ascontiguousarray(local.reshape(len(local), -1), dtype=np.float64)


#: frames a clip is resampled to for the rocket peers (whole clips: ~4 s at 10 fps)
PEER_FRAMES = 40


def peer_series(clip) -> np.ndarray:
    """The rocket peers' input: :func:`body_frame` resampled to ``PEER_FRAMES`` frames,
    channels first (48, PEER_FRAMES)."""
    f = body_frame(clip)
    at = np.linspace(0.0, len(f) - 1, PEER_FRAMES)
    lo = np.floor(at).astype(int)
    hi = np.minimum(lo + 1, len(f) - 1)
    w = (at - lo)[:, None]
    return np.ascontiguousarray((f[lo] * (1 - w) + f[hi] * w).T)


class Peers:
    """The peers fitted once on a library's clips (those whose package is installed)."""

    def __init__(self, clips, labels: list[str]) -> None:
        self.feats = [body_frame(c) for c in clips]
        self.labels = labels
        self.rockets: dict = {}
        self.dtw = importlib.util.find_spec("dtaidistance") is not None
        if not self.dtw:
            print("dtaidistance is not installed (pip install -e '.[peers]'): no 1-NN DTW peer")
        try:
            from aeon.classification.convolution_based import (
                MiniRocketClassifier,
                MultiRocketClassifier,
            )
        except ImportError:
            print("aeon is not installed (pip install -e '.[peers]'): no rocket peers")
            return
        x = np.stack([peer_series(c) for c in clips])
        for name, kind in (("minirocket", MiniRocketClassifier),
                           ("multirocket", MultiRocketClassifier)):  # fmt: skip
            started = time.perf_counter()
            self.rockets[name] = kind(random_state=0, n_jobs=2).fit(x, np.array(labels))
            print(f"{name}: fitted on {len(x)} clips in {time.perf_counter() - started:.1f} s")

    def said(self, queries) -> dict[str, list[str]]:
        """Each peer's labels for the query clips."""
        out: dict[str, list[str]] = {}
        if self.dtw:
            out["dtw"] = baseline(self.feats, self.labels, [body_frame(q) for q in queries])
        if self.rockets:
            x = np.stack([peer_series(q) for q in queries])
            for name, model in self.rockets.items():
                out[name] = [str(v) for v in model.predict(x)]
        return out


def baseline(library_feats, library_labels, query_feats) -> list[str]:
    """1-NN label by multivariate DTW (dtaidistance's C kernels, both cores)."""
    from dtaidistance import dtw_ndim

    series = list(library_feats) + list(query_feats)
    n = len(library_feats)
    # the block above the diagonal (library rows, query columns): dtaidistance fills that half
    d = dtw_ndim.distance_matrix_fast(
        series, block=((0, n), (n, len(series))), parallel=True, compact=False
    )
    d = np.asarray(d)[:n, n:]
    return [library_labels[int(k)] for k in np.nanargmin(d, axis=0)]


def wrong_hand(truth: list[str], said: list[str]) -> dict:
    """Of the one-hand raises and waves, the share labelled with the other hand or both
    hands (the issue's "which hand": at most 2 %)."""
    one = [
        (t, s)
        for t, s in zip(truth, said, strict=True)
        if t.endswith(("-left-hand", "-right-hand"))
    ]
    if not one:
        return {"queries": 0}

    def other(t: str, s: str) -> bool:
        side = "left" if t.endswith("-left-hand") else "right"
        return s.endswith(("-both-hands", "-left-hand" if side == "right" else "-right-hand"))

    return {"queries": len(one), "share": round(sum(other(t, s) for t, s in one) / len(one), 4)}


def scores(truth: list[str], said: list[str], known: set[str]) -> dict:
    known_q = [(t, s) for t, s in zip(truth, said, strict=True) if t in known]
    if not known_q:
        return {"queries": 0}
    t, s = zip(*known_q, strict=True)
    pr = precision_recall(list(t), list(s))
    return {
        "queries": len(t),
        "accuracy": round(sum(a == b for a, b in known_q) / len(t), 4),
        "unknown": round(sum(b == UNKNOWN for b in s) / len(t), 4),
        "labels": {
            k: {m: round(v, 4) if isinstance(v, float) else v for m, v in x.items()}
            for k, x in pr.items()
            if not k.startswith("_")
        },
    }


def run_cell(lib, queries, shift: str, top: int, use_rise: bool = True) -> list:
    """Every query of a cell: (truth, label, vote, rules-as-library-label, query clip)."""
    out = []
    seed = 0  # each query's jitter its own draw, the same in every run
    for path, label in queries:
        clip = clip_features(load_bvh(path), lib.scheme)
        if shift.startswith("gestures") and not label.startswith(ARMS):
            continue
        q = clip
        if shift != "as captured":
            q = clip_features(shifts.shift_clip(clip, shift, seed), lib.scheme)
            seed += 1
        truth = shifts.shifted_label(label, shift)
        rule = query_rule(q.codes, q.body.fps, q.keyspaces.min_frames)
        rise = hand_rises(q.model_positions, q.body.up, q.body.scale) if use_rise else None
        res = query(lib, clip_sequences(q), top=top, rule=rule, hand_rises=rise,
                    motion=clip_motion(q))  # fmt: skip
        activity = lib.rule_labels.get(truth)
        rules = truth if rule == activity and activity is not None else rule
        out.append((truth, res.label, res.stats.knn_label or res.label, rules, q, res.confidence))
    return out


def calibration(right: list[bool], confidence: list[float], bins: int = 10) -> dict:
    """Expected calibration error and the reliability diagram's bins (confidence in [0, 1])."""
    conf = np.clip(np.asarray(confidence, dtype=np.float64), 0.0, 1.0)
    hit = np.asarray(right, dtype=np.float64)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.minimum(np.digitize(conf, edges[1:-1]), bins - 1)
    rows, ece = [], 0.0
    for b in range(bins):
        mask = which == b
        if not mask.any():
            continue
        mean_c, acc = float(conf[mask].mean()), float(hit[mask].mean())
        ece += mask.mean() * abs(mean_c - acc)
        rows.append({"bin": [float(edges[b]), float(edges[b + 1])], "queries": int(mask.sum()),
                     "confidence": round(mean_c, 4), "accuracy": round(acc, 4)})  # fmt: skip
    wrong = hit == 0
    # of the wrong labels, how many were said at 0.9 or more (the issue: at most 10 %)
    sure = float(np.mean(conf[wrong] >= 0.9)) if wrong.any() else 0.0
    return {"ece": round(float(ece), 4), "auroc": auroc(hit == 1, conf),
            "wrong_at_0_9": round(sure, 4), "bins": rows}  # fmt: skip


def auroc(right: np.ndarray, score: np.ndarray) -> float | None:
    """The area under the ROC curve of ``score`` telling right from wrong: the chance that a
    right answer's score is above a wrong one's (ties half); None without both kinds."""
    pos, neg = score[right], score[~right]
    if not len(pos) or not len(neg):
        return None
    above = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return round(float(above / (len(pos) * len(neg))), 4)


#: dataset-1 contents no dataset-2 library has: right only as ``unknown``
DISTRACTORS = ("bow", "guide", "walk-back", "slash", "kick", "punch", "dance-short", "call",
               "respond")  # fmt: skip
#: dataset-1's goodbyes: a one-hand wave (either hand) and a both-hands one
GOODBYES = {"bye": ("wave-left-hand", "wave-right-hand", "raise-up-left-hand", "raise-up-right-hand"),
            "byebye": ("wave-both-hands", "raise-up-both-hands")}  # fmt: skip
#: the confidence floors tried: a label said below one is ``unknown`` (None: no floor)
FLOORS = (None, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95)


def _prepared(clip, lib) -> tuple:
    rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
    return (
        clip_sequences(clip),
        rule,
        hand_rises(clip.model_positions, clip.body.up, clip.body.scale),
        clip_motion(clip),
    )


def open_set(rows, lib, known_queries, top: int) -> dict:
    """Known accuracy against the unknown rate on motions the library has nothing for, over
    a floor on the label's calibrated confidence (``FLOORS``: below it, ``unknown``)."""
    known = [(_prepared(clip_features(load_bvh(p), lib.scheme), lib), t) for p, t in known_queries]
    others = [(DATA / r["path"], r["content"]) for r in rows
              if r["dataset"] == "dataset-1" and r["content"] in (*DISTRACTORS, *GOODBYES)]  # fmt: skip
    with open(CMU / "manifest.csv", newline="") as fh:
        others += [(CMU / t["path"], "playground") for t in csv.DictReader(fh)
                   if t["content"] == "playground"]  # fmt: skip
    prepared = [(_prepared(clip_features(load_bvh(p), lib.scheme), lib), c) for p, c in
                progress(others, label="open set")]  # fmt: skip

    def said(q, rises=True) -> tuple[str, float]:
        (seqs, rule, hand_rises, motion) = q
        got = query(lib, seqs, top=top, rule=rule, hand_rises=hand_rises if rises else None,
                    motion=motion)  # fmt: skip
        return got.label, got.confidence

    known_said = [(said(q), t) for q, t in known]
    other_said = [(said(q), c) for q, c in prepared]
    curve = []
    for floor in FLOORS:

        def label(got: tuple[str, float], floor=floor) -> str:
            return UNKNOWN if floor is not None and got[1] < floor else got[0]

        distractor = [label(g) for g, c in other_said if c not in GOODBYES]
        curve.append({
            "floor": floor,
            "known_accuracy": round(float(np.mean([label(g) == t for g, t in known_said])), 4),
            "known_unknown": round(float(np.mean([label(g) == UNKNOWN for g, _ in known_said])), 4),
            "distractors_unknown": round(float(np.mean([d == UNKNOWN for d in distractor])), 4),
            "goodbyes_right": round(float(np.mean(
                [label(g) in GOODBYES[c] for g, c in other_said if c in GOODBYES])), 4),
        })  # fmt: skip
        c = curve[-1]
        print(f"open set: floor {floor}: known {c['known_accuracy']:.3f} (unknown "
              f"{c['known_unknown']:.3f}), distractors unknown {c['distractors_unknown']:.3f}, "
              f"goodbyes right {c['goodbyes_right']:.3f}")  # fmt: skip

    # without the hands' rise (a raise needing a hand above its shoulder, as before
    # HAND_RISE): the goodbyes are other performers' real waves no threshold was chosen on
    plain_known = [said(q, rises=False)[0] == t for q, t in known]
    plain = [(said(q, rises=False)[0], c) for q, c in prepared]
    without = {
        "known_accuracy": round(float(np.mean(plain_known)), 4),
        "distractors_unknown": round(
            float(np.mean([s == UNKNOWN for s, c in plain if c not in GOODBYES])), 4
        ),
        "goodbyes_right": round(
            float(np.mean([s in GOODBYES[c] for s, c in plain if c in GOODBYES])), 4
        ),
    }
    print(f"open set without the hands' rise: {without}")
    return {
        "known_queries": len(known),
        "distractors": sum(1 for _, c in prepared if c not in GOODBYES),
        "goodbyes": sum(1 for _, c in prepared if c in GOODBYES),
        "curve": curve,
        "without_hand_rise": without,
    }


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``eval_generalization.json``: calibration and the open
    set (``{{eval_generalization:NAME}}``)."""
    report = load("eval_generalization")
    ece = report["ece_as_captured"]
    worst = max(c["calibration"]["ece"] for c in report["cells"].values() if "calibration" in c)
    open_set = report["open_set"]
    learned = next(c for c in open_set["curve"] if c["floor"] is None)
    half = next(c for c in open_set["curve"] if c["floor"] == 0.9)  # the docs' example floor
    without = open_set["without_hand_rise"]
    cmu = report["cells"]["CMU takes"]

    def cal(group: str) -> dict:
        return report["cells"][f"{group} / as captured"]["calibration"]

    dataset2 = [c for c in report["cells"].values() if c.get("group", "").startswith("dataset-2")]
    aurocs = [c["calibration"]["auroc"] for c in dataset2 if c["calibration"]["auroc"] is not None]
    gestures = [c for c in dataset2 if c["shift"].startswith("gestures")]
    hands = [c["combined"]["wrong_hand"].get("share", 0.0) for c in gestures]
    return {
        "distractors": f"{open_set['distractors']}",
        "distractors_unknown": f"{learned['distractors_unknown']:.3f}",
        "distractors_unknown_floor": f"{half['distractors_unknown']:.3f}",
        "known_accuracy": f"{learned['known_accuracy']:.3f}",
        "known_accuracy_floor": f"{half['known_accuracy']:.3f}",
        "known_unknown_floor": f"{half['known_unknown']:.3f}",
        "cmu_walks": f"{cmu['walks']}",
        "cmu_walks_right": f"{cmu['walks_right']}",
        "cmu_playground": f"{cmu['playground']}",
        "cmu_playground_unknown": f"{cmu['playground_unknown']}",
        "ece_a": f"{ece['dataset-2 active, elderly, exhausted / as captured']:.3f}",
        "ece_b": f"{ece['dataset-2 masculine, normal / as captured']:.3f}",
        "ece_one": f"{ece['dataset-1 performers / as captured']:.3f}",
        "ece_worst": f"{worst:.3f}",
        "known_unknown": f"{learned['known_unknown']:.3f}",
        "goodbyes_right": f"{learned['goodbyes_right']:.3f}",
        "goodbyes_right_floor": f"{half['goodbyes_right']:.3f}",
        "auroc_a": f"{cal('dataset-2 active, elderly, exhausted')['auroc']:.2f}",
        "auroc_b": f"{cal('dataset-2 masculine, normal')['auroc']:.2f}",
        "auroc_one": f"{cal('dataset-1 performers')['auroc']:.2f}",
        "wrong_sure_a": f"{cal('dataset-2 active, elderly, exhausted')['wrong_at_0_9']:.2f}",
        "wrong_sure_b": f"{cal('dataset-2 masculine, normal')['wrong_at_0_9']:.2f}",
        "auroc_low": f"{min(aurocs):.2f}",
        "auroc_high": f"{max(aurocs):.2f}",
        "wrong_hand": f"{max(hands):.3f}",
        "wrong_hand_queries": f"{sum(c['combined']['wrong_hand']['queries'] for c in gestures)}",
        "goodbyes_right_without_rise": f"{without['goodbyes_right']:.3f}",
        "distractors_unknown_without_rise": f"{without['distractors_unknown']:.3f}",
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--every", type=int, default=3, help="query every N-th clip of a group (3)")
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--shifts", nargs="*", default=list(SHIFTS), choices=SHIFTS)
    ap.add_argument("--no-peers", action="store_true", help="skip the peers (DTW, rockets)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/eval_generalization.json"))
    args = ap.parse_args(argv)
    logging.getLogger("mocaprec.clip").setLevel(logging.ERROR)
    rows = rows_of()
    started = time.perf_counter()
    cells: dict = {}
    libraries: dict = {}
    open_doc = None
    for group in GROUPS:
        dataset = GROUPS[group][0]
        if dataset == "dataset-2":
            train_rows = [r for r in rows if r["dataset"] == "dataset-2" and not in_group(r, group)]
        else:
            train_rows = [r for r in rows if r["dataset"] == "dataset-2"]
        key = tuple(r["path"] for r in train_rows)
        if key not in libraries:
            # each clip's style its group: the confidence is calibrated across them
            items = [(DATA / r["path"], r["content"], r["style"]) for r in train_rows]
            lib = build_library(items, wrap=lambda xs: progress(xs, label="library"))
            libraries[key] = (train(lib, TrainSettings()), items)
        lib, items = libraries[key]
        every = args.every if dataset == "dataset-2" else 1  # dataset-1 shares 78 clips
        held = [r for r in rows if in_group(r, group)][::every]
        queries = [(DATA / r["path"], SHARED.get(r["content"], r["content"])) for r in held]
        known = set(lib.labels)
        peers = None
        for shift in args.shifts:
            got = run_cell(lib, progress(queries, label=f"{shift[:12]:<12}"), shift, args.top)
            truth = [g[0] for g in got]
            if not got:  # no query the shift applies to (gestures of dataset-1's gaits)
                continue
            cell = {
                "group": group,
                "shift": shift,
                "library_clips": len(lib),
                "combined": scores(truth, [g[1] for g in got], known),
                "vote": scores(truth, [g[2] for g in got], known),
                "rules": scores(truth, [g[3] for g in got], known),
            }
            for name, k in (("combined", 1), ("vote", 2)):
                cell[name]["wrong_hand"] = wrong_hand(truth, [g[k] for g in got])
            if not args.no_peers:
                if peers is None:
                    clips = [clip_features(load_bvh(p), lib.scheme) for p, *_ in items]
                    peers = Peers(clips, [label for _, label, _ in items])
                for name, said in peers.said([g[4] for g in got]).items():
                    cell[name] = scores(truth, said, known)
                    cell[name]["wrong_hand"] = wrong_hand(truth, said)
            cell["calibration"] = calibration([g[0] == g[1] for g in got], [g[5] for g in got])
            cells[f"{group} / {shift}"] = cell
            if shift == "as captured" and group == OPEN_SET_GROUP:
                open_doc = open_set(rows, lib, queries, args.top)
            c, v = cell["combined"], cell["vote"]
            peer = "".join(f" {p} {cell[p]['accuracy']:.3f}" for p in PEERS if p in cell)
            print(
                f"{group[:30]:<30} {shift:<20} n {c['queries']:>4}  label {c['accuracy']:.3f} "
                f"vote {v['accuracy']:.3f} rules {cell['rules']['accuracy']:.3f} "
                f"unknown {c['unknown']:.3f}{peer}",
                flush=True,
            )
    cells["CMU takes"] = cmu_cell(rows, libraries, args.top)
    doc = {
        "every": args.every,
        "top": args.top,
        "jitter_leg_lengths": shifts.JITTER,
        "seconds": round(time.perf_counter() - started, 1),
        "cells": cells,
        "open_set": open_doc,
        "ece_as_captured": {
            k: c["calibration"]["ece"] for k, c in cells.items() if k.endswith("/ as captured")
        },
    }
    out = write_results(args.out, doc)
    heat_map(cells, out.with_suffix(".png"))
    pictures(doc, out.with_name(out.stem + "_calibration_open_set.png"))
    return 0


def pictures(doc: dict, path: Path) -> None:
    """The reliability diagram of the held-apart groups as captured, and the open-set curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4.2))
    left.plot([0, 1], [0, 1], color="grey", lw=0.8, ls="--")
    for name, cell in doc["cells"].items():
        if not name.endswith("/ as captured"):
            continue
        bins = cell["calibration"]["bins"]
        left.plot([b["confidence"] for b in bins], [b["accuracy"] for b in bins], marker="o",
                  label=f"{cell['group']} (ECE {cell['calibration']['ece']:.3f})")  # fmt: skip
    left.set(xlabel="confidence", ylabel="accuracy", title="Reliability of the label's confidence",
             xlim=(0, 1), ylim=(0, 1.02))  # fmt: skip
    left.legend(fontsize=7)
    curve = (doc.get("open_set") or {}).get("curve", [])
    if curve:
        xs = [c["distractors_unknown"] for c in curve]
        ys = [c["known_accuracy"] for c in curve]
        right.plot(xs, ys, marker="o")
        for c, x, y in zip(curve, xs, ys, strict=True):
            tag = "none" if c["floor"] is None else f"{c['floor']:g}"
            right.annotate(tag, (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        right.set(xlabel="distractors said unknown", ylabel="known accuracy",
                  title="Open set over a floor on the confidence")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"written to {path}")


def markdown_table(doc: dict) -> str:
    """The docs' table of a run, a row per cell: accuracy of the label, the vote, the rules
    and each peer, the label's unknown rate, and its confidence's expected calibration
    error, AUROC and share of wrong labels at 0.9 or more (the docs hook renders it from
    the committed JSON)."""
    lines = [
        "| held apart | shift | queries | label | vote | rules | "
        + " | ".join(PEERS.values())
        + " | unknown | ECE | AUROC | wrong at ≥ 0.9 |",
        "| --- | --- | --- | --- | --- | --- | "
        + "--- | " * len(PEERS)
        + "--- | --- | --- | --- |",
    ]
    for cell in doc["cells"].values():
        if "combined" not in cell:
            continue
        c, v, r = cell["combined"], cell["vote"], cell["rules"]
        peers = " | ".join(_or_dash(cell.get(p, {}).get("accuracy")) for p in PEERS)
        lines.append(
            f"| {cell['group']} | {cell['shift']} | {c['queries']} | {c['accuracy']:.3f} | "
            f"{v['accuracy']:.3f} | {r['accuracy']:.3f} | {peers} | "
            f"{c['unknown']:.3f} | {cell['calibration']['ece']:.3f} | "
            f"{_or_dash(cell['calibration'].get('auroc'))} | "
            f"{_or_dash(cell['calibration'].get('wrong_at_0_9'))} |"
        )
    return "\n".join(lines)


def _or_dash(value: float | None) -> str:
    return "–" if value is None else f"{value:.3f}"


def cmu_cell(rows, libraries, top: int) -> dict:
    """The real CMU takes against the whole dataset-2 library: walks as walks; playground
    motions, which it has nothing for, right only as ``unknown``."""
    key = tuple(r["path"] for r in rows if r["dataset"] == "dataset-2")
    lib, _ = libraries[key]
    with open(CMU / "manifest.csv", newline="") as fh:
        takes = list(csv.DictReader(fh))
    said: Counter = Counter()
    walks = []
    for t in progress(takes, label="CMU takes"):
        clip = clip_features(load_bvh(CMU / t["path"]), lib.scheme)
        rule = query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)
        rise = hand_rises(clip.model_positions, clip.body.up, clip.body.scale)
        res = query(lib, clip_sequences(clip), top=top, rule=rule, hand_rises=rise,
                    motion=clip_motion(clip))  # fmt: skip
        if t["content"] == "walk":
            walks.append(res.label == "walk")
        said[(t["content"], res.label)] += 1
    play = sum(v for (c, _), v in said.items() if c == "playground")
    play_unknown = said[("playground", UNKNOWN)]
    cell = {
        "walks": len(walks),
        "walks_right": sum(walks),
        "playground": play,
        "playground_unknown": play_unknown,
        "said": {f"{c} as {lab}": v for (c, lab), v in sorted(said.items())},
    }
    print(f"CMU takes: walks {sum(walks)}/{len(walks)}, playground unknown {play_unknown}/{play}")
    return cell


def heat_map(cells: dict, path: Path) -> None:
    """Accuracy of the label, the vote, the rules and the peers per cell, as a picture."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [k for k in cells if "combined" in cells[k]]
    cols = ("combined", "vote", "rules", *PEERS)
    grid = np.full((len(names), len(cols)), np.nan)
    for i, k in enumerate(names):
        for j, c in enumerate(cols):
            grid[i, j] = cells[k].get(c, {}).get("accuracy", np.nan)
    fig, ax = plt.subplots(figsize=(8.5, 0.32 * len(names) + 1.5))
    im = ax.imshow(grid, cmap="RdYlGn", vmin=0.5, vmax=1.0, aspect="auto")
    ax.set_xticks(range(len(cols)), ["label", "vote", "rules", *PEERS.values()], fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    for i in range(len(names)):
        for j in range(len(cols)):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, label="accuracy over the contents")
    ax.set_title("Held-apart performer groups and shifts of them")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"written to {path}")


if __name__ == "__main__":
    sys.exit(main())
