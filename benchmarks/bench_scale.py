"""Nearest clips from large libraries: the indexed search against the cascade, exact and all.

Run from the project root::

    python benchmarks/bench_scale.py                              # 10k, 100k and 1M segments
    python benchmarks/bench_scale.py --sizes 10000,100000         # quicker
    python benchmarks/bench_scale.py --sizes 1000000 --save scale_1m.lib   # keep it, for
    python benchmarks/bench_stream.py --library scale_1m.lib --performers 32
    python benchmarks/bench_scale.py --profile-load scale_1m.lib  # where its load's time goes
    python benchmarks/bench_scale.py --profile-query scale_1m.lib # and a query's

Library: 2-s segments every 0.5 s of every dataset-2 take of session A (active, elderly,
exhausted): 7,914 real segments of 1,251 takes. Larger libraries add **augmented** copies
of those takes (:func:`mocaprec.engine.shifts.augmented`: another tempo, arm and leg lengths, arm
amplitude, jitter, half of them mirrored with their labels' sides swapped), cut alike,
until the size is reached: the copies are label-preserving but not new performers, and
the figures of quality are on real queries. The tree and weights are learned from the
real segments alone and used by every size (the cascade needs them).

Queries: the 2-s windows, one a second, of ``--queries`` takes of session B (masculine,
normal): performers no library holds, each window with its rule label and hands' rise as
the service queries it. Per size: ms per query of ``indexed`` (every query), ``exact``
(every query), ``cascade`` and ``all`` (the first ``--slow-queries`` at 1M and above, the
sizes' linear cost); the indexed search's top-5 recall against ``exact``'s top 5, its top
clip's label against exact's, its published label against exact's; the cascade's
agreement alike; the index's build time (2 threads), its files' size; and in a fresh
process, the time to load the library and its index (``open_library``, what ``serve``
does before it listens; the library's and the index's part of it apart) and the resident
memory after (the median of three such processes, started once the builder let go of
its copies). At the largest size, the indexed search again with each of ``--curve``
candidates: its time, recall and top-1 label against exact's. Writes
``benchmarks/results/bench_scale.json``, ``bench_scale.png`` (ms per query against
library size, log-log) and ``bench_scale_curve.png`` (the largest library's candidates
against agreement and time).
"""

from __future__ import annotations

import argparse
import gc
import json
import multiprocessing
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_results  # noqa: E402
from eval_retrieval import DATA, rows_of  # noqa: E402
from eval_windows import windows  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.clip import load_clip  # noqa: E402
from mocaprec.engine.dtw import DtwSettings  # noqa: E402
from mocaprec.engine.features import BodyParams, PartitionScheme, space_codes  # noqa: E402
from mocaprec.engine.index import IndexSettings, attach, build_index, index_files  # noqa: E402
from mocaprec.engine.library import Library, clip_entries, pack, save_library  # noqa: E402
from mocaprec.engine.retrieval import query  # noqa: E402
from mocaprec.engine.shifts import augmented, mirrored_label  # noqa: E402
from mocaprec.engine.training import TrainSettings, train  # noqa: E402

SEGMENT, HOP = 2.0, 0.5
#: fresh processes timed loading each library (the median is reported: a start-up's
#: time moves by a fair part of a second from one to the next)
READY_RUNS = 3
MODES = ("indexed", "cascade", "exact", "all")
TOP = 5

_TAKES: list = []  # the worker processes' takes (set by _init)


def _init(rows: list[dict]) -> None:
    _TAKES[:] = [(r, load_clip(DATA / r["path"])) for r in rows]


def _copy(k: int) -> list:
    """Library entries of copy ``k`` of every take (``k = 0``: the takes themselves)."""
    out = []
    rng = np.random.default_rng(k)
    for r, clip in _TAKES:
        label, ident, source = r["content"], Path(r["path"]).name.removesuffix(".bvh.gz"), r["path"]
        if k == 0:
            codes, fps = clip.codes, clip.body.fps
        else:
            model, fps, scale, mirror = augmented(clip, rng)
            codes = space_codes(model, BodyParams(clip.body.up, scale, fps), clip.scheme)
            label = mirrored_label(label) if mirror else label
            ident, source = f"{ident}~{k}", f"{source} (augmented {k})"
        out.extend(clip_entries(codes, fps, ident, source, label, SEGMENT, HOP, clip.scheme))
    return out


def entries(size: int, made: list, pool) -> list:
    """The first ``size`` entries: the real ones (``made[0]``), then augmented copies,
    made in ``pool`` as needed and kept in ``made`` for the next size."""
    need = -(-size // len(made[0]))
    todo = list(range(len(made), need))
    for batch in progress(pool.imap(_copy, todo), total=len(todo), label="copies "):
        made.append(batch)
    return [e for batch in made for e in batch][:size]


def library_of(entries_: list, trained: Library | None = None) -> Library:
    """A library of ``entries_``, with the tree and weights of ``trained`` where given."""
    infos = tuple(info for info, _ in entries_)
    elements, offsets = pack([seqs for _, seqs in entries_])
    lib = Library(infos, PartitionScheme(), DtwSettings(), elements, offsets)
    return lib if trained is None else lib.with_model(trained.model)


def scale_library(size: int) -> Library:
    """A library of ``size`` segments as the table's rows make it (for the other programs
    that choose the index by it)."""
    with multiprocessing.get_context("fork").Pool(2, _init, (rows_of("A"),)) as pool:
        made = [pool.apply(_copy, (0,))]
        trained = train(library_of(made[0]), TrainSettings(uniform_mix=0.5))
        return library_of(entries(size, made, pool), trained)


def ready(path: Path, queries: int, seed: int) -> dict:
    """Load time and resident memory of ``open_library`` in a fresh process (this program
    with ``--ready``), from the interpreter's start to its ready line; of that, the seconds
    reading the library and reading its index; then, as ``serve`` would search it, the
    ms of the indexed search of the query windows one after another in that process."""
    started = time.perf_counter()
    cmd = [sys.executable, __file__, "--ready", str(path), "--queries", str(queries),
           "--seed", str(seed)]  # fmt: skip
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) as proc:
        assert proc.stdout is not None
        doc = json.loads(proc.stdout.readline())
        doc["seconds"] = time.perf_counter() - started
        doc["served_ms"] = json.loads(proc.stdout.readline())
    assert proc.returncode == 0, proc.returncode
    return doc


def _timed(spent: dict[str, float], name: str, f):
    """``f``, adding the seconds of each call to ``spent[name]``."""

    def run(*args, **kwargs):
        started = time.perf_counter()
        out = f(*args, **kwargs)
        spent[name] = spent.get(name, 0.0) + time.perf_counter() - started
        return out

    return run


def _ready(path: str, make_queries) -> None:
    from mocaprec.engine import index, library

    timed: dict[str, float] = {}
    # open_library, timed in its two parts (the index file's CRC runs beside the first)
    index.load_library = _timed(timed, "load_library", library.load_library)
    index.load_index = _timed(timed, "load_index", index.load_index)
    lib = index.open_library(path)  # kept while its memory is measured
    assert "index" in lib.cache
    status = Path("/proc/self/status").read_text().splitlines()
    rss = int(next(line for line in status if line.startswith("VmRSS")).split()[1]) * 1024
    print(json.dumps({"rss_bytes": rss, "library_seconds": timed["load_library"],
                      "index_seconds": timed["load_index"]}), flush=True)  # fmt: skip
    lib.rule_labels  # noqa: B018  # as serve makes them before it listens
    queries = make_queries()
    for seqs, rule, rises in queries[:10]:  # the kernels loaded, as serve's warm-up does
        query(lib, seqs, top=TOP, mode="indexed", rule=rule, hand_rises=rises)
    ms = [1000 * query(lib, seqs, top=TOP, mode="indexed", rule=rule, hand_rises=rises).stats.seconds
          for seqs, rule, rises in queries]  # fmt: skip
    print(json.dumps({"p50": float(np.median(ms)), "p99": float(np.percentile(ms, 99))}))


def profile_load(path: str) -> None:
    """Print the calls that take most of ``open_library(path)``'s time (cumulative)."""
    import cProfile
    import pstats

    from mocaprec.engine.index import open_library

    profile = cProfile.Profile()
    started = time.perf_counter()
    profile.runcall(open_library, path)
    print(f"open_library({path}): {time.perf_counter() - started:.2f} s under the profiler")
    pstats.Stats(profile).sort_stats("cumulative").print_stats(15)


def profile_query(path: str, queries: list) -> None:
    """Print where ``path``'s indexed query takes its time: the index search, gathering the
    candidates' keyspaces, their lower bounds and the ranking (ms per query)."""
    from mocaprec.engine import retrieval
    from mocaprec.engine.index import open_library

    lib = open_library(path)
    lib.rule_labels  # noqa: B018  # made once, as serve does before it listens
    spent: dict[str, float] = {}
    index = lib.cache["index"]
    index.candidates = _timed(spent, "index search", index.candidates)
    for name in ("_gathered", "joint_lower_bounds", "_exact_kernel"):
        setattr(retrieval, name, _timed(spent, name, getattr(retrieval, name)))
    for seqs, rule, rises in queries[:10]:  # the kernels loaded
        query(lib, seqs, top=TOP, mode="indexed", rule=rule, hand_rises=rises)
    spent.clear()
    ms = []
    for seqs, rule, rises in queries:
        res = query(lib, seqs, top=TOP, mode="indexed", rule=rule, hand_rises=rises)
        ms.append(1000 * res.stats.seconds)
    print(f"{len(queries)} queries of {path}: indexed p50 {np.median(ms):.2f} ms, "
          f"mean {np.mean(ms):.2f} ms; of the mean:")  # fmt: skip
    for name, seconds in spent.items():
        print(f"  {name.strip('_'):<20} {1000 * seconds / len(queries):.2f} ms")


#: distances this close are a tie (the kernels sum float64 joint distances alike)
TIE = 1e-9


def recall_of(exact, got) -> tuple[float, float]:
    """``got``'s top-5 recall against ``exact``'s: the share of exact's top 5 that ``got``
    matched by a clip as near (the augmented copies of a still pose are at the same
    distance: which of them is the 5th is the order of the library, not of nearness, as
    ann-benchmarks counts); and the share of exact's very clips."""
    want = exact.matches
    if not want:
        return 1.0, 1.0
    worst = want[-1].distance + TIE
    near = min(len(want), sum(m.distance <= worst for m in got.matches))
    same = len({m.clip for m in want} & {m.clip for m in got.matches})
    return near / len(want), same / len(want)


def measure(lib: Library, queries: list, slow: int) -> dict:
    """Per mode: ms per query, and the indexed search's and cascade's agreement with exact."""
    ms: dict[str, list[float]] = {m: [] for m in MODES}
    recall, same = [], []
    top1, labels = {"indexed": 0, "cascade": 0}, {"indexed": 0, "cascade": 0}
    counted = {"indexed": 0, "cascade": 0}
    ranked, exacts = [], []
    for q, (seqs, rule, rises) in enumerate(progress(queries, label="queries")):
        res = {}
        for m in MODES:
            if m in ("cascade", "all") and q >= slow:
                continue
            res[m] = query(lib, seqs, top=TOP, mode=m, rule=rule, hand_rises=rises)
            ms[m].append(1000 * res[m].stats.seconds)
        exact = res["exact"]
        exacts.append(exact)
        near, ids = recall_of(exact, res["indexed"])
        recall.append(near)
        same.append(ids)
        ranked.append(res["indexed"].stats.search["ranked"])
        for m in ("indexed", "cascade"):
            if m in res:
                counted[m] += 1
                first = res[m].matches[0].label if res[m].matches else None
                top1[m] += first == (exact.matches[0].label if exact.matches else None)
                labels[m] += res[m].label == exact.label
    return {
        "queries": {m: len(v) for m, v in ms.items()},
        "ms": {
            m: {"p50": float(np.median(v)), "p99": float(np.percentile(v, 99))}
            for m, v in ms.items()
        },
        "indexed_recall_top5": float(np.mean(recall)),
        "indexed_recall_top5_same_clips": float(np.mean(same)),
        "top1_label_agreement": {m: top1[m] / counted[m] for m in top1},
        "label_agreement": {m: labels[m] / counted[m] for m in labels},
        "candidates_ranked": int(np.median(ranked)),
    }, exacts


def curve(lib: Library, queries: list, exacts: list, counts: list[int]) -> list[dict]:
    """The indexed search with each number of candidates: ms per query, top-5 recall against
    exact's top 5 and the top clip's label against exact's (``exacts``, as ``measure`` ran)."""
    index = lib.cache["index"]
    kept = index.settings
    out = []
    for k in counts:
        index.settings = replace(kept, candidates=k)
        ms, recall, same, top1 = [], [], [], 0
        for (seqs, rule, rises), exact in zip(progress(queries, label=f"k={k:<5}"), exacts,
                                              strict=True):  # fmt: skip
            res = query(lib, seqs, top=TOP, mode="indexed", rule=rule, hand_rises=rises)
            ms.append(1000 * res.stats.seconds)
            near, ids = recall_of(exact, res)
            recall.append(near)
            same.append(ids)
            first = res.matches[0].label if res.matches else None
            top1 += first == (exact.matches[0].label if exact.matches else None)
        out.append({"candidates": k, "p50": float(np.median(ms)),
                    "p99": float(np.percentile(ms, 99)), "recall_top5": float(np.mean(recall)),
                    "recall_top5_same_clips": float(np.mean(same)),
                    "top1_label_agreement": top1 / len(queries)})  # fmt: skip
    index.settings = kept
    return out


def markdown_table(doc: dict) -> str:
    """The docs' table of a run (the docs hook renders it from the committed JSON)."""
    lines = [
        "| segments (real) | indexed ms p50 / p99 | cascade | exact | all | top-5 recall | "
        "top-1 label = exact's (indexed, cascade) | index build s | index MB | "
        "ready s | RSS MB |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in doc["rows"]:
        ms = r["ms"]
        cells = [f"{r['segments']:,} ({r['real_segments']:,})"]
        cells += [f"{ms[m]['p50']:.2f} / {ms[m]['p99']:.1f}" for m in MODES]
        agree = r["top1_label_agreement"]
        cells += [
            f"{r['indexed_recall_top5']:.3f}",
            f"{agree['indexed']:.3f}, {agree['cascade']:.3f}",
            f"{r['index_build_seconds']:.1f}",
            f"{r['index_bytes'] / 1e6:.0f}",
            f"{r['ready']['seconds']:.1f}",
            f"{r['ready']['rss_bytes'] / 1e6:.0f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def curve_table(doc: dict) -> str:
    """The docs' table of the largest library's indexed search at each candidate count."""
    big = doc["rows"][-1]
    lines = [
        f"| candidates ({big['segments']:,} segments) | ms p50 / p99 | top-5 recall | "
        "top-1 label = exact's |",
        "| --- | --- | --- | --- |",
    ]
    for r in big["curve"]:
        lines.append(f"| {r['candidates']:,} | {r['p50']:.2f} / {r['p99']:.1f} | "
                     f"{r['recall_top5']:.3f} | {r['top1_label_agreement']:.3f} |")  # fmt: skip
    return "\n".join(lines)


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``bench_scale.json`` (``{{bench_scale:NAME}}``): the
    largest library's against the targets, and the smallest's speed against the cascade."""
    doc = load("bench_scale")
    rows = doc["rows"]
    big, small, mid = rows[-1], rows[0], rows[len(rows) // 2]
    return {
        "candidates": f"{big['index_candidates']:,}",
        "small_candidates": f"{small['index_candidates']:,}",
        "mid": f"{mid['segments']:,}",
        "mid_recall": f"{mid['indexed_recall_top5']:.3f}",
        "big": f"{big['segments']:,}",
        "big_p50": f"{big['ms']['indexed']['p50']:.2f}",
        "big_p99": f"{big['ms']['indexed']['p99']:.1f}",
        "big_recall": f"{big['indexed_recall_top5']:.3f}",
        "big_recall_same": f"{big['indexed_recall_top5_same_clips']:.3f}",
        "big_top1": f"{big['top1_label_agreement']['indexed']:.3f}",
        "big_label": f"{big['label_agreement']['indexed']:.3f}",
        "big_cascade_p50": f"{big['ms']['cascade']['p50']:,.0f}",
        "big_build": f"{big['index_build_seconds']:.0f}",
        "big_make": f"{big['make_seconds']:.0f}",
        "big_index_mb": f"{big['index_bytes'] / 1e6:.0f}",
        "big_library_mb": f"{big['library_bytes'] / 1e6:.0f}",
        "big_ready": f"{big['ready']['seconds']:.1f}",
        "big_served_p50": f"{big['ready']['served_ms']['p50']:.2f}",
        "big_served_p99": f"{big['ready']['served_ms']['p99']:.1f}",
        "big_ready_library": f"{big['ready']['library_seconds']:.2f}",
        "big_ready_index": f"{big['ready']['index_seconds']:.2f}",
        "big_ready_rest": f"{big['ready']['seconds'] - big['ready']['library_seconds'] - big['ready']['index_seconds']:.1f}",
        "big_rss_gb": f"{big['ready']['rss_bytes'] / 1e9:.1f}",
        "big_ranked": f"{big['candidates_ranked']}",
        "small": f"{small['segments']:,}",
        "small_speedup": f"{small['ms']['cascade']['p50'] / small['ms']['indexed']['p50']:.1f}",
        "small_top1": f"{small['top1_label_agreement']['indexed']:.3f}",
        "small_top1_cascade": f"{small['top1_label_agreement']['cascade']:.3f}",
        "small_recall": f"{small['indexed_recall_top5']:.3f}",
        "small_p50": f"{small['ms']['indexed']['p50']:.2f}",
        "small_cascade_p50": f"{small['ms']['cascade']['p50']:.1f}",
        **curve_figures(big),
        **alone_figures(load),
    }


def alone_figures(load) -> dict[str, str]:
    """The smallest library's speed-up in a run of its own (``--sizes 10000 --curve
    100,200,400 --out benchmarks/results/bench_scale_10k.json``), nothing else on the
    machine, at the default candidates and at each of the curve's."""
    row = load("bench_scale_10k")["rows"][0]
    cascade = row["ms"]["cascade"]["p50"]
    out = {
        "alone_candidates": f"{row['index_candidates']:,}",
        "alone_speedup": f"{cascade / row['ms']['indexed']['p50']:.1f}",
        "alone_p50": f"{row['ms']['indexed']['p50']:.2f}",
        "alone_cascade_p50": f"{cascade:.1f}",
        "alone_recall": f"{row['indexed_recall_top5']:.3f}",
        "alone_top1": f"{row['top1_label_agreement']['indexed']:.3f}",
        "alone_top1_cascade": f"{row['top1_label_agreement']['cascade']:.3f}",
    }
    for r in row.get("curve") or []:  # fewer candidates (--curve of that run)
        k = r["candidates"]
        out[f"alone_{k}_speedup"] = f"{cascade / r['p50']:.1f}"
        out[f"alone_{k}_recall"] = f"{r['recall_top5']:.3f}"
        out[f"alone_{k}_top1"] = f"{r['top1_label_agreement']:.3f}"
    return out


def curve_figures(big: dict) -> dict[str, str]:
    """The curve's figures, by its candidates."""
    out = {}
    for r in big.get("curve") or []:
        out[f"curve_{r['candidates']}_p50"] = f"{r['p50']:.1f}"
        out[f"curve_{r['candidates']}_p99"] = f"{r['p99']:.1f}"
        out[f"curve_{r['candidates']}_recall"] = f"{r['recall_top5']:.3f}"
    return out


def plot(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "curve" in rows[-1]:
        plot_curve(rows[-1], out.with_name(out.stem + "_curve.png"), plt)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for m in MODES:
        sizes = [r["segments"] for r in rows]
        ax.plot(sizes, [r["ms"][m]["p50"] for r in rows], marker="o", label=m)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("library segments (real, then augmented)")
    ax.set_ylabel("ms per window query (median)")
    ax.set_title("Nearest clips against library size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"written to {out}")


def plot_curve(row: dict, out: Path, plt) -> None:
    """Top-5 recall and ms per query against the candidates, at the largest library."""
    k = [r["candidates"] for r in row["curve"]]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(k, [r["recall_top5"] for r in row["curve"]], marker="o", label="top-5 recall")
    ax.plot(k, [r["top1_label_agreement"] for r in row["curve"]], marker="s",
            label="top-1 label = exact's")  # fmt: skip
    ax.axhline(0.95, color="grey", lw=0.8, ls=":")
    ax.set_xscale("log")
    ax.set_xticks(k, [f"{v:,}" for v in k], rotation=45)  # the counts run, not powers of 10
    ax.minorticks_off()
    ax.set_xlabel(f"candidates ranked ({row['segments']:,} segments)")
    ax.set_ylabel("agreement with exact")
    ms = ax.twinx()
    ms.plot(k, [r["p50"] for r in row["curve"]], color="black", ls="--", marker=".",
            label="ms p50 (right)")  # fmt: skip
    ms.set_ylabel("ms per window query (median)")
    fig.legend(loc="center left", bbox_to_anchor=(0.13, 0.6))  # where the lines are not
    ax.set_title("The indexed search: candidates against agreement and time")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(f"written to {out}")


def query_windows(takes: int, seed: int) -> list:
    """The 2-s windows, one a second, of ``takes`` session B takes picked by ``seed``."""
    rng = np.random.default_rng(seed)
    picked = [rows_of("B")[i] for i in sorted(rng.choice(len(rows_of("B")), takes, False))]
    return [w for r in picked for w in windows(load_clip(DATA / r["path"]))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="10000,100000,1000000", help="library segments")
    ap.add_argument("--queries", type=int, default=60, help="session B takes cut into windows")
    ap.add_argument("--slow-queries", type=int, default=30,
                    help="queries of cascade and all at 1M segments and above")  # fmt: skip
    ap.add_argument("--candidates", type=int, default=IndexSettings().candidates,
                    help="clips a query ranks from the index (0: by the library's size)")  # fmt: skip
    ap.add_argument("--curve", default="200,400,800,1000,1200,1600,3200",
                    help="candidates to time the largest library's indexed search with ('' none)")  # fmt: skip
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--save", metavar="LIB", help="keep the largest library and its index here "
                    "(for bench_stream.py --library)")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "bench_scale.json"))
    ap.add_argument("--ready", metavar="LIB", help=argparse.SUPPRESS)  # the fresh process's part
    ap.add_argument("--profile-load", metavar="LIB",
                    help="where loading LIB and its index takes its time (cProfile), then exit")  # fmt: skip
    ap.add_argument("--profile-query", metavar="LIB",
                    help="where LIB's indexed query takes its time (the --queries windows), then exit")  # fmt: skip
    args = ap.parse_args()
    if args.profile_load:
        return profile_load(args.profile_load)
    sizes = sorted(int(s) for s in args.sizes.split(","))
    rows_a = rows_of("A")
    if args.ready:
        return _ready(args.ready, lambda: query_windows(args.queries, args.seed))
    queries = query_windows(args.queries, args.seed)
    if args.profile_query:
        return profile_query(args.profile_query, queries)
    made: list = []
    results = []
    with multiprocessing.get_context("fork").Pool(2, _init, (rows_a,)) as pool:
        made.append(pool.apply(_copy, (0,)))
        real = made[0]
        trained = train(library_of(real), TrainSettings(uniform_mix=0.5))
        for size in sizes:
            started = time.perf_counter()
            lib = library_of(entries(size, made, pool), trained)
            made_s = time.perf_counter() - started
            print(f"{len(lib):,} segments ({len(real):,} real) in {made_s:.0f} s", flush=True)
            started = time.perf_counter()
            settings = IndexSettings(candidates=args.candidates)
            index = build_index(lib, settings, wrap=lambda xs: progress(xs, label="index  "))
            build_s = time.perf_counter() - started
            attach(lib, index)
            slow = args.slow_queries if size >= 1_000_000 else len(queries)
            measured, exacts = measure(lib, queries, slow)
            row = {"segments": len(lib), "real_segments": len(real), "make_seconds": made_s,
                   "index_build_seconds": build_s, "index_candidates": index.count} | measured  # fmt: skip
            if size == max(sizes) and args.curve:
                row["curve"] = curve(lib, queries, exacts, [int(k) for k in args.curve.split(",")])
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "scale.lib"
                started = time.perf_counter()
                save_library(lib, path)
                row["library_save_seconds"] = time.perf_counter() - started
                index.save(path)
                row["library_bytes"] = path.stat().st_size
                row["index_bytes"] = sum(f.stat().st_size for f in index_files(path))
                if args.save and size == max(sizes):
                    save_library(lib, args.save)
                    index.save(args.save)
                del lib, index, exacts
                if size == max(sizes):
                    made.clear()  # the builder's gigabytes, not the fresh process's to share
                gc.collect()
                runs = sorted((ready(path, args.queries, args.seed) for _ in range(READY_RUNS)),
                              key=lambda r: r["seconds"])  # fmt: skip
                row["ready"] = runs[len(runs) // 2] | {"runs": [r["seconds"] for r in runs]}
            results.append(row)
            print(row, flush=True)
    out = Path(args.out)
    write_results(out, {"queries": len(queries), "query_takes": args.queries, "top": TOP,
                        "candidates": args.candidates,
                        "segment": SEGMENT, "hop": HOP, "rows": results})  # fmt: skip
    plot(results, out.with_suffix(".png"))


if __name__ == "__main__":
    main()
