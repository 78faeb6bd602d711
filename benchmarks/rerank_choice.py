"""Which motion features and how long a shortlist the motion stage takes, on new performers.

Run from the project root::

    python benchmarks/rerank_choice.py      # table, and benchmarks/results/rerank_choice.json

For each held-apart dataset-2 group (the library: every whole clip of the other group; the
queries: every ``--every``-th clip of the group, as captured and under ``--shifts``), the
label of the nearest library clip by the motion distance (:mod:`mocaprec.engine.motion`), among

- ``codes 30``: the exact code search's first 30 (the space codes alone as the filter);
- ``summaries 50``: the 50 entries of nearest motion summaries;
- ``codes 30 + summaries 50``: both, the shortlist the cascade's stage ranks
  (:mod:`mocaprec.engine.rerank`);
- ``all``: every entry (``exact``).

with the root's travel weighed at each of ``TRAVEL_WEIGHTS`` (0: the joints about the root
alone; :data:`mocaprec.engine.motion.TRAVEL_WEIGHT` is the default). ``code vote`` is the code
search's own vote, no rules, from the same search. ``5-vote`` is the distance-weighted
vote of the 5 nearest of all (what a query of top 5 labels by).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402
from eval_generalization import DATA, in_group, rows_of  # noqa: E402

import mocaprec.engine.motion as motion  # noqa: E402
from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine import shifts  # noqa: E402
from mocaprec.engine.bvh import load_bvh  # noqa: E402
from mocaprec.engine.clip import clip_features  # noqa: E402
from mocaprec.engine.library import build_library, clip_motion, clip_sequences  # noqa: E402
from mocaprec.engine.retrieval import query, votes  # noqa: E402
from mocaprec.engine.training import TrainSettings, train  # noqa: E402

GROUPS = ("dataset-2 active, elderly, exhausted", "dataset-2 masculine, normal")
TRAVEL_WEIGHTS = (0.0, 0.2, 0.4)
SHORTLISTS = ("codes 30", "summaries 50", "codes 30 + summaries 50", "all")
ARMS = ("raise", "wave")


def prepared(rows: list[dict], held: str, shift_names: list[str], every: int) -> dict:
    """The library's labels and motion table, and per shift the queries: truth, motion,
    the code search's first 30 and its vote."""
    lib_rows = [r for r in rows if r["dataset"] == "dataset-2" and not in_group(r, held)]
    query_rows = [r for r in rows if in_group(r, held)][::every]
    lib = train(
        build_library(
            [(DATA / r["path"], r["content"]) for r in progress(lib_rows, label="library")]
        ),
        TrainSettings(),
    )
    cells = {}
    for shift in shift_names:
        queries = []
        for seed, r in enumerate(progress(query_rows, label=shift[:7].ljust(7))):
            if shift.startswith("gestures") and not r["content"].startswith(ARMS):
                continue
            clip = clip_features(load_bvh(DATA / r["path"]), lib.scheme)
            truth = r["content"]
            if shift != "as captured":
                clip = clip_features(shifts.shift_clip(clip, shift, seed), lib.scheme)
                truth = shifts.shifted_label(truth, shift)
            found = query(lib, clip_sequences(clip), top=30, mode="exact")
            vote = found.stats.knn_label or found.label
            queries.append((truth, clip_motion(clip), [m.clip for m in found.matches], vote))
        cells[shift] = queries
    return {"labels": np.array(lib.labels), "table": lib.motion, "cells": cells}


def scored(prep: dict, held: str, weight: float) -> list[dict]:
    motion.TRAVEL_WEIGHT = weight  # read by the distance at each call
    table, labels = prep["table"], prep["labels"]
    table.cache.clear()  # the summaries weigh the travel too
    out = []
    for shift, queries in prep["cells"].items():
        hits: Counter[str] = Counter()
        started = time.perf_counter()
        for truth, qm, codes, vote in queries:
            d = motion.motion_distances(qm, table, np.arange(len(table)))
            near = table.nearest_summaries(qm, 50)
            lists = {
                "codes 30": np.array(codes[:30]),
                "summaries 50": near,
                "codes 30 + summaries 50": np.union1d(codes[:30], near).astype(np.int64),
                "all": np.arange(len(table)),
            }
            for name, shortlist in lists.items():
                best = shortlist[np.lexsort((shortlist, d[shortlist]))[0]]
                hits[name] += labels[best] == truth
            hits["code vote"] += vote == truth
            top5 = np.lexsort((np.arange(len(d)), d))[:5]
            tally = votes([_Near(labels[c], float(d[c])) for c in top5])
            hits["5-vote"] += tally.most_common(1)[0][0] == truth
        n = max(len(queries), 1)
        out.append({
            "group": held, "shift": shift, "travel_weight": weight, "queries": len(queries),
            "accuracy": {k: round(v / n, 4) for k, v in hits.items()},
            "seconds": round(time.perf_counter() - started, 1),
        })  # fmt: skip
        print(out[-1], flush=True)
    return out


class _Near:
    """What :func:`mocaprec.engine.retrieval.votes` reads of a match."""

    def __init__(self, label: str, distance: float) -> None:
        self.label, self.distance = label, distance


def markdown_table(doc: dict) -> str:
    """A row per group, shift and travel weight: the code vote, the 1-NN label among each
    shortlist, the 5-vote of all."""
    header = ["group", "shift", "travel", "queries", "code vote", *SHORTLISTS, "5-vote (all)"]
    rows = []
    for c in doc["cells"]:
        a = c["accuracy"]
        rows.append(
            [c["group"], c["shift"], c["travel_weight"], c["queries"], f"{a['code vote']:.3f}"]
            + [f"{a[k]:.3f}" for k in SHORTLISTS]
            + [f"{a['5-vote']:.3f}"]
        )
    return markdown(header, rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--every", type=int, default=3, help="every N-th clip of a group a query (3)")
    ap.add_argument("--shifts", nargs="*",
                    default=["gestures-0.6", "mirrored", "tempo-0.7", "body-15", "jittered"],
                    help="synthetic shifts beside 'as captured' (mocaprec.engine.shifts.SHIFTS)")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/rerank_choice.json"))
    args = ap.parse_args()
    rows = rows_of()
    cells = []
    default = motion.TRAVEL_WEIGHT
    for held in GROUPS:
        prep = prepared(rows, held, ["as captured", *args.shifts], args.every)
        for weight in TRAVEL_WEIGHTS:
            cells += scored(prep, held, weight)
    motion.TRAVEL_WEIGHT = default
    doc = {"travel_weights": list(TRAVEL_WEIGHTS), "default_travel_weight": default,
           "shortlists": list(SHORTLISTS), "cells": cells}  # fmt: skip
    print(markdown_table(doc))
    write_results(args.out, doc)


if __name__ == "__main__":
    main()
