"""How the index's vectors are made: parts of equal time or of equal element count, the
weight of the keyspace count, and the axes and codec they are kept in, by the exact
search's nearest clips they find.

Run from the project root::

    python benchmarks/embedding_choice.py       # table, and benchmarks/results/embedding_choice.json

Library: ``--size`` segments as ``bench_scale.py`` makes them (session A's real 2-s
segments, then augmented copies; its tree and weights learned from the real ones).
Queries: the 2-s windows, one a second, of every dataset-1 take: other performers than
either session of dataset 2, so that the choice is not made on the session B windows
``bench_scale.py`` reports (nor on the library's own performers). For each
:class:`mocaprec.engine.embedding.Embedding` of the grid, the index is built as ``library index``
builds it and each window's ``--candidates`` candidates are taken from it: the share of
``exact``'s top 5 among them (the indexed search's top-5 recall: it ranks them as exact
does). Then, for the chosen embedding, each of :data:`DIMS` principal axes kept as each
of :data:`mocaprec.engine.index.CODECS`: the same share, and the ms of the index's search
alone (one thread).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_results  # noqa: E402
from bench_scale import TOP, scale_library  # noqa: E402
from eval_retrieval import DATA  # noqa: E402
from eval_windows import windows  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.clip import load_clip  # noqa: E402
from mocaprec.engine.embedding import ALONG, Embedding, embed_sequences  # noqa: E402
from mocaprec.engine.index import CODECS, IndexSettings, build_index  # noqa: E402
from mocaprec.engine.retrieval import query  # noqa: E402

COUNT_WEIGHTS = (0.25, 0.5, 1.0, 1.5, 2.0)
#: principal axes the vectors are projected onto, of the embedding's 288
DIMS = (64, 96, 128, 192)


def dataset_1_windows() -> list:
    with open(DATA / "manifest.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["dataset"] == "dataset-1"]
    return [w for r in rows for w in windows(load_clip(DATA / r["path"]))]


def markdown_table(doc: dict) -> str:
    weights = sorted({r["count_weight"] for r in doc["rows"]})
    lines = [
        f"| parts of equal … | {' | '.join(f'count weight {w:g}' for w in weights)} |",
        "| --- |" + " --- |" * len(weights),
    ]
    for along in ALONG:
        got = {r["count_weight"]: r["recall_top5"] for r in doc["rows"] if r["along"] == along}
        cells = " | ".join(f"{got[w]:.3f}" if w in got else "" for w in weights)
        lines.append(f"| {'element count' if along == 'elements' else along} | {cells} |")
    return "\n".join(lines)


def projections_table(doc: dict) -> str:
    """Recall and search time by the axes kept (rows) and how each number is kept."""
    lines = [
        f"| axes | {' | '.join(f'{c}: recall, search ms' for c in CODECS)} |",
        "| --- |" + " --- |" * len(CODECS),
    ]
    for dim in sorted({r["dim"] for r in doc["projections"]}):
        got = {r["codec"]: r for r in doc["projections"] if r["dim"] == dim}
        cells = [f"{got[c]['recall_top5']:.3f}, {got[c]['search_ms']:.2f}" for c in CODECS]
        lines.append(f"| {dim} | {' | '.join(cells)} |")
    return "\n".join(lines)


def figures(load) -> dict[str, str]:
    doc = load("embedding_choice")
    chosen = asdict(Embedding())
    got = {(r["along"], r["count_weight"]): r["recall_top5"] for r in doc["rows"]}
    projected = {(r["dim"], r["codec"]): r for r in doc["projections"]}
    default = IndexSettings()
    return {
        "segments": f"{doc['segments']:,}",
        "windows": f"{doc['queries']}",
        "candidates": f"{doc['candidates']:,}",
        "chosen": f"{got[chosen['along'], chosen['count_weight']]:.3f}",
        "before": f"{got['time', 0.5]:.3f}",
        "sq8_128": f"{projected[default.dim, default.codec]['recall_top5']:.3f}",
        "sq8_128_ms": f"{projected[default.dim, default.codec]['search_ms']:.2f}",
        "flat_64": f"{projected[64, 'flat']['recall_top5']:.3f}",
        "flat_64_ms": f"{projected[64, 'flat']['search_ms']:.2f}",
        "flat_128": f"{projected[128, 'flat']['recall_top5']:.3f}",
    }


def recall(lib, index, queries: list, exact: list, embedding: Embedding) -> tuple[float, float]:
    """The share of ``exact``'s top 5 among ``index``'s candidates of each query, and the ms
    of its search alone."""
    import faiss

    shares, seconds = [], 0.0
    before = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        for (seqs, _, _), want in zip(queries, exact, strict=True):
            vector = embed_sequences(seqs, index.weights, lib.dtw.duration_weight, embedding)
            started = time.perf_counter()
            got = set(index.candidates(vector).tolist())
            seconds += time.perf_counter() - started
            shares.append(len(want & got) / len(want) if want else 1.0)
    finally:
        faiss.omp_set_num_threads(before)
    return float(np.mean(shares)), 1000 * seconds / len(queries)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=100000, help="library segments")
    ap.add_argument("--candidates", type=int, default=IndexSettings().candidates)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "embedding_choice.json"))
    args = ap.parse_args()
    lib = scale_library(args.size)
    queries = dataset_1_windows()
    exact = [
        {
            m.clip
            for m in query(lib, seqs, top=TOP, mode="exact", rule=rule, hand_rises=rises).matches
        }
        for seqs, rule, rises in progress(queries, label="exact  ")
    ]
    rows = []
    settings = IndexSettings(candidates=args.candidates)
    for along in ALONG:
        for count_weight in COUNT_WEIGHTS:
            embedding = Embedding(along, count_weight)
            index = build_index(lib, settings, embedding=embedding)
            share, _ = recall(lib, index, queries, exact, embedding)
            rows.append(asdict(embedding) | {"recall_top5": share})
            print(rows[-1], flush=True)
    projections = []
    for dim in DIMS:
        for codec in CODECS:
            index = build_index(
                lib, IndexSettings(dim=dim, codec=codec, candidates=args.candidates)
            )
            share, ms = recall(lib, index, queries, exact, Embedding())
            projections.append({"dim": dim, "codec": codec, "recall_top5": share, "search_ms": ms})
            print(projections[-1], flush=True)
    doc = {"segments": len(lib), "queries": len(queries), "candidates": args.candidates,
           "top": TOP, "rows": rows, "projections": projections}  # fmt: skip
    write_results(Path(args.out), doc)
    print(markdown_table(doc))
    print(projections_table(doc))


if __name__ == "__main__":
    main()
