"""Which vector index the indexed search uses: faiss, hnswlib and usearch on the same vectors.

Run from the project root (``pip install -e '.[index-choice]'`` for hnswlib and usearch)::

    python benchmarks/index_choice.py       # table, and benchmarks/results/index_choice.json

Vectors: the projected clip vectors (:mod:`mocaprec.engine.index`) of a ``--size``-segment library
made as ``bench_scale.py`` makes it (session A's real 2-s segments, then augmented
copies). Queries: the vectors of the 2-s windows of every dataset-1 take, performers no
library holds (as ``embedding_choice.py``). For each index: build time on two threads,
search time on one (median ms per query, the ``--k`` nearest, as the indexed search asks
for its candidates), recall of the brute-force ``k`` nearest, and whether the built index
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
from bench_scale import scale_library  # noqa: E402
from embedding_choice import dataset_1_windows  # noqa: E402

from mocaprec.engine.embedding import embed_sequences  # noqa: E402
from mocaprec.engine.index import IndexSettings, build_index, library_vectors, lists_for  # noqa: E402

PROBES = (16, 32, 64, 128)


def vectors(size: int) -> tuple[np.ndarray, np.ndarray]:
    lib = scale_library(size)
    index = build_index(lib)
    base = index.project(library_vectors(lib, weights=index.weights))
    dw = lib.dtw.duration_weight
    queries = [embed_sequences(seqs, index.weights, dw) for seqs, _, _ in dataset_1_windows()]
    return base, index.project(np.stack(queries))


def brute(base: np.ndarray, queries: np.ndarray, k: int) -> np.ndarray:
    norms = (base**2).sum(1)
    return np.stack([np.argpartition(norms - 2 * base @ q, k)[:k] for q in queries])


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


def candidates(base: np.ndarray, k: int) -> dict:
    """name: (build, search, deletes) of each index, as the indexed search would set it up."""
    import faiss
    import hnswlib
    from usearch.index import Index

    def hnsw(ef):
        def build():
            p = hnswlib.Index(space="l2", dim=base.shape[1])
            p.init_index(len(base), ef_construction=200, M=16)
            p.add_items(base, np.arange(len(base)), num_threads=2)
            p.set_ef(ef)
            return p

        return build

    def faiss_index(spec, probes=0):
        def build():
            faiss.omp_set_num_threads(2)
            idx = faiss.index_factory(base.shape[1], spec)
            if not idx.is_trained:
                idx.train(base)
            if probes:
                idx.nprobe = probes
            else:
                idx.hnsw.efConstruction = 200
            idx.add(base)
            if not probes:
                idx.hnsw.efSearch = k
            faiss.omp_set_num_threads(1)
            return idx

        return build

    def usearch_index(dtype):
        def build():
            u = Index(ndim=base.shape[1], metric="l2sq", dtype=dtype, connectivity=16,
                      expansion_add=200, expansion_search=k)  # fmt: skip
            u.add(np.arange(len(base)), base, threads=2)
            return u

        return build

    def faiss_search(i, q):
        return i.search(q[None], k)[1][0]

    lists = lists_for(len(base))
    ivf = {
        f"faiss IVF{lists},{codec} probes {p}": (
            faiss_index(f"IVF{lists},{codec}", p),
            faiss_search,
            True,
        )
        for codec in ("Flat", "SQ8")
        for p in PROBES
    }
    return ivf | {
        "hnswlib HNSW M16, ef = k": (
            hnsw(k),
            lambda p, q: p.knn_query(q, k=k, num_threads=1)[0][0],
            True,
        ),
        "hnswlib HNSW M16, ef = 2k": (
            hnsw(2 * k),
            lambda p, q: p.knn_query(q, k=k, num_threads=1)[0][0],
            True,
        ),
        "faiss HNSW32": (faiss_index("HNSW32"), faiss_search, False),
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


def figures(load) -> dict[str, str]:
    doc = load("index_choice")
    default = IndexSettings()
    codec = {"flat": "Flat", "sq8": "SQ8"}[default.codec]
    ivf = next(r for name, r in doc["rows"].items()
               if name.endswith(f",{codec} probes {default.probes}"))  # fmt: skip
    hnsw = doc["rows"]["hnswlib HNSW M16, ef = k"]
    return {
        "vectors": f"{doc['vectors']:,}",
        "queries": f"{doc['queries']}",
        "k": f"{doc['k']:,}",
        "ivf_recall": f"{ivf['recall']:.3f}",
        "ivf_ms": f"{ivf['ms']:.2f}",
        "hnsw_recall": f"{hnsw['recall']:.3f}",
        "hnsw_ms": f"{hnsw['ms']:.2f}",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=100_000)
    ap.add_argument("--k", type=int, default=IndexSettings().candidates,
                    help="nearest asked for (the candidates)")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "index_choice.json"))
    args = ap.parse_args()
    base, queries = vectors(args.size)
    truth = brute(base, queries, args.k)
    rows = {}
    for name, (build, search, deletes) in candidates(base, args.k).items():
        rows[name] = timed(build, search, queries, truth, args.k) | {"deletes": deletes}
        print(name, rows[name], flush=True)
    doc = {"vectors": len(base), "dim": base.shape[1], "queries": len(queries), "k": args.k,
           "rows": rows}  # fmt: skip
    print(markdown_table(doc))
    write_results(args.out, doc)


if __name__ == "__main__":
    main()
