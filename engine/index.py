"""A vector index of a library's clips: the candidates of the ``indexed`` search.

Every query of the ``cascade``, ``exact`` and ``all`` searches looks at every clip of the
library (:mod:`engine.retrieval`), so its cost grows with the library. The index finds
the clips whose vectors (:mod:`engine.embedding`) are nearest the query's in time that
grows with the logarithm of the library (an HNSW graph, hnswlib's), and the indexed
search ranks only those by the per-joint DTW. Its answer is the exact search's where the
exact top clips are among the candidates (``benchmarks/bench_scale.py`` measures how often).

The vectors are projected onto their :data:`IndexSettings.dim` principal axes (learned
from the library's own vectors when the index is built, kept with it): 64 of the 288
numbers hold 98 % of their variance and the same candidates, in a quarter of the memory.

Files, beside the library file ``LIB``::

    LIB.index        npz, no pickle: header (JSON), mean and projection (float32),
                     labels (int64: the clip each vector stands for, -1 when removed)
    LIB.index.hnsw   hnswlib's own binary format

Each is written atomically (temp file + rename), the graph first; the header holds the
graph file's size and CRC-32, checked before hnswlib reads it (a damaged graph would
crash the reader, not raise), and what the index was built from: the library's clip
count and its offsets' CRC-32, so an index left from another library, or from before
the library changed, is refused by name. ``library add`` and ``library remove`` keep the
index current (:meth:`ClipIndex.added`, :meth:`ClipIndex.removed`): new clips are linked
into the graph, removed ones marked deleted, none of the rest touched.
"""

from __future__ import annotations

import io
import json
import logging
import os
import zipfile
import zlib
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from engine.embedding import DIM, embed
from engine.errors import LibraryError
from engine.files import replace_atomically, write_atomically
from engine.library import Library, load_library, ranking_weights
from engine.skeleton import N_MODEL

log = logging.getLogger("mocaprec.index")

FORMAT = "mocaprec-index"
#: 2: the joints' weights in the vectors are the file's (version 1: alike, still read)
VERSION = 2
#: vectors added in one call while building (a progress step)
CHUNK = 20000


@dataclass(frozen=True)
class IndexSettings:
    """How the index is built and searched.

    Attributes:
        dim: principal axes the vectors are projected onto (at most the embedding's 288).
        m: the HNSW graph's links per vector (hnswlib's ``M``).
        ef_construction: candidates kept while linking a new vector.
        candidates: clips a query's DTW ranking takes from the index (the search's ``ef``
            is at least this).
        threads: threads building the graph (0: one per core).
    """

    dim: int = 64
    m: int = 16
    ef_construction: int = 200
    candidates: int = 800
    threads: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.dim <= DIM:
            raise ValueError(f"dim must be 1 to {DIM}, got {self.dim}")
        for name in ("m", "ef_construction", "candidates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")


#: the joints' weights in the vectors of an index file that names none (version 1: alike)
WEIGHTS = np.full(N_MODEL, 1.0 / N_MODEL)


def library_fingerprint(library: Library) -> dict:
    """What an index was built from: the clip count and the offsets' CRC-32."""
    return {
        "clips": len(library),
        "offsets_crc32": zlib.crc32(np.ascontiguousarray(library.offsets).tobytes()),
    }


def library_vectors(
    library: Library, clips: np.ndarray | None = None, weights: np.ndarray | None = None
) -> np.ndarray:
    """``(n, 288)`` embedding vectors of the library's clips (all, or ``clips``), the joints
    weighted by ``weights`` (default: the library's ranking weights)."""
    weights = ranking_weights(library) if weights is None else weights
    parts = library.elements
    shift = np.concatenate([[0], np.cumsum([len(p) for p in parts])])
    flat = np.concatenate(parts) if shift[-1] else np.zeros((0, 5))
    offsets = library.offsets + shift[:-1, None]
    starts, ends = offsets[:, :-1], offsets[:, 1:]
    if clips is not None:
        starts, ends = starts[:, clips], ends[:, clips]
    return embed(flat, starts, ends, weights, library.dtw.duration_weight)


class ClipIndex:
    """The HNSW graph of a library's projected clip vectors; :func:`build_index` makes one."""

    def __init__(
        self,
        graph,
        mean: np.ndarray,
        projection: np.ndarray,
        labels: np.ndarray,
        settings: IndexSettings,
        fingerprint: dict,
        weights: np.ndarray = WEIGHTS,
    ) -> None:
        self.graph = graph
        self.mean = np.ascontiguousarray(mean, dtype=np.float32)
        self.projection = np.ascontiguousarray(projection, dtype=np.float32)
        #: the clip each graph label stands for (-1: removed from the library)
        self.labels = np.ascontiguousarray(labels, dtype=np.int64)
        self.settings = settings
        self.fingerprint = fingerprint
        #: the joints' weights in the vectors: the library's ranking weights when it was
        #: built, kept when ``library add``/``remove`` learn them again (the vectors stay alike)
        self.weights = np.ascontiguousarray(weights, dtype=np.float64)
        self.graph.set_ef(max(settings.candidates, 10))

    def __len__(self) -> int:
        return int(np.count_nonzero(self.labels >= 0))

    def project(self, vectors: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray((np.asarray(vectors, np.float32) - self.mean) @ self.projection)

    def candidates(self, vector: np.ndarray, k: int | None = None) -> np.ndarray:
        """Clip indices of the ``k`` (default :attr:`IndexSettings.candidates`) vectors
        nearest ``vector`` (a query's 288 numbers), nearest first."""
        k = min(k or self.settings.candidates, len(self))
        if k == 0:
            return np.zeros(0, dtype=np.int64)
        ef = max(k, self.settings.candidates)  # the rules' wider search does not stay wide
        if self.graph.ef != ef:
            self.graph.set_ef(ef)
        found, _ = self.graph.knn_query(self.project(vector[None]), k=k, num_threads=1)
        return self.labels[found[0].astype(np.int64)]

    def serves(self, library: Library) -> bool:
        """Whether this index was built from (or kept current with) ``library``."""
        return self.fingerprint == library_fingerprint(library)

    # -- keeping it current -------------------------------------------------------------

    def added(self, library: Library, first: int) -> ClipIndex:
        """The index of ``library``, whose clips from ``first`` on were added to the one
        this index serves: their vectors linked into the graph (the projection kept)."""
        new = np.arange(first, len(library), dtype=np.int64)
        if new.size:
            start = len(self.labels)
            if start + new.size > self.graph.get_max_elements():
                self.graph.resize_index(start + new.size)
            vectors = self.project(library_vectors(library, new, self.weights))
            self.graph.add_items(vectors, np.arange(start, start + new.size), num_threads=1)
            self.labels = np.concatenate([self.labels, new])
        self.fingerprint = library_fingerprint(library)
        return self

    def removed(self, library: Library, kept: Sequence[int] | np.ndarray) -> ClipIndex:
        """The index of ``library``, made of the clips ``kept`` (old indices, in order) of
        the one this index serves: the others' vectors deleted from the graph."""
        renumber = np.full(int(self.labels.max(initial=-1)) + 1, -1, dtype=np.int64)
        renumber[np.asarray(kept, dtype=np.int64)] = np.arange(len(kept))
        live = self.labels >= 0
        new = np.full_like(self.labels, -1)
        new[live] = renumber[self.labels[live]]
        for label in np.flatnonzero(live & (new < 0)):
            self.graph.mark_deleted(int(label))
        self.labels = new
        self.fingerprint = library_fingerprint(library)
        return self

    # -- files ---------------------------------------------------------------------------

    def save(self, library_path: str | Path) -> Path:
        """Write ``LIB.index`` and ``LIB.index.hnsw`` beside the library file, atomically."""
        path = index_path(library_path)
        graph_path = Path(str(path) + ".hnsw")
        size, crc = _save_graph(self.graph, graph_path)
        header = {"format": FORMAT, "version": VERSION, "settings": asdict(self.settings),
                  "library": self.fingerprint, "graph": {"bytes": size, "crc32": crc},
                  "vectors": len(self.labels), "weights": self.weights.tolist()}  # fmt: skip
        arrays = {
            "header": np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8),
            "mean": self.mean,
            "projection": self.projection,
            "labels": self.labels,
        }
        return write_atomically(
            path,
            lambda fh: np.savez(fh, **arrays),  # type: ignore[arg-type]  # numpy's stubs
            "the index",
            LibraryError,
        )


def attach(library: Library, index: ClipIndex) -> Library:
    """The library with ``index`` attached for the indexed search (``ValueError`` unless it
    was built from this library as it is, or kept current with it)."""
    if not index.serves(library):
        raise ValueError("the index was built from another library, or before this one changed")
    library.cache.pop("file", None)  # reopening the file would not give this index
    library.cache["index"] = index
    library.label_codes()  # the rules' search by label: at a million clips a fair part of a second
    return library


def index_path(library_path: str | Path) -> Path:
    return Path(str(library_path) + ".index")


def index_files(library_path: str | Path) -> tuple[Path, Path]:
    """The index's two files beside a library: ``LIB.index`` and ``LIB.index.hnsw``."""
    path = index_path(library_path)
    return path, Path(str(path) + ".hnsw")


def _save_graph(graph, path: Path) -> tuple[int, int]:
    """The graph written atomically (hnswlib writes to a path); its size and CRC-32."""
    replace_atomically(path, lambda tmp: graph.save_index(str(tmp)), "the index", LibraryError)
    return _crc_of(path)


def _crc_of(path: Path) -> tuple[int, int]:
    crc, size = 0, 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 22):
            crc = zlib.crc32(chunk, crc)
            size += len(chunk)
    return size, crc


def build_index(
    library: Library,
    settings: IndexSettings | None = None,
    *,
    wrap: Callable[[Iterable], Iterable] = lambda xs: xs,
) -> ClipIndex:
    """The index of a library's clips (``wrap`` may draw progress over its steps)."""
    import hnswlib

    settings = settings or IndexSettings()
    n = len(library)
    if n == 0:
        raise LibraryError("an empty library has nothing to index")
    weights = ranking_weights(library)
    vectors = library_vectors(library, weights=weights)
    mean = vectors.mean(axis=0, dtype=np.float64)
    # principal axes from a sample: at a million clips the whole covariance is no better
    sample = vectors[:: max(1, n // 200000)].astype(np.float64) - mean
    _, _, axes = np.linalg.svd(sample, full_matrices=False)
    dim = min(settings.dim, axes.shape[0])
    projection = axes[:dim].T
    graph = hnswlib.Index(space="l2", dim=dim)
    graph.init_index(max_elements=n, ef_construction=settings.ef_construction, M=settings.m)
    threads = settings.threads or os.cpu_count() or 1
    index = ClipIndex(graph, mean, projection, np.arange(n), settings,
                      library_fingerprint(library), weights)  # fmt: skip
    for start in wrap(range(0, n, CHUNK)):
        stop = min(n, start + CHUNK)
        graph.add_items(index.project(vectors[start:stop]), np.arange(start, stop), threads)
    return index


def load_index(
    library_path: str | Path, library: Library, graph_crc: Future | None = None
) -> ClipIndex:
    """The index beside ``library_path``, checked against its file and ``library``;
    :class:`LibraryError` says what is wrong (missing, damaged, another library's).
    ``graph_crc``: the graph file's size and CRC-32 being read already (:func:`open_library`)."""
    import hnswlib

    path = index_path(library_path)
    graph_path = Path(str(path) + ".hnsw")
    try:
        raw = path.read_bytes()
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        header = json.loads(arrays["header"].tobytes().decode("utf-8"))
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise ValueError("not a mocaprec index")
        if header.get("version") not in (1, VERSION):
            raise ValueError(
                f"index format version {header.get('version')}, this mocaprec reads {VERSION}: "
                "rebuild it with `mocaprec library index`"
            )
        settings = IndexSettings(**header["settings"])
        mean, projection, labels = arrays["mean"], arrays["projection"], arrays["labels"]
        if mean.shape != (DIM,) or projection.shape[0] != DIM or projection.ndim != 2:
            raise ValueError(f"projection of shape {projection.shape}, expected ({DIM}, dim)")
        if labels.ndim != 1 or labels.dtype.kind != "i" or len(labels) != header["vectors"]:
            raise ValueError("labels are not one clip index per vector")
        weights = np.asarray(header.get("weights", WEIGHTS), dtype=np.float64)
        if weights.shape != (N_MODEL,) or not (np.isfinite(weights) & (weights >= 0)).all():
            raise ValueError(f"weights are not {N_MODEL} numbers >= 0")
    except FileNotFoundError:
        raise LibraryError(
            f"{path}: no index beside the library (make it with `mocaprec library index`)"
        ) from None
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
        raise LibraryError(f"{path}: corrupt index: {exc}") from exc
    fingerprint = header["library"]
    if fingerprint != library_fingerprint(library):
        raise LibraryError(
            f"{path}: the index is of another library, or of this one before it changed: "
            "rebuild it with `mocaprec library index`"
        )
    if labels.max(initial=-1) >= len(library):  # the kernels index the library with these
        raise LibraryError(f"{path}: corrupt index: labels name clips past the library's end")
    try:
        size, crc = graph_crc.result() if graph_crc else _crc_of(graph_path)
    except OSError as exc:
        raise LibraryError(f"{graph_path}: cannot read the index: {exc.strerror or exc}") from exc
    if (size, crc) != (header["graph"]["bytes"], header["graph"]["crc32"]):
        raise LibraryError(f"{graph_path}: the index graph is truncated or corrupt (CRC-32)")
    graph = hnswlib.Index(space="l2", dim=projection.shape[1])
    graph.load_index(str(graph_path), max_elements=len(labels))
    return ClipIndex(graph, mean, projection, labels, settings, fingerprint, weights)


def open_library(path: str | Path) -> Library:
    """The library at ``path`` with its index attached where one lies beside it
    (``LIB.index``) and serves it; an index that does not (damaged, another library's) is
    said in one warning and left out: the library's other searches still work."""
    if not index_path(path).exists():
        return load_library(path)
    with ThreadPoolExecutor(max_workers=1) as pool:
        # the graph's CRC-32 (a third of a second at a million clips) while the library loads
        graph_crc = pool.submit(_crc_of, index_files(path)[1])
        library = load_library(path)
        source = library.cache.get("file")
        try:
            attach(library, load_index(path, library, graph_crc))
        except LibraryError as exc:
            log.warning("%s (searching without it)", exc)
        if source is not None:  # the index is the one beside it: opening the file gives both
            library.cache["file"] = source
    return library
