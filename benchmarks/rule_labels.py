"""The semantic rules' label of every Bandai clip, by content, and the gaits they leave unknown.

Run from the project root::

    python benchmarks/rule_labels.py      # table, and benchmarks/results/rule_labels.json

Per content, how often ``mocaprec.engine.semantics.clip_label`` (the online labeler
run over the clip, the label held longest) says each rule label, and, where
the rules have a label for the content (walks, turning walks and runs; a
dash is a run, dataset-1's walks heading left or right are walks; a wave is
its hand raised), how many it gets right.

Apart, the gait clips the rules call ``unknown`` from start to end: how
many of them have windows the rules call a walk (or turning walk) and a run
by turns, neither holding the labeler's dwell, and the feet's step rate
(front-bit alternations per second and foot) of their windows beside that
of the clips the rules label, by content and style. The rate is measured
from the times of a foot's front-bit changes of one direction (whole
cycles), not from their count in the window as the rules count them, so
that a window holds no quantisation of its own.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_results  # noqa: E402
from eval_retrieval import DATA  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.clip import load_clip  # noqa: E402
from mocaprec.engine.semantics import (  # noqa: E402
    LOCOMOTION,
    RuleSettings,
    _bit,
    _clean,
    clip_label,
    window_measures,
)
from mocaprec.engine.semantics import rule_label as window_label  # noqa: E402

#: the rule label a content should get, where the rules have one for it
EXPECTED = {
    "walk": "walk",
    "walk-left": "walk",
    "walk-right": "walk",
    "walk-turn-left": "walk-turn-left",
    "walk-turn-right": "walk-turn-right",
    "run": "run",
    "dash": "run",
    **{f"{kind}-{side}": f"raise-{side}" for kind in ("raise-up", "wave")
       for side in ("left-hand", "right-hand", "both-hands")},
}  # fmt: skip
GAITS = {c for c, want in EXPECTED.items() if want in LOCOMOTION}
#: seconds between the windows sampled for the step rates
HOP = 0.25
#: share of a clip's gait windows each of walk and run must have for "by turns"
BY_TURNS = 0.2


def step_rate(window: np.ndarray, fps: float, min_frames: int) -> float:
    """Front-bit alternations per second and foot over a window of codes, from the times of
    each foot's changes to front (whole cycles); NaN where neither foot made two."""
    rates = []
    for foot in ("l_foot", "r_foot"):
        front = _clean(_bit(window, foot, 3), min_frames)
        rises = np.flatnonzero((front[1:] == 1) & (front[:-1] == 0))
        if len(rises) >= 2:
            rates.append(2.0 * (len(rises) - 1) / ((rises[-1] - rises[0]) / fps))
    return float(np.mean(rates)) if rates else float("nan")


def gait_windows(clip, rules: RuleSettings) -> list[tuple[str, float]]:
    """(rule label, step rate) of the clip's gait windows, one every ``HOP`` seconds."""
    fps, m = clip.body.fps, clip.keyspaces.min_frames
    n = round(rules.window * fps)
    out = []
    for end in range(n, len(clip.codes) + 1, max(1, round(HOP * fps))):
        window = clip.codes[end - n : end]
        label = window_label(window_measures(window, m), n, fps, rules)[0]
        if label in LOCOMOTION:
            out.append((label, step_rate(window, fps, m)))
    return out


def quantiles(values: list[float]) -> list[float] | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return np.round(np.quantile(v, [0.05, 0.5, 0.95]), 2).tolist() if len(v) else None


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``rule_labels.json`` (``load(name)`` gives a committed
    run; the docs hook renders ``{{rule_labels:NAME}}`` with them)."""
    report = load("rule_labels")
    g = report["gaits"]
    style = g["unknown_by_style"]
    rates = {k: v[1] for k, v in report["step_rates"]["by_group"].items()}
    return {
        "right": f"{g['right']}",
        "clips": f"{g['clips']}",
        "unknown": f"{g['unknown']}",
        "by_turns": f"{g['unknown_walk_and_run_by_turns']}",
        "active_walks": f"{style['dataset-2 walks active']}",
        "elderly_runs": f"{style['dataset-2 runs elderly']}",
        "rate_walks_unknown": f"{rates['dataset-2 walks, unknown']:.2f}",
        "rate_runs_unknown": f"{rates['dataset-2 runs, unknown']:.2f}",
        "rate_walks_labelled": f"{rates['dataset-2 walks, labelled']:.2f}",
        "rate_runs_labelled": f"{rates['dataset-2 runs, labelled']:.2f}",
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", choices=("dataset-1", "dataset-2"), help="one dataset only")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "rule_labels.json"))
    args = ap.parse_args()
    with open(DATA / "manifest.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if args.dataset in (None, r["dataset"])]
    rules = RuleSettings()
    said: dict[str, Counter] = {}
    unknown_gaits, rates, style_rates = [], {}, {}
    for r in progress(rows, label="clips"):
        clip = load_clip(DATA / r["path"])
        label = clip_label(clip.codes, clip.body.fps, clip.keyspaces.min_frames, rules)
        said.setdefault(r["content"], Counter())[label] += 1
        if r["content"] not in GAITS:
            continue
        windows = gait_windows(clip, rules)
        gait = EXPECTED[r["content"]].split("-turn")[0]  # turning walks are walks here
        said_so = "unknown" if label == "unknown" else "labelled"
        step = [rate for _, rate in windows]
        rates.setdefault(f"{r['dataset']} {gait}s, {said_so}", []).extend(step)
        style_rates.setdefault(f"{r['dataset']} {gait}s {r['style']}, {said_so}", []).extend(step)
        if label == "unknown":
            kinds = Counter("run" if w == "run" else "walk" for w, _ in windows)
            total = max(sum(kinds.values()), 1)
            unknown_gaits.append(
                {
                    "path": r["path"],
                    "content": r["content"],
                    "group": f"{r['dataset']} {gait}s {r['style']}",
                    "run_share": round(kinds["run"] / total, 3),
                    "walk_share": round(kinds["walk"] / total, 3),
                    "gait_windows": sum(kinds.values()),
                }
            )
    contents = {}
    for content, counts in sorted(said.items()):
        row = {"clips": sum(counts.values()), "rule_labels": dict(counts.most_common())}
        if content in EXPECTED:
            row["expected"] = EXPECTED[content]
            row["right"] = counts[EXPECTED[content]]
        contents[content] = row
    by_turns = [g for g in unknown_gaits if min(g["run_share"], g["walk_share"]) >= BY_TURNS]
    gait_clips = sum(contents[c]["clips"] for c in GAITS if c in contents)
    report = {
        "contents": contents,
        "gaits": {
            "clips": gait_clips,
            "right": sum(contents[c]["right"] for c in GAITS if c in contents),
            "unknown": len(unknown_gaits),
            "unknown_walk_and_run_by_turns": len(by_turns),
            "unknown_by_style": dict(Counter(g["group"] for g in unknown_gaits).most_common()),
            "unknown_clips": unknown_gaits,
        },
        "step_rates": {
            "what": "front-bit alternations per second and foot of the gait windows "
            "(5th, 50th, 95th percentile), from the times of the changes",
            "run_cadence": rules.run_cadence,
            "by_group": {k: quantiles(v) for k, v in sorted(rates.items()) if quantiles(v)},
            "by_style": {k: quantiles(v) for k, v in sorted(style_rates.items()) if quantiles(v)},
        },
    }
    labels = sorted({lab for c in said.values() for lab in c})
    print(f"{'content':<22} {'clips':>5} {'right':>5}  rule labels")
    for content, row in contents.items():
        right = f"{row['right']:>5}" if "right" in row else f"{'':>5}"
        top = ", ".join(f"{k} {v}" for k, v in row["rule_labels"].items())
        print(f"{content:<22} {row['clips']:>5} {right}  {top}")
    g = report["gaits"]
    print(
        f"\ngaits: {g['right']} of {g['clips']} right; {g['unknown']} unknown from start to end, "
        f"{g['unknown_walk_and_run_by_turns']} of them with walk and run windows by turns "
        f"(each on >= {BY_TURNS:.0%} of their gait windows); by style {g['unknown_by_style']}"
    )
    print(f"\nstep rates (alternations/s and foot; the rules' run cadence {rules.run_cadence}):")
    for k, q in report["step_rates"]["by_group"].items():
        print(f"  {k:<40} {q[0]:.2f}  {q[1]:.2f}  {q[2]:.2f}")
    print(f"labels seen: {', '.join(labels)}")
    write_results(args.out, report)


if __name__ == "__main__":
    main()
