"""Live-style queries: 2-second windows against whole clips or against segments, across sessions.

Run from the project root::

    python benchmarks/eval_windows.py        # table, and benchmarks/results/eval_windows.json

The service queries the last 2 s of a stream; this measures what library
serves that best. Library: every third dataset-2 clip of session A (active,
elderly, exhausted); queries: 2 s windows, one every second, of 60 clips of
session B (masculine, normal), with the window cut as the service cuts it
(``window_ranges``, ``clip_sequences`` of the frames). Label of the top 3 with the window's rule
label and the hands' rise, as the service queries (and the nearest clips' vote alone), accuracy
over the 10 contents, for a library of whole clips and one of 2 s segments (every
second), each with the learned weights alone (``uniform_mix=0``) and with half
the weight spread evenly (``uniform_mix=0.5``, the default of ``--segment``);
and the same for the 60 clips the shipped demo library is built from
(``engine/samples/demo-library.args``).

Also each session held apart from the other, both ways, as ``serve`` meets a
performer it has never seen (``held_apart`` in the JSON): a library of 2 s
segments of every third clip of one session (``--segment 2``'s defaults), the
windows of 60 clips of the other, the top 5 as the service asks, the label it
publishes, the vote alone, the share of windows said ``unknown``, and the
expected calibration error of the label's confidence.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402
from eval_generalization import calibration  # noqa: E402
from eval_retrieval import DATA, rows_of  # noqa: E402

from mocaprec.engine.clip import load_clip  # noqa: E402
from mocaprec.engine.library import build_library, clip_motion, clip_sequences  # noqa: E402
from mocaprec.engine.retrieval import query  # noqa: E402
from mocaprec.engine.semantics import hand_rises, query_rule  # noqa: E402
from mocaprec.engine.training import TrainSettings, train  # noqa: E402
from mocaprec.engine.windows import window_ranges  # noqa: E402

#: nearest clips per held-apart window query: the service's default (``SessionSettings.top``)
TOP = 5


def windows(clip, seconds: float = 2.0):
    """Each window's 16 sequences, its rule label and its hands' rise, as the service's window
    query makes them (``window_ranges``, one a second)."""
    fps = clip.body.fps
    for start, end in window_ranges(clip.motion.n_frames, fps, seconds, 1.0):
        rule = query_rule(clip.codes[start:end], fps, clip.keyspaces.min_frames)
        rises = hand_rises(clip.model_positions[start:end], clip.body.up, clip.body.scale)
        yield clip_sequences(clip, start, end), rule, rises


def motion_windows(clip, seconds: float = 2.0):
    """:func:`windows` with each window's motion features (:func:`mocaprec.engine.library.clip_motion`)."""
    ranges = window_ranges(clip.motion.n_frames, clip.body.fps, seconds, 1.0)
    for (seqs, rule, rises), (start, end) in zip(windows(clip, seconds), ranges, strict=True):
        yield seqs, rule, rises, clip_motion(clip, start, end)


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``eval_windows.json``'s held-apart sessions
    (``{{eval_windows:NAME}}``)."""
    a_lib, b_lib = load("eval_windows")["held_apart"]
    return {
        "b_accuracy": f"{a_lib['accuracy']:.3f}",
        "b_vote": f"{a_lib['accuracy_vote_only']:.3f}",
        "b_windows": f"{a_lib['windows']}",
        "a_accuracy": f"{b_lib['accuracy']:.3f}",
        "a_vote": f"{b_lib['accuracy_vote_only']:.3f}",
        "a_windows": f"{b_lib['windows']}",
        "b_ece": f"{a_lib['calibration']['ece']:.3f}",
        "a_ece": f"{b_lib['calibration']['ece']:.3f}",
        "b_auroc": f"{a_lib['calibration']['auroc']:.3f}",
        "a_auroc": f"{b_lib['calibration']['auroc']:.3f}",
        "unknown": f"{max(a_lib['unknown'], b_lib['unknown']):g}",
    }


def markdown_table(doc: dict) -> str:
    """The docs' table of the library setups (``<!-- table: eval_windows -->``)."""
    header = (
        "library",
        "entries",
        "ranking weight spread evenly",
        "windows",
        "accuracy (vote alone)",
        "ms per query",
    )
    rows = [
        (r["library"], f"{r['entries']:,}", f"{r['uniform_mix']:.0%}", r["windows"],
         f"{r['accuracy']:.3f} ({r['accuracy_vote_only']:.3f})", f"{r['ms_per_query']:.2f}")
        for r in doc["rows"]
    ]  # fmt: skip
    return markdown(header, rows)


def library_rows(setups: list, queries: list) -> list[dict]:
    """Each library setup, learned weights alone and half spread evenly, on the windows."""
    rows = []
    for name, chosen, segment in setups:
        base = build_library(chosen, segment=segment, segment_hop=1.0 if segment else None)
        for uniform in (0.0, 0.5):
            lib = train(base, TrainSettings(pairs=2000, uniform_mix=uniform))
            ok = ok_vote = n = 0
            started = time.perf_counter()
            for clip, label in queries:
                for seqs, rule, rises, motion in motion_windows(clip):
                    result = query(lib, seqs, top=3, mode="cascade", rule=rule, hand_rises=rises,
                                   motion=motion)  # fmt: skip
                    ok += result.label == label
                    ok_vote += result.stats.knn_label == label
                    n += 1
            row = {
                "library": name,
                "entries": len(lib),
                "uniform_mix": uniform,
                "windows": n,
                "accuracy": round(ok / n, 3),
                "accuracy_vote_only": round(ok_vote / n, 3),
                "ms_per_query": round((time.perf_counter() - started) / n * 1e3, 2),
            }
            rows.append(row)
            print(
                f"{row['library']:<26} {row['entries']:>5} entries  uniform_mix {uniform:.1f}  "
                f"{n} windows  accuracy {row['accuracy']:.3f} (vote only {row['accuracy_vote_only']:.3f})  "
                f"{row['ms_per_query']} ms/query",
                flush=True,
            )
    return rows


def held_apart(args: argparse.Namespace) -> list[dict]:
    """Each session held apart from a library of the other's segments, both ways."""
    held = []
    for lib_group, query_group in (("A", "B"), ("B", "A")):
        # each clip's style its group: the confidence is calibrated across them
        chosen = [(DATA / r["path"], r["content"], r["style"]) for r in rows_of(lib_group)[::3]]
        base = build_library(chosen, segment=2.0, segment_hop=1.0)
        lib = train(base, TrainSettings(pairs=2000, uniform_mix=0.5))
        picked = random.Random(args.seed).sample(rows_of(query_group), args.queries)
        ok = ok_vote = unknown = n = 0
        right, confidence = [], []
        for r in picked:
            clip = load_clip(DATA / r["path"])
            for seqs, rule, rises, motion in motion_windows(clip):
                result = query(lib, seqs, top=TOP, mode="cascade", rule=rule, hand_rises=rises,
                               motion=motion)  # fmt: skip
                ok += result.label == r["content"]
                ok_vote += result.stats.knn_label == r["content"]
                unknown += result.label == "unknown"
                n += 1
                right.append(result.label == r["content"])
                confidence.append(result.confidence)
        row = {
            "library": f"session {lib_group}, 2 s segments",
            "queries": f"session {query_group}",
            "entries": len(lib),
            "windows": n,
            "accuracy": round(ok / n, 3),
            "accuracy_vote_only": round(ok_vote / n, 3),
            "unknown": round(unknown / n, 3),
            "calibration": calibration(right, confidence),
        }
        held.append(row)
        print(
            f"held apart: {row['library']} <- windows of {row['queries']}: {n} windows, "
            f"accuracy {row['accuracy']:.3f} (vote only {row['accuracy_vote_only']:.3f}), "
            f"unknown {row['unknown']:.3f}, ECE {row['calibration']['ece']:.3f}, "
            f"AUROC {row['calibration']['auroc']}",
            flush=True,
        )
    return held


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--queries", type=int, default=60, help="session B clips cut into windows")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "eval_windows.json"))
    args = ap.parse_args()
    items = [(DATA / r["path"], r["content"]) for r in rows_of("A")[::3]]
    rng = random.Random(args.seed)
    picked = rng.sample(rows_of("B"), args.queries)
    queries = [(load_clip(DATA / r["path"]), r["content"]) for r in picked]
    args_file = ROOT / "engine" / "samples" / "demo-library.args"
    demo = [
        DATA / line.split("bandai-namco/", 1)[1]
        for line in args_file.read_text().splitlines()
        if line.endswith(".bvh.gz")
    ]
    labels = {DATA / r["path"]: r["content"] for r in rows_of("A")}
    setups = [
        ("whole clips", items, None),
        ("2 s segments", items, 2.0),
        ("demo's 60 clips, segments", [(p, labels[p]) for p in demo], 2.0),
    ]
    rows = library_rows(setups, queries)
    held = held_apart(args)
    write_results(args.out, {"rows": rows, "held_apart": held})


if __name__ == "__main__":
    main()
