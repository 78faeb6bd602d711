"""mocaprec eval: held-apart labelled takes against a library, scored as queries score them."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest

from mocaprec.cli import main
from mocaprec.cli.evaluate import SHOWN_WRONG
from mocaprec.engine.clip import load_clip
from mocaprec.engine.library import clip_sequences
from mocaprec.engine.retrieval import query
from mocaprec.engine.scores import confusion, precision_recall
from mocaprec.engine.semantics import LABELS, query_rule
from mocaprec.engine.windows import window_ranges

from conftest import DATA, manifest, small_rows

MANIFEST = DATA / "manifest.csv"


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def held_apart(contents=("walk", "run"), style="exhausted", per=2) -> list[dict]:
    """dataset-2 clips of a style the small library was not built from."""
    out = []
    for content in contents:
        rows = [r for r in manifest() if r["dataset"] == "dataset-2" and r["content"] == content
                and r["style"] == style]  # fmt: skip
        out.extend(rows[:per])
    return out


def label_of(lib, path, start=0, end=None):
    clip = load_clip(path, lib.scheme)
    fps, m = clip.body.fps, clip.keyspaces.min_frames
    rule = query_rule(clip.codes[start:end], fps, m)
    res = query(lib, clip_sequences(clip, start, end), top=5, mode="cascade", rule=rule)
    return res.label, res.stats.knn_label


def query_rule_of(lib, path):
    clip = load_clip(path, lib.scheme)
    return query_rule(clip.codes, clip.body.fps, clip.keyspaces.min_frames)


def test_precision_recall_and_confusions_by_hand():
    truth = ["walk", "walk", "walk", "run", "run"]
    said = ["walk", "run", "unknown", "run", "run"]
    s = precision_recall(truth, said)
    assert s["walk"] == {"precision": 1.0, "recall": 1 / 3, "queries": 3}
    assert s["run"] == {"precision": 2 / 3, "recall": 1.0, "queries": 2}
    assert s["_accuracy"] == 3 / 5
    assert confusion(truth, said) == {
        "run": {"run": 2},
        "walk": {"run": 1, "unknown": 1, "walk": 1},
    }
    assert precision_recall([], [])["_accuracy"] == 0.0
    with pytest.raises(ValueError, match="3 true labels but 2 predicted"):
        precision_recall(["a"] * 3, ["a"] * 2)


def test_eval_scores_each_file_as_query_labels_it(capsys, small_library):
    path, lib = small_library
    rows = held_apart()
    inside = small_rows()[0]  # a clip of the library: left out
    bow = next(r for r in manifest() if r["content"] == "bow")  # a label the library has not
    files = [DATA / r["path"] for r in [*rows, inside, bow]]
    code, out, _ = run(capsys, "eval", path, *files, "--labels", MANIFEST, "--json",
                       "--group-column", "style")  # fmt: skip
    doc = json.loads(out)
    assert code == 0
    truth = [r["content"] for r in rows]
    said, vote = zip(*(label_of(lib, DATA / r["path"]) for r in rows), strict=True)
    right = [s == t for s, t in zip(said, truth, strict=True)]
    assert doc["groups"] == {"exhausted": {
        "queries": len(rows), "accuracy": sum(right) / len(rows),
        "vote_accuracy": sum(v == t for v, t in zip(vote, truth, strict=True)) / len(rows),
    }}  # fmt: skip
    want = precision_recall(truth, list(said))
    assert doc["accuracy"] == want.pop("_accuracy") and doc["labels"] == want
    assert doc["vote_accuracy"] == precision_recall(truth, list(vote))["_accuracy"]
    assert doc["confusion"] == confusion(truth, list(said))
    rules = [query_rule_of(lib, DATA / r["path"]) for r in rows]
    activity = lib.rule_labels  # walk -> walk, run -> run in this library
    assert activity["walk"] == "walk" and activity["run"] == "run"
    want_rules = precision_recall([activity[t] for t in truth], rules)
    want_rules.pop("_accuracy")
    assert doc["rules"] == want_rules
    assert doc["files"] == len(rows) + 1 and doc["queries"] == len(rows)
    assert doc["skipped"] == [str(DATA / inside["path"])]
    other = doc["unknown_to_library"]
    assert other["queries"] == 1 and list(other["confusion"]) == ["bow"]
    assert other["said_unknown"] == (label_of(lib, DATA / bow["path"])[0] == "unknown")
    assert doc["ms_per_query"]["median"] > 0 and doc["windows"] is None
    code, out, _ = run(capsys, "eval", path, *files, "--labels", MANIFEST)
    lines = out.splitlines()
    assert code == 0 and f"{len(rows) + 1} files (files whole), cascade, top 5" in lines[0]
    assert "left out 1 file of the library's clips" in out
    assert "1 query of labels the library has not (bow): " in out
    assert any(line.split()[:2] == ["walk", "2"] for line in lines)
    assert "  the rules alone: run P " in out


def test_eval_windows_are_queries_of_their_files_label(capsys, small_library):
    path, lib = small_library
    row = held_apart(("walk",), per=1)[0]
    code, out, _ = run(capsys, "eval", path, DATA / row["path"], "--labels", MANIFEST,
                       "--windows", "--hop", "1", "--json")  # fmt: skip
    doc = json.loads(out)
    clip = load_clip(DATA / row["path"], lib.scheme)
    ranges = window_ranges(clip.motion.n_frames, clip.body.fps, 2.0, 1.0)
    said = [label_of(lib, DATA / row["path"], a, b)[0] for a, b in ranges]
    assert code == 0 and doc["queries"] == len(ranges) > 3
    assert doc["windows"] == {"seconds": 2.0, "hop": 1.0}
    assert doc["labels"]["walk"]["recall"] == said.count("walk") / len(said)


def test_eval_of_whole_takes_against_segments_says_to_use_windows(capsys):
    walk = DATA / "dataset-1" / "dataset-1_walk_normal_001.bvh.gz"  # 6.5 s, segments of 2 s
    code, out, _ = run(capsys, "eval", "sample:demo", walk, "--labels", MANIFEST)
    assert code == 0 and "1 query more than twice as long as the library's clips" in out
    code, out, _ = run(capsys, "eval", "sample:demo", walk, "--labels", MANIFEST, "--windows",
                       "--json")  # fmt: skip
    assert code == 0 and json.loads(out)["too_long"] == 0


def test_eval_relabels_and_draws(capsys, small_library, tmp_path):
    path, _ = small_library
    dash = [r for r in manifest() if r["content"] == "dash"][:2]
    png = tmp_path / "eval.png"
    code, out, _ = run(capsys, "eval", path, *(DATA / r["path"] for r in dash), "--labels",
                       MANIFEST, "--relabel", "dash=run", "--plot", png)  # fmt: skip
    assert code == 0 and "counted as: dash as run" in out and f"scores drawn in {png}" in out
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 10_000
    code, out, _ = run(capsys, "eval", path, *(DATA / r["path"] for r in dash), "--labels",
                       MANIFEST, "--json")  # fmt: skip
    doc = json.loads(out)
    assert doc["queries"] == 0 and doc["unknown_to_library"]["queries"] == 2


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--relabel", "dash"], "--relabel takes OLD=NEW"),
        (["--relabel", "=run"], "--relabel takes OLD=NEW"),
        (["--hop", "1"], "--hop goes with --windows"),
        (["--group-column", "mood"], "expected columns 'path' and 'mood'"),
    ],
)
def test_eval_bad_options_are_one_line(capsys, small_library, extra, words):
    path, _ = small_library
    row = held_apart(("walk",), per=1)[0]
    code, out, err = run(capsys, "eval", path, DATA / row["path"], "--labels", MANIFEST, *extra)
    assert code == 1 and out == "" and words in err and err.count("\n") == 1


def test_eval_leaves_out_a_file_it_cannot_query_and_says_why(capsys, small_library, tmp_path):
    path, _ = small_library
    row = held_apart(("walk",), per=1)[0]
    good = DATA / row["path"]
    text = gzip.decompress(good.read_bytes()).decode()
    broken = tmp_path / "dataset-2_walk_broken_001.bvh"
    broken.write_text(text.split("MOTION")[0] + "MOTION\nFrames: 0\nFrame Time: 0.0333333\n")
    code, out, _ = run(capsys, "eval", path, good, broken, "--label-from", "name", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["files"] == 1 and doc["queries"] == 1
    assert doc["unreadable"] == [
        {"file": str(broken), "error": f"{broken}: the clip has no frames to query with"}
    ]
    code, out, _ = run(capsys, "eval", path, good, broken, "--label-from", "name")
    assert f"could not query: {broken}: the clip has no frames" in out
    code, _, err = run(capsys, "eval", path, broken, "--label-from", "name")
    assert code == 1 and "none of the 1 query files could be queried" in err


def test_eval_groups_need_the_labels_csv(capsys, small_library):
    path, _ = small_library
    row = held_apart(("walk",), per=1)[0]
    code, _, err = run(capsys, "eval", path, DATA / row["path"], "--label-from", "name",
                       "--group-column", "style")  # fmt: skip
    assert code == 1 and "--group-column reads the --labels CSV" in err


def test_eval_of_the_library_itself_says_why_not(capsys, small_library):
    path, _ = small_library
    files = [DATA / r["path"] for r in small_rows()[:3]]
    code, _, err = run(capsys, "eval", path, *files, "--labels", MANIFEST)
    assert code == 1 and "every one of the 3 query files is a clip of" in err
    code, _, err = run(capsys, "eval", path, "/no/such/folder", "--labels", MANIFEST)
    assert code == 1 and "no such file or folder" in err


@pytest.mark.parametrize("command", ["eval", "query", "serve"])
def test_top_is_checked_as_it_is_read(capsys, command):
    args = [command] + ([] if command == "serve" else ["sample:demo", "sample:walk"])
    for bad, words in (
        ("0", "expected a whole number from 1 to 100, got 0"),
        ("x", "expected a whole number, got 'x'"),
    ):
        with pytest.raises(SystemExit) as exc:
            main([*args, "--top", bad])
        assert exc.value.code == 2 and f"argument --top: {words}" in capsys.readouterr().err


def test_eval_names_each_query_it_got_wrong(capsys, small_library):
    """Which take (and window) was taken for what, by the vote and by the rules, with its
    nearest clip: walks counted as runs (``--relabel walk=run``) are all wrong unless the
    library says run, and every one of them is listed, in file order, nothing else."""
    path, lib = small_library
    rows = held_apart(("walk", "run"), per=2)
    files = [DATA / r["path"] for r in rows]
    code, out, _ = run(capsys, "eval", path, *files, "--labels", MANIFEST, "--relabel",
                       "walk=run", "--json")  # fmt: skip
    doc = json.loads(out)
    truth = ["run"] * len(rows)
    said = [label_of(lib, f) for f in files]
    want = [(str(f), label, vote) for f, (label, vote), t in zip(files, said, truth, strict=True)
            if label != t]  # fmt: skip
    assert code == 0 and len(want) >= 2  # the walks at least
    assert [(w["file"], w["said"], w["vote"]) for w in doc["wrong"]] == want
    for w in doc["wrong"]:
        assert w["label"] == "run" and w["window"] is None and w["rule"] in LABELS
        assert w["nearest"]["label"] in lib.labels and w["nearest"]["distance"] >= 0
    code, out, _ = run(capsys, "eval", path, *files, "--labels", MANIFEST, "--relabel", "walk=run")
    for (f, label, vote), w in zip(want, doc["wrong"], strict=True):
        line = (
            f"    {Path(f).name}: run taken for {label} (vote {vote}, rules {w['rule']}; nearest "
        )
        assert line in out
    # windows: each wrong window named with its seconds, at most SHOWN_WRONG lines of them
    code, out, _ = run(capsys, "eval", path, files[0], "--labels", MANIFEST, "--relabel",
                       "walk=run", "--windows", "--hop", "0.5")  # fmt: skip
    listed = [line for line in out.splitlines() if line.startswith(f"    {files[0].name} ")]
    doc = json.loads(run(capsys, "eval", path, files[0], "--labels", MANIFEST, "--relabel",
                         "walk=run", "--windows", "--hop", "0.5", "--json")[1])  # fmt: skip
    assert len(listed) == min(len(doc["wrong"]), SHOWN_WRONG) and len(doc["wrong"]) > 0
    a, b = doc["wrong"][0]["window"]
    assert f" {a:.2f}-{b:.2f} s: run taken for " in listed[0]
    if len(doc["wrong"]) > SHOWN_WRONG:
        assert f"and {len(doc['wrong']) - SHOWN_WRONG} more (--json lists them all)" in out


def test_the_evaluation_s_windows_are_the_live_service_s():
    """One definition of the windows (mocaprec.engine.library's), which SessionSettings and the
    evaluation both take, so that `query --windows` and `eval --windows` cut as serve."""
    from mocaprec.engine.session import SessionSettings
    from mocaprec.engine.windows import WINDOW_HOP, WINDOW_SECONDS

    assert (SessionSettings.window, SessionSettings.hop) == (WINDOW_SECONDS, WINDOW_HOP)
