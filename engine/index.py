"""A vector index of a library's clips: the candidates of the ``indexed`` search.

Every query of the ``cascade``, ``exact`` and ``all`` searches looks at every clip of the
library (:mod:`mocaprec.engine.retrieval`), so its cost grows with the library. The index finds
the clips whose vectors (:mod:`mocaprec.engine.embedding`) are nearest the query's among a small
part of the library: faiss' inverted file sorts the vectors into
:attr:`IndexSettings.lists` clusters (k-means, about 4·√n of them), and a query scans the
vectors of the :attr:`IndexSettings.probes` clusters nearest it (``IndexIVFScalarQuantizer``:
each number kept in one byte, :attr:`IndexSettings.codec`). The indexed
search ranks the nearest of those by the per-joint DTW; its answer is the exact search's
where the exact top clips are among the candidates (``benchmarks/bench_scale.py``
measures how often). An HNSW graph (hnswlib's, this index before format 3) searched as
fast missed more of them on windows of performers the library does not hold
(``benchmarks/index_choice.py``).

The vectors are projected onto their :data:`IndexSettings.dim` principal axes (learned
from the library's own vectors when the index is built, kept with it): 128 of the 288
numbers. The axes past the 64th hold little of the vectors' variance, but cut off (the index
before format 4) they lose some of the exact search's nearest clips, more in a denser
library; a byte a number instead of a float finds as many, and 128 bytes are scanned in
about the time of 64 floats (``benchmarks/embedding_choice.py``, ``bench_scale.py``).

Files, beside the library file ``LIB``::

    LIB.index        npz, no pickle: header (JSON), mean and projection (float32),
                     labels (int64: the clip each vector stands for, -1 when removed)
    LIB.index.faiss  faiss' own binary format

Each is written atomically (temp file + rename), the vectors first; the header holds the
vector file's size and CRC-32, checked before faiss reads it (a damaged file could
crash the reader, not raise), and what the index was built from: the library's clip
count and its offsets' CRC-32, so an index left from another library, or from before
the library changed, is refused by name. ``library add`` and ``library remove`` keep the
index current (:meth:`ClipIndex.added`, :meth:`ClipIndex.removed`): new clips are added
to their nearest clusters, removed ones taken out, none of the rest touched.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import zipfile
import zlib
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mocaprec.engine.embedding import DIM, EMBEDDING, Embedding, embed
from mocaprec.engine.errors import LibraryError
from mocaprec.engine.files import replace_atomically, write_atomically
from mocaprec.engine.library import Library, load_library, ranking_weights
from mocaprec.engine.skeleton import N_MODEL

log = logging.getLogger("mocaprec.index")

FORMAT = "mocaprec-index"
#: 4: the codec and 128 projected axes (3: the same inverted file of 64 floats; 1 and 2
#: were hnswlib graphs of other vectors: all rebuilt, not read)
VERSION = 4
#: vectors added in one call while building (a progress step)
CHUNK = 20000
#: vectors a cluster is learned from at most (faiss' own cap: more only take longer)
TRAIN_PER_LIST = 256
#: how the vectors are kept in their clusters: a float32 each, or a byte each (faiss'
#: scalar quantizer, from each axis' range in the vectors it was trained on)
CODECS = ("sq8", "flat")


#: the most clusters an index is sorted into (and so scanned): a thousand million vectors'
#: 4·√n is 126,000
MOST_LISTS = 1 << 17
#: the most candidates a query ranks by the DTW: the exact search's work at 100,000 clips
MOST_RANKED = 100_000


@dataclass(frozen=True)
class IndexSettings:
    """How the index is built and searched.

    Attributes:
        dim: principal axes the vectors are projected onto (at most the embedding's 288).
        codec: how the projected vectors are kept (:data:`CODECS`).
        lists: clusters the vectors are sorted into (0: :func:`lists_for` the library).
        probes: clusters a query scans, nearest first (at most ``lists``).
        candidates: clips a query's DTW ranking takes from the index (0:
            :func:`candidates_for` the library's size, as it is when searched).
        threads: threads building the index (0: one per core).
    """

    dim: int = 128
    codec: str = "sq8"
    lists: int = 0
    probes: int = 64
    candidates: int = 0
    threads: int = 0

    def __post_init__(self) -> None:
        for name in ("dim", "lists", "probes", "candidates", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be a whole number, got {value!r}")
        if not 1 <= self.dim <= DIM:
            raise ValueError(f"dim must be 1 to {DIM}, got {self.dim}")
        if self.codec not in CODECS:
            raise ValueError(f"codec must be one of {', '.join(CODECS)}, got {self.codec!r}")
        if not 1 <= self.probes <= MOST_LISTS:
            raise ValueError(f"probes must be 1 to {MOST_LISTS:,}, got {self.probes}")
        for name, most in (("lists", MOST_LISTS), ("candidates", MOST_RANKED), ("threads", 1024)):
            if not 0 <= getattr(self, name) <= most:
                raise ValueError(f"{name} must be 0 to {most:,}, got {getattr(self, name)}")


#: the most candidates a query ranks by default: at a million segments, 1,000 hold 0.95 of
#: exact's top 5 on windows of performers the library does not hold (``bench_scale.py``)
MOST_CANDIDATES = 1000
#: the fewest by default (or the whole library, if smaller)
FEWEST_CANDIDATES = 100
#: below the most, a library's default candidates are this share of it (1 in 25): a
#: smaller library's nearest clips are found among fewer; at 10,000 segments 400 rank
#: 8.3 times as fast as the cascade, 1,000 only 3.9 times, their recall against exact
#: still above what 1,000 find at 100,000 (``benchmarks/candidates_choice.py``, on
#: dataset-1's windows)
CANDIDATE_SHARE = 25


def candidates_for(n: int) -> int:
    """The candidates a query of an index of ``n`` vectors ranks by default: a
    :data:`CANDIDATE_SHARE`-th of them, between :data:`FEWEST_CANDIDATES` and
    :data:`MOST_CANDIDATES` (and no more than ``n``)."""
    return min(n, max(FEWEST_CANDIDATES, min(MOST_CANDIDATES, n // CANDIDATE_SHARE)))


def lists_for(n: int) -> int:
    """Clusters of an index of ``n`` vectors: about 4·√n (faiss' rule of thumb), at least
    one and at most one per 39 vectors (k-means needs that many to learn a cluster)."""
    return max(1, min(round(4 * math.sqrt(n)), n // 39))


#: the joints' weights alike (the vectors' before an index learned them)
WEIGHTS = np.full(N_MODEL, 1.0 / N_MODEL)


def library_fingerprint(library: Library) -> dict:
    """What an index was built from: the clip count and the offsets' CRC-32."""
    return {
        "clips": len(library),
        "offsets_crc32": zlib.crc32(np.ascontiguousarray(library.offsets).tobytes()),
    }


def library_vectors(
    library: Library,
    clips: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    embedding: Embedding = EMBEDDING,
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
    return embed(flat, starts, ends, weights, library.dtw.duration_weight, embedding)


class ClipIndex:
    """The inverted file of a library's projected clip vectors; :func:`build_index` makes one."""

    def __init__(
        self,
        ivf,
        mean: np.ndarray,
        projection: np.ndarray,
        labels: np.ndarray,
        settings: IndexSettings,
        fingerprint: dict,
        weights: np.ndarray = WEIGHTS,
        embedding: Embedding = EMBEDDING,
    ) -> None:
        #: faiss' inverted file of the projected vectors (:func:`faiss_index`), ids the
        #: positions in ``labels``
        self.ivf = ivf
        self.mean = np.ascontiguousarray(mean, dtype=np.float32)
        self.projection = np.ascontiguousarray(projection, dtype=np.float32)
        #: the clip each vector id stands for (-1: removed from the library)
        self.labels = np.ascontiguousarray(labels, dtype=np.int64)
        self.settings = settings
        self.fingerprint = fingerprint
        #: the joints' weights in the vectors: the library's ranking weights when it was
        #: built, kept when ``library add``/``remove`` learn them again (the vectors stay alike)
        self.weights = np.ascontiguousarray(weights, dtype=np.float64)
        #: how the vectors were made (a query's is made alike)
        self.embedding = embedding
        ivf.nprobe = min(settings.probes, ivf.nlist)

    def __getstate__(self) -> dict:
        """Picklable (a worker process's copy): faiss' index as its own bytes."""
        import faiss

        state = self.__dict__.copy()
        state["ivf"] = faiss.serialize_index(self.ivf)
        return state

    def __setstate__(self, state: dict) -> None:
        import faiss

        state["ivf"] = faiss.deserialize_index(state["ivf"])
        self.__dict__.update(state)

    def __len__(self) -> int:
        # the vectors in faiss' index are the clips' (removed ones taken out): counting the
        # labels of a million clips took a millisecond a query
        return int(self.ivf.ntotal)

    def project(self, vectors: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray((np.asarray(vectors, np.float32) - self.mean) @ self.projection)

    @property
    def count(self) -> int:
        """The candidates a query ranks: :attr:`IndexSettings.candidates`, or where that
        is 0, :func:`candidates_for` the vectors the index holds now."""
        return self.settings.candidates or candidates_for(len(self))

    def candidates(self, vector: np.ndarray, k: int | None = None) -> np.ndarray:
        """Clip indices of the ``k`` (default :attr:`count`) vectors nearest ``vector``
        (a query's 288 numbers), nearest first."""
        k = min(k or self.count, len(self))
        if k == 0:
            return np.zeros(0, dtype=np.int64)
        _, found = self.ivf.search(self.project(vector[None]), k)
        found = found[0]
        # -1: fewer than k in the clusters scanned; past the labels only in a crafted file
        # (load_index checks the counts): never an IndexError in a served query
        found = found[(found >= 0) & (found < len(self.labels))]
        clips = self.labels[found]
        return clips[clips >= 0]

    def serves(self, library: Library) -> bool:
        """Whether this index was built from (or kept current with) ``library``."""
        return self.fingerprint == library_fingerprint(library)

    # -- keeping it current -------------------------------------------------------------

    def added(self, library: Library, first: int) -> ClipIndex:
        """The index of ``library``, whose clips from ``first`` on were added to the one
        this index serves: their vectors added to their clusters (projection, clusters and
        the scalar quantizer's ranges kept: a number past its axis' range is kept at its end)."""
        new = np.arange(first, len(library), dtype=np.int64)
        if new.size:
            start = len(self.labels)
            vectors = self.project(library_vectors(library, new, self.weights, self.embedding))
            self.ivf.add_with_ids(vectors, np.arange(start, start + new.size, dtype=np.int64))
            self.labels = np.concatenate([self.labels, new])
        self.fingerprint = library_fingerprint(library)
        return self

    def removed(self, library: Library, kept: Sequence[int] | np.ndarray) -> ClipIndex:
        """The index of ``library``, made of the clips ``kept`` (old indices, in order) of
        the one this index serves: the others' vectors taken out of the index."""
        renumber = np.full(int(self.labels.max(initial=-1)) + 1, -1, dtype=np.int64)
        renumber[np.asarray(kept, dtype=np.int64)] = np.arange(len(kept))
        live = self.labels >= 0
        new = np.full_like(self.labels, -1)
        new[live] = renumber[self.labels[live]]
        gone = np.flatnonzero(live & (new < 0)).astype(np.int64)
        if gone.size:
            import faiss

            self.ivf.remove_ids(faiss.IDSelectorBatch(gone))
        self.labels = new
        self.fingerprint = library_fingerprint(library)
        return self

    # -- files ---------------------------------------------------------------------------

    def save(self, library_path: str | Path) -> Path:
        """Write ``LIB.index`` and ``LIB.index.faiss`` beside the library file, atomically."""
        path, ivf_path = index_files(library_path)
        size, crc = _save_ivf(self.ivf, ivf_path)
        header = {"format": FORMAT, "version": VERSION, "settings": asdict(self.settings),
                  "library": self.fingerprint, "ivf": {"bytes": size, "crc32": crc},
                  "vectors": len(self.labels), "weights": self.weights.tolist(),
                  "embedding": asdict(self.embedding)}  # fmt: skip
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
    """The index's two files beside a library: ``LIB.index`` and ``LIB.index.faiss``."""
    path = index_path(library_path)
    return path, Path(str(path) + ".faiss")


def _save_ivf(ivf, path: Path) -> tuple[int, int]:
    """The inverted file written atomically (faiss writes to a path); its size and CRC-32."""
    import faiss

    replace_atomically(path, lambda tmp: faiss.write_index(ivf, str(tmp)), "the index",
                       LibraryError)  # fmt: skip
    return _crc_of(path)


def _crc_of(path: Path) -> tuple[int, int]:
    crc, size = 0, 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 22):
            crc = zlib.crc32(chunk, crc)
            size += len(chunk)
    return size, crc


def faiss_index(codec: str, dim: int, lists: int):
    """An untrained inverted file of ``lists`` clusters of ``dim``-number vectors kept as
    ``codec`` says (:data:`CODECS`)."""
    import faiss

    quantizer = faiss.IndexFlatL2(dim)
    if codec == "flat":
        return faiss.IndexIVFFlat(quantizer, dim, lists)
    return faiss.IndexIVFScalarQuantizer(quantizer, dim, lists, faiss.ScalarQuantizer.QT_8bit)


def _is_codec(ivf, codec: str) -> bool:
    """Whether faiss' index ``ivf`` (as read from a file) is an inverted file of ``codec``."""
    import faiss

    if codec == "flat":
        return isinstance(ivf, faiss.IndexIVFFlat)
    return (
        isinstance(ivf, faiss.IndexIVFScalarQuantizer)
        and ivf.sq.qtype == faiss.ScalarQuantizer.QT_8bit
    )


def build_index(
    library: Library,
    settings: IndexSettings | None = None,
    *,
    wrap: Callable[[Iterable], Iterable] = lambda xs: xs,
    embedding: Embedding = EMBEDDING,
) -> ClipIndex:
    """The index of a library's clips (``wrap`` may draw progress over its steps), its
    vectors made as ``embedding`` says."""
    import faiss

    settings = settings or IndexSettings()
    n = len(library)
    if n == 0:
        raise LibraryError("an empty library has nothing to index")
    weights = ranking_weights(library)
    vectors = library_vectors(library, weights=weights, embedding=embedding)
    mean = vectors.mean(axis=0, dtype=np.float64)
    # principal axes from a sample: at a million clips the whole covariance is no better
    sample = vectors[:: max(1, n // 200000)].astype(np.float64) - mean
    _, _, axes = np.linalg.svd(sample, full_matrices=False)
    dim = min(settings.dim, axes.shape[0])
    projection = axes[:dim].T
    lists = min(settings.lists or lists_for(n), n)
    ivf = faiss_index(settings.codec, dim, lists)
    ivf.cp.seed = 1  # the same library gives the same index
    index = ClipIndex(ivf, mean, projection, np.arange(n), settings,
                      library_fingerprint(library), weights, embedding)  # fmt: skip
    train = vectors[:: max(1, n // (TRAIN_PER_LIST * lists))]
    before = faiss.omp_get_max_threads()  # faiss' threads are the process's: given back
    faiss.omp_set_num_threads(settings.threads or os.cpu_count() or 1)
    try:
        ivf.train(index.project(train))
        for start in wrap(range(0, n, CHUNK)):
            stop = min(n, start + CHUNK)
            ids = np.arange(start, stop, dtype=np.int64)
            ivf.add_with_ids(index.project(vectors[start:stop]), ids)
    finally:
        faiss.omp_set_num_threads(before)
    ivf.nprobe = min(settings.probes, lists)
    return index


def load_index(
    library_path: str | Path, library: Library, ivf_crc: Future | None = None
) -> ClipIndex:
    """The index beside ``library_path``, checked against its file and ``library``;
    :class:`LibraryError` says what is wrong (missing, damaged, another library's).
    ``ivf_crc``: the vector file's size and CRC-32 being read already (:func:`open_library`)."""
    import faiss

    path, ivf_path = index_files(library_path)
    settings, mean, projection, labels, weights, embedding, fingerprint, expected = (
        _read_index_file(path)
    )
    if fingerprint != library_fingerprint(library):
        raise LibraryError(
            f"{path}: the index is of another library, or of this one before it changed: "
            "rebuild it with `mocaprec library index`"
        )
    if labels.max(initial=-1) >= len(library):  # the kernels index the library with these
        raise LibraryError(f"{path}: corrupt index: labels name clips past the library's end")
    try:
        size, crc = ivf_crc.result() if ivf_crc else _crc_of(ivf_path)
    except OSError as exc:
        raise LibraryError(f"{ivf_path}: cannot read the index: {exc.strerror or exc}") from exc
    if (size, crc) != expected:
        raise LibraryError(f"{ivf_path}: the index's vectors are truncated or corrupt (CRC-32)")
    try:
        ivf = faiss.read_index(str(ivf_path))
    except RuntimeError as exc:  # faiss' own checks (the file is the one the header names)
        raise LibraryError(f"{ivf_path}: corrupt index: {exc}") from exc
    if not _is_codec(ivf, settings.codec) or ivf.d != projection.shape[1]:
        raise LibraryError(
            f"{ivf_path}: corrupt index: not an inverted file of the projection ({settings.codec})"
        )
    kept = int(np.count_nonzero(labels >= 0))
    if ivf.ntotal != kept or labels.min(initial=0) < -1 or (kept == 0 and len(library)):
        raise LibraryError(
            f"{ivf_path}: corrupt index: {ivf.ntotal:,} vectors for {kept:,} clips' labels"
        )
    return ClipIndex(ivf, mean, projection, labels, settings, fingerprint, weights, embedding)


def _read_index_file(path: Path) -> tuple:
    """The index file's settings, mean, projection, labels, weights, embedding, library
    fingerprint and the vector file's (bytes, CRC-32), each checked for its shape;
    :class:`LibraryError` says what is wrong."""
    try:
        raw = path.read_bytes()
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        header = json.loads(arrays["header"].tobytes().decode("utf-8"))
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise ValueError("not a mocaprec index")
        if header.get("version") != VERSION:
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
        weights = np.asarray(header["weights"], dtype=np.float64)
        if weights.shape != (N_MODEL,) or not (np.isfinite(weights) & (weights >= 0)).all():
            raise ValueError(f"weights are not {N_MODEL} numbers >= 0")
        if not isinstance(header["embedding"], dict):
            raise ValueError("no embedding settings")
        embedding = Embedding(**header["embedding"])
        fingerprint = dict(header["library"])
        expected = (int(header["ivf"]["bytes"]), int(header["ivf"]["crc32"]))
    except FileNotFoundError:
        raise LibraryError(
            f"{path}: no index beside the library (make it with `mocaprec library index`)"
        ) from None
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
        raise LibraryError(f"{path}: corrupt index: {exc}") from exc
    return settings, mean, projection, labels, weights, embedding, fingerprint, expected


def open_library(path: str | Path) -> Library:
    """The library at ``path`` with its index attached where one lies beside it
    (``LIB.index``) and serves it; an index that does not (damaged, another library's) is
    said in one warning and left out: the library's other searches still work."""
    if not index_path(path).exists():
        return load_library(path)
    with ThreadPoolExecutor(max_workers=1) as pool:
        # the vectors' CRC-32 (a fair part of a second at a million clips) while the library loads
        ivf_crc = pool.submit(_crc_of, index_files(path)[1])
        library = load_library(path)
        source = library.cache.get("file")
        try:
            attach(library, load_index(path, library, ivf_crc))
        except LibraryError as exc:
            log.warning("%s (searching without it)", exc)
        if source is not None:  # the index is the one beside it: opening the file gives both
            library.cache["file"] = source
    return library
