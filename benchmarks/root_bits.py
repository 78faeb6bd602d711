"""How often the root's motion bits are set, per content, on random Bandai clips.

Run from the project root::

    python benchmarks/root_bits.py        # table, and benchmarks/results/root_bits.json

Per content, the mean share of frames with the root moving forward (front),
turning left (left), turning right (high) and fast (far), and, apart, the
two things far now joins: horizontally faster than the scheme's
``root_fast_speed`` and rising faster than ``root_rise_speed`` (each measured
over ``root_window`` as the code kernel does). The figures behind the root's
bits in ``engine/features.py`` and the turn thresholds of
``engine/semantics.py`` come from this table.

Apart, dataset-1's walks by direction: for every walk-left, walk-right and
walk-back take, the share of frames with the root moving forward (the body
frame's front) and the turn of its heading (the hip line's mean horizontal
direction) from the same style's first walk, in degrees, positive to the
left: which way the walker faces in the room, not how it steps.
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
from eval_retrieval import DATA  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.clip import load_clip  # noqa: E402

BITS = {"front": 3, "left": 2, "high": 1, "far": 0}


def speeds(clip) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal and upward root speed per frame (body units per second), as the kernel
    measures them: against the frame ``root_window`` before (frame 0 has none)."""
    pos = clip.model_positions[:, 0]
    up = np.asarray(clip.body.up)
    fps, scale = clip.body.fps, clip.body.scale
    w, _ = clip.scheme.root_window_frames(fps)
    t = np.arange(len(pos))
    s = np.maximum(t - w, 0)
    dt = np.maximum(t - s, 1) / fps
    v = (pos - pos[s]) / (dt[:, None] * scale)
    rise = v @ up
    horizontal = np.linalg.norm(v - rise[:, None] * up, axis=1)
    valid = t > s
    return np.where(valid, horizontal, 0.0), np.where(valid, rise, 0.0)


def heading(clip) -> np.ndarray:
    """The clip's mean horizontal hip line (left hip minus right hip), a unit vector."""
    from mocaprec.engine.skeleton import MODEL_INDEX

    pos = clip.model_positions
    left = (pos[:, MODEL_INDEX["l_hip"]] - pos[:, MODEL_INDEX["r_hip"]]).mean(axis=0)
    up = np.asarray(clip.body.up)
    left = left - (left @ up) * up
    return left / np.linalg.norm(left)


def walk_directions(rows: list[dict]) -> dict:
    """Per dataset-1 walk-left / walk-right / walk-back take: the root's front share and the
    heading's turn from its style's walk (degrees, positive to the left); and the walks'."""
    one = [r for r in rows if r["dataset"] == "dataset-1"]
    walks = {
        r["style"]: r for r in one if r["content"] == "walk" and r["path"].endswith("_001.bvh.gz")
    }
    out: dict = {}
    for content in ("walk", "walk-left", "walk-right", "walk-back"):
        fronts, turns = [], []
        for r in (r for r in one if r["content"] == content):
            clip = load_clip(DATA / r["path"])
            fronts.append(float(np.mean((clip.codes[:, 0] >> BITS["front"]) & 1)))
            if content != "walk" and r["style"] in walks:
                a, b = heading(load_clip(DATA / walks[r["style"]]["path"])), heading(clip)
                up = np.asarray(clip.body.up)
                turns.append(float(np.degrees(np.arctan2(np.cross(a, b) @ up, a @ b))))
        out[content] = {
            "takes": len(fronts),
            "front": [round(min(fronts), 3), round(max(fronts), 3)],
        }
        if turns:
            out[content]["turn_from_walk_deg"] = [round(min(turns), 1), round(max(turns), 1)]
    return out


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``root_bits.json`` (``{{root_bits:NAME}}``): shares of
    frames with each root bit, by content."""
    c = load("root_bits")["contents"]
    others = [v["rising"] for k, v in c.items() if k not in ("run", "dash", "dance-short")]

    def pct(content: str, bit: str) -> str:
        return f"{c[content][bit]:.0%}".replace("%", " %")

    return {
        "run_rising": pct("run", "rising"),
        "run_fast": pct("run", "fast"),
        "dash_rising": pct("dash", "rising"),
        "dash_fast": pct("dash", "fast"),
        "others_rising": f"{max(others):.0%}".replace("%", " %"),
        "dance_rising": pct("dance-short", "rising"),
        "turn_left_left": pct("walk-turn-left", "left"),
        "turn_right_right": pct("walk-turn-right", "high"),
        "walk_left": pct("walk", "left"),
        "walk_right": pct("walk", "high"),
        "raise_left_right": pct("raise-up-left-hand", "high"),
        "raise_right_left": pct("raise-up-right-hand", "left"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", type=int, default=400, help="random clips of the manifest")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "root_bits.json"))
    args = ap.parse_args()
    with open(DATA / "manifest.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    picked = np.random.default_rng(args.seed).permutation(len(rows))[: args.clips]
    shares: dict[str, list[list[float]]] = {}
    for k in progress(list(picked), label="clips"):
        r = rows[k]
        clip = load_clip(DATA / r["path"])
        root = clip.codes[:, 0]
        horizontal, rise = speeds(clip)
        s = clip.scheme
        row = [float(np.mean((root >> b) & 1)) for b in BITS.values()]
        row += [
            float(np.mean(horizontal > s.root_fast_speed)),
            float(np.mean(rise > s.root_rise_speed)),
        ]
        shares.setdefault(r["content"], []).append(row)
    names = [*BITS, "fast", "rising"]
    table = {
        content: {
            "clips": len(v),
            **dict(zip(names, np.round(np.mean(v, axis=0), 3).tolist(), strict=True)),
        }
        for content, v in sorted(shares.items())
    }
    print(f"{'content':<22} {'clips':>5} " + " ".join(f"{n:>7}" for n in names))
    for content, t in table.items():
        print(f"{content:<22} {t['clips']:>5} " + " ".join(f"{t[n]:>7.3f}" for n in names))
    directions = walk_directions(rows)
    print("\ndataset-1 walks by direction: root front share (min-max), heading turn from the walk")
    for content, t in directions.items():
        turn = t.get("turn_from_walk_deg")
        print(f"  {content:<11} {t['takes']:>3} takes  front {t['front'][0]:.2f}-{t['front'][1]:.2f}"
              + (f"  turned {turn[0]:+.0f} to {turn[1]:+.0f} degrees" if turn else ""))  # fmt: skip
    write_results(args.out, {"contents": table, "dataset1_walk_directions": directions})


if __name__ == "__main__":
    main()
