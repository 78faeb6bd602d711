"""A live window's query with and without the motion stage, side by side in one run.

Run from the project root::

    python benchmarks/bench_rerank.py     # table, and benchmarks/results/bench_rerank.json

Library: 2-s segments every 0.5 s of every dataset-2 take of session A (active, elderly,
exhausted), as ``serve`` is given a ``--segment 2`` library (about 8,000 segments), trained
with ``--segment``'s defaults. Queries: the 2-s windows, one a second, of every
``--every``-th take of session B (masculine, normal: performers the library has not),
each as the service's query worker makes it (its sequences, rule label, hands' rise and
motion features). For each way of searching, the time a query takes (p50, p99, on one
thread, the kernels compiled first) and what it says: the label (vote and rules), the
vote alone, and the nearest clip's content; ``codes`` is the same library without its
motion features (the codes rank alone, as before the stage), ``codes + motion`` the
default.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402
from eval_generalization import DATA, rows_of  # noqa: E402
from eval_windows import motion_windows  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.clip import load_clip  # noqa: E402
from mocaprec.engine.library import build_library  # noqa: E402
from mocaprec.engine.retrieval import query  # noqa: E402
from mocaprec.engine.training import TrainSettings, train  # noqa: E402

SESSION_A = {"active", "elderly", "exhausted"}
#: (row name, search mode, whether the motion stage ranks)
WAYS = (
    ("cascade, codes", "cascade", False),
    ("cascade, codes + motion", "cascade", True),
    ("exact, codes", "exact", False),
    ("exact, codes + motion", "exact", True),
)
TOP = 5


def measure(lib, windows: list, mode: str, moving: bool) -> dict:
    searched = lib if moving else replace(lib, motion=None, cache={})
    for seqs, rule, rises, motion, _ in windows[:5]:  # the kernels compiled, the caches made
        query(searched, seqs, top=TOP, mode=mode, rule=rule, hand_rises=rises, motion=motion)
    seconds, label, vote, first = [], 0, 0, 0
    for (seqs, rule, rises, motion), truth in progress(
        [(w[:4], w[4]) for w in windows], label=f"{mode[:7]:<7}"
    ):
        started = time.perf_counter()
        got = query(searched, seqs, top=TOP, mode=mode, rule=rule, hand_rises=rises,
                    motion=motion)  # fmt: skip
        seconds.append(time.perf_counter() - started)
        label += got.label == truth
        vote += (got.stats.knn_label or got.label) == truth
        first += bool(got.matches) and got.matches[0].label == truth
    n = len(windows)
    ms = np.array(seconds) * 1e3
    return {
        "ms_p50": round(float(np.percentile(ms, 50)), 3),
        "ms_p99": round(float(np.percentile(ms, 99)), 3),
        "label": round(label / n, 4),
        "vote": round(vote / n, 4),
        "nearest": round(first / n, 4),
    }


def markdown_table(doc: dict) -> str:
    """A row per way of searching: its time and what it says of the held-apart windows."""
    header = ["search", "ms p50", "ms p99", "label", "vote alone", "nearest clip"]
    rows = [
        [r["search"], f"{r['ms_p50']:.2f}", f"{r['ms_p99']:.2f}", f"{r['label']:.3f}",
         f"{r['vote']:.3f}", f"{r['nearest']:.3f}"]
        for r in doc["rows"]
    ]  # fmt: skip
    return markdown(header, rows)


def figures(load) -> dict[str, str]:
    """The docs' figures of ``bench_rerank.json`` (``{{bench_rerank:NAME}}``)."""
    doc = load("bench_rerank")
    rows = {r["search"]: r for r in doc["rows"]}
    codes, both = rows["cascade, codes"], rows["cascade, codes + motion"]
    return {
        "segments": f"{doc['segments']:,}",
        "windows": f"{doc['windows']:,}",
        "codes_p50": f"{codes['ms_p50']:.2f}",
        "motion_p50": f"{both['ms_p50']:.2f}",
        "ratio": f"{both['ms_p50'] / codes['ms_p50']:.2f}",
        "codes_vote": f"{codes['vote']:.3f}",
        "motion_vote": f"{both['vote']:.3f}",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--every", type=int, default=8, help="every N-th take of session B (8)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_rerank.json"))
    args = ap.parse_args()
    rows = [r for r in rows_of() if r["dataset"] == "dataset-2"]
    a = [(DATA / r["path"], r["content"]) for r in rows if r["style"] in SESSION_A]
    b = [r for r in rows if r["style"] not in SESSION_A][:: args.every]
    lib = train(
        build_library(
            a, segment=2.0, segment_hop=0.5, wrap=lambda xs: progress(xs, label="library")
        ),
        TrainSettings(uniform_mix=0.5),
    )
    windows = []
    for r in progress(b, label="windows"):
        clip = load_clip(DATA / r["path"], lib.scheme)
        windows += [(*w, r["content"]) for w in motion_windows(clip)]
    out = []
    for name, mode, moving in WAYS:
        out.append({"search": name} | measure(lib, windows, mode, moving))
        print(out[-1], flush=True)
    doc = {"segments": len(lib), "windows": len(windows), "top": TOP, "rows": out}
    print(markdown_table(doc))
    write_results(args.out, doc)


if __name__ == "__main__":
    main()
