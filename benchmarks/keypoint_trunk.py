"""Where mocaprec.engine.keypoints puts the trunk, and where mocaprec.engine.root_motion tells frames centred on the root.

Run from the project root::

    python benchmarks/keypoint_trunk.py     # table, and benchmarks/results/keypoint_trunk.json

* The shares ``mocaprec.engine.keypoints`` places the root, the spine (chest) and the
  neck at, measured on the Bandai skeletons' walks (every clip of content
  walk): the root's and the spine's height above the hips' centre as a share of
  the shoulders' centre's, and the neck's height above the shoulders' centre as
  a share of the head joint's (medians of the frames, then over the clips).
* ``mocaprec.engine.root_motion.STILL_HEIGHT``: the standard deviation of the root's
  height (leg lengths) of every Bandai walk, run and dash with its horizontal
  travel taken out (a capture in place keeps its rise and fall), against the
  same clips made MediaPipe keypoints about their hips' centre
  (``mocaprec.engine.keypoints.keypoints_of``, ``about_hips``) with 2 cm across and 6 cm in
  depth of jitter (every fifth clip), read back as model joints.
* What that height is for: every dataset-2 run about its root (the root's
  position taken out of every joint, as a 3D lifter's poses come), moved by the
  supporting foot's steps with the height (``vertical``, what frames centred on
  the root get) and without it (the travel over the ground alone), and the rule
  label of each.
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
from mocaprec.engine.features import space_codes  # noqa: E402
from mocaprec.engine.keypoints import (  # noqa: E402
    NECK_SHARE,
    ROOT_SHARE,
    SPINE_SHARE,
    about_hips,
    keypoints_of,
    model_positions,
)
from mocaprec.engine.root_motion import STILL_HEIGHT, with_root_motion  # noqa: E402
from mocaprec.engine.semantics import clip_label  # noqa: E402
from mocaprec.engine.skeleton import MODEL_INDEX as I  # noqa: E402

GAITS = ("walk", "walk-turn-left", "walk-turn-right", "run", "dash", "walk-back", "walk-left",
         "walk-right")  # fmt: skip
#: leg lengths of the keypoints' jitter, across the camera's view and along it (eval_captures')
JITTER = (0.025, 0.075)


def shares(clip) -> tuple[float, float, float]:
    """(root, spine, neck) shares of one clip (module docstring)."""
    p = clip.model_positions / clip.body.scale
    up = np.asarray(clip.body.up)
    hips = 0.5 * (p[:, I["l_hip"]] + p[:, I["r_hip"]]) @ up
    shoulders = 0.5 * (p[:, I["l_shoulder"]] + p[:, I["r_shoulder"]]) @ up
    trunk = shoulders - hips
    head = p[:, I["head"]] @ up - shoulders
    return (
        float(np.median((p[:, I["root"]] @ up - hips) / trunk)),
        float(np.median((p[:, I["spine"]] @ up - hips) / trunk)),
        float(np.median((p[:, I["neck"]] @ up - shoulders) / head)),
    )


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``keypoint_trunk.json`` (``{{keypoint_trunk:NAME}}``)."""
    report = load("keypoint_trunk")
    s, sh, r = report["still_height"], report["shares"], report["runs_about_their_root"]
    out = {
        "in_place_clips": f"{s['in_place_clips']}",
        "in_place_lowest": f"{s['in_place_lowest']:g}",
        "in_place_lowest_over_used": f"{s['in_place_lowest_over_used']:g}",
        "centred_highest": f"{s['centred_highest']:g}",
        "centred_highest_over_used": f"{s['centred_highest_over_used']:g}",
        "run_clips": f"{r['clips']}",
        "run_with_height": f"{r['run_with_height_from_feet']}",
        "run_with_travel": f"{r['run_with_travel_alone']}",
    }
    for k in ("root", "spine", "neck"):
        out[f"{k}_used"] = f"{sh[k]['used']:g}"
        out[f"{k}_median"] = f"{sh[k]['median']:g}"
    return out


def print_report(report: dict) -> None:
    print(
        f"trunk shares over {report['walks']} Bandai walks (median, range; what mocaprec.engine.keypoints uses):"
    )
    for name, v in report["shares"].items():
        print(
            f"  {name:<6} {v['median']:.3f}  {v['range'][0]:.3f}-{v['range'][1]:.3f}  used {v['used']}"
        )
    s = report["still_height"]
    print(
        f"root height std, leg lengths (STILL_HEIGHT {STILL_HEIGHT}): {s['in_place_clips']} gaits "
        f"in place, lowest {s['in_place_lowest']} ({s['in_place_lowest_over_used']}x); "
        f"{s['centred_keypoint_clips']} as jittered keypoints about the hips, highest "
        f"{s['centred_highest']} ({s['centred_highest_over_used']}x)"
    )
    r = report["runs_about_their_root"]
    print(
        f"dataset-2 runs about their root, rule label run: {r['run_with_height_from_feet']} of "
        f"{r['clips']} with the height from the feet, {r['run_with_travel_alone']} with the "
        "travel alone"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "keypoint_trunk.json"))
    args = ap.parse_args()
    with open(DATA / "manifest.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["content"] in GAITS]
    rng = np.random.default_rng(args.seed)
    measured, in_place, centred = [], [], []
    runs = {True: 0, False: 0}
    n_runs = 0
    for k, r in enumerate(progress(rows, label="clips")):
        clip = load_clip(DATA / r["path"])
        m, up, scale = clip.model_positions, np.asarray(clip.body.up), clip.body.scale
        if r["content"] == "walk":
            measured.append(shares(clip))
        root = m[:, :1]
        still = m - (root - (root @ up)[..., None] * up)
        in_place.append(float(np.std(still[:, 0] @ up) / scale))
        if r["dataset"] == "dataset-2" and r["content"] == "run":
            n_runs += 1
            about_root = m - m[:, :1]
            for vertical in (True, False):
                moved = with_root_motion(about_root, up, scale, vertical)
                codes = space_codes(moved, clip.body, clip.scheme)
                label = clip_label(codes, clip.body.fps, clip.keyspaces.min_frames)
                runs[vertical] += label == "run"
        if k % 5 == 0:
            points = keypoints_of(m, "mediapipe33", up, scale)
            points = (
                points
                + rng.normal(0, 1, points.shape)
                * np.array([JITTER[0], JITTER[0], JITTER[1]])
                * scale
            )
            joints = model_positions(about_hips(points, "mediapipe33"), "mediapipe33")
            centred.append(float(np.std(joints[:, 0] @ up) / scale))
    a = np.array(measured)
    report = {
        "walks": len(a),
        "shares": {
            name: {
                "median": round(float(np.median(a[:, j])), 3),
                "range": [round(float(a[:, j].min()), 3), round(float(a[:, j].max()), 3)],
                "used": used,
            }
            for j, (name, used) in enumerate(
                (("root", ROOT_SHARE), ("spine", SPINE_SHARE), ("neck", NECK_SHARE))
            )
        },
        "still_height": {
            "used": STILL_HEIGHT,
            "in_place_clips": len(in_place),
            "in_place_lowest": round(min(in_place), 4),
            "in_place_lowest_over_used": round(min(in_place) / STILL_HEIGHT, 2),
            "centred_keypoint_clips": len(centred),
            "centred_highest": round(max(centred), 4),
            "centred_highest_over_used": round(max(centred) / STILL_HEIGHT, 2),
        },
        "runs_about_their_root": {
            "clips": n_runs,
            "run_with_height_from_feet": runs[True],
            "run_with_travel_alone": runs[False],
        },
    }
    print_report(report)
    write_results(args.out, report)


if __name__ == "__main__":
    main()
