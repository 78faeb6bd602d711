"""The indexed search: clip vectors, the HNSW index beside the library, kept current."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest

from mocaprec.cli import main
from mocaprec.engine.clip import load_clip
from mocaprec.engine.embedding import DIM, Embedding, embed, embed_sequences
from mocaprec.engine.errors import LibraryError
from mocaprec.engine.index import (
    CODECS,
    WEIGHTS,
    IndexSettings,
    attach,
    build_index,
    index_files,
    library_vectors,
    load_index,
    open_library,
)
from mocaprec.engine.library import clip_motion, clip_sequences, load_library
from mocaprec.engine.retrieval import default_mode, query
from mocaprec.engine.samples import sample_path
from mocaprec.engine.windows import window_ranges

import naive
from conftest import DATA


def test_vectors_equal_the_plain_python_reference(small_library):
    _, lib = small_library
    rng = np.random.default_rng(0)
    for c in (0, 7, 31, len(lib) - 1):
        seqs = [lib.sequence(j, c) for j in range(16)]
        w = rng.uniform(0.0, 0.2, 16)
        got = embed_sequences(seqs, w, lib.dtw.duration_weight)
        want = naive.embedding(seqs, w, lib.dtw.duration_weight)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        # parts of equal time (the index's vectors before format 3)
        got = embed_sequences(seqs, w, lib.dtw.duration_weight, Embedding("time", 0.5))
        want = naive.embedding(seqs, w, lib.dtw.duration_weight, count_weight=0.5, along="time")
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # a joint with no keyspace, and one of a single keyspace
    seqs = [np.zeros((0, 5))] * 8 + [np.array([[1.0, 0, 1, 0, np.log(0.4)]])] * 8
    np.testing.assert_allclose(
        embed_sequences(seqs, WEIGHTS, 0.25), naive.embedding(seqs, WEIGHTS, 0.25), atol=1e-6
    )
    vectors = library_vectors(lib)
    assert vectors.shape == (len(lib), DIM) and vectors.dtype == np.float32
    some = np.array([3, 1, 4])
    np.testing.assert_array_equal(library_vectors(lib, some), vectors[some])
    with pytest.raises(ValueError, match="within the elements"):
        embed(np.zeros((3, 5)), np.zeros((16, 1), int), np.full((16, 1), 4), WEIGHTS, 0.25)
    for bad in ({"along": "frames"}, {"count_weight": -1}, {"count_weight": float("nan")}):
        with pytest.raises(ValueError, match=r"along|count_weight"):
            Embedding(**bad)  # type: ignore[arg-type]


def test_clips_at_the_same_distance_are_the_exact_search_s(small_library):
    """Every clip twice: each query's nearest clips come in pairs at one distance, and the
    indexed search answers with exact's of each pair (the first in the library), not with
    whichever the index happened to give first."""
    _, lib = small_library
    n = len(lib)
    twice = lib.subset([*range(n), *range(n)]).with_model(lib.model)
    index = build_index(twice, IndexSettings(candidates=2 * n))
    attach(twice, index)
    nearest_first = index.candidates
    # an index that gives the later of two clips at one distance first
    index.candidates = lambda v, k=None: nearest_first(v, k)[::-1]  # type: ignore[method-assign]
    for c in (1, 12, 33, 50):
        seqs = [lib.sequence(j, c) for j in range(16)]
        ex, ix = query(twice, seqs, mode="exact"), query(twice, seqs, mode="indexed")
        assert [m.clip for m in ex.matches][:2] == [c, c + n]
        assert [(m.clip, m.distance) for m in ix.matches] == [
            (m.clip, pytest.approx(m.distance)) for m in ex.matches
        ]


def test_the_clusters_grow_as_the_root_of_the_library():
    from mocaprec.engine.index import lists_for

    assert [lists_for(n) for n in (1, 38, 390, 10_000, 1_000_000)] == [1, 1, 10, 256, 4000]
    for bad in ({"probes": 0}, {"lists": -1}, {"candidates": -1}, {"dim": 0}, {"codec": "pq"},
                {"probes": 64.5}, {"candidates": "9"}, {"lists": True}):  # fmt: skip
        with pytest.raises(ValueError):
            IndexSettings(**bad)


def test_the_default_candidates_are_a_share_of_the_library_between_bounds(small_library):
    """A 25th of the library's vectors, at least 100 (or all of a smaller library) and at
    most 1,000; an index built with its own count keeps it whatever the library's size."""
    from mocaprec.engine.index import candidates_for

    sizes = (1, 99, 100, 2_500, 10_000, 25_000, 26_000, 1_000_000)
    assert [candidates_for(n) for n in sizes] == [1, 99, 100, 100, 400, 1000, 1000, 1000]
    _, lib = small_library
    assert build_index(lib).count == min(len(lib), 100)
    assert build_index(lib, IndexSettings(candidates=7)).count == 7


def test_with_every_clip_a_candidate_the_indexed_search_is_the_exact_one(small_library):
    """The index only chooses which clips the DTW ranks: given them all, the indexed
    search's nearest clips, label and per-joint distances are the exact search's."""
    _, lib = small_library
    lib = lib.with_model(lib.model)  # a copy of its own to attach the index to
    attach(lib, build_index(lib, IndexSettings(candidates=len(lib))))
    clip = load_clip(sample_path("walk"), lib.scheme)
    for first, last in window_ranges(clip.motion.n_frames, clip.body.fps)[:6]:
        seqs = clip_sequences(clip, first, last)
        ex, ix = query(lib, seqs, mode="exact"), query(lib, seqs, mode="indexed")
        assert [(m.clip, m.distance) for m in ix.matches] == [
            (m.clip, pytest.approx(m.distance)) for m in ex.matches
        ]
        assert ix.label == ex.label
        for a, b in zip(ix.matches, ex.matches, strict=True):
            shared = a.joints.keys() & b.joints.keys()
            assert shared and all(a.joints[j] == pytest.approx(b.joints[j]) for j in shared)
        doc = ix.stats.to_dict()
        # every clip a candidate; those the lower bounds did not pass over ranked
        assert doc["index_candidates"] == len(lib) and 0 < doc["ranked"] <= len(lib)
    # a clip's own sequences find it first, among few candidates, its vector kept either way
    for codec in CODECS:
        index = build_index(lib, IndexSettings(candidates=5, codec=codec))
        attach(lib, index)
        assert len(index.candidates(library_vectors(lib, np.array([0]))[0], 40)) == 40
        assert len(index.candidates(library_vectors(lib, np.array([0]))[0])) == 5
        for c in (2, 20, 40):
            seqs = [lib.sequence(j, c) for j in range(16)]
            assert query(lib, seqs, mode="indexed").matches[0].clip == c


def test_the_index_is_written_beside_the_library_and_checked_on_load(
    small_library, tmp_path, caplog
):
    path, lib = small_library
    mine = tmp_path / "lib.npz"
    shutil.copy(path, mine)
    index = build_index(lib)
    index.save(mine)
    main_file, graph = index_files(mine)
    assert main_file.exists() and graph.exists()
    loaded = load_index(mine, lib)
    # the vectors weigh the joints as the ranking does, and the file keeps those weights
    np.testing.assert_array_equal(index.weights, lib.model.weights)
    np.testing.assert_array_equal(loaded.weights, index.weights)
    assert not np.allclose(index.weights, WEIGHTS)
    vector = library_vectors(lib, np.array([9]))[0]
    np.testing.assert_array_equal(loaded.candidates(vector, 10), index.candidates(vector, 10))
    assert json.loads(np.load(main_file)["header"].tobytes())["format"] == "mocaprec-index"
    assert loaded.embedding == index.embedding == Embedding()
    # an index of format 2 (an HNSW graph of other vectors) or 3 (64 floats): rebuilt, not read
    _rewrite_header(main_file, version=2, embedding=None)
    with pytest.raises(LibraryError, match="version 2, this mocaprec reads 4: rebuild it"):
        load_index(mine, lib)
    _rewrite_header(main_file, version=3)
    with pytest.raises(LibraryError, match="version 3, this mocaprec reads 4: rebuild it"):
        load_index(mine, lib)
    _rewrite_header(main_file, version=4, embedding={"along": "frames"})
    with pytest.raises(LibraryError, match="corrupt index: along"):
        load_index(mine, lib)
    index.save(mine)
    # a header whose codec is not the vector file's: refused by name, not searched wrongly
    settings = json.loads(np.load(main_file)["header"].tobytes())["settings"]
    assert settings["codec"] == "sq8"
    _rewrite_header(main_file, settings=settings | {"codec": "flat"})
    with pytest.raises(LibraryError, match=r"not an inverted file of the projection \(flat\)"):
        load_index(mine, lib)
    index.save(mine)
    # a flipped byte in the vectors' file: refused before faiss reads it
    raw = bytearray(graph.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    graph.write_bytes(bytes(raw))
    with pytest.raises(LibraryError, match="truncated or corrupt"):
        load_index(mine, lib)
    index.save(mine)
    # another library's index (here: the library with one clip less)
    with pytest.raises(LibraryError, match="another library"):
        load_index(mine, lib.subset(range(len(lib) - 1)))
    main_file.write_bytes(main_file.read_bytes()[:100])
    with pytest.raises(LibraryError, match="corrupt index"):
        load_index(mine, lib)
    # opened with its library: a bad index is said in one line and left out
    with caplog.at_level(logging.WARNING, logger="mocaprec.index"):
        opened = open_library(mine)
    assert "index" not in opened.cache and "searching without it" in caplog.text
    with pytest.raises(ValueError, match="needs the library's index"):
        query(opened, [lib.sequence(j, 0) for j in range(16)], mode="indexed")
    index.save(mine)
    assert open_library(mine).cache["index"].serves(lib)
    with pytest.raises(LibraryError, match="no index beside"):
        load_index(tmp_path / "other.npz", lib)


def _rewrite_header(path, **changes) -> None:
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(arrays["header"].tobytes()) | changes
    header = {k: v for k, v in header.items() if v is not None}
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_clips_added_and_removed_keep_the_index_current(small_library):
    """Added clips are linked into the graph, removed ones never come back, and every
    other clip keeps being found under its new number."""
    _, lib = small_library
    first = lib.subset(range(40))
    index = build_index(first)
    both = lib  # the first 40 clips, then the other 20
    index.added(both, 40)
    assert index.serves(both) and len(index) == len(lib)
    for c in (5, 45, 59):
        seqs = [both.sequence(j, c) for j in range(16)]
        assert (
            index.candidates(embed_sequences(seqs, index.weights, lib.dtw.duration_weight), 1)[0]
            == c
        )
    keep = [k for k in range(len(lib)) if k % 3]
    rest = lib.subset(keep)
    index.removed(rest, keep)
    assert index.serves(rest) and len(index) == len(keep)
    for new, old in ((0, keep[0]), (17, keep[17]), (len(keep) - 1, keep[-1])):
        seqs = [lib.sequence(j, old) for j in range(16)]
        vector = embed_sequences(seqs, index.weights, lib.dtw.duration_weight)
        assert index.candidates(vector, 1)[0] == new
        assert (index.candidates(vector, len(keep)) < len(keep)).all()


def test_library_index_add_and_remove_from_the_command_line(small_library, tmp_path, capsys):
    path, lib = small_library
    mine = tmp_path / "lib.npz"
    shutil.copy(path, mine)
    assert main(["library", "index", str(mine), "--candidates", "50"]) == 0
    assert "indexed 60 clips" in capsys.readouterr().out
    walk = str(sample_path("walk"))
    assert main(["query", str(mine), walk, "--mode", "indexed", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["mode"] == "indexed" and doc["stats"]["index_candidates"] == 50
    assert doc["label"] == "walk"
    ids = {c.id for c in lib.clips}
    runs = sorted((DATA / "dataset-2").glob("dataset-2_run_*.bvh.gz"))
    extra = [f for f in runs if f.name.removesuffix(".bvh.gz") not in ids][:2]
    assert main(["library", "add", str(mine), *map(str, extra), "--label-from", "name"]) == 0
    assert "index kept current" in capsys.readouterr().out
    grown = load_library(mine)
    assert load_index(mine, grown).serves(grown) and len(grown) == len(lib) + 2
    assert main(["library", "remove", str(mine), "--label", "walk"]) == 0
    out = capsys.readouterr().out
    assert "index kept current" in out
    trimmed = open_library(mine)
    assert "index" in trimmed.cache and "walk" not in trimmed.labels
    assert default_mode(trimmed) == "cascade"  # a small library: the cascade is as fast


@pytest.mark.parametrize("workers", ["thread", "process"])
async def test_a_live_session_queries_the_index(workers):
    """``serve``'s recognizer with an indexed library: every window query is the indexed
    search (in a worker process too, which gets the index with the library), and its
    nearest clips are what the same window's offline indexed query finds."""
    import asyncio

    from mocaprec.engine.samples import library_path
    from mocaprec.engine.session import SessionSettings
    from mocaprec.stream import wire
    from mocaprec.stream.recognizer import MatchEvent, Recognizer

    lib = load_library(library_path("demo"))
    attach(lib, build_index(lib, IndexSettings(candidates=20)))
    walk = load_clip(sample_path("walk"), lib.scheme)
    fps = walk.body.fps
    settings = SessionSettings(mode="indexed", top=3)
    async with Recognizer(lib, settings, workers=workers) as rec:
        events = rec.events()
        for i, frame in enumerate(walk.model_positions[: round(3 * fps)]):
            rec.feed(wire.Frame("walker", i / fps, i, frame * 0.01))
            await rec.settled()  # each frame's query answered: none skipped as late
        match = None
        while match is None:
            e = await asyncio.wait_for(events.__anext__(), 60)
            match = e if isinstance(e, MatchEvent) else None
    assert match.doc["stats"]["index_candidates"] == 20
    w = match.doc["window"]
    first, last = w["first_frame"], w["last_frame"] + 1
    offline = query(lib, clip_sequences(walk, first, last), top=3, mode="indexed",
                    motion=clip_motion(walk, first, last))  # fmt: skip
    assert [m.clip for m in match.nearest] == [m.id for m in offline.matches]
