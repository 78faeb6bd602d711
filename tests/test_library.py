"""The library file: contents, labels, atomic writes, and every way a file can be bad."""

from __future__ import annotations

import json
import re
import struct
import zlib

import numpy as np
import pytest

from mocaprec.engine import LibraryError, load_clip
from mocaprec.engine.arrayfile import read_arrays, write_arrays
from mocaprec.engine.features import PartitionScheme
from mocaprec.engine.library import (
    VERSION,
    build_library,
    clip_sequences,
    find_clips,
    label_from_json,
    label_from_name,
    labels_from_csv,
    load_library,
    save_library,
)
from mocaprec.engine.skeleton import N_MODEL

from conftest import DATA, small_rows


def test_round_trip_keeps_everything(small_library, tmp_path):
    path, lib = small_library
    again = load_library(path)
    assert again.clips == lib.clips
    assert again.scheme == lib.scheme and again.dtw == lib.dtw
    assert again.model == lib.model and again.build == lib.build
    assert lib.build["train"]["pairs"] == 600 and lib.build["segment"] is None  # conftest's
    np.testing.assert_array_equal(again.offsets, lib.offsets)
    for a, b in zip(again.elements, lib.elements, strict=True):
        np.testing.assert_array_equal(a, b)
    header, arrays = read_arrays(path)  # plain arrays, no pickle
    assert header["version"] == VERSION == 4 and header["clips"] == len(lib)
    assert {"element_starts", "codes", "durations", "id_text", "clip_labels"} <= set(arrays)
    assert arrays["codes"].dtype == np.uint8 and arrays["durations"].dtype == np.float32
    assert all(e.dtype == np.float32 for e in again.elements)
    np.testing.assert_array_equal(again.motion.frames, lib.motion.frames)
    np.testing.assert_array_equal(again.motion.starts, lib.motion.starts)


def test_groups_are_kept_and_a_file_without_them_reads_as_none(small_library, tmp_path):
    """Each clip's group survives a round trip and a subset; a format-4 file written before
    groups (no group columns) reads with every clip's group "" (calibrated as before)."""
    path, lib = small_library
    again = load_library(path)
    assert [c.group for c in again.clips] == [r["style"] for r in small_rows()]
    assert again.subset([0, len(lib) - 1]).clips.column("groups") == ["active", "normal"]
    header, arrays = read_arrays(path)
    older = {k: v for k, v in arrays.items() if "groups" not in k}
    assert len(older) == len(arrays) - 3
    old_path = tmp_path / "older.lib"
    with open(old_path, "wb") as fh:
        write_arrays(fh, header, older)
    old = load_library(old_path)
    assert set(old.clips.column("groups")) == {""} and old.labels == lib.labels
    with pytest.raises(LibraryError, match="group"):
        build_library([(DATA / small_rows()[0]["path"], "walk", "bad\x1bname")])


def write_version_2(lib, path):
    """``lib`` as mocaprec wrote libraries before version 3: an .npz, the clips in the header."""
    header = {**lib.header(), "version": 2, "clips": [c.__dict__ for c in lib.clips]}
    arrays = {"header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
              "offsets": lib.offsets}  # fmt: skip
    for j, e in enumerate(lib.elements):
        arrays[f"elements_{j:02d}"] = e.astype(np.float64)
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def test_a_version_2_library_reads_as_the_same_library(small_library, tmp_path):
    _path, lib = small_library
    old = tmp_path / "v2.lib"
    write_version_2(lib, old)
    again = load_library(old)
    # the same library, less the motion features version 2 never held
    assert again.clips == lib.clips and again.header() == lib.header() | {"motion": None}
    assert again.motion is None and lib.motion is not None
    for a, b in zip(again.elements, lib.elements, strict=True):
        np.testing.assert_array_equal(a, b)
    assert load_library(save_library(again, tmp_path / "v4.lib")).clips == lib.clips


def test_index_lists_hold_each_clips_absorbed_keyspaces(small_library, data_dir):
    _, lib = small_library
    assert lib.offsets.shape == (N_MODEL, len(lib) + 1)
    for c in (0, 17, len(lib) - 1):
        clip = load_clip(lib.clips[c].source, lib.scheme)
        for j, seq in enumerate(clip_sequences(clip)):
            np.testing.assert_array_equal(lib.sequence(j, c), seq)
    info = lib.clips[0]
    assert info.frames == clip_frames(info.source) and info.fps == 30.0
    assert info.id == "dataset-2_walk_active_001" and info.label == "walk"


def clip_frames(source: str) -> int:
    return load_clip(source).motion.n_frames


def test_labels_from_csv_json_and_names(data_dir):
    csv_labels = labels_from_csv(DATA / "manifest.csv", "content")
    path = DATA / "dataset-2" / "dataset-2_walk-turn-left_normal_003.bvh.gz"
    assert csv_labels[path.resolve()] == "walk-turn-left"
    assert label_from_json(path) == "walk-turn-left"
    assert label_from_name(path) == "walk-turn-left"
    assert label_from_name(DATA / "dataset-1" / "dataset-1_kick_normal_001.bvh.gz") == "kick"
    assert label_from_name(path, r"_(?P<label>[a-z]+)_\d+$") == "normal"
    assert labels_from_csv(DATA / "manifest.csv", "style")[path.resolve()] == "normal"
    with pytest.raises(ValueError, match=r"the name pattern '\(' is not a regular expression"):
        label_from_name(path, "(")
    with pytest.raises(LibraryError, match="gives an empty label"):
        label_from_name(path, r"^(?P<label>x)?")
    with pytest.raises(LibraryError, match="expected columns"):
        labels_from_csv(DATA / "manifest.csv", "mood")


def test_labels_from_a_spreadsheets_csv_and_bad_rows(tmp_path):
    csv_path = tmp_path / "labels.csv"
    # a byte order mark, as spreadsheets write it, and spaces around the fields
    csv_path.write_bytes(b"\xef\xbb\xbfpath,content\r\na.bvh, walk \r\nsub/b.bvh,run\r\n")
    assert labels_from_csv(csv_path, "content") == {
        (tmp_path / "a.bvh").resolve(): "walk",
        (tmp_path / "sub" / "b.bvh").resolve(): "run",
    }
    for body, words in (
        ("path,content\na.bvh,walk\nb.bvh\n", "labels.csv:3: expected a path and a 'content'"),
        ("path,content\na.bvh,walk\n,run\n", "labels.csv:3: expected a path and a 'content'"),
        ("path,content\na.bvh,walk\n./a.bvh,run\n", "labels.csv:3: ./a.bvh listed again, as 'run' after 'walk'"),
    ):  # fmt: skip
        csv_path.write_text(body)
        with pytest.raises(LibraryError, match=re.escape(words)):
            labels_from_csv(csv_path, "content")
    csv_path.write_text("path,content\na.bvh,walk\na.bvh,walk\n")  # the same twice: one
    assert list(labels_from_csv(csv_path, "content").values()) == ["walk"]
    csv_path.write_bytes("path,content\na.bvh,marché\n".encode("latin-1"))
    with pytest.raises(LibraryError, match=r"labels.csv: not UTF-8 text \(invalid"):
        labels_from_csv(csv_path, "content")


def test_a_sidecar_naming_no_content_is_an_error_naming_it(tmp_path):
    (tmp_path / "content_label.txt").write_text("dataset-9_walk\ndataset-9_run\n")
    for content, words in ((-1, "content -1 is not one of the 2"), ("x", "invalid literal")):
        (tmp_path / "clip_001.json").write_text(json.dumps({"content": content}))
        with pytest.raises(LibraryError, match=f"clip_001.json: no content label.*{words}"):
            label_from_json(tmp_path / "clip_001.bvh")
    (tmp_path / "clip_001.json").write_text(json.dumps({"content": 1}))
    assert label_from_json(tmp_path / "clip_001.bvh") == "run"


def test_find_clips_searches_folders(tmp_path, data_dir):
    (tmp_path / "a" / "b").mkdir(parents=True)
    for name in ("x.bvh", "a/y.bvh.gz", "a/b/z.BVH", "a/notes.txt"):
        (tmp_path / name).write_text("")
    assert [p.relative_to(tmp_path).as_posix() for p in find_clips([tmp_path])] == [
        "a/b/z.BVH",
        "a/y.bvh.gz",
        "x.bvh",
    ]
    with pytest.raises(LibraryError, match="no such file"):
        find_clips([tmp_path / "nothere"])


def test_bad_clips_are_reported_and_left_out(tmp_path, data_dir):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\n")
    good = DATA / small_rows()[0]["path"]
    errors = []
    lib = build_library(
        [(good, "walk"), (bad, "walk")], on_error=lambda p, e: errors.append((p, str(e)))
    )
    assert len(lib) == 1 and errors[0][0] == bad and "broken.bvh" in errors[0][1]
    with pytest.raises(LibraryError, match="empty"):
        build_library([(bad, "walk")], on_error=lambda p, e: None)


def test_write_is_atomic(small_library, tmp_path, monkeypatch):
    _path, lib = small_library
    target = tmp_path / "lib.npz"
    save_library(lib.subset(range(5)), target)
    before = target.read_bytes()

    def explode(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr("mocaprec.engine.library.write_arrays", explode)
    with pytest.raises(LibraryError, match="cannot write the library: disk full"):
        save_library(lib, target)
    assert target.read_bytes() == before  # the old library is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib.npz"]  # no temp file left


def rewrite_arrays(src, dst, change):
    """``src`` with ``change(header, arrays)`` made to its header and (writable) arrays."""
    header, arrays = read_arrays(src)
    arrays = {k: v.copy() for k, v in arrays.items()}
    header = change(header, arrays) or header
    with open(dst, "wb") as fh:
        write_arrays(fh, header, arrays)


def rewrite_header(src, dst, change):
    rewrite_arrays(src, dst, lambda h, a: change(h))


def test_a_library_whose_content_is_not_what_it_says_is_refused(small_library, tmp_path):
    """Content the compiled kernels would index with unchecked (a code beyond 0..15 read
    past a table and crashed the process) and a tree the cascade could not walk are
    refused at load, saying where."""
    path, _ = small_library

    def code(h, a):
        a["codes"][3] = 16

    def duration(h, a):
        a["durations"][5] = np.nan

    def counts(h, a):
        a["element_counts"][0, 0] = -1
        a["element_counts"][0, 1] += 1  # the clip's count as it was

    def starts(h, a):
        a["element_starts"][3] += 1

    def no_durations(h, a):
        del a["durations"]

    def cut(h, a):  # an id's end inside a character
        a["id_text"][:2] = np.frombuffer("é".encode(), np.uint8)
        a["id_ends"][0] = 1

    def float_counts(h, a):
        a["element_counts"] = a["element_counts"].astype(np.float64)

    def joint(h, a):
        h["model"]["tree"]["joint"] = "l_toe"

    def branch(h, a):
        h["model"]["tree"]["branches"].pop("different")

    def leaf(h, a):
        node = h["model"]["tree"]
        while "leaf" not in node:
            node = node["branches"]["similar"]
        node["leaf"] = "maybe"

    def tau(h, a):
        h["model"]["taus"]["l_foot"] = -1.0

    def dtw(h, a):
        h["dtw"]["threshold"] = "2"

    cases = {
        "code": (code, "a space code beyond 0..15"),
        "duration": (duration, "a log duration that is not a finite number"),
        "elements": (no_durations, "corrupt library: 'durations'"),
        "counts": (counts, "a clip's joint has a negative count"),
        "starts": (starts, "element starts do not rise from 0 by each clip's count"),
        "float counts": (float_counts, r"element counts are float64 \(60, 16\)"),
        "joint": (joint, "tree: 'l_toe' is not a model joint"),
        "branch": (branch, "tree: a test needs the branches similar and different"),
        "leaf": (leaf, "leaf 'maybe' is neither"),
        "tau": (tau, "model taus must be finite numbers >= 0"),
        "dtw": (dtw, "threshold must be a number"),
        "clip fps": (lambda h, a: a["clip_fps"].__setitem__(1, -30.0), "fps must be > 0"),
        "clip frames": (lambda h, a: a.update(clip_frames=a["clip_fps"]), "clip frames: float64"),
        "clip label": (lambda h, a: a["clip_labels"].__setitem__(0, 99), "index past the"),
        "clip id": (cut, "clip ids: an end cuts a character in two"),
        "clip count": (lambda h, a: h.update(clips="60"), "clips is '60', not a count"),
        "build": (lambda h, a: h.update(build=[2.0]), "build is a JSON list, not an object"),
    }
    for name, (change, words) in cases.items():
        p = tmp_path / f"{name}.lib"
        rewrite_arrays(path, p, change)
        with pytest.raises(LibraryError, match=words):
            load_library(p)
    same = tmp_path / "same.lib"
    rewrite_arrays(path, same, lambda h, a: None)
    assert load_library(same).header() == load_library(path).header()


def test_bad_library_files_say_which(small_library, tmp_path):
    path, _ = small_library
    raw = path.read_bytes()
    deep = b"[" * 10**5 + b"]" * 10**5
    cases = {
        "truncated": (raw[: len(raw) // 2], "truncated"),
        "corrupt": (
            b"not a library at all" * 10,
            r"not a mocaprec library \(a library is a mocaprec array file",
        ),
        "empty": (b"", "not a mocaprec library"),
        "damaged": (raw[:200] + bytes(200) + raw[400:], "the library file is corrupt"),
        "list": (
            b"MOCAPARR" + struct.pack("<QI", 3, zlib.crc32(b"[1]")) + b"[1]",
            "its header is a JSON list",
        ),
        "deep": (
            b"MOCAPARR" + struct.pack("<QI", 2 * 10**5, zlib.crc32(deep)) + deep,
            "nested too deeply",
        ),
    }
    for name, (data, words) in cases.items():
        p = tmp_path / f"{name}.lib"
        p.write_bytes(data)
        with pytest.raises(LibraryError, match=words):
            load_library(p)
    newer = tmp_path / "newer.lib"
    rewrite_header(path, newer, lambda h: h.update(version=VERSION + 1))
    with pytest.raises(LibraryError, match=f"version {VERSION + 1} is newer"):
        load_library(newer)
    older = tmp_path / "older.lib"
    rewrite_header(path, older, lambda h: h.update(version=1))
    with pytest.raises(LibraryError, match=r"version 1 was written by an older mocaprec.*rebuild"):
        load_library(older)
    other = tmp_path / "other.lib"
    rewrite_header(path, other, lambda h: h.update(format="something-else"))
    with pytest.raises(LibraryError, match="not a mocaprec library"):
        load_library(other)
    heading = tmp_path / "heading.lib"  # a root heading this mocaprec does not know
    rewrite_header(path, heading, lambda h: h["scheme"].update(root_heading="knees"))
    with pytest.raises(LibraryError, match=r"heading\.lib: corrupt library: root_heading must"):
        load_library(heading)
    shrunk = tmp_path / "shrunk.lib"
    rewrite_header(path, shrunk, lambda h: h.update(clips=h["clips"] - 1))
    with pytest.raises(LibraryError, match=r"element counts are int32 \(60, 16\), expected"):
        load_library(shrunk)
    with pytest.raises(LibraryError, match="cannot read"):
        load_library(tmp_path / "missing.lib")
    # damage anywhere: a LibraryError, never another error; or, where the bytes hit were
    # not checked ones (the padding between the arrays), the same library (CRCs on the rest)
    rng = np.random.default_rng(8)
    original = load_library(path)
    refused = 0
    for k in range(60):
        data = bytearray(raw)
        at = int(rng.integers(len(raw)))
        if k % 3 == 0:
            data[at : at + 8] = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
        elif k % 3 == 1:
            del data[at : at + int(rng.integers(1, 64))]
        else:
            data = data[:at]
        p = tmp_path / "damaged.lib"
        p.write_bytes(bytes(data))
        try:
            lib = load_library(p)
        except LibraryError:
            refused += 1
            continue
        assert lib.header() == original.header()
        for a, b in zip(lib.elements, original.elements, strict=True):
            np.testing.assert_array_equal(a, b)
    assert refused >= 50
    with pytest.raises(LibraryError, match=r"no-folder/x\.lib: cannot write the library"):
        save_library(load_library(path), tmp_path / "no-folder" / "x.lib")


def test_a_library_of_segments_holds_windows_of_each_clip(data_dir, tmp_path):
    walk = DATA / "dataset-2/dataset-2_walk_normal_001.bvh.gz"  # 273 frames at 30 fps
    run = DATA / "dataset-2/dataset-2_run_normal_001.bvh.gz"  # 68 frames: shorter than a segment
    lib = build_library([(walk, "walk"), (run, "run")], segment=2.5, segment_hop=1.0)
    walks = [c for c in lib.clips if c.label == "walk"]
    assert [c.start for c in walks] == [*range(0, 181, 30), 198]  # the end is a window too
    assert {c.frames for c in walks} == {75}
    assert walks[1].id == "dataset-2_walk_normal_001@1.00"
    runs = [c for c in lib.clips if c.label == "run"]
    assert len(runs) == 1 and runs[0].frames == 68 and runs[0].start == 0
    clip = load_clip(walk)
    k = lib.clips.index(walks[3])
    for j, seq in enumerate(clip_sequences(clip, 90, 165)):
        np.testing.assert_array_equal(lib.sequence(j, k), seq)
    save_library(lib, tmp_path / "seg.lib")
    assert load_library(tmp_path / "seg.lib").clips == lib.clips
    with pytest.raises(ValueError, match="segment"):
        build_library([(walk, "walk")], segment=0.0)


def test_library_files_are_ordinary_files(small_library, tmp_path):
    import os
    import stat

    _, lib = small_library
    path = save_library(lib.subset(range(3)), tmp_path / "x.lib")
    mode = stat.S_IMODE(path.stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask  # not mkstemp's 0600


def test_the_shipped_demo_library_is_what_its_command_builds(
    tmp_path, data_dir, monkeypatch, capsys
):
    from pathlib import Path

    from mocaprec.cli import main
    from mocaprec.engine.samples import library_path

    root = Path(__file__).resolve().parents[1]
    if DATA.resolve() != (root.parent / "shared" / "data" / "bandai-namco").resolve():
        pytest.skip("the args file names the clips under ../shared/data/bandai-namco")
    monkeypatch.chdir(root)
    out = tmp_path / "demo.lib"
    assert main(["@engine/samples/demo-library.args", "-o", str(out)]) == 0
    capsys.readouterr()
    built, shipped = load_library(out), load_library(library_path("demo"))
    assert built.clips == shipped.clips and built.model == shipped.model
    np.testing.assert_array_equal(built.offsets, shipped.offsets)
    for a, b in zip(built.elements, shipped.elements, strict=True):
        np.testing.assert_array_equal(a, b)


def test_merged_is_the_library_built_of_both(data_dir):
    from mocaprec.engine.library import merged

    rows = small_rows(per=2)
    items = [(DATA / r["path"], r["content"]) for r in rows]
    whole = build_library(items)
    both = merged(build_library(items[:7]), build_library(items[7:]))
    assert both.clips == whole.clips and both.build == whole.build and both.model is None
    np.testing.assert_array_equal(both.offsets, whole.offsets)
    for a, b in zip(both.elements, whole.elements, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(LibraryError, match="clips already in the library: "):
        merged(whole, build_library(items[:1]))
    other = build_library(items[:1], PartitionScheme(noise_seconds=0.2))
    with pytest.raises(ValueError, match="different schemes"):
        merged(whole, other)


def test_a_subset_holds_each_clip_it_names_in_order_loaded_or_not(small_library, tmp_path):
    """Clips picked out of order and twice: each clip's record and elements as the whole
    library's (plain Python reads them clip by clip); a loaded library's subset takes its
    packed elements without unpacking the library's."""
    from mocaprec.engine.cliptable import runs
    from mocaprec.engine.packed import Unpacked

    assert runs([5, 0, 9], [2, 0, 3]).tolist() == [5, 6, 9, 10, 11]
    assert runs([], []).tolist() == []
    _, lib = small_library
    pick = [17, 3, 44, 3, 0, len(lib) - 1]
    loaded = load_library(save_library(lib, tmp_path / "lib.lib"))
    for source in (lib, loaded):
        part = source.subset(pick)
        assert list(part.clips) == [lib.clips[c] for c in pick] and part.model is None
        for j in range(N_MODEL):
            for k, c in enumerate(pick):
                np.testing.assert_array_equal(part.sequence(j, k), lib.sequence(j, c))
                np.testing.assert_array_equal(
                    part.elements[j][part.offsets[j, k] : part.offsets[j, k + 1]],
                    lib.sequence(j, c),
                )
    assert isinstance(loaded.elements, Unpacked) and not loaded.elements.ready
    halves = lib.clips.take(pick[:2]) + loaded.clips.take(pick[2:])  # column by column
    assert list(halves) == [lib.clips[c] for c in pick] and list(halves + []) == list(halves)
    empty = lib.subset([])
    assert len(empty) == 0 and empty.offsets.shape == (N_MODEL, 1)
