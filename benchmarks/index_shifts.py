"""The indexed search on shifted windows: how much of exact's top 5 its candidates hold when
the query is another body, tempo, amplitude, side or capture than the library's takes.

Run from the project root::

    python benchmarks/index_shifts.py       # table, and benchmarks/results/index_shifts.json

Library: ``--size`` segments as ``bench_scale.py`` makes them (session A's real 2-s
segments, then augmented copies). Queries: the 2-s windows, one a second, of ``--takes``
session B takes (``bench_scale.py``'s, by ``--seed``), as captured and under each of
:data:`mocaprec.engine.shifts.SHIFTS` (each take's jitter its own draw). The vectors and the
index were chosen on dataset-1's windows as captured (``embedding_choice.py``); here they
are scored on motion they were not chosen on. For each index setup (the default, and
format 3's 64 floats beside it): the share of exact's top 5 the indexed search matched
by a clip as near (``bench_scale.py``'s recall) and whether its nearest clip's label is
exact's.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_results  # noqa: E402
from bench_scale import TOP, recall_of, scale_library  # noqa: E402
from eval_retrieval import DATA, rows_of  # noqa: E402
from eval_windows import windows  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.clip import clip_features, load_clip  # noqa: E402
from mocaprec.engine.index import IndexSettings, attach, build_index  # noqa: E402
from mocaprec.engine.retrieval import query  # noqa: E402
from mocaprec.engine.shifts import SHIFTS, shift_clip  # noqa: E402

AS_CAPTURED = "as captured"
#: the index setups scored: the default, and the one before it (format 3)
SETUPS = {"128 axes, sq8 (format 4)": IndexSettings(), "64 axes, flat (format 3)":
          IndexSettings(dim=64, codec="flat", candidates=IndexSettings().candidates)}  # fmt: skip


def shifted_windows(takes: int, seed: int) -> dict[str, list]:
    """Per shift, the windows of the ``takes`` session B takes ``bench_scale.py`` picks."""
    rng = np.random.default_rng(seed)
    rows = rows_of("B")
    picked = [rows[i] for i in sorted(rng.choice(len(rows), takes, False))]
    clips = [load_clip(DATA / r["path"]) for r in picked]
    out = {AS_CAPTURED: [w for c in clips for w in windows(c)]}
    for shift in progress(SHIFTS, label="shifts "):
        out[shift] = [
            w
            for k, c in enumerate(clips)
            for w in windows(clip_features(shift_clip(c, shift, k), c.scheme))
        ]
    return out


def markdown_table(doc: dict) -> str:
    """Recall and top-1 label agreement per shift (rows) and index setup (columns)."""
    setups = list(doc["setups"])
    lines = [
        f"| windows | {' | '.join(f'{s}: recall, top-1' for s in setups)} |",
        "| --- | --- |" + " --- |" * (len(setups) - 1),
    ]
    for shift, row in doc["shifts"].items():
        cells = [
            f"{row[s]['recall_top5']:.3f}, {row[s]['top1_label_agreement']:.3f}" for s in setups
        ]
        lines.append(f"| {shift} ({row['windows']}) | {' | '.join(cells)} |")
    return "\n".join(lines)


def figures(load) -> dict[str, str]:
    doc = load("index_shifts")
    now, before = list(doc["setups"])
    shifted = [r for shift, r in doc["shifts"].items() if shift != AS_CAPTURED]
    out = {
        "segments": f"{doc['segments']:,}",
        "captured": f"{doc['shifts'][AS_CAPTURED][now]['recall_top5']:.3f}",
        "shifted_mean": f"{np.mean([r[now]['recall_top5'] for r in shifted]):.3f}",
        "shifted_mean_before": f"{np.mean([r[before]['recall_top5'] for r in shifted]):.3f}",
    }
    for shift, r in doc["shifts"].items():
        key = re.sub(r"\W", "_", shift)  # tempo-1.4: tempo_1_4
        out[f"{key}_recall"] = f"{r[now]['recall_top5']:.3f}"
        out[f"{key}_top1"] = f"{r[now]['top1_label_agreement']:.3f}"
        out[f"{key}_recall_before"] = f"{r[before]['recall_top5']:.3f}"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=100000, help="library segments")
    ap.add_argument("--takes", type=int, default=20, help="session B takes cut into windows")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "index_shifts.json"))
    args = ap.parse_args()
    lib = scale_library(args.size)
    queries = shifted_windows(args.takes, args.seed)
    exact = {
        shift: [query(lib, s, top=TOP, mode="exact", rule=r, hand_rises=h) for s, r, h in ws]
        for shift, ws in progress(list(queries.items()), label="exact  ")
    }
    shifts: dict[str, dict] = {shift: {"windows": len(ws)} for shift, ws in queries.items()}
    for name, settings in SETUPS.items():
        attach(lib, build_index(lib, settings))
        for shift, ws in queries.items():
            recall, top1 = [], 0
            for (seqs, rule, rises), ex in zip(ws, exact[shift], strict=True):
                res = query(lib, seqs, top=TOP, mode="indexed", rule=rule, hand_rises=rises)
                recall.append(recall_of(ex, res)[0])
                first = res.matches[0].label if res.matches else None
                top1 += first == (ex.matches[0].label if ex.matches else None)
            shifts[shift][name] = {"recall_top5": float(np.mean(recall)),
                                   "top1_label_agreement": top1 / max(1, len(ws))}  # fmt: skip
            print(name, shift, shifts[shift][name], flush=True)
    doc = {"segments": len(lib), "takes": args.takes, "top": TOP,
           "setups": {name: asdict(s) for name, s in SETUPS.items()}, "shifts": shifts}  # fmt: skip
    write_results(Path(args.out), doc)
    print(markdown_table(doc))


if __name__ == "__main__":
    main()
