"""Elements packed clip by clip: the compiled packing, unpacking and gathering against
plain Python, and a loaded library searched from its mapped file."""

from __future__ import annotations

import numpy as np

from mocaprec.engine.cascade import _gather_packed
from mocaprec.engine.index import attach, build_index, open_library
from mocaprec.engine.library import load_library, save_library
from mocaprec.engine.packed import BITS, Packed, Unpacked
from mocaprec.engine.retrieval import query
from mocaprec.engine.skeleton import N_MODEL

from naive import packed_clips


def test_packing_and_unpacking_are_plain_pythons(small_library):
    _, lib = small_library
    packed = Packed.of(lib.elements, lib.offsets)
    rows, counts = packed_clips(lib.elements, lib.offsets)
    assert packed.codes.tolist() == [code for code, _ in rows]
    np.testing.assert_array_equal(packed.durations, np.float32([d for _, d in rows]))
    np.testing.assert_array_equal(packed.counts, counts)
    assert packed.starts[-1] == len(rows) and (np.diff(packed.starts) == counts.sum(1)).all()
    np.testing.assert_array_equal(packed.offsets(), lib.offsets)
    for a, b in zip(packed.unpacked(lib.offsets), lib.elements, strict=True):
        np.testing.assert_array_equal(a, b)
    for j, c in ((0, 0), (7, 13), (15, len(lib) - 1)):
        np.testing.assert_array_equal(packed.sequence(j, c), lib.sequence(j, c))


def test_gathering_candidates_is_plain_pythons(small_library):
    _, lib = small_library
    packed = lib.packed()
    clips = np.array([17, 3, 44, 3, 0], dtype=np.int64)
    scale = lib.dtw.scale()
    rows = int(packed.counts[clips].sum())
    flat, codes = np.empty((rows, 5)), np.empty(rows, dtype=np.int64)
    offsets = np.empty((N_MODEL, len(clips) + 1), dtype=np.int64)
    masks = np.empty((N_MODEL, len(clips)), dtype=np.int64)
    n = _gather_packed(packed.codes, packed.durations, packed.starts, packed.counts, clips,
                       scale, BITS, flat, offsets, codes, masks)  # fmt: skip
    assert n == rows
    at = 0
    for j in range(N_MODEL):  # joint after joint, each candidate's rows in turn
        for i, c in enumerate(clips):
            seq = lib.sequence(j, c)
            assert offsets[j, i] == at
            np.testing.assert_array_equal(flat[at : at + len(seq)], seq * scale)
            want = (8 * seq[:, 0] + 4 * seq[:, 1] + 2 * seq[:, 2] + seq[:, 3]).astype(int)
            assert codes[at : at + len(seq)].tolist() == want.tolist()
            assert masks[j, i] == np.bitwise_or.reduce(1 << want, initial=0)
            at += len(seq)
        assert offsets[j, len(clips)] == at


def test_a_loaded_library_is_searched_from_its_file_and_unpacked_when_needed(
    small_library, tmp_path
):
    _, lib = small_library
    path = save_library(lib, tmp_path / "lib.lib")
    loaded = load_library(path)
    assert isinstance(loaded.elements, Unpacked) and not loaded.elements.ready
    seqs = [lib.sequence(j, 21) for j in range(N_MODEL)]
    attach(loaded, build_index(loaded))  # the vectors read the elements: unpacked now
    assert loaded.elements.ready
    again = load_library(path)
    again.cache["index"] = loaded.cache["index"]
    by_index = query(again, seqs, mode="indexed")
    assert not again.elements.ready  # the indexed search read the packed, mapped elements
    assert by_index.matches == query(lib.with_model(lib.model), seqs, mode="exact").matches
    assert query(again, seqs, mode="cascade").matches == query(lib, seqs, mode="cascade").matches
    assert again.elements.ready


def test_a_loaded_library_knows_its_file_while_it_is_the_one_read(small_library, tmp_path):
    """What a worker process opens instead of receiving a copy (mocaprec.stream.recognizer)."""
    _, lib = small_library
    path = save_library(lib, tmp_path / "a.lib")
    loaded = load_library(path)
    stamp = loaded.cache["file"]
    assert stamp.current() and stamp.path == str(path.resolve())
    assert "file" not in loaded.with_model(None).cache  # another model: not the file's
    assert "file" not in lib.cache  # built, not read
    save_library(lib.subset(range(10)), path)  # rewritten
    assert not stamp.current()
    loaded = load_library(path)
    assert loaded.cache["file"].current()
    # an index attached in memory is not the file's: a worker opening the file would lack it
    attach(loaded, build_index(loaded))
    assert "file" not in loaded.cache
    loaded.cache["index"].save(path)
    opened = open_library(path)
    assert "index" in opened.cache and opened.cache["file"].current()


def test_serve_says_when_it_reads_a_large_library(small_library, tmp_path, capsys):
    from mocaprec.cli.live import read_for_serving

    path, lib = small_library
    assert len(read_for_serving(path)) == len(lib)
    assert capsys.readouterr().err == ""  # a small one: nothing to wait for
    read_for_serving(path, large=1)
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith(f"mocaprec serve: reading {path} (")
    assert err[1].startswith(f"mocaprec serve: read {len(lib)} clips (no index beside it) in ")
