"""Per-joint DTW over keyspace sequences (paper §3.3).

Each keyspace is an element vector: its four rule bits (front, left, high,
far) and ``log(seconds)`` of its duration. With weights ``w``::

    d(i, j)   = sqrt(Σ_k w_k (a_ik − b_jk)²)
    DA(i, j)  = d(i, j) + min(DA(i−1, j), DA(i−1, j−1), DA(i−1, j−2)),   DA(0, b) = d(0, b)
    b         = first j with d(0, j)   ≤ threshold
    e         = last  j with d(N−1, j) ≤ threshold
    DA(A→B)   = DA(N−1, e)  (∞ when there is no b or no e, or e is out of reach)
    D(A, B)   = ½ (DA(A→B) + DA(B→A))

The default divides each DA by the length of its first sequence, so that
clips of different lengths rank fairly; ``DtwSettings(normalise=False)`` is
the paper's form. A one-element sequence matches at ``b``.

With these steps row i of A reaches at most column b + 2i of B: a sequence of
n elements spans at most 2n − 1 elements of the other. A sequence more than
about twice as long as the other (after its start ``b``) therefore cannot
reach its ``e`` and the distance is ∞: very unequal keyspace counts mean
"dissimilar", by construction.

The kernels keep two rolling rows, compute only the cells of a row that lie on
some path from ``(0, b)`` to ``(N−1, e)``, stop a pair as soon as a whole row
exceeds its bound (early abandoning: later cells only add), and take all candidates
of one query in one call over a flat array plus offsets, since the sequences
are short and per-call overhead would dominate.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from mocaprec.engine.kernels import kernel

N_FEATURES = 5  # front, left, high, far, log seconds


@dataclass(frozen=True)
class DtwSettings:
    """Settings of the per-joint DTW.

    Attributes:
        bit_weight: w of each rule bit (a differing bit adds this under the root).
        duration_weight: w of log(seconds); 0.25 makes a keyspace twice as long
            as another cost 0.35, about a third of one differing bit.
        threshold: largest element distance d at which the first and last
            keyspaces of one sequence may meet the other (paper's boundary
            threshold); 1.0 allows one differing bit with equal durations, 2.0
            (the default, best across capture sessions of the Bandai clips)
            up to four, or two with very different durations.
        normalise: divide each DA by its sequence length (default) or not (paper).
        cap: what a dissimilar joint (D = ∞) counts as when joint distances are
            summed to rank clips; with normalised D a differing bit costs 1.
    """

    bit_weight: float = 1.0
    duration_weight: float = 0.25
    threshold: float = 2.0
    normalise: bool = True
    cap: float = 3.0

    def __post_init__(self) -> None:
        for name in ("bit_weight", "duration_weight", "threshold", "cap"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            object.__setattr__(self, name, float(value))  # an int from JSON, the kernels' float
        if not (math.isfinite(self.cap) and self.cap > 0):
            raise ValueError(f"cap must be a finite distance > 0, got {self.cap}")
        for name in ("bit_weight", "duration_weight", "threshold"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        if not isinstance(self.normalise, bool):
            raise ValueError(f"normalise must be true or false, got {self.normalise!r}")

    def scale(self) -> np.ndarray:
        """sqrt(w) per element feature: distances are Euclidean on scaled features."""
        return np.sqrt(np.array([self.bit_weight] * 4 + [self.duration_weight]))

    def to_dict(self) -> dict:
        return {
            "bit_weight": self.bit_weight,
            "duration_weight": self.duration_weight,
            "threshold": self.threshold,
            "normalise": self.normalise,
            "cap": self.cap,
        }

    @classmethod
    def from_dict(cls, data: dict) -> DtwSettings:
        return cls(**data)


def element_features(absorbed: np.ndarray, fps: float) -> np.ndarray:
    """Element vectors ``(k, 5)`` float32 of absorbed keyspaces rows ``(code, start, length)``:
    four bits, and the log duration (s) in float32, which a library holds in 4 bytes (its
    DTW costs are float64: the elements scaled by float64 weights)."""
    absorbed = np.asarray(absorbed, dtype=np.int64).reshape(-1, 3)
    out = np.empty((absorbed.shape[0], N_FEATURES), dtype=np.float32)
    codes = absorbed[:, 0]
    for k, shift in enumerate((3, 2, 1, 0)):
        out[:, k] = (codes >> shift) & 1
    out[:, 4] = np.log(np.maximum(absorbed[:, 2], 1) / fps)
    return out


@kernel
def elements_valid(every):  # pragma: no cover
    """Whether every row of ``every`` (elements as :func:`element_features` makes them) has
    bits of 0 or 1 and a finite duration."""
    for k in range(every.shape[0]):
        for f in range(4):
            if every[k, f] != 0.0 and every[k, f] != 1.0:
                return False
        if not math.isfinite(every[k, 4]):
            return False
    return True


@kernel
def _dist(a, i, b, j):  # pragma: no cover
    # written out for the N_FEATURES = 5 columns: a loop over a.shape[1] does not unroll
    x0 = a[i, 0] - b[j, 0]
    x1 = a[i, 1] - b[j, 1]
    x2 = a[i, 2] - b[j, 2]
    x3 = a[i, 3] - b[j, 3]
    x4 = a[i, 4] - b[j, 4]
    return math.sqrt(x0 * x0 + x1 * x1 + x2 * x2 + x3 * x3 + x4 * x4)


# A sequence is a run of rows of a 2-D array: (array, first row, length). The kernels take
# the flat arrays of a query and a library with offsets rather than slices of them:
# a slice is a new array object per pair, whose reference counting is a real share of a
# node test on short windows.


@kernel
def _ends(a, a0, n, b, b0, m, threshold, corner0, corner1):  # pragma: no cover
    """(b, e, d(a_0, b_b), d(a_N−1, b_e)) of DA(A→B), or b = e = -1 when there is no b or
    no e or e is out of reach (the distances returned spare the callers computing them again).
    ``corner0`` = d(a_0, b_0) and ``corner1`` = d(a_N−1, b_M−1), the scans' first distances:
    the same for DA(B→A), so :func:`_bounds` computes them once for both directions."""
    start = -1
    first = corner0
    for j in range(m):
        if j > 0:
            first = _dist(a, a0, b, b0 + j)
        if first <= threshold:
            start = j
            break
    if start < 0:
        return -1, -1, 0.0, 0.0
    if n == 1:
        return start, start, first, first
    last = corner1
    for j in range(m - 1, -1, -1):
        if j < m - 1:
            last = _dist(a, a0 + n - 1, b, b0 + j)
        if last <= threshold:
            if j < start or j > start + 2 * (n - 1):
                return -1, -1, 0.0, 0.0
            return start, j, first, last
    return -1, -1, 0.0, 0.0


@kernel
def _corners(a, a0, n, b, b0, m):  # pragma: no cover
    """d(a_0, b_0) and d(a_N−1, b_M−1), the boundary scans' first distances."""
    return _dist(a, a0, b, b0), _dist(a, a0 + n - 1, b, b0 + m - 1)


@kernel(inline=True)
def _da(a, a0, n, b, b0, m, normalise, bound, prev, cur, start, end, first):  # pragma: no cover
    """DA(A→B) from its boundary (b, e) = (``start``, ``end``) and the cost ``first`` of
    cell (0, b) (:func:`_ends`), normalised by len(A) if asked; ∞ past ``bound``. Returns
    (value, cells of the recursion)."""
    inf = np.inf
    cells = 0
    norm = float(n) if normalise else 1.0
    limit = bound * norm
    if n == 1:
        return (first / norm if first <= limit else inf), 1
    # Only cells on a path from (0, b) to (N-1, e) matter: j never decreases and grows by
    # at most 2 a row, so row i spans max(b, e - 2(N-1-i)) .. min(e, b + 2i). Cells just
    # outside the span are ∞ for the next row's reads; the rows swap instead of copying.
    prev[start] = first
    _fence(prev, start, start, m)
    for i in range(1, n):
        lo = max(start, end - 2 * (n - 1 - i))
        hi = min(end, start + 2 * i)
        best = inf
        # row i's features in locals: the stores into `cur` could alias `a`, so the
        # compiler would load them again for every cell; ∞ + d stays ∞ without a branch
        r = a0 + i
        y0, y1, y2, y3, y4 = a[r, 0], a[r, 1], a[r, 2], a[r, 3], a[r, 4]
        for j in range(lo, hi + 1):
            p = prev[j]
            if j >= 1:
                p = min(p, prev[j - 1])
            if j >= 2:
                p = min(p, prev[j - 2])
            v = inf
            if p < inf:
                k = b0 + j
                x0 = y0 - b[k, 0]
                x1 = y1 - b[k, 1]
                x2 = y2 - b[k, 2]
                x3 = y3 - b[k, 3]
                x4 = y4 - b[k, 4]
                v = p + math.sqrt(x0 * x0 + x1 * x1 + x2 * x2 + x3 * x3 + x4 * x4)
                best = min(best, v)
            cur[j] = v
        _fence(cur, lo, hi, m)
        cells += hi - lo + 1
        if best > limit:
            return inf, cells
        prev, cur = cur, prev
    v = prev[end]
    return (v / norm if v <= limit else inf), cells


@kernel
def _fence(row, lo, hi, m):  # pragma: no cover
    """∞ in the two cells either side of ``row[lo..hi]`` (what the next row may read)."""
    for j in (lo - 2, lo - 1, hi + 1, hi + 2):
        if 0 <= j < m:
            row[j] = np.inf


@kernel
def _symmetric(a, a0, n, b, b0, m, threshold, normalise, bound, prev, cur):  # pragma: no cover
    """D(A, B), ∞ past ``bound``; returns (value, cells), the cells counting 2·(N + M)
    for the boundary scans (their worst case)."""
    if n == 0 or m == 0:
        return (0.0 if n == m else np.inf), 0
    corner0, corner1 = _corners(a, a0, n, b, b0, m)  # d is symmetric: for both directions
    s1, e1, f1, _ = _ends(a, a0, n, b, b0, m, threshold, corner0, corner1)
    if s1 < 0:
        return np.inf, 2 * m
    s2, e2, f2, l2 = _ends(b, b0, m, a, a0, n, threshold, corner0, corner1)
    if s2 < 0:
        return np.inf, 2 * (m + n)
    # D ≤ bound needs DA(A→B) ≤ 2·bound − DA(B→A), and DA(B→A) is at least the cost of
    # its boundary cells: the first direction abandons against what that leaves
    room = 2.0 * bound - _ends_da(m, f2, l2, normalise)
    d1, c1 = _da(a, a0, n, b, b0, m, normalise, room, prev, cur, s1, e1, f1)
    cells = 2 * (m + n) + c1
    if d1 == np.inf:
        return np.inf, cells
    d2, c2 = _da(b, b0, m, a, a0, n, normalise, 2.0 * bound - d1, prev, cur, s2, e2, f2)
    if d2 == np.inf:
        return np.inf, cells + c2
    return 0.5 * (d1 + d2), cells + c2


@kernel
def _path_da(a, a0, n, b, b0, start, end, first, last, normalise):  # pragma: no cover
    """DA along the straight path from (0, b) to (N−1, e): an upper bound of DA(A→B).
    Row i takes column b + round(i·(e − b)/(N − 1)); the slope is at most 2, so every step
    is one of the recursion's. ``first`` and ``last`` are the end cells' costs (:func:`_ends`)."""
    if n == 1:
        return first  # exactly DA: a one-element sequence matches at b
    total = first
    span = end - start
    for i in range(1, n - 1):
        total += _dist(a, a0 + i, b, b0 + start + (2 * i * span + n - 1) // (2 * (n - 1)))
    total += last
    return total / n if normalise else total


@kernel
def _ends_da(n, first, last, normalise):  # pragma: no cover
    """The cost of DA's first and last cells, (0, b) and (N−1, e): every path has them (a
    path takes one cell a row), so this bounds DA(A→B) from below; it is DA when N ≤ 2."""
    v = first + last if n > 1 else first
    return v / n if normalise else v


@kernel
def _bounds(a, a0, n, b, b0, m, threshold, normalise):  # pragma: no cover
    """Bounds of D(A, B) in O(N + M), and whether they are D itself: exactly ∞ when a
    b or an e is missing or out of reach, else from above the cost of the straight paths
    and from below that of the boundary cells. Returns (upper, lower, exact, cells), the
    cells counting the boundary scans' worst case."""
    if n == 0 or m == 0:
        v = 0.0 if n == m else np.inf
        return v, v, True, 0
    corner0, corner1 = _corners(a, a0, n, b, b0, m)  # d is symmetric: both scans start here
    s1, e1, f1, l1 = _ends(a, a0, n, b, b0, m, threshold, corner0, corner1)
    if s1 < 0:
        return np.inf, np.inf, True, 2 * m
    s2, e2, f2, l2 = _ends(b, b0, m, a, a0, n, threshold, corner0, corner1)
    if s2 < 0:
        return np.inf, np.inf, True, 2 * (m + n)
    upper = 0.5 * (
        _path_da(a, a0, n, b, b0, s1, e1, f1, l1, normalise)
        + _path_da(b, b0, m, a, a0, s2, e2, f2, l2, normalise)
    )
    lower = 0.5 * (_ends_da(n, f1, l1, normalise) + _ends_da(m, f2, l2, normalise))
    return upper, lower, False, 3 * (m + n)


@kernel
def _batch(query, lib, offsets, candidates, bounds, threshold, normalise, out):  # pragma: no cover
    """D(query, clip c) for each candidate c into ``out``; returns the cells computed."""
    n = query.shape[0]
    longest = n
    for c in candidates:
        length = offsets[c + 1] - offsets[c]
        if length > longest:
            longest = length
    prev = np.empty(longest + 1)
    cur = np.empty(longest + 1)
    cells = 0
    for k in range(candidates.shape[0]):
        c = candidates[k]
        d, used = _symmetric(
            query, 0, n, lib, offsets[c], offsets[c + 1] - offsets[c], threshold, normalise,
            bounds[k], prev, cur,
        )  # fmt: skip
        out[k] = d
        cells += used
    return cells


def _prepare(seq: np.ndarray, name: str) -> np.ndarray:
    a = np.ascontiguousarray(seq, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != N_FEATURES:
        raise ValueError(f"{name} must have shape (k, {N_FEATURES}), got {a.shape}")
    return a


def dtw_distance(
    a: np.ndarray, b: np.ndarray, settings: DtwSettings | None = None, bound: float = np.inf
) -> float:
    """D(A, B) of two element sequences ``(k, 5)`` (unscaled features); ∞ if dissimilar or past ``bound``."""
    s = settings or DtwSettings()
    scale = s.scale()
    a = _prepare(a, "a") * scale
    b = _prepare(b, "b") * scale
    n, m = a.shape[0], b.shape[0]
    rows = max(n, m) + 1
    d, _ = _symmetric(
        a, 0, n, b, 0, m, float(s.threshold), bool(s.normalise), float(bound),
        np.empty(rows), np.empty(rows),
    )  # fmt: skip
    return float(d)


def dtw_batch(
    query: np.ndarray,
    lib: np.ndarray,
    offsets: np.ndarray,
    candidates: np.ndarray,
    settings: DtwSettings,
    bounds: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """D(query, clip c) for clips ``candidates`` of a packed list (``lib[offsets[c]:offsets[c+1]]``).

    ``query`` and ``lib`` are *scaled* features (``element_features(...) * settings.scale()``).
    Returns the distances and the number of DTW cells computed.
    """
    query = _prepare(query, "query")
    lib = _prepare(lib, "lib")
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    candidates = np.ascontiguousarray(candidates, dtype=np.int64)
    if offsets.ndim != 1 or (
        candidates.size and (candidates.min() < 0 or candidates.max() >= offsets.size - 1)
    ):
        raise ValueError(f"candidates must index the {offsets.size - 1} clips of offsets")
    if bounds is None:
        bounds = np.full(candidates.shape[0], np.inf)
    bounds = np.ascontiguousarray(bounds, dtype=np.float64)
    out = np.empty(candidates.shape[0], dtype=np.float64)
    cells = _batch(
        query,
        lib,
        offsets,
        candidates,
        bounds,
        float(settings.threshold),
        bool(settings.normalise),
        out,
    )
    return out, int(cells)


def bit_roots(settings: DtwSettings) -> np.ndarray:
    """sqrt(w · k) for k = 0..4 differing bits: what the code-set bounds add per element."""
    return np.sqrt(settings.bit_weight * np.arange(5.0))


@functools.cache
def hamming_rings() -> np.ndarray:
    """RINGS[c, k]: the 16-bit set of the codes that differ from code c in exactly k bits."""
    rings = np.zeros((16, 5), dtype=np.int64)
    for c in range(16):
        for x in range(16):
            rings[c, bin(c ^ x).count("1")] |= 1 << x
    return rings


@kernel
def _nearest_bits(code, mask, rings):  # pragma: no cover
    """Fewest bits in which ``code`` differs from a code of the set ``mask`` (4 if empty)."""
    k = 0
    while k < 4 and (mask & rings[code, k]) == 0:
        k += 1
    return k


def element_codes(elements: np.ndarray) -> np.ndarray:
    """Space codes of element vectors (from their four bits)."""
    e = np.asarray(elements)
    return (8 * e[:, 0] + 4 * e[:, 1] + 2 * e[:, 2] + e[:, 3]).round().astype(np.int64)


@kernel
def _query_codes(codes, rings, roots, count, cost):  # pragma: no cover
    """Of the query's codes: how many of each code (``count``), and what an element of each
    code costs at least against them (``cost[c]`` = sqrt(w · fewest bits in which c
    differs from a query code))."""
    mask = 0
    count[:] = 0
    for i in range(codes.shape[0]):
        mask |= 1 << codes[i]
        count[codes[i]] += 1
    for c in range(16):
        cost[c] = roots[_nearest_bits(c, mask, rings)]


@kernel
def _lower_bounds(
    query, a0, n, qcodes, lib, codes, offsets, masks, candidates, threshold, normalise, roots,
    rings, out,
):  # pragma: no cover  # fmt: skip
    """A lower bound of D(query, c) for each candidate c (the query the ``n`` rows of
    ``query`` and ``qcodes`` from ``a0``): exactly ∞ where a boundary has no
    match or cannot be reached, else from code sets: each element costs at least
    sqrt(w · bits it differs in from the nearest code present on the other side).
    O(M + 16) per clip, no square roots (``roots[k]`` = sqrt(w · k)). Written out in the
    loop: a called kernel taking these arrays cost more than the bound itself."""
    count = np.zeros(16, dtype=np.int64)
    cost = np.empty(16)
    _query_codes(qcodes[a0 : a0 + n], rings, roots, count, cost)
    for k in range(candidates.shape[0]):
        c = candidates[k]
        b0, m = offsets[c], offsets[c + 1] - offsets[c]
        if n == 0 or m == 0:
            out[k] = 0.0 if n == m else np.inf
            continue
        corner0, corner1 = _corners(query, a0, n, lib, b0, m)
        if (
            _ends(query, a0, n, lib, b0, m, threshold, corner0, corner1)[0] < 0
            or _ends(lib, b0, m, query, a0, n, threshold, corner0, corner1)[0] < 0
        ):
            out[k] = np.inf
            continue
        s1 = 0.0
        for code in range(16):
            if count[code]:
                s1 += count[code] * roots[_nearest_bits(code, masks[c], rings)]
        s2 = 0.0
        for i in range(b0, b0 + m):
            s2 += cost[codes[i]]
        out[k] = 0.5 * (s1 / n + s2 / m) if normalise else 0.5 * (s1 + s2)


def lower_bounds(
    query: np.ndarray,
    lib: np.ndarray,
    lib_codes: np.ndarray,
    offsets: np.ndarray,
    masks: np.ndarray,
    candidates: np.ndarray,
    settings: DtwSettings,
) -> np.ndarray:
    """Lower bounds of D(query, c) for ``candidates`` (scaled features, as :func:`dtw_batch`)."""
    query = _prepare(query, "query")
    qcodes = element_codes(query / settings.scale()) if len(query) else np.zeros(0, np.int64)
    out = np.empty(len(candidates))
    _lower_bounds(
        query,
        0,
        len(query),
        qcodes,
        _prepare(lib, "lib"),
        np.ascontiguousarray(lib_codes, dtype=np.int64),
        np.ascontiguousarray(offsets, dtype=np.int64),
        np.ascontiguousarray(masks, dtype=np.int64),
        np.ascontiguousarray(candidates, dtype=np.int64),
        float(settings.threshold),
        bool(settings.normalise),
        bit_roots(settings),
        hamming_rings(),
        out,
    )
    return out


@kernel
def _joint_lower_bounds(
    qflat, qoff, qcodes, lflat, loff, lcodes, masks, joints, threshold, normalise, roots, rings, out
):  # pragma: no cover
    """:func:`_lower_bounds` of every clip for each of ``joints`` into ``out[:, j]``, over the
    flat arrays of the query and the library with their ``(16 [, n] + 1)`` offsets."""
    every = np.arange(out.shape[0])
    for j in joints:
        _lower_bounds(
            qflat, qoff[j], qoff[j + 1] - qoff[j], qcodes, lflat, lcodes, loff[j], masks[j],
            every, threshold, normalise, roots, rings, out[:, j],
        )  # fmt: skip


def joint_lower_bounds(
    qflat: np.ndarray,
    qoff: np.ndarray,
    qcodes: np.ndarray,
    lflat: np.ndarray,
    loff: np.ndarray,
    lcodes: np.ndarray,
    masks: np.ndarray,
    joints: np.ndarray,
    settings: DtwSettings,
) -> np.ndarray:
    """Lower bounds ``(n clips, 16)`` of each of ``joints`` (0 elsewhere), in one call: the
    query and the library as flat scaled rows with their codes and offsets, ``masks`` the
    ``(16, n)`` code sets of the library's sequences."""
    out = np.zeros((loff.shape[1] - 1, loff.shape[0]))
    _joint_lower_bounds(
        qflat, qoff, qcodes, lflat, loff, lcodes, masks, joints, float(settings.threshold),
        bool(settings.normalise), bit_roots(settings), hamming_rings(),
        out,
    )  # fmt: skip
    return out
