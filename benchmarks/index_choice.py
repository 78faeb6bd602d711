"""Which vector index the indexed search uses: hnswlib, faiss and usearch on the same vectors.

Run from the project root (``pip install -e '.[index-choice]'`` for faiss-cpu and usearch)::

    python benchmarks/index_choice.py       # table, and benchmarks/results/index_choice.json

Vectors: the projected clip vectors (:mod:`engine.index`) of the 7,914 real 2-s segments
of session A (as ``bench_scale.py`` cuts them), then noisy copies of them (Gaussian, 0.05
a number) up to ``--size``; queries: ``--queries`` real vectors with noise of 0.1. For
each index: build time on two threads, search time on one (median ms per query, the
``--k`` nearest), recall of the brute-force ``k`` nearest, and whether the built index
can delete vectors (``library remove`` keeps the index current by deleting).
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

from _results import write_results  # noqa: E402
from bench_scale import HOP, SEGMENT  # noqa: E402
from eval_retrieval import DATA, rows_of  # noqa: E402

from engine.index import build_index, library_vectors  # noqa: E402
from engine.library import build_library  # noqa: E402


def vectors(size: int, queries: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    items = [(DATA / r["path"], r["content"]) for r in rows_of("A")]
    lib = build_library(items, segment=SEGMENT, segment_hop=HOP)
    index = build_index(lib)
    real = index.project(library_vectors(lib))
    copies = -(-size // len(real))
    noisy = [real] + [real + rng.normal(0, 0.05, real.shape) for _ in range(copies - 1)]
    base = np.ascontiguousarray(np.concatenate(noisy)[:size], dtype=np.float32)
    picked = real[rng.choice(len(real), queries)]
    return base, np.ascontiguousarray(picked + rng.normal(0, 0.1, picked.shape), np.float32)


def brute(base: np.ndarray, queries: np.ndarray, k: int) -> np.ndarray:
    d = (queries**2).sum(1)[:, None] - 2 * queries @ base.T + (base**2).sum(1)[None]
    return np.argsort(d, axis=1)[:, :k]


def timed(build, search, queries: np.ndarray, truth: np.ndarray, k: int) -> dict:
    started = time.perf_counter()
    index = build()
    built = time.perf_counter() - started
    ms, found = [], []
    for q in queries:
        t = time.perf_counter()
        found.append(search(index, q))
        ms.append(1000 * (time.perf_counter() - t))
    recall = np.mean([len(set(f) & set(t)) / k for f, t in zip(found, truth, strict=True)])
    return {"build_seconds": built, "ms": float(np.median(ms)), "recall": float(recall)}


def candidates(base: np.ndarray, k: int, ef: int) -> dict:
    """name: (build, search, deletes) of each index, as the indexed search would set it up."""
    import faiss
    import hnswlib
    from usearch.index import Index

    def hnsw():
        p = hnswlib.Index(space="l2", dim=base.shape[1])
        p.init_index(len(base), ef_construction=200, M=16)
        p.add_items(base, np.arange(len(base)), num_threads=2)
        p.set_ef(ef)
        return p

    def faiss_index(spec):
        def build():
            faiss.omp_set_num_threads(2)
            idx = faiss.index_factory(base.shape[1], spec)
            if not idx.is_trained:
                idx.train(base)
            idx.hnsw.efConstruction = 200
            idx.add(base)
            idx.hnsw.efSearch = ef
            faiss.omp_set_num_threads(1)
            return idx

        return build

    def usearch_index(dtype):
        def build():
            u = Index(ndim=base.shape[1], metric="l2sq", dtype=dtype, connectivity=16,
                      expansion_add=200, expansion_search=ef)  # fmt: skip
            u.add(np.arange(len(base)), base, threads=2)
            return u

        return build

    return {
        "hnswlib HNSW M16": (hnsw, lambda p, q: p.knn_query(q, k=k, num_threads=1)[0][0], True),
        "faiss HNSW32": (faiss_index("HNSW32"), lambda i, q: i.search(q[None], k)[1][0], False),
        "faiss HNSW32,SQ8": (
            faiss_index("HNSW32,SQ8"),
            lambda i, q: i.search(q[None], k)[1][0],
            False,
        ),
        "usearch f32": (usearch_index("f32"), lambda u, q: u.search(q, k, threads=1).keys, True),
        "usearch i8": (usearch_index("i8"), lambda u, q: u.search(q, k, threads=1).keys, True),
    }


def markdown_table(doc: dict) -> str:
    """The docs' table of a run (the docs hook renders it from the committed JSON)."""
    lines = [
        "| index | build s (2 threads) | ms per query | recall | deletes vectors |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, r in doc["rows"].items():
        lines.append(
            f"| {name} | {r['build_seconds']:.1f} | {r['ms']:.2f} | {r['recall']:.3f} | "
            f"{'yes' if r['deletes'] else 'no'} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=100_000)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--k", type=int, default=800, help="nearest asked for (the candidates)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "index_choice.json"))
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    base, queries = vectors(args.size, args.queries, rng)
    truth = brute(base, queries, args.k)
    rows = {}
    for name, (build, search, deletes) in candidates(base, args.k, args.k).items():
        rows[name] = timed(build, search, queries, truth, args.k) | {"deletes": deletes}
        print(name, rows[name], flush=True)
    doc = {"vectors": len(base), "dim": base.shape[1], "queries": len(queries), "k": args.k,
           "rows": rows}  # fmt: skip
    print(markdown_table(doc))
    write_results(args.out, doc)


if __name__ == "__main__":
    main()
