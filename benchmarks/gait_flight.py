"""Flight and bob of walks and runs: could a run need both feet off the ground?

Run from the project root::

    python benchmarks/gait_flight.py        # table, and benchmarks/results/gait_flight.json

A walk sped up (tempo ×1.4 in ``mocaprec.engine.shifts``) steps at a run's cadence and
moves at a run's speed, which is how the rules tell a run; what it keeps is its
gait: a walk always has a foot on the ground, a run has moments with neither
(flight), whatever the tempo. Per group and gait of the Bandai clips, and for the
CMU takes: the share of frames with both feet more than ``LIFT`` leg lengths above
the clip's ground (the 2nd percentile of the feet's heights), and the root's
vertical bob (its 95th less its 5th percentile height, leg lengths); 10th, 50th
and 90th percentiles over the clips. Neither changes with tempo.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_results  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine import load_bvh  # noqa: E402
from mocaprec.engine.clip import clip_features  # noqa: E402
from mocaprec.engine.skeleton import MODEL_INDEX  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "bandai-namco"
CMU = ROOT.parent / "shared" / "data" / "cmu-sample"
#: leg lengths above the ground that count a foot as off it
LIFT = 0.04
GAITS = {"walk": "walk", "walk-left": "walk", "walk-right": "walk", "walk-turn-left": "walk",
         "walk-turn-right": "walk", "run": "run", "dash": "run"}  # fmt: skip


def flight_and_bob(clip) -> tuple[float, float]:
    """Share of frames with both feet off the ground, and the root's bob, in leg lengths."""
    model, up, scale = clip.model_positions, np.asarray(clip.body.up, float), clip.body.scale
    feet = model[:, [MODEL_INDEX["l_foot"], MODEL_INDEX["r_foot"]]] @ up
    lift = (feet - np.percentile(feet, 2)) / scale
    root = model[:, MODEL_INDEX["root"]] @ up / scale
    return float(np.mean((lift > LIFT).all(axis=1))), float(np.ptp(np.percentile(root, [5, 95])))


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``gait_flight.json`` (``{{gait_flight:NAME}}``)."""
    rows = {r["clips"]: r for r in load("gait_flight")["rows"]}
    runs = [rows[f"dataset-2 {s} run"]["flight"][1]
            for s in ("active", "exhausted", "masculine", "normal")]  # fmt: skip
    return {
        "elderly_p90": f"{rows['dataset-2 elderly run']['flight'][2]:.3f}",
        "runs_low": f"{min(runs):.3f}",
        "runs_high": f"{max(runs):.3f}",
        "walks_low": f"{rows['dataset-2 normal walk']['flight'][1]:.3f}",
        "walks_high": f"{rows['dataset-2 active walk']['flight'][1]:.3f}",
        "cmu_walk": f"{rows['CMU walk']['flight'][1]:.3f}",
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/gait_flight.json"))
    args = ap.parse_args(argv)
    with open(DATA / "manifest.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["content"] in GAITS]
    groups: dict[str, list] = {}
    for r in progress(rows, label="clips"):
        style = r["style"] if r["dataset"] == "dataset-2" else "performers"
        key = f"{r['dataset']} {style} {GAITS[r['content']]}"
        groups.setdefault(key, []).append(flight_and_bob(clip_features(load_bvh(DATA / r["path"]))))
    with open(CMU / "manifest.csv", newline="") as fh:
        for t in csv.DictReader(fh):
            key = f"CMU {t['content']}"
            groups.setdefault(key, []).append(
                flight_and_bob(clip_features(load_bvh(CMU / t["path"])))
            )
    table = []
    for key, values in sorted(groups.items()):
        a = np.array(values)
        row = {
            "clips": key,
            "n": len(a),
            "flight": [round(float(v), 3) for v in np.percentile(a[:, 0], [10, 50, 90])],
            "bob": [round(float(v), 3) for v in np.percentile(a[:, 1], [10, 50, 90])],
        }
        table.append(row)
        print(f"{key:<34} {row['n']:>4}  flight {row['flight']}  bob {row['bob']}")
    write_results(args.out, {"lift": LIFT, "rows": table})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
