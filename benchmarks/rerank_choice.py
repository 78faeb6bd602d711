"""Which continuous features, and how long a shortlist, a re-ranking stage needs on new performers.

Run from the project root (``pip install -e '.[bench]'`` for dtaidistance)::

    python benchmarks/rerank_choice.py      # table, and benchmarks/results/rerank_choice.json

The space codes' vote alone is right about 0.6 of the time on a dataset-2 performer group
the library does not hold (``eval_generalization.py``). This program measures what a stage
on continuous features would make of the same queries, before such a stage is built: for
each held-apart dataset-2 group (the library: every whole clip of the other group; the
queries: every ``--every``-th clip of the group, as captured and under ``--shifts``), the
label of the nearest library clip by a multivariate DTW (dtaidistance, a band of a fifth
of the longer series) on per-frame joint features, among

- the first K clips of the exact code search (``engine.retrieval.query``, mode exact): the
  space codes as the filter, K in ``SHORTLISTS``;
- every clip of the library (``all``): what a filter that never misses would allow.

Features (``FEATURES``), all from the 16 model joints about the root, turned to face +z by
the hips' line across and divided by the leg length, at 10 fps
(``eval_generalization.body_frame``):

- ``positions``: those positions;
- ``posture-free``: minus the clip's own mean pose (a stooped or upright style is one
  offset for the whole clip, and the motion is what is left);
- ``posture-free+velocity``: that, and each joint's velocity (leg lengths per second / 3).

The code vote's accuracy (the label of the code search's nearest clips, no rules) is
beside them, from the same search.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402
from eval_generalization import DATA, body_frame, in_group, rows_of  # noqa: E402

from engine import shifts  # noqa: E402
from engine.bvh import load_bvh  # noqa: E402
from engine.clip import clip_features  # noqa: E402
from engine.library import build_library, clip_sequences  # noqa: E402
from engine.progress import progress  # noqa: E402
from engine.retrieval import query  # noqa: E402
from engine.training import TrainSettings, train  # noqa: E402

GROUPS = ("dataset-2 active, elderly, exhausted", "dataset-2 masculine, normal")
SHORTLISTS = (10, 30, 100)
FEATURES = ("positions", "posture-free", "posture-free+velocity")
ARMS = ("raise", "wave")
#: frames a second of the features (the DTW's cost grows with the square)
FPS = 10.0


def features(clip) -> dict[str, np.ndarray]:
    """Each of :data:`FEATURES` of a clip: ``(frames, 48)`` or ``(frames, 96)``."""
    f = body_frame(clip, FPS).reshape(-1, 16, 3)
    free = f - f.mean(axis=0, keepdims=True)
    velocity = np.diff(f, axis=0, prepend=f[:1]) * FPS / 3.0
    n = len(f)
    return {
        "positions": f.reshape(n, -1),
        "posture-free": free.reshape(n, -1),
        "posture-free+velocity": np.concatenate([free.reshape(n, -1), velocity.reshape(n, -1)], 1),
    }


def distances(query_f: np.ndarray, library_f: list[np.ndarray]) -> np.ndarray:
    from dtaidistance import dtw_ndim

    band = [max(len(query_f), len(c)) // 5 + 5 for c in library_f]
    return np.array(
        [dtw_ndim.distance_fast(query_f, c, window=w) for c, w in zip(library_f, band, strict=True)]
    )


def run_group(rows: list[dict], held: str, shift_names: list[str], every: int) -> list[dict]:
    lib_rows = [r for r in rows if r["dataset"] == "dataset-2" and not in_group(r, held)]
    query_rows = [r for r in rows if in_group(r, held)][::every]
    lib = train(
        build_library([(DATA / r["path"], r["content"]) for r in lib_rows]), TrainSettings()
    )
    library_f = [
        features(clip_features(load_bvh(DATA / r["path"]), lib.scheme))
        for r in progress(lib_rows, label="library")
    ]
    labels = [r["content"] for r in lib_rows]
    cells = []
    for shift in shift_names:
        hits: dict[str, int] = {"code vote": 0}
        hits |= {f"{k} @ {s}": 0 for k in FEATURES for s in (*SHORTLISTS, "all")}
        n = 0
        started = time.perf_counter()
        for seed, r in enumerate(progress(query_rows, label=shift[:7].ljust(7))):
            if shift.startswith("gestures") and not r["content"].startswith(ARMS):
                continue
            clip = clip_features(load_bvh(DATA / r["path"]), lib.scheme)
            truth = r["content"]
            if shift != "as captured":
                clip = clip_features(shifts.shift_clip(clip, shift, seed), lib.scheme)
                truth = shifts.shifted_label(truth, shift)
            n += 1
            found = query(lib, clip_sequences(clip), top=max(SHORTLISTS), mode="exact")
            order = [m.clip for m in found.matches]
            hits["code vote"] += (found.stats.knn_label or found.label) == truth
            qf = features(clip)
            for k in FEATURES:
                d = distances(qf[k], [f[k] for f in library_f])
                hits[f"{k} @ all"] += labels[int(np.argmin(d))] == truth
                for size in SHORTLISTS:
                    shortlist = order[:size]
                    best = shortlist[int(np.argmin(d[shortlist]))]
                    hits[f"{k} @ {size}"] += labels[best] == truth
        cells.append(
            {
                "group": held,
                "shift": shift,
                "queries": n,
                "library": len(lib),
                "accuracy": {k: round(v / max(n, 1), 4) for k, v in hits.items()},
                "seconds": round(time.perf_counter() - started, 1),
            }
        )
        print(cells[-1], flush=True)
    return cells


def markdown_table(doc: dict) -> str:
    """A row per group and shift: the code vote, then each feature set's 1-NN accuracy
    among the code search's first 30 clips and among all."""
    header = ["group", "shift", "queries", "code vote"]
    header += [f"{k} (top 30 / all)" for k in FEATURES]
    rows = []
    for c in doc["cells"]:
        a = c["accuracy"]
        rows.append(
            [c["group"], c["shift"], c["queries"], f"{a['code vote']:.3f}"]
            + [f"{a[f'{k} @ 30']:.3f} / {a[f'{k} @ all']:.3f}" for k in FEATURES]
        )
    return markdown(header, rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--every", type=int, default=3, help="every N-th clip of a group a query (3)")
    ap.add_argument("--shifts", nargs="*", default=["gestures-0.6", "mirrored"],
                    help="synthetic shifts beside 'as captured' (engine.shifts.SHIFTS)")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/rerank_choice.json"))
    args = ap.parse_args()
    rows = rows_of()
    cells = []
    for held in GROUPS:
        cells += run_group(rows, held, ["as captured", *args.shifts], args.every)
    doc = {"fps": FPS, "shortlists": list(SHORTLISTS), "features": list(FEATURES), "cells": cells}
    print(markdown_table(doc))
    write_results(args.out, doc)


if __name__ == "__main__":
    main()
