"""Loading speed: mocaprec vs bvhio on the same clips, the whole dataset-2 folder, and features.

Run from the project root::

    python benchmarks/bench_load.py            # prints a table, writes benchmarks/results/bench_load.json

Part 1 loads the same real clips with mocaprec and with bvhio (the independent
pure-Python reader the tests compare against) to world positions of every
joint, in one run, and prints frames/s of each and their ratio. bvhio reads
only plain files, so both read the same decompressed copies; mocaprec reading
the .bvh.gz directly is shown too. Part 2 parses every clip of
``dataset-2/`` to world positions on one core. Part 3 measures space codes +
keyspaces from model positions, batch (frames/s) and online (µs per pushed
frame). The process is pinned to one core where the OS allows it.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from mocaprec.cli.progress import progress  # noqa: E402
from mocaprec.engine import OnlineKeyspaces, keyspaces, load_bvh, load_clip, space_codes  # noqa: E402
from mocaprec.engine import bvh as bvh_module  # noqa: E402
from mocaprec.engine.online import KeyspaceChanges, RunTracker  # noqa: E402

from naive import bvhio_positions  # noqa: E402  (the tests' reference reader)

DATA = Path(os.environ.get("MOCAPREC_DATA", ROOT.parent / "shared" / "data" / "bandai-namco"))


def timed(fn, items) -> tuple[float, int]:
    frames = 0
    start = time.perf_counter()
    for item in items:
        frames += fn(item)
    return time.perf_counter() - start, frames


def same_clips(chosen: list[Path]) -> dict:
    """bvhio and mocaprec on the same clips: plain, gzipped, without the hierarchy cache."""
    with tempfile.TemporaryDirectory() as tmp:
        plain = []
        for p in chosen:
            q = Path(tmp) / p.name[:-3]
            q.write_bytes(gzip.decompress(p.read_bytes()))
            plain.append(q)
        t_ref, f_ref = timed(
            lambda p: bvhio_positions(p)[0].shape[0], progress(plain, label="bvhio   ")
        )
        t_ours, f_ours = timed(lambda p: load_bvh(p).n_frames, plain)

        def cold(p: Path) -> int:
            bvh_module._HIERARCHY_CACHE.clear()  # every file parses its hierarchy anew
            return load_bvh(p).n_frames

        t_cold, _ = timed(cold, plain)
    t_gz, f_gz = timed(lambda p: load_bvh(p).n_frames, chosen)
    assert f_ref == f_ours == f_gz
    return {
        "clips": len(chosen),
        "frames": f_ref,
        "bvhio_frames_per_s": f_ref / t_ref,
        "mocaprec_frames_per_s": f_ours / t_ours,
        "mocaprec_gz_frames_per_s": f_gz / t_gz,
        "mocaprec_no_hierarchy_cache_frames_per_s": f_ours / t_cold,
        "ratio": (f_ours / t_ours) / (f_ref / t_ref),
    }


def feature_rates(feats: list) -> dict:
    """Codes and keyspaces from positions, batch and pushed a frame at a time."""
    total = sum(c.motion.n_frames for c in feats)
    # the kernels loaded from numba's cache (or compiled) before the clocks start
    warm = feats[0]
    keyspaces(space_codes(warm.model_positions, warm.body, warm.scheme), warm.body.fps, 3)
    OnlineKeyspaces(warm.scheme, warm.body, keep_codes=False).push(warm.model_positions[0])
    start = time.perf_counter()
    for c in feats:
        codes = space_codes(c.model_positions, c.body, c.scheme)
        keyspaces(codes, c.body.fps, c.scheme.noise_frames(c.body.fps))
    t_batch = time.perf_counter() - start
    online_frames = 0
    start = time.perf_counter()
    for c in feats[:40]:
        online = OnlineKeyspaces(c.scheme, c.body, keep_codes=False)
        for frame in c.model_positions:
            online.push(frame)
        online_frames += c.motion.n_frames
    t_online = time.perf_counter() - start
    return {
        "clips": len(feats),
        "frames": total,
        "batch_frames_per_s": total / t_batch,
        "online_frames": online_frames,
        "online_us_per_frame": 1e6 * t_online / online_frames,
    }


def keyspace_change_rates(feats: list) -> dict:
    """The service's keyspace changes (serve --keyspaces): the compiled step against the
    plain-Python run bookkeeping it replaces, on the same codes."""
    rows = [
        (np.ascontiguousarray(c.codes), c.scheme.noise_frames(c.body.fps), c.body.fps)
        for c in feats[:40]
    ]  # C-ordered rows, as the session's ring holds them
    KeyspaceChanges(rows[0][1]).push(rows[0][0][0])  # compiled before the clock starts
    start = time.perf_counter()
    for codes, m, fps in rows:
        tracker = RunTracker(m, fps)
        for row in codes:
            tracker.advance(row)
            tracker.forget()
    t_tracker = time.perf_counter() - start
    start = time.perf_counter()
    for codes, m, _ in rows:
        changes = KeyspaceChanges(m)
        for row in codes:
            changes.push(row)
    t_compiled = time.perf_counter() - start
    n_rows = sum(len(codes) for codes, _, _ in rows)
    return {
        "frames": n_rows,
        "tracker_us_per_frame": 1e6 * t_tracker / n_rows,
        "compiled_us_per_frame": 1e6 * t_compiled / n_rows,
        "ratio": t_tracker / t_compiled,
    }


def markdown_table(doc: dict) -> str:
    """The docs' table of a run (``<!-- table: bench_load -->``)."""
    same, f, k = doc["same_clips"], doc["features"], doc["keyspace_changes"]
    lines = [
        "| what | figure |",
        "| --- | --- |",
        f"| BVH to world positions, same {same['clips']} clips: mocaprec / bvhio | "
        f"{same['ratio']:.1f}x ({same['mocaprec_frames_per_s']:,.0f} vs "
        f"{same['bvhio_frames_per_s']:,.0f} frames/s) |",
        "| the same without the hierarchy cache | "
        f"{same['mocaprec_no_hierarchy_cache_frames_per_s']:,.0f} frames/s |",
    ]
    if "dataset2_folder" in doc:
        d = doc["dataset2_folder"]
        lines.append(
            f"| the whole dataset-2 folder ({d['clips']:,} clips, {d['frames']:,} frames) to "
            f"world positions | {d['seconds']:.1f} s |"
        )
    lines += [
        f"| space codes + keyspaces from positions, batch | {f['batch_frames_per_s']:,.0f} "
        "frames/s |",
        f"| online codes + keyspaces, per pushed frame | {f['online_us_per_frame']:.1f} µs |",
        "| a live session's keyspace changes (`serve --keyspaces`), per frame: compiled / "
        f"Python run tracker | {k['compiled_us_per_frame']:.2f} / "
        f"{k['tracker_us_per_frame']:.2f} µs ({k['ratio']:.1f}x) |",
    ]
    return "\n".join(lines)


def print_results(results: dict) -> None:
    part1 = results["same_clips"]
    print()
    print(
        f"{'same ' + str(part1['clips']) + ' clips (' + str(part1['frames']) + ' frames)':<44} frames/s"
    )
    print(f"  {'bvhio (plain .bvh, world positions)':<42} {part1['bvhio_frames_per_s']:>10,.0f}")
    print(
        f"  {'mocaprec (plain .bvh, world positions)':<42} {part1['mocaprec_frames_per_s']:>10,.0f}"
    )
    print(
        f"  {'mocaprec (.bvh.gz, world positions)':<42} {part1['mocaprec_gz_frames_per_s']:>10,.0f}"
    )
    print(
        f"  {'mocaprec (plain, no hierarchy cache)':<42} "
        f"{part1['mocaprec_no_hierarchy_cache_frames_per_s']:>10,.0f}"
    )
    print(f"  {'ratio mocaprec / bvhio':<42} {part1['ratio']:>10.1f}x")
    if "dataset2_folder" in results:
        d = results["dataset2_folder"]
        print(
            f"dataset-2 folder: {d['clips']} clips, {d['frames']:,} frames to world positions "
            f"in {d['seconds']:.1f} s on one core ({d['frames_per_s']:,.0f} frames/s)"
        )
    f = results["features"]
    print(
        f"codes + keyspaces from positions: batch {f['batch_frames_per_s']:,.0f} frames/s "
        f"({f['clips']} clips), online {f['online_us_per_frame']:.1f} µs per pushed frame"
    )
    k = results["keyspace_changes"]
    print(
        f"keyspace changes per frame: compiled {k['compiled_us_per_frame']:.2f} µs, "
        f"Python run tracker {k['tracker_us_per_frame']:.2f} µs ({k['ratio']:.1f}x)"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clips", type=int, default=40, help="clips for the bvhio comparison")
    parser.add_argument(
        "--feature-clips", type=int, default=300, help="clips for the feature timings"
    )
    parser.add_argument("--no-full", action="store_true", help="skip the whole-folder parse")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_load.json"
    )
    args = parser.parse_args(argv)

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    folder = DATA / "dataset-2"
    all_clips = sorted(folder.glob("*.bvh.gz"))
    step = max(1, len(all_clips) // args.clips)
    chosen = all_clips[::step][: args.clips]
    load_bvh(chosen[0])  # compile the kernels outside the timings
    results: dict = {"machine": platform.platform(), "python": platform.python_version()}
    results["command"] = "python benchmarks/bench_load.py " + " ".join(sys.argv[1:])
    results["same_clips"] = same_clips(chosen)
    if not args.no_full:
        t_all, f_all = timed(lambda p: load_bvh(p).n_frames, progress(all_clips, label="dataset-2"))
        results["dataset2_folder"] = {
            "clips": len(all_clips),
            "frames": f_all,
            "seconds": t_all,
            "frames_per_s": f_all / t_all,
        }
    every = max(1, len(all_clips) // args.feature_clips)
    feats = [load_clip(p) for p in all_clips[::every][: args.feature_clips]]
    results["features"] = feature_rates(feats)
    results["keyspace_changes"] = keyspace_change_rates(feats)
    print_results(results)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
