"""How many candidates the indexed search ranks by default, by the library's size: at each
size and each count, its agreement with exact and its speed against the cascade.

Run from the project root::

    python benchmarks/candidates_choice.py    # table, and benchmarks/results/candidates_choice.json

Libraries: ``--sizes`` segments as ``bench_scale.py`` makes them (session A's real 2-s
segments, then augmented copies; its tree and weights learned from the real ones), each
with the index ``library index`` builds. Queries: the 2-s windows, one a second, of every
dataset-1 take, as ``embedding_choice.py`` chooses the vectors: other performers than
either session of dataset 2, so that the default is not chosen on the session B windows
``bench_scale.py`` reports. Per size: the cascade's and exact's ms per window; then the
indexed search with each of ``--counts`` candidates: its ms, its speed-up over the
cascade (medians of the same windows, one after another in this process), its top-5
recall against exact's (``bench_scale.recall_of``) and its top clip's label against
exact's. The row of the default (:func:`mocaprec.engine.index.candidates_for`) is marked.
``--shift NAME`` scores it on session B's windows under a synthetic shift instead
(``--sizes 10000 --shift jittered --out ...``: the default chosen above, on another
performer group and a shift).
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402
from bench_scale import TOP, recall_of, scale_library  # noqa: E402
from embedding_choice import dataset_1_windows  # noqa: E402
from index_shifts import shifted_windows  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.index import attach, build_index, candidates_for  # noqa: E402
from mocaprec.engine.retrieval import query  # noqa: E402
from mocaprec.engine.shifts import SHIFTS  # noqa: E402

SIZES = (10000, 30000, 100000)
COUNTS = (100, 200, 400, 700, 1000, 1500)
#: the shifts the docs quote a run of at 10,000 segments (``--sizes 10000 --shift NAME --out
#: benchmarks/results/candidates_choice_NAME.json``)
SHIFTED = ("jittered", "tempo-1.4", "gestures-0.6")


def _ms(res) -> float:
    return 1000 * res.stats.seconds


def _label(res) -> str | None:
    return res.matches[0].label if res.matches else None


def size_row(size: int, windows: list, counts: list[int]) -> dict:
    """The cascade, exact and the indexed search at each of ``counts`` on a library of
    ``size`` segments."""
    lib = scale_library(size)
    attach(lib, build_index(lib))
    index = lib.cache["index"]
    ran = {"cascade": [], "exact": []}
    for seqs, rule, rises in progress(windows, label=f"{size:>7,} "):
        for mode in ran:
            ran[mode].append(query(lib, seqs, top=TOP, mode=mode, rule=rule, hand_rises=rises))
    cascade = float(np.median([_ms(r) for r in ran["cascade"]]))
    rows = []
    kept = index.settings
    for k in counts:
        index.settings = replace(kept, candidates=k)
        got = [query(lib, seqs, top=TOP, mode="indexed", rule=rule, hand_rises=rises)
               for seqs, rule, rises in windows]  # fmt: skip
        ms = float(np.median([_ms(r) for r in got]))
        rows.append({
            "candidates": k,
            "ms_p50": ms,
            "speedup": cascade / ms,
            "recall_top5": float(np.mean([recall_of(e, r)[0] for e, r in
                                          zip(ran["exact"], got, strict=True)])),
            "top1_label_agreement": float(np.mean([_label(e) == _label(r) for e, r in
                                                   zip(ran["exact"], got, strict=True)])),
        })  # fmt: skip
        print(size, rows[-1], flush=True)
    index.settings = kept
    return {
        "segments": len(lib),
        "default_candidates": candidates_for(len(lib)),
        "cascade_ms_p50": cascade,
        "exact_ms_p50": float(np.median([_ms(r) for r in ran["exact"]])),
        "cascade_top1_label_agreement": float(np.mean([_label(e) == _label(c) for e, c in
                                                       zip(ran["exact"], ran["cascade"],
                                                           strict=True)])),
        "counts": rows,
    }  # fmt: skip


def markdown_table(doc: dict) -> str:
    """Speed-up over the cascade, top-5 recall and top-1 label, by size (rows) and count."""
    out = []
    for r in doc["rows"]:
        for c in r["counts"]:
            mark = " (default)" if c["candidates"] == r["default_candidates"] else ""
            out.append([f"{r['segments']:,}", f"{c['candidates']:,}{mark}",
                        f"{c['ms_p50']:.2f}", f"{c['speedup']:.1f}", f"{c['recall_top5']:.3f}",
                        f"{c['top1_label_agreement']:.3f}"])  # fmt: skip
    header = ["segments", "candidates", "ms p50", "× cascade", "top-5 recall",
              "top-1 label = exact's"]  # fmt: skip
    return markdown(header, out)


def _count_figures(name: str, counts: list[dict]) -> dict[str, str]:
    """Speed-up, recall and top-1 label of each count, as ``NAME_COUNT_...``."""
    out = {}
    for c in counts:
        key = f"{name}_{c['candidates']}"
        out[f"{key}_speedup"] = f"{c['speedup']:.1f}"
        out[f"{key}_recall"] = f"{c['recall_top5']:.3f}"
        out[f"{key}_top1"] = f"{c['top1_label_agreement']:.3f}"
    return out


def figures(load) -> dict[str, str]:
    """The figures the docs quote (``{{candidates_choice:NAME}}``): of the smallest, middle
    and largest libraries (``small``, ``mid``, ``big``), by the candidates ranked."""
    doc = load("candidates_choice")
    rows = doc["rows"]
    out = {"windows": f"{doc['queries']}"}
    for name, r in (("small", rows[0]), ("mid", rows[len(rows) // 2]), ("big", rows[-1])):
        out[name] = f"{r['segments']:,}"
        out[f"{name}_cascade"] = f"{r['cascade_ms_p50']:.1f}"
        out[f"{name}_cascade_top1"] = f"{r['cascade_top1_label_agreement']:.3f}"
        out[f"{name}_default"] = f"{r['default_candidates']:,}"
        out |= _count_figures(name, r["counts"])
    for shift in SHIFTED:  # the 10k runs of --shift: the default on session B, shifted
        row = load(f"candidates_choice_{shift}")["rows"][0]
        name = re.sub(r"\W", "_", shift)  # tempo-1.4: tempo_1_4
        out[f"{name}_cascade_top1"] = f"{row['cascade_top1_label_agreement']:.3f}"
        out |= _count_figures(name, row["counts"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)), help="library segments")
    ap.add_argument("--counts", default=",".join(map(str, COUNTS)), help="candidates to try")
    ap.add_argument("--shift", choices=SHIFTS, help="instead of dataset-1's windows, those of "
                    "session B's takes under this synthetic shift (as index_shifts.py makes them)")  # fmt: skip
    ap.add_argument(
        "--out", default=str(ROOT / "benchmarks" / "results" / "candidates_choice.json")
    )
    args = ap.parse_args()
    windows = shifted_windows(20, 1)[args.shift] if args.shift else dataset_1_windows()
    counts = sorted({int(c) for c in args.counts.split(",")})
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        # the default's own count beside the grid's, so that its row is measured too
        rows.append(size_row(size, windows, sorted({*counts, candidates_for(size)})))
    doc = {"queries": len(windows), "shift": args.shift, "top": TOP, "rows": rows}
    write_results(Path(args.out), doc)
    print(markdown_table(doc))


if __name__ == "__main__":
    main()
