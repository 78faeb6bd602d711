"""The open set by leaving one content out: what the library says of a motion it has no clip of.

Run from the project root::

    python benchmarks/eval_open_set.py   # table, results/eval_open_set.json and .png

For each dataset-2 performer group held apart (as ``eval_generalization.py`` holds them)
the library is the other group's clips, each clip's style its group. For each of the 10
contents in turn the library is trained again without that content's clips, and every
``--every``-th clip of the held-apart group is queried against it (top 5, the rules, the
motion stage): the held-out content's clips are right only as ``unknown``; the others'
only as their own content. Each query's label and calibrated confidence are kept, so that
one run scores every floor on the confidence (a label said below it is ``unknown``):
the share of held-out clips said ``unknown`` against the known clips' accuracy and
``unknown`` rate, per floor, over both groups and all contents.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402
from eval_generalization import DATA, GROUPS, _prepared, in_group, rows_of  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.bvh import load_bvh  # noqa: E402
from mocaprec.engine.clip import clip_features  # noqa: E402
from mocaprec.engine.library import build_library  # noqa: E402
from mocaprec.engine.retrieval import UNKNOWN, query  # noqa: E402
from mocaprec.engine.training import TrainSettings, train  # noqa: E402

#: the floors on the calibrated confidence scored (None: none, the default)
FLOORS = (None, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
HELD = ("dataset-2 active, elderly, exhausted", "dataset-2 masculine, normal")


def group_queries(rows: list[dict], group: str, every: int, top: int) -> list[dict]:
    """Each held-out content's run of one held-apart group: the queries' labels and
    confidences against the library without that content."""
    train_rows = [r for r in rows if r["dataset"] == "dataset-2" and not in_group(r, group)]
    full = build_library([(DATA / r["path"], r["content"], r["style"]) for r in train_rows],
                         wrap=lambda xs: progress(xs, label="library"))  # fmt: skip
    held = [r for r in rows if in_group(r, group)][::every]
    prepared = [(_prepared(clip_features(load_bvh(DATA / r["path"]), full.scheme), full),
                 r["content"]) for r in progress(held, label="queries")]  # fmt: skip
    out = []
    labels = np.array(full.labels)
    for content in sorted(set(labels)):
        started = time.perf_counter()
        lib = train(full.subset(np.flatnonzero(labels != content)), TrainSettings())
        for (seqs, rule, rises, motion), truth in prepared:
            got = query(lib, seqs, top=top, rule=rule, hand_rises=rises, motion=motion)
            out.append({"group": group, "left_out": content, "truth": truth,
                        "label": got.label, "confidence": got.confidence})  # fmt: skip
        mine = [o for o in out if o["left_out"] == content]
        away = [o for o in mine if o["truth"] == content]
        print(
            f"{group[:30]:<30} without {content:<22} its clips unknown "
            f"{np.mean([o['label'] == UNKNOWN for o in away]):.3f} (of {len(away)}), known right "
            f"{np.mean([o['label'] == o['truth'] for o in mine if o['truth'] != content]):.3f} "
            f"in {time.perf_counter() - started:.0f} s",
            flush=True,
        )
    return out


def curve(said: list[dict]) -> list[dict]:
    """Per floor: the held-out clips said unknown, the known clips' accuracy and unknown."""
    rows = []
    for floor in FLOORS:

        def label(o: dict, floor=floor) -> str:
            return UNKNOWN if floor is not None and o["confidence"] < floor else o["label"]

        away = [label(o) == UNKNOWN for o in said if o["truth"] == o["left_out"]]
        known = [o for o in said if o["truth"] != o["left_out"]]
        rows.append({
            "floor": floor,
            "held_out_unknown": round(float(np.mean(away)), 4),
            "known_accuracy": round(float(np.mean([label(o) == o["truth"] for o in known])), 4),
            "known_unknown": round(float(np.mean([label(o) == UNKNOWN for o in known])), 4),
            "held_out": len(away),
            "known": len(known),
        })  # fmt: skip
    return rows


def markdown_table(doc: dict) -> str:
    """The docs' table (``<!-- table: eval_open_set -->``): a row per floor."""
    header = ("floor on the confidence", "held-out contents said unknown", "known: accuracy",
              "known: unknown")  # fmt: skip
    rows = [
        ("none" if r["floor"] is None else f"{r['floor']:g}", f"{r['held_out_unknown']:.3f}",
         f"{r['known_accuracy']:.3f}", f"{r['known_unknown']:.3f}")
        for r in doc["curve"]
    ]  # fmt: skip
    return markdown(header, rows)


def figures(load) -> dict[str, str]:
    """The figures the docs quote (``{{eval_open_set:NAME}}``): without a floor and at the
    highest floor that keeps the known clips' ``unknown`` within 3 %."""
    doc = load("eval_open_set")
    none = next(r for r in doc["curve"] if r["floor"] is None)
    kept = [r for r in doc["curve"] if r["floor"] is not None and r["known_unknown"] <= 0.03]
    best = max(kept, key=lambda r: r["held_out_unknown"]) if kept else none
    return {
        "held_out": f"{none['held_out']}",
        "held_out_unknown": f"{none['held_out_unknown']:.3f}",
        "known_accuracy": f"{none['known_accuracy']:.3f}",
        "floor": "none" if best["floor"] is None else f"{best['floor']:g}",
        "held_out_unknown_floor": f"{best['held_out_unknown']:.3f}",
        "known_accuracy_floor": f"{best['known_accuracy']:.3f}",
        "known_unknown_floor": f"{best['known_unknown']:.3f}",
    }


def picture(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    xs = [r["held_out_unknown"] for r in doc["curve"]]
    ys = [r["known_unknown"] for r in doc["curve"]]
    ax.plot(xs, ys, marker="o")
    for r, x, y in zip(doc["curve"], xs, ys, strict=True):
        tag = "none" if r["floor"] is None else f"{r['floor']:g}"
        ax.annotate(tag, (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.axhline(0.03, color="grey", lw=0.8, ls="--")
    ax.axvline(0.8, color="grey", lw=0.8, ls="--")
    ax.set(xlabel="held-out contents' clips said unknown", ylabel="known clips said unknown",
           title="Leave one content out, over a floor on the confidence")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"written to {path}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--every", type=int, default=3, help="query every N-th clip of a group (3)")
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/eval_open_set.json"))
    args = ap.parse_args(argv)
    logging.getLogger("mocaprec.clip").setLevel(logging.ERROR)
    assert set(HELD) <= set(GROUPS)
    rows = rows_of()
    started = time.perf_counter()
    said = [o for group in HELD for o in group_queries(rows, group, args.every, args.top)]
    doc = {"every": args.every, "top": args.top, "groups": list(HELD),
           "seconds": round(time.perf_counter() - started, 1), "curve": curve(said),
           "per_group": {g: curve([o for o in said if o["group"] == g]) for g in HELD}}  # fmt: skip
    print(markdown_table(doc))
    out = write_results(args.out, doc)
    picture(doc, out.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
