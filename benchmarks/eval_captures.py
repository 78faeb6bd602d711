"""Other performers as other capture systems would send them: mirrored, in place, Z up.

Run from the project root::

    python benchmarks/eval_captures.py       # table, and benchmarks/results/eval_captures.json

The dataset-1 walks (walk-left and walk-right too), runs and dashes (other
performers, 13 other styles; a dash counts as a run) against a library of every second dataset-2 clip, as
``eval_retrieval.py``'s other performers, each query also:

* mirrored: one horizontal axis the other way (a left-handed capture; the same
  as sides named from the viewer's side);
* in place: the root's horizontal motion taken out (a treadmill, an animation
  exported "in place");
* mirrored and in place;
* Z up: the whole clip turned so that Z is up (Blender, Vicon, Unreal);
* 120 fps: resampled from its 30 fps, linearly (optical systems and suits
  stream at 60 to 240 fps; every threshold is in seconds and body units);
* jittered: ``JITTER`` leg lengths of Gaussian noise on every coordinate of
  every joint in every frame (camera-based capture), as captured and in place;
* keypoints: as a markerless pose estimator's world landmarks (MediaPipe's 33,
  made of the clip's joints by ``mocaprec.engine.keypoints.keypoints_of``): about the
  hips' centre (in place), turned so that y points down, read through
  ``mocaprec.engine.keypoints`` and written as ``mocaprec keypoints`` writes a BVH file;
  and with ``KEYPOINT_JITTER`` (more along the camera's axis, depth, than across).

Each is labelled by ``mocaprec.engine.clip.clip_features`` as it reads files (mirrored
captures read with their sides exchanged, captures in place given the root
motion of their feet) and with ``as_captured=True`` (the frames as they are),
side by side in one run: the label (the library's cascade, the rules
overruling as in ``mocaprec query``) and the rule label alone. Also live: the
model joints' positions, frame by frame at the clip's rate, into a
``mocaprec.engine.session.Session`` (no sockets) as ``serve`` takes them and with
``as_sent=True``: its rule label at the last frame (the looks decide after
the first window, and the features then start afresh, so a short clip has
little time left to say it).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import logging
import sys
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown, write_results  # noqa: E402
from eval_retrieval import DATA, OTHER_PERFORMERS, train_settings  # noqa: E402

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine.bvh import load_bvh, parse_bvh  # noqa: E402
from mocaprec.engine.clip import clip_features  # noqa: E402
from mocaprec.engine.keypoints import about_hips, keypoints_of, model_bvh, model_positions  # noqa: E402
from mocaprec.engine.library import build_library, clip_sequences  # noqa: E402
from mocaprec.engine.retrieval import query  # noqa: E402
from mocaprec.engine.semantics import clip_label, query_rule  # noqa: E402
from mocaprec.engine.session import Session, SessionSettings  # noqa: E402
from mocaprec.engine.training import train  # noqa: E402


def mirrored(positions: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The mirror image across a vertical plane: the horizontal axis after ``up``'s, negated."""
    axis = (int(np.argmax(np.abs(up))) + 1) % 3
    flip = np.ones(3)
    flip[axis] = -1.0
    return positions * flip


def in_place(positions: np.ndarray, root: int, up: np.ndarray) -> np.ndarray:
    """The positions with the root's horizontal motion taken out."""
    r = positions[:, root : root + 1]
    return positions - (r - (r @ up)[..., None] * up)


def turn(up: np.ndarray, to) -> np.ndarray:
    """The rotation taking the unit vector ``up`` to ``to`` (right-handed stays right-handed)."""
    u = up / np.linalg.norm(up)
    to = np.asarray(to, dtype=np.float64)
    a = np.cross(u, to)
    s, c = np.linalg.norm(a), float(u @ to)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # half a turn about an axis across ``up`` (the first one not along it)
        k = np.cross(u, np.eye(3)[int(np.argmin(np.abs(u)))])
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = a / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def z_up(positions: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Turned so that ``up`` becomes +z (a rotation: right-handed stays right-handed)."""
    return positions @ turn(up, [0.0, 0.0, 1.0]).T


def resampled(motion, fps: float):
    """The motion at ``fps``: positions interpolated linearly in time over the same span (the
    last frame's time kept as the last sample's bound). The channels are resampled alike
    only so that the frame count agrees: Euler angles do not interpolate across their
    wrap, and :func:`mocaprec.engine.clip.clip_features` reads the positions."""
    n = motion.n_frames
    t_old = np.arange(n) * motion.frame_time
    t_new = np.arange(0.0, t_old[-1] + 1e-9, 1.0 / fps)

    def interp(a: np.ndarray) -> np.ndarray:
        flat = a.reshape(n, -1)
        out = np.empty((t_new.size, flat.shape[1]))
        for k in range(flat.shape[1]):
            out[:, k] = np.interp(t_new, t_old, flat[:, k])
        return out.reshape(t_new.size, *a.shape[1:])

    return dataclasses.replace(
        motion,
        channels=interp(motion.channels),
        positions=np.ascontiguousarray(interp(motion.positions)),
        frame_time=1.0 / fps,
    )


#: leg lengths of jitter (4 cm on the Bandai clips' 80-cm legs), as eval_retrieval's largest
JITTER = 0.05

VARIANTS = (
    "as shipped",
    "mirrored",
    "in place",
    "mirrored, in place",
    "Z up",
    "120 fps",
    "jittered",
    "in place, jittered",
    "keypoints",
    "keypoints, jittered",
)
#: leg lengths of the keypoints' jitter: across the camera's view and along it (depth, which
#: one camera measures worst): 2 and 6 cm on the Bandai clips' 80-cm legs
KEYPOINT_JITTER = (0.025, 0.075)


def as_keypoints(clip, rng: np.random.Generator | None):
    """The clip as a pose estimator's world landmarks would give it, made a BVH file as
    ``mocaprec keypoints`` makes one: MediaPipe's 33 points (:func:`mocaprec.engine.keypoints.keypoints_of`),
    with ``KEYPOINT_JITTER`` if ``rng`` is given, about their hips' centre (an estimator
    centres on the hips it finds), the camera's y down and z away from it (a turn, not a
    mirror image)."""
    points = keypoints_of(
        clip.model_positions, "mediapipe33", np.asarray(clip.body.up), clip.body.scale
    )
    if rng is not None:
        across, depth = (s * clip.body.scale for s in KEYPOINT_JITTER)
        points = points + rng.normal(0.0, 1.0, points.shape) * np.array([across, across, depth])
    points = about_hips(points, "mediapipe33") @ turn(np.asarray(clip.body.up), [0.0, -1.0, 0.0]).T
    model = model_positions(points, "mediapipe33")
    return parse_bvh(model_bvh(model, clip.body.fps), f"{clip.motion.source} as keypoints")


def count_live(cell: dict, clip, as_sent: bool, want: str, content: str) -> None:
    """A clip's frames pushed into a live session, its last label counted in ``cell``."""
    session = Session("p", SessionSettings(as_sent=as_sent))
    for i, frame in enumerate(clip.model_positions):
        session.push(i / clip.body.fps, i, frame)
    cell["label"] += session.label == want
    by = cell.setdefault("right_by_content", {})
    by[content] = by.get(content, 0) + (session.label == want)
    if session.label != want:
        cell["wrong"][session.label] = cell["wrong"].get(session.label, 0) + 1
    cell["changed"] += bool(session.counts["sides_swapped"] or session.counts["in_place"])


#: how the docs' table names each variant
SHOWN = {
    "as shipped": "as shipped",
    "mirrored": "mirrored",
    "in place": "in place",
    "mirrored, in place": "mirrored and in place",
    "Z up": "turned Z up",
    "120 fps": "at 120 fps",
    "jittered": "4 cm of jitter",
    "in place, jittered": "in place, 4 cm of jitter",
    "keypoints": "as a pose estimator's keypoints",
    "keypoints, jittered": "the same, 2 cm across and 6 cm in depth of jitter",
}
TURNING = ("walk-left", "walk-right")
PROPER = ("walk", "run", "dash")


def markdown_table(doc: dict) -> str:
    """The docs' table of a run (``<!-- table: eval_captures -->``): labels right per
    variant and way of reading it."""
    header = (
        "the clips",
        "file, by mocaprec: label (rules alone)",
        "file as it is: label (rules alone)",
        "live, by mocaprec",
        "live as sent",
    )
    rows = [
        (SHOWN.get(name, name), f"{v['mocaprec']['label']} ({v['mocaprec']['rules']})",
         f"{v['as captured']['label']} ({v['as captured']['rules']})", v["live"]["label"],
         v["live as sent"]["label"])
        for name, v in doc["variants"].items()
    ]  # fmt: skip
    return f"Labels right of {doc['queries']}:\n\n" + markdown(header, rows)


def _right(doc: dict, variant: str, contents: tuple[str, ...], read: str = "mocaprec") -> int:
    by = doc["variants"][variant][read]["right_by_content"]
    return sum(by.get(c, 0) for c in contents)


def figures(load) -> dict[str, str]:
    """The figures the docs quote of ``eval_captures.json`` (``{{eval_captures:NAME}}``)."""
    doc = load("eval_captures")
    v, each = doc["variants"], doc["queries_by_content"]
    jittered = v["in place, jittered"]
    return {
        "queries": f"{doc['queries']}",
        "fps_gain": f"{v['120 fps']['mocaprec']['label'] - v['as shipped']['mocaprec']['label']}",
        "in_place_jitter_found": f"{jittered['mocaprec']['changed']}",
        "in_place_jitter_found_live": f"{jittered['live']['changed']}",
        "in_place_jitter_right": f"{jittered['mocaprec']['label']}",
        "in_place_jitter_not_by_rules": (
            f"{jittered['mocaprec']['label'] - jittered['mocaprec']['rules']}"
        ),
        "turning": f"{sum(each[c] for c in TURNING)}",
        "turning_shipped": f"{_right(doc, 'as shipped', TURNING)}",
        "turning_jittered": f"{_right(doc, 'jittered', TURNING)}",
        "turning_in_place_jittered": f"{_right(doc, 'in place, jittered', TURNING)}",
        "proper": f"{sum(each[c] for c in PROPER)}",
        "proper_shipped": f"{_right(doc, 'as shipped', PROPER)}",
        "proper_jittered": f"{_right(doc, 'jittered', PROPER)}",
        "proper_in_place_jittered": f"{_right(doc, 'in place, jittered', PROPER)}",
        "runs": f"{each['run'] + each['dash']}",
        "runs_keypoints": f"{_right(doc, 'keypoints', ('run', 'dash'))}",
        "runs_in_place": f"{_right(doc, 'in place', ('run', 'dash'))}",
    }


def print_table(table: dict, n: int, library_clips: int, each: dict) -> None:
    print(
        f"\n{n} other-performer walks, runs and dashes; library of {library_clips} dataset-2 clips"
    )
    print(f"{'variant':<20} {'read':<12} {'label right':>12} {'rules right':>12} {'adjusted':>9}")
    for v in VARIANTS:
        for read, c in table[v].items():
            rules = f"{c['rules']:>8} / {n}" if not read.startswith("live") else f"{'':>13}"
            print(f"{v:<20} {read:<12} {c['label']:>8} / {n} {rules} {c['changed']:>9}")
    print(
        "right by content, file by mocaprec (of "
        + ", ".join(f"{k} {v}" for k, v in each.items())
        + "):"
    )
    for v in VARIANTS:
        by = table[v]["mocaprec"]["right_by_content"]
        print(f"  {v:<20} " + ", ".join(f"{k} {by.get(k, 0)}" for k in each))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--top", type=int, default=5)
    parser.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "eval_captures.json"
    )
    args = parser.parse_args(argv)
    logging.getLogger("mocaprec.clip").setLevel(logging.ERROR)  # a warning per changed query
    with open(DATA / "manifest.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    items = [(DATA / r["path"], r["content"]) for r in rows if r["dataset"] == "dataset-2"][::2]
    settings = train_settings(argparse.Namespace(uniform_mix=0.0, same_recall=None))
    lib = train(build_library(items, wrap=lambda xs: progress(xs, label="library")), settings)
    queries = [r for r in rows if r["dataset"] == "dataset-1" and r["content"] in OTHER_PERFORMERS]
    table: dict = {
        v: {
            read: {
                "label": 0,
                "changed": 0,
                "wrong": {},
                **({} if "live" in read else {"rules": 0}),
            }
            for read in ("mocaprec", "as captured", "live", "live as sent")
        }
        for v in VARIANTS
    }
    rng = np.random.default_rng(0)
    keypoint_rng = np.random.default_rng(1)  # apart: the other variants' draws stay as they were
    for r in progress(queries, label="dataset-1"):
        motion = load_bvh(DATA / r["path"])
        want = OTHER_PERFORMERS[r["content"]]
        base = clip_features(motion, lib.scheme)
        up, root = np.asarray(base.body.up), base.smap.indices[0]
        pos = motion.positions
        noise = rng.normal(0.0, JITTER * base.body.scale, pos.shape)
        versions = {
            "as shipped": pos,
            "mirrored": mirrored(pos, up),
            "in place": in_place(pos, root, up),
            "mirrored, in place": mirrored(in_place(pos, root, up), up),
            "Z up": z_up(pos, up),
            "jittered": pos + noise,
            "in place, jittered": in_place(pos, root, up) + noise,
        }
        motions = {
            name: dataclasses.replace(motion, positions=np.ascontiguousarray(p))
            for name, p in versions.items()
        }
        motions["120 fps"] = resampled(motion, 120.0)
        motions["keypoints"] = as_keypoints(base, None)
        motions["keypoints, jittered"] = as_keypoints(base, keypoint_rng)
        for name, m in motions.items():
            for read, as_captured in (("mocaprec", False), ("as captured", True)):
                clip = clip_features(m, lib.scheme, as_captured=as_captured)
                if as_captured:  # the frames as a sender would send them, into a live session
                    for live, as_sent in (("live", False), ("live as sent", True)):
                        count_live(table[name][live], clip, as_sent, want, r["content"])
                fps, eps = clip.body.fps, clip.keyspaces.min_frames
                rule = query_rule(clip.codes, fps, eps)
                res = query(lib, clip_sequences(clip), top=args.top, mode="cascade", rule=rule)
                cell = table[name][read]
                cell["label"] += res.label == want
                cell["rules"] += clip_label(clip.codes, fps, eps) == want
                cell["changed"] += clip.sides_swapped or clip.in_place
                by = cell.setdefault("right_by_content", {})
                by[r["content"]] = by.get(r["content"], 0) + (res.label == want)
                if res.label != want:
                    cell["wrong"][res.label] = cell["wrong"].get(res.label, 0) + 1
    n = len(queries)
    each = dict(sorted(Counter(r["content"] for r in queries).items()))
    print_table(table, n, len(lib), each)
    write_results(
        args.out,
        {"queries": n, "queries_by_content": each, "library_clips": len(lib), "variants": table},
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
