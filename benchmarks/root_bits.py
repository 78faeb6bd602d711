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

from engine.clip import load_clip  # noqa: E402
from engine.progress import progress  # noqa: E402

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
    write_results(
        args.out,
        {
            "contents": table,
        },
    )


if __name__ == "__main__":
    main()
