"""mocaprec library build/info/curve, query and label through main()."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from mocaprec.cli import main
from mocaprec.cli.demo import demo_library_path
from mocaprec.engine.clip import load_clip
from mocaprec.engine.features import PartitionScheme
from mocaprec.engine.library import load_library, save_library
from mocaprec.engine.samples import sample_path
from mocaprec.engine.windows import window_ranges

from conftest import DATA, small_rows


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_a_library_built_with_groups_is_calibrated_across_them(capsys, tmp_path, data_dir):
    """--group-column names each clip's performer (here the manifest's style): the library
    keeps it, `library add` too, and its confidence is fitted on one group against the
    others, which `library info` says; a group column the CSV lacks is one line."""
    rows = small_rows(per=4)
    lib = tmp_path / "lib.npz"
    code, out, err = run(capsys, "library", "build", *[DATA / r["path"] for r in rows[:-1]],
                         "-o", lib, "--labels", DATA / "manifest.csv", "--group-column", "style",
                         "--pairs", "300")  # fmt: skip
    assert code == 0, err
    code, out, _ = run(capsys, "library", "info", lib, "--json")
    assert json.loads(out)["groups"] == {"active": 20, "normal": 19}
    code, out, _ = run(capsys, "library", "add", lib, DATA / rows[-1]["path"], "--labels",
                       DATA / "manifest.csv", "--group-column", "style")  # fmt: skip
    assert code == 0
    code, out, _ = run(capsys, "library", "info", lib)
    assert "calibrated on" in out and "without the other groups' (2 groups)" in out
    code, out, err = run(capsys, "library", "build", DATA / rows[0]["path"], "-o", lib,
                         "--labels", DATA / "manifest.csv", "--group-column", "performer")  # fmt: skip
    assert code != 0 and "expected columns 'path' and 'performer'" in err
    assert len(err.strip().splitlines()) == 1


def test_build_with_csv_labels_then_info_query_and_curve(capsys, tmp_path, data_dir):
    files = [DATA / r["path"] for r in small_rows(per=4)]
    lib = tmp_path / "lib.npz"
    code, out, err = run(capsys, "library", "build", *files, "-o", lib, "--labels", DATA / "manifest.csv",
                         "--label-column", "content", "--pairs", "300")  # fmt: skip
    assert code == 0, err
    assert "40 clips, 5 labels, tree learned" in out
    assert "clips" in err  # the progress line

    code, out, _ = run(capsys, "library", "info", lib, "--json")
    doc = json.loads(out)
    assert doc["clips"] == 40 and doc["labels"]["walk"] == 8
    assert doc["groups"] == {}  # none named: calibrated across source files
    assert doc["rule_labels"]["walk"] == "walk" and doc["rule_labels"]["run"] == "run"
    assert doc["model"]["depth"] <= 3 and doc["model"]["order"][0] == doc["model"]["tree"]["joint"]
    assert set(doc["model"]["taus"]) == set(doc["elements"])
    png = tmp_path / "tree.png"
    code, out, _ = run(capsys, "library", "info", lib, "--plot", png)
    assert code == 0 and "tree:" in out and png.stat().st_size > 5000

    query_file = DATA / "dataset-2" / "dataset-2_run_masculine_001.bvh.gz"
    code, out, _ = run(capsys, "query", lib, query_file, "sample:walk", "--json", "--top", "3")
    lines = [json.loads(line) for line in out.splitlines()]
    assert [d["query"] for d in lines] == [str(query_file), "sample:walk"]
    for d in lines:
        assert {"query", "label", "confidence", "matches", "stats"} <= set(d)
        assert len(d["matches"]) == 3 and {"clip", "label", "distance"} <= set(d["matches"][0])
        assert [m["distance"] for m in d["matches"]] == sorted(m["distance"] for m in d["matches"])
        assert {"candidates", "dtw_cells", "seconds"} <= set(d["stats"])
        assert d["knn_label"] == d["stats"]["knn_label"] and d["rule"] == d["stats"]["rule"]
    assert lines[0]["label"] == "run" and lines[1]["label"] == "walk"
    assert [d["rule"] for d in lines] == ["run", "walk"]  # what the rules see in the two clips

    code, out, _ = run(
        capsys, "query", lib, "sample:walk", "--mode", "exact", "--start", "1", "--end", "3"
    )
    assert code == 0 and "exact" in out and "walk" in out
    for window, words in (
        (("--start", "3", "--end", "2"), "--end must come after --start"),
        (("--start", "1", "--end", "1.01"), "the window 1-1.01 s holds no frame at 30 fps"),
        (("--start", "99"), "past the end of the clip"),
    ):
        code, _, err = run(capsys, "query", lib, "sample:walk", *window)
        assert code == 1 and words in err and err.count("\n") == 1, err

    curve_png = tmp_path / "curve.png"
    code, out, _ = run(
        capsys,
        "library",
        "curve",
        lib,
        "--sizes",
        "10,40",
        "--repeats",
        "2",
        "--json",
        "--plot",
        curve_png,
    )
    doc = json.loads(out)
    assert [r["train_pairs"] for r in doc["curve"]] == [10, 40]
    assert all(0 <= r["accuracy"] <= 1 for r in doc["curve"]) and curve_png.stat().st_size > 5000


def test_build_from_a_folder_with_json_sidecar_labels(capsys, tmp_path, data_dir):
    folder = tmp_path / "clips"
    folder.mkdir()
    for r in small_rows(per=2):
        src = DATA / r["path"]
        (folder / src.name).write_bytes(src.read_bytes())
        (folder / src.name.replace(".bvh.gz", ".json")).write_bytes(
            src.with_name(src.name.replace(".bvh.gz", ".json")).read_bytes()
        )
    (folder / "content_label.txt").write_bytes(
        (DATA / "dataset-2" / "content_label.txt").read_bytes()
    )
    lib = tmp_path / "lib.npz"
    code, _out, err = run(
        capsys, "library", "build", folder, "-o", lib, "--label-from", "json", "--pairs", "100"
    )
    assert code == 0, err
    assert sorted(set(load_library(lib).labels)) == sorted(
        ["walk", "run", "raise-up-left-hand", "wave-both-hands", "walk-turn-left"]
    )


def test_query_window_outside_the_clip(capsys, small_library):
    path, _ = small_library
    code, _out, err = run(capsys, "query", path, "sample:run", "--start", "30")
    assert code == 1 and "past the end of the clip (2.27 s)" in err
    code, _out, err = run(capsys, "query", path, "sample:run", "--start", "2", "--end", "1")
    assert code == 1 and "--end must come after --start" in err
    code, out, _ = run(capsys, "query", path, "sample:run", "--start", "1", "--end", "1.05")
    assert code == 0 and "unknown" in out and "no keyspaces: the window is shorter" in out


def test_a_file_that_cannot_be_queried_does_not_stop_the_others(capsys, tmp_path):
    empty = tmp_path / "empty.bvh"
    empty.write_text("")
    code, out, err = run(capsys, "query", "sample:demo", "sample:run", empty, "sample:walk",
                         "--start", "1", "--end", "3", "--json")  # fmt: skip
    assert code == 1 and [json.loads(line)["query"] for line in out.splitlines()] == [
        "sample:run", "sample:walk"
    ]  # fmt: skip
    assert f"mocaprec: error: {empty}:1: expected 'HIERARCHY', found an empty file" in err
    assert "1 of 3 files could not be queried" in err


def test_a_query_much_longer_than_the_library_clips_says_so(capsys):
    """The demo library holds 2-s segments; a whole 9-s walk cannot be near any of them (DTW
    spans at most twice a sequence's length): the answer says so, a 2-s window's does not."""
    code, out, _ = run(capsys, "query", "sample:demo", "sample:walk", "--json")
    doc = json.loads(out)
    assert code == 0 and "9.1 s" in doc["note"] and "--start/--end" in doc["note"]
    code, out, _ = run(capsys, "query", "sample:demo", "sample:walk", "--start", "3", "--end", "5")
    assert (
        code == 0 and "note:" not in out and out.splitlines()[0].split(": ")[1].startswith("walk")
    )


def test_query_windows_are_the_live_windows_each_as_its_own_query(capsys):
    """--windows cuts the windows the service queries (mocaprec.engine.windows.window_ranges); each
    line is what `query --start --end` says for that window."""
    code, out, _ = run(capsys, "query", "sample:demo", "sample:walk", "--windows", "--json")
    docs = [json.loads(line) for line in out.splitlines()]
    assert code == 0
    clip = load_clip(sample_path("walk"))
    fps = clip.body.fps
    want = window_ranges(clip.motion.n_frames, fps, 2.0, 0.5)
    assert [(round(d["window"][0] * fps), round(d["window"][1] * fps)) for d in docs] == want
    assert all("note" not in d for d in docs)
    assert [d["label"] for d in docs].count("walk") >= 0.9 * len(docs)
    for d in docs[:: len(docs) // 3]:
        code, out, _ = run(capsys, "query", "sample:demo", "sample:walk", "--json",
                           "--start", d["window"][0], "--end", d["window"][1])  # fmt: skip
        alone = json.loads(out)
        for doc in (alone, d):
            doc["stats"].pop("seconds")
        assert alone == d


def test_matches_say_where_the_clip_starts_in_its_source(capsys, small_library):
    code, out, _ = run(capsys, "query", "sample:demo", "sample:run", "--json")
    matches = json.loads(out)["matches"]
    assert code == 0 and matches
    for m in matches:  # segments: <file>@<start seconds>
        name, start = m["clip"].split("@")
        assert m["start"] == pytest.approx(float(start), abs=0.006)
        assert m["source"].endswith(f"{name}.bvh.gz")
    path, lib = small_library
    code, out, _ = run(capsys, "query", path, "sample:run", "--json")
    doc = json.loads(out)
    assert code == 0 and all(m["start"] == 0.0 for m in doc["matches"])  # whole clips
    assert {m["source"] for m in doc["matches"]} <= {c.source for c in lib.clips}


def test_query_windows_text_start_end_hop_and_short_clips(capsys):
    code, out, _ = run(capsys, "query", "sample:demo", "sample:walk", "--windows", "2",
                       "--hop", "2", "--start", "1", "--end", "7")  # fmt: skip
    lines = out.splitlines()
    assert code == 0 and lines[0].startswith("sample:walk: 3 windows of 2 s every 2 s (cascade, ")
    assert [line.split()[:2] for line in lines[2:]] == [
        ["1.00", "3.00"], ["3.00", "5.00"], ["5.00", "7.00"]
    ]  # fmt: skip
    assert lines[1].split()[:4] == ["from", "to", "label", "conf"]
    code, out, _ = run(capsys, "query", "sample:demo", "sample:run", "--windows", "3")
    lines = out.splitlines()
    assert code == 0 and "shorter than a window of 3 s: one query of its 2.27 s" in lines[0]
    assert len(lines) == 3 and lines[2].split()[:3] == ["0.00", "2.27", "run"]
    # windows longer than the library's clips say so once
    code, out, err = run(capsys, "query", "sample:demo", "sample:walk", "--windows", "6")
    assert code == 0 and out.count("note: the query is 6.0 s") == 1 and err == ""


def test_query_windows_hint_at_segments_against_whole_clips(capsys, small_library):
    path, _ = small_library  # whole Bandai clips, several seconds each
    code, out, err = run(capsys, "query", path, "sample:walk", "sample:run", "--windows")
    assert code == 0 and err.count("--segment 2") == 1 and "query --windows" in err
    assert out.count("windows of 2 s every 0.5 s") == 1 and "1 window of 2 s every" in out


def test_query_windows_before_a_file_name_says_where_it_goes(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["query", "sample:demo", "--windows", "sample:walk"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "put --windows after the files" in err and "'sample:walk'" in err


def test_query_windows_plot_draws_the_windows_and_the_rules(capsys, tmp_path):
    png = tmp_path / "walk.png"
    code, out, _ = run(capsys, "query", "sample:demo", "sample:walk", "--windows", "--plot", png)
    assert code == 0 and out.endswith(f"labels over time drawn in {png}\n")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    code, out, _ = run(capsys, "query", "sample:demo", "sample:walk", "--windows", "--json",
                       "--plot", tmp_path / "j.png")  # fmt: skip
    assert code == 0 and all(json.loads(line) for line in out.splitlines())
    # a picture that cannot be written: the windows are printed first, then one error line
    code, out, err = run(capsys, "query", "sample:demo", "sample:run", "--windows", "--plot",
                         tmp_path / "no" / "x.png")  # fmt: skip
    assert code == 1 and "1 window of 2 s" in out and "cannot write the picture" in err
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--hop", "1"], "--hop goes with --windows"),
        (["--windows", "--start", "30"], "past the end of the clip (2.27 s)"),
        (["--plot", "x.png"], "--plot draws the windows of one file"),
        (["sample:walk", "--windows", "--plot", "x.png"], "--plot draws the windows of one file"),
    ],
)
def test_query_windows_errors_are_one_line(capsys, args, words):
    code, out, err = run(capsys, "query", "sample:demo", "sample:run", *args)
    assert code == 1 and out == "" and words in err and err.count("\n") == 1


def test_label_plot_draws_the_rules_labels(capsys, tmp_path):
    png = tmp_path / "labels.png"
    code, out, _ = run(capsys, "label", "sample:walk", "--plot", png)
    assert code == 0 and out.splitlines()[0] == "sample:walk: walk"
    assert out.endswith(f"labels over time drawn in {png}\n")
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 10_000
    code, _, err = run(capsys, "label", "sample:walk", "--plot", tmp_path / "no" / "x.png")
    assert code == 1 and "cannot write the picture" in err


def test_label_command(capsys):
    code, out, _ = run(capsys, "label", "sample:run", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["label"] == "run" and doc["timeline"][-1]["label"] == "run"
    assert doc["sides_swapped"] is False and doc["in_place"] is False
    code, out, _ = run(capsys, "label", "sample:raise-left-hand")
    assert out.splitlines()[0].endswith("raise-left-hand")


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["query", "/no/lib.npz", "sample:walk"], "cannot read the library"),
        (["library", "build", "/no/folder", "-o", "x.npz"], "no such file or folder"),
        (["library", "info", "README.md"], "not a mocaprec library"),
        (["query", "README.md", "sample:walk"], "not a mocaprec library"),
        (["library", "build", "sample:walk", "-o", "/no/folder/x.npz"], "no folder /no/folder"),
        (["library", "curve", "sample:demo", "--sizes", "ten"], "--sizes: expected whole numbers"),
        (["library", "curve", "sample:demo", "--sizes", "0,10"], "sizes of at least 2 pairs"),
    ],
)
def test_retrieval_errors_are_one_line(capsys, args, words):
    code, _out, err = run(capsys, *args)
    assert (
        code == 1 and err.startswith("mocaprec: error: ") and words in err and err.count("\n") == 1
    )


def test_the_text_output_names_the_nearest_clips_of_the_rules_activity():
    from mocaprec.cli.query import format_query

    doc = {
        "query": "q.bvh", "label": "raise-up-left-hand", "confidence": 0.1, "knn_label": "run",
        "rule": "raise-left-hand", "mode": "cascade",
        "matches": [{"clip": "a_run", "label": "run", "distance": 0.2}],
        "stats": {"candidates": 9, "joint_distances": 30, "dtw_cells": 1200, "seconds": 0.001,
                  "rule_matches": [{"clip": "b_raise", "label": "raise-up-left-hand", "distance": 1.5}]},
    }  # fmt: skip
    out = format_query(doc)
    assert "the rules see raise-left-hand: nearest clips said run" in out
    assert "nearest clips of raise-left-hand: b_raise 1.5000" in out
    assert "0. a_run" in out


def test_the_text_output_says_what_the_query_lacked():
    from mocaprec.cli.query import format_query

    doc = {
        "query": "bow.bvh", "label": "unknown", "confidence": 0.0, "knn_label": "raise-up-both-hands",
        "rule": "idle", "mode": "cascade", "matches": [],
        "stats": {"candidates": 9, "joint_distances": 30, "dtw_cells": 1200, "seconds": 0.001,
                  "lacks": "raised hand"},
    }  # fmt: skip
    out = format_query(doc)
    assert "no raised hand in it: nearest clips said raise-up-both-hands" in out
    assert "the rules see" not in out


def test_the_text_output_says_what_the_cascade_skipped_admitted_and_ranked():
    from mocaprec.cli.query import format_query

    stats = {"candidates": 9, "joint_distances": 30, "dtw_cells": 1200, "seconds": 0.001,
             "skipped_at_level": {"2": 5}, "admitted": 4, "ranked": 3, "ranking_dtws": 7}  # fmt: skip
    doc = {"query": "q.bvh", "label": "run", "confidence": 0.9, "knn_label": "run", "rule": "run",
           "mode": "cascade", "matches": [], "stats": stats}  # fmt: skip
    assert "skipped at tree level: {'2': 5}, admitted 4, ranked 3 (7 DTWs)" in format_query(doc)


def test_a_library_without_a_tree_is_queried_exactly_unless_the_cascade_is_asked_for(
    capsys, tmp_path, data_dir
):
    """One label (a user's own clips, unlabelled): no tree to learn. Queries default to
    exact search, saying so; asking for the cascade is one clear error."""
    walks = [DATA / r["path"] for r in small_rows(per=2) if r["content"] == "walk"]
    lib = tmp_path / "walks.lib"
    code, out, err = run(capsys, "library", "build", *walks, "-o", lib, "--label-from", "name")
    assert code == 0 and "1 labels, no tree (all clips have one label)" in out, err
    code, out, err = run(capsys, "query", lib, "sample:walk", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["mode"] == "exact" and doc["label"] == "walk"
    assert "no learned tree: exact search" in err
    code, out, err = run(capsys, "query", lib, "sample:walk", "--mode", "cascade")
    assert code == 1 and "needs a library with a learned tree" in err


async def test_the_recognizer_takes_the_same_default_mode(small_library):
    """serve, and the Python API, without a mode: the cascade where the library has a tree,
    else exact; a mode asked for is kept (and the cascade without a tree refused)."""
    from mocaprec.cli import build_parser
    from mocaprec.cli.live import session_settings
    from mocaprec.engine.library import build_library
    from mocaprec.engine.samples import sample_path
    from mocaprec.engine.session import SessionSettings
    from mocaprec.stream.recognizer import Recognizer

    _, tree_lib = small_library
    no_tree = build_library([(sample_path("walk"), "walk"), (sample_path("run"), "walk")])
    assert session_settings(build_parser().parse_args(["serve"])).mode is None
    assert Recognizer(tree_lib).settings.mode == "cascade"
    assert Recognizer(no_tree).settings.mode == "exact"
    assert Recognizer(None).settings.mode == "cascade"  # rules only: no query is made
    assert Recognizer(no_tree, SessionSettings(mode="all")).settings.mode == "all"
    with pytest.raises(ValueError, match="learned tree"):
        Recognizer(no_tree, SessionSettings(mode="cascade"))


def test_a_library_of_one_clip_per_label_learns_no_tree(capsys, tmp_path, data_dir):
    """Takes named take01, take02, …: a label each, so no pair shows what "same" is. A tree
    from different-label pairs alone would skip every clip; none is learned, and queries
    find the nearest takes by exact search."""
    import shutil

    from mocaprec.engine.library import build_library
    from mocaprec.engine.training import train, untrainable

    rows = [r for r in small_rows(per=2) if r["content"] in ("walk", "run")]
    for k, r in enumerate(rows):
        shutil.copy(DATA / r["path"], tmp_path / f"take{k:02d}.bvh.gz")
    lib = tmp_path / "takes.lib"
    code, out, err = run(capsys, "library", "build", tmp_path, "-o", lib)
    assert code == 0 and "no tree (no label has clips of two files)" in out, err
    code, out, err = run(capsys, "query", lib, tmp_path / "take00.bvh.gz", "--json")
    doc = json.loads(out)
    assert doc["mode"] == "exact" and doc["matches"][0]["clip"] == "take00"
    assert doc["matches"][0]["distance"] == 0.0
    two = build_library([(tmp_path / "take00.bvh.gz", "a"), (tmp_path / "take01.bvh.gz", "b")])
    assert untrainable(two) == "no label has clips of two files"
    with pytest.raises(ValueError, match="no tree can be learned"):
        train(two)
    code, out, err = run(capsys, "library", "curve", lib)
    assert code == 1 and "no tree can be learned: no label has clips of two files" in err
    code, out, err = run(capsys, "library", "info", lib)
    assert "no tree learned" in out and "queries search exactly" in out
    from mocaprec.engine.training import learning_curve

    four = build_library(
        [(tmp_path / f"take{k:02d}.bvh.gz", rows[k]["content"]) for k in (0, 1, 4, 5)]
    )  # two walks, two runs: a held-apart third of one clip has no pair
    assert untrainable(four) is None
    with pytest.raises(ValueError, match="too few clips for a learning curve"):
        learning_curve(four, [10])


def test_serve_hints_at_segments_when_the_clips_are_too_long_for_its_windows(small_library):
    from mocaprec.cli.demo import demo_library_path
    from mocaprec.engine.library import (
        load_library,
        window_hint,  # what serve says too
    )

    _, whole = small_library  # whole Bandai clips, several seconds each
    hint = window_hint(whole, 2.0)
    assert hint is not None and "--segment 2" in hint
    assert window_hint(whole, 8.0) is None  # clips of 4.5 s: within twice either way
    assert "less than half as long as the 30 s windows" in window_hint(whole, 30.0)
    assert window_hint(load_library(demo_library_path()), 2.0) is None  # 2 s segments
    # windows far longer than the segments (serve --window 8 against 2-s segments): said
    short = window_hint(load_library(demo_library_path()), 8.0)
    assert short is not None and "2-s segments" in short and "8 s windows" in short
    assert window_hint(load_library(demo_library_path()), 4.0) is None


def strict(line: str):
    """Parse as JSON readers other than Python's do: no Infinity or NaN."""

    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")

    return json.loads(line, parse_constant=refuse)


def test_json_output_is_standard_json_with_null_for_infinite_distances(capsys):
    # the run against the demo library: a nearest clip with a joint that has no alignment
    code, out, _ = run(capsys, "query", "sample:demo", "sample:run", "--json")
    assert code == 0
    doc = strict(out)
    joints = [d for m in doc["matches"] for d in m["joints"].values()]
    assert None in joints and all(d is None or d >= 0 for d in joints)
    for argv in (("label", "sample:run", "--json"), ("library", "info", "sample:demo", "--json")):
        code, out, _ = run(capsys, *argv)
        assert code == 0 and strict(out)


def test_info_says_when_a_library_was_built_with_single_frame_headings(capsys, tmp_path):
    code, out, _ = run(capsys, "library", "info", "sample:demo")
    assert code == 0 and "single-frame headings" not in out
    lib = load_library(demo_library_path())
    old = tmp_path / "old.lib"
    save_library(replace(lib, scheme=PartitionScheme(root_turn_smooth=0.0)), old)
    code, out, _ = run(capsys, "library", "info", old)
    assert code == 0 and "built with single-frame headings" in out
    from mocaprec.engine.library import heading_hint  # what serve says of it too

    assert "rebuild it" in heading_hint(load_library(old).scheme)
    assert heading_hint(lib.scheme) is None
    save_library(replace(lib, scheme=PartitionScheme(root_heading="hips")), old)
    code, out, _ = run(capsys, "library", "info", old)
    assert code == 0 and "headings from the hips alone" in out


def test_build_sums_up_the_clips_it_read_adjusted(capsys, tmp_path):
    """A clip with its sides named from the viewer's side among the library's: one line for
    them after the build (not a warning per clip through the progress bar)."""
    import gzip
    import re

    from mocaprec.engine.samples import sample_path

    text = gzip.decompress(sample_path("walk").read_bytes()).decode()
    viewer = re.sub(r"^(\s*(?:JOINT|ROOT) \S+_)([LR])$", lambda m: m[1] + "RL"[m[2] == "R"], text,
                    flags=re.M)  # fmt: skip
    (tmp_path / "walk_viewer.bvh").write_text(viewer)
    (tmp_path / "walk_plain.bvh").write_text(text)
    lib = tmp_path / "lib.npz"
    code, out, err = run(capsys, "library", "build", tmp_path, "-o", lib, "--label-from", "name")
    assert code == 0 and "knees" not in err
    assert "1 clips read with left and right exchanged" in out and "walk_viewer.bvh" in out
    code, out, _ = run(capsys, "library", "build", tmp_path, "-o", lib, "--label-from", "name",
                       "--as-captured")  # fmt: skip
    assert code == 0 and "exchanged" not in out


def manifest_path_of(content, style):
    from conftest import manifest

    return next(r["path"] for r in manifest() if r["content"] == content and r["style"] == style)


def built(capsys, files, out, extra):
    """`library build` of ``files`` (labels from the manifest) into ``out``; the library."""
    code, _, err = run(capsys, "library", "build", *files, "-o", out, "--labels",
                       DATA / "manifest.csv", *extra)  # fmt: skip
    assert code == 0, err
    return load_library(out)


def same_library(a, b):
    assert a.clips == b.clips and a.model == b.model and a.build == b.build
    np.testing.assert_array_equal(a.offsets, b.offsets)
    for x, y in zip(a.elements, b.elements, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("cut", [[], ["--segment", "2", "--pairs", "500"]])
def test_library_add_gives_the_library_built_of_all_the_clips(capsys, tmp_path, cut):
    files = [DATA / r["path"] for r in small_rows(per=2)]
    first, more = files[:12], files[12:]
    labels = ["--labels", DATA / "manifest.csv"]
    built(capsys, files, tmp_path / "all.lib", cut)
    built(capsys, first, tmp_path / "grown.lib", cut)
    code, out, err = run(capsys, "library", "add", tmp_path / "grown.lib", *more, first[0], *labels)
    assert code == 0, err
    assert "already in the library, not added: 1 file\n" in out
    assert f"grown.lib: {len(load_library(tmp_path / 'all.lib'))} clips" in out
    same_library(load_library(tmp_path / "grown.lib"), load_library(tmp_path / "all.lib"))
    code, out, _ = run(capsys, "library", "info", tmp_path / "grown.lib")
    cut_words = "2-s segments every 1 s" if cut else "whole clips"
    assert (
        f"  built of {cut_words}, tree from {500 if cut else 4000} pairs, at most 3 levels" in out
    )


def test_library_add_learns_the_tree_a_second_label_allows(capsys, tmp_path):
    walks = [DATA / r["path"] for r in small_rows(per=2) if r["content"] == "walk"]
    runs = [DATA / r["path"] for r in small_rows(per=2) if r["content"] == "run"]
    lib, grown = tmp_path / "walks.lib", tmp_path / "grown.lib"
    code, out, _ = run(capsys, "library", "build", *walks, "-o", lib, "--label-from", "name",
                       "--pairs", "300")  # fmt: skip
    assert code == 0 and "no tree" in out and load_library(lib).model is None
    code, out, _ = run(capsys, "library", "add", lib, *runs, "-o", grown, "--label-from", "name")
    assert code == 0 and "tree learned" in out
    grown_lib = load_library(grown)  # trained with the settings the build was given
    assert grown_lib.model and grown_lib.build["train"]["pairs"] == 300
    assert load_library(lib).model is None


def test_library_add_refuses_what_it_cannot_repeat(capsys, tmp_path, small_library):
    path, lib = small_library
    files = [DATA / r["path"] for r in small_rows()[:2]]
    code, _, err = run(capsys, "library", "add", path, *files, "--labels", DATA / "manifest.csv")
    assert code == 1 and "every one of the 2 files is in" in err
    old = tmp_path / "old.lib"
    save_library(replace(lib, build=None), old)
    code, _, err = run(capsys, "library", "add", old, *files, "--labels", DATA / "manifest.csv")
    assert code == 1 and "does not say how it was built" in err
    code, out, _ = run(capsys, "library", "info", old)
    assert "built before libraries kept how, or saved from Python" in out
    odd = tmp_path / "odd.lib"
    save_library(replace(lib, build={"segment": None}), odd)
    code, _, err = run(capsys, "library", "add", odd, DATA / manifest_path_of("walk", "elderly"),
                       "--labels", DATA / "manifest.csv")  # fmt: skip
    assert code == 1 and "corrupt build settings" in err


@pytest.mark.parametrize("cut", [[], ["--segment", "2", "--pairs", "500"]])
def test_library_remove_gives_the_library_built_without_those_takes(capsys, tmp_path, cut):
    files = [DATA / r["path"] for r in small_rows(per=2)]
    gone = files[3:5]
    kept = built(capsys, [f for f in files if f not in gone], tmp_path / "kept.lib", cut)
    before = len(built(capsys, files, tmp_path / "all.lib", cut))
    # a file name and a path both name a take (all its segments)
    code, out, err = run(capsys, "library", "remove", tmp_path / "all.lib", gone[0].name, gone[1])
    assert code == 0, err
    after = load_library(tmp_path / "all.lib")
    assert f"removed {before - len(after)} of {before} clips" in out
    same_library(after, kept)


def test_library_remove_errors(capsys, tmp_path, small_library):
    path, lib = small_library
    for args, words in (
        ([], "name the takes to remove"),
        (["no_such_take"], "no such take or label: no_such_take"),
        (["--label", "dance"], "no such take or label: dance"),
        ([f"--label={x}" for x in sorted(set(lib.labels))], "that would remove every clip"),
    ):
        code, _, err = run(capsys, "library", "remove", path, *args, "-o", tmp_path / "x.lib")
        assert code == 1 and words in err and not (tmp_path / "x.lib").exists()
    code, _, _ = run(capsys, "library", "remove", path, "--label", "run", "-o", tmp_path / "x.lib")
    assert code == 0 and "run" not in load_library(tmp_path / "x.lib").labels
    assert len(load_library(path)) == len(lib)  # -o: the library itself is left as it was
