"""``mocaprec inspect``, ``features``, ``keypoints`` and ``samples``: one clip, or the shipped ones.

JSON schemas (stable; keys may be added, never renamed or removed; those of the other
commands at the top of their modules). Every ``--json``
line is standard JSON (:func:`json_line`): a number that is ∞ or NaN, such as the D of a
joint with no alignment within the boundary threshold, is ``null``.

``inspect --json``::

    {"file": str, "frames": int, "fps": float, "duration": float (s),
     "joints": [source joint names, file order, end sites excluded],
     "hierarchy": [{"name", "parent" (name or null), "offset": [x, y, z], "channels": [...]}],
     "mapping": {model joint: source joint}, "up_axis": "+y", "leg_length": float (file units),
     "sides_swapped": bool (knees bent backwards as named: sides read exchanged),
     "in_place": bool (captured in place: given the root motion of its feet)}

``features --json``::

    {"file", "frames", "fps", "up_axis", "leg_length",
     "code_bits": {"front": 8, "left": 4, "high": 2, "far": 1},
     "noise_frames": int, "scheme": {PartitionScheme.to_dict()},
     "joints": {model joint: {"source": str,
                              "codes": [int per frame],
                              "keyspaces": [[code, start, length], ...],   # frames
                              "seconds": [length / fps per keyspace],     # space speed
                              "noise": [[code, start, length], ...],
                              "absorbed": [[code, start, length], ...]}}}
"""

from __future__ import annotations

import argparse

from mocaprec.cli.options import FILE_HELP, Number, as_captured, json_line, seconds
from mocaprec.cli.plots import plot_keyspaces
from mocaprec.engine.bvh import load_bvh
from mocaprec.engine.clip import ClipFeatures, clip_features
from mocaprec.engine.features import PartitionScheme, code_letters
from mocaprec.engine.keypoints import LAYOUTS, keypoints_file_to_bvh
from mocaprec.engine.samples import resolve, sample_names, sample_path
from mocaprec.engine.session import MAX_FPS, SessionSettings
from mocaprec.engine.skeleton import MODEL_JOINTS


def _features_of(args: argparse.Namespace) -> ClipFeatures:
    path = resolve(args.file)
    motion = load_bvh(path)
    scheme = PartitionScheme() if args.noise is None else PartitionScheme(noise_seconds=args.noise)
    return clip_features(
        motion, scheme, mapping=args.mapping, up=args.up, as_captured=args.as_captured
    )


def inspect_document(clip: ClipFeatures) -> dict:
    """The ``inspect --json`` document."""
    m = clip.motion
    h = m.hierarchy
    nodes = []
    for i, name in enumerate(h.names):
        if h.is_end_site[i]:
            continue
        p = int(h.parents[i])
        nodes.append(
            {
                "name": name,
                "parent": h.names[p] if p >= 0 else None,
                "offset": [float(x) for x in h.offsets[i]],
                "channels": list(h.channels[i]),
            }
        )
    return {
        "file": m.source,
        "frames": m.n_frames,
        "fps": m.fps,
        "duration": m.duration,
        "joints": m.names,
        "hierarchy": nodes,
        "mapping": clip.smap.mapping,
        "sides_swapped": clip.sides_swapped,
        "in_place": clip.in_place,
        "up_axis": clip.up_axis,
        "leg_length": clip.body.scale,
    }


def format_inspect(doc: dict) -> str:
    """Text form of an inspect document."""
    lines = [
        f"{doc['file']}",
        f"  {doc['frames']} frames at {doc['fps']:g} fps ({doc['duration']:.2f} s), "
        f"{len(doc['joints'])} joints, up axis {doc['up_axis']}, "
        f"leg length {doc['leg_length']:.4g} file units",
        "  16-joint model"
        + (
            " (sides read exchanged: the knees bent backwards as named):"
            if doc["sides_swapped"]
            else ":"
        ),
    ]
    if doc["in_place"]:
        lines.insert(2, "  captured in place: the body travels as the supporting foot steps")
    for model, source in doc["mapping"].items():
        lines.append(f"    {model:<11} = {source}")
    return "\n".join(lines)


def features_document(clip: ClipFeatures) -> dict:
    """The ``features --json`` document."""
    fps = clip.body.fps
    joints = {}
    for k, model in enumerate(MODEL_JOINTS):
        ks = clip.keyspaces[k]
        joints[model] = {
            "source": clip.smap.mapping[model],
            "codes": clip.codes[:, k].tolist(),
            "keyspaces": ks.raw.tolist(),
            "seconds": [round(float(x), 6) for x in ks.speed(fps)[1]],
            "noise": ks.noise.tolist(),
            "absorbed": ks.absorbed.tolist(),
        }
    return {
        "file": clip.motion.source,
        "frames": clip.motion.n_frames,
        "fps": fps,
        "up_axis": clip.up_axis,
        "leg_length": clip.body.scale,
        "code_bits": {"front": 8, "left": 4, "high": 2, "far": 1},
        "noise_frames": clip.keyspaces.min_frames,
        "scheme": clip.scheme.to_dict(),
        "joints": joints,
    }


def format_features(doc: dict, width: int = 100) -> str:
    """Text form of a features document: one line per joint with its absorbed keyspaces."""
    fps = doc["fps"]
    lines = [
        f"{doc['file']}: {doc['frames']} frames at {fps:g} fps, up {doc['up_axis']}, "
        f"noise < {doc['noise_frames']} frames",
        f"{'joint':<11} {'raw':>4} {'noise':>5}  keyspaces after noise (F front, L left, H high, X far; seconds)",
    ]
    for model, j in doc["joints"].items():
        seq = " ".join(f"{code_letters(c)}:{n / fps:.2f}" for c, _, n in j["absorbed"])
        room = width - 25
        if len(seq) > room:
            seq = seq[: room - 3].rsplit(" ", 1)[0] + " …"
        lines.append(f"{model:<11} {len(j['keyspaces']):>4} {len(j['noise']):>5}  {seq}")
    return "\n".join(lines)


def _cmd_inspect(args: argparse.Namespace) -> int:
    doc = inspect_document(_features_of(args))
    print(json_line(doc) if args.json else format_inspect(doc))
    return 0


def _cmd_features(args: argparse.Namespace) -> int:
    clip = _features_of(args)
    doc = features_document(clip)
    if args.plot:
        plot_keyspaces(clip, args.plot)
    if args.json:
        print(json_line(doc))
    else:
        print(format_features(doc))
        if args.plot:
            print(f"keyspace timeline written to {args.plot}")
    return 0


def _cmd_keypoints(args: argparse.Namespace) -> int:
    target, frames, held = keypoints_file_to_bvh(
        args.file, args.layout, args.fps, args.out, args.hold, args.min_confidence
    )
    print(
        f"{target}: {frames} frames at {args.fps:g} fps, the 16 model joints of {args.layout} "
        f"keypoints ({held} joint positions of lost keypoints held)"
    )
    return 0


def _cmd_samples(args: argparse.Namespace) -> int:
    for name in sample_names():
        print(f"sample:{name:<18} {sample_path(name)}")
    return 0


def add_commands(sub) -> None:
    """inspect, features, keypoints, samples: one clip, or the clips mocaprec ships."""

    def clip_options(p: argparse.ArgumentParser) -> None:
        p.add_argument("file", metavar="FILE", help=FILE_HELP)
        p.add_argument("--json", action="store_true", help="print one JSON document")
        p.add_argument(
            "--mapping", metavar="JSON", help="explicit {model joint: source joint} mapping file"
        )
        p.add_argument(
            "--up", metavar="AXIS", help="up axis (+y, -z, x, ...) instead of detecting it"
        )
        p.add_argument(
            "--noise",
            type=seconds(0, 10),
            metavar="SECONDS",
            help="space noise threshold ε in seconds",
        )
        as_captured(p)

    p = sub.add_parser("inspect", help="skeleton, mapping onto the 16 joints, frames, fps, up axis")
    clip_options(p)
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser("features", help="per-joint space codes, keyspaces, space speed and noise")
    clip_options(p)
    p.add_argument("--plot", metavar="OUT.png", help="draw a keyspace timeline of the 16 joints")
    p.set_defaults(func=_cmd_features)

    p = sub.add_parser(
        "keypoints",
        help="a camera pose estimator's keypoints (.npy) as a BVH file every command reads",
    )
    p.add_argument(
        "file",
        metavar="FILE.npy",
        help="(frames, K, 3) keypoints, or (frames, K, 4) with a confidence, by numpy.save",
    )
    p.add_argument("--layout", required=True, choices=list(LAYOUTS), help="the keypoints' order")
    p.add_argument("--fps", type=Number(1, MAX_FPS), required=True, help="frames per second")
    p.add_argument("-o", "--out", metavar="OUT.bvh", help="default: FILE with .bvh")
    p.add_argument(
        "--hold",
        type=seconds(0, 60),
        default=SessionSettings().hold,
        metavar="SECONDS",
        help="a lost (NaN) keypoint keeps its last place this long, as a live session holds "
        "it (default: SessionSettings.hold, 1)",
    )
    p.add_argument(
        "--min-confidence",
        type=Number(0, 1),
        default=0.5,
        metavar="C",
        help="with a fourth column, points below C are lost (default 0.5)",
    )
    p.set_defaults(func=_cmd_keypoints)

    p = sub.add_parser("samples", help="list the clips shipped with mocaprec")
    p.set_defaults(func=_cmd_samples)
