"""The tree cascade and the exact top-K as single numba kernels (one call per query).

The Python versions in :mod:`mocaprec.engine.retrieval` call a kernel per tree node or
per joint and block of clips; with ~1,000 short sequences per joint the calls
cost more than the DTW cells. Here every clip walks the tree inside one
kernel and admitted clips are ranked against the running k-th best with
abandoning, exactly as :func:`mocaprec.engine.retrieval.ranked` ranks them (the same
capped, weighted sum in joint order).

A node test only asks "D_j ≤ τ_j?", and it takes the same branch as the
Python cascade's full DTW, decided as cheaply as it can be
(:func:`mocaprec.engine.dtw._bounds`, then a DTW if need be): a missing or unreachable
boundary makes D_j exactly ∞; the cost of the straight warping paths bounds
D_j from above and says "similar" in O(N + M) when it is within τ_j (the cost
of the boundary cells bounds it from below and says "different" past τ_j,
rarely: τ_j is large); only otherwise does a DTW run, abandoned at τ_j. The
larger the learned τ_j (about the boundary threshold in the evaluation's
libraries of 200 and 800 clips, smaller in small ones), the more tests the
bounds decide (``stats["node_tests_by_bound"]``). The joint distances the
walk leaves unknown the ranking computes, for the clips that can still enter
the top K, in order of their upper bounds; until K clips are ranked the K-th
smallest upper bound caps the K-th best. What the walk learned from below
(the boundary cells' cost, or τ_j where a DTW was abandoned) lets the ranking
pass over a clip, or abandon a joint's DTW, sooner.

The exact mode passes each clip's per-joint lower bounds too: a joint's DTW
then abandons once it cannot fit under the k-th best beside the other
joints' bounds.
"""

from __future__ import annotations

import numpy as np

from mocaprec.engine.dtw import N_FEATURES, _bounds, _symmetric
from mocaprec.engine.kernels import kernel
from mocaprec.engine.skeleton import MODEL_JOINTS, N_MODEL

#: the slots of the ``stats`` counters the kernels fill (an int64 array the caller reads):
#: DTW cells in all; joint DTWs the ranking ran (abandoned ones too); clips admitted to the
#: ranking (the cascade) or entered in it (exact); the tree walk's cells, node tests, and
#: tests decided by a bound; admitted clips ranked (not passed over by their lower bound)
CELLS, COMPUTED, ADMITTED, WALK_CELLS, NODE_TESTS, BY_BOUND, RANKED = range(7)
#: slots of :func:`_cascade_kernel`'s counters, and of :func:`_exact_kernel`'s (the first three)
CASCADE_STATS, EXACT_STATS = 7, 3


def tree_arrays(tree: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nodes in preorder: joint index (-1 at leaves), leaf value (1 same, 0 different, -1 internal),
    child for similar, child for different, depth."""
    joint: list[int] = []
    leaf: list[int] = []
    sim: list[int] = []
    diff: list[int] = []
    depth: list[int] = []

    def add(node: dict, d: int) -> int:
        k = len(joint)
        joint.append(-1)
        leaf.append(-1)
        sim.append(-1)
        diff.append(-1)
        depth.append(d)
        if "leaf" in node:
            leaf[k] = 1 if node["leaf"] == "same" else 0
            return k
        joint[k] = MODEL_JOINTS.index(node["joint"])
        sim[k] = add(node["branches"]["similar"], d + 1)
        diff[k] = add(node["branches"]["different"], d + 1)
        return k

    add(tree, 0)
    j, le, s, d, de = (np.asarray(a, dtype=np.int64) for a in (joint, leaf, sim, diff, depth))
    return j, le, s, d, de


@kernel
def _rows(qoff, loff):  # pragma: no cover
    """The two rolling DTW rows, long enough for any query or library sequence."""
    longest = 1
    for j in range(qoff.shape[0] - 1):
        longest = max(longest, qoff[j + 1] - qoff[j])
        for c in range(loff.shape[1] - 1):
            longest = max(longest, loff[j, c + 1] - loff[j, c])
    return np.empty(longest + 1), np.empty(longest + 1)


@kernel
def _rank_clip(
    c, qflat, qoff, lflat, loff, d, lb, order, weights, cap, threshold, normalise, kth, prev, cur
):  # pragma: no cover
    """The ranked distance of clip c, or ∞ once it cannot beat ``kth``. ``lb[j]`` bounds the
    joints not yet known from below (0 where nothing better is known). Fills ``d[c]``;
    returns (total, cells, joint distances computed)."""
    slack = 1e-9
    cells = 0
    computed = 0
    partial = 0.0  # the known joints' share of the total plus the others' lower bounds
    for j in order:  # weighted joints, heaviest first
        if np.isnan(d[c, j]):
            partial += weights[j] * min(lb[j], cap)
        else:
            partial += weights[j] * min(d[c, j], cap)
    for j in order:
        if not np.isnan(d[c, j]):
            continue
        own = weights[j] * min(lb[j], cap)
        room = (kth + slack - (partial - own)) / weights[j]
        if room < 0.0:
            return np.inf, cells, computed
        bound = np.inf if room >= cap else room
        v, n = _symmetric(
            qflat, qoff[j], qoff[j + 1] - qoff[j], lflat, loff[j, c], loff[j, c + 1] - loff[j, c],
            threshold, normalise, bound, prev, cur,
        )  # fmt: skip
        cells += n
        computed += 1
        if v == np.inf and bound < np.inf:
            return np.inf, cells, computed  # past its bound: cannot enter the top-K
        d[c, j] = v
        partial += weights[j] * min(v, cap) - own
        if partial > kth + slack:
            return np.inf, cells, computed
    total = 0.0
    for j in range(weights.shape[0]):  # the same sum, in the same order, as `ranked`
        if weights[j] > 0:
            total += min(d[c, j], cap) * weights[j]
    return total, cells, computed


@kernel
def _cascade_kernel(query, library, plan, tree, settings, out):  # pragma: no cover
    """The cascade of one query (see the module), its arguments in tuples (numba takes
    tuples of arrays): ``query`` (qflat, qoff) and ``library`` (lflat, loff), the scaled
    rows and offsets; ``plan`` (taus, weights, order, n_bounded); ``tree`` the arrays of
    :func:`tree_arrays`; ``settings`` (cap, threshold, normalise, top); ``out`` (d,
    best_d, best_c, skipped, stats), written in place. Returns the matches' count."""
    qflat, qoff = query
    lflat, loff = library
    taus, weights, order, n_bounded = plan
    node_joint, node_leaf, node_sim, node_diff, node_depth = tree
    cap, threshold, normalise, top = settings
    d, best_d, best_c, skipped, stats = out
    n_clips = loff.shape[1] - 1
    prev, cur = _rows(qoff, loff)
    cells = 0
    computed = 0
    admitted = np.empty(n_clips, dtype=np.int64)
    known = np.empty(n_clips)
    uppers = np.empty(n_clips)
    estimate = np.empty(d.shape[1])
    floor = np.empty(d.shape[1])
    # per admitted clip, lower bounds of its unknown weighted joints: the only entries the
    # ranking reads, each written at admission (empty, not zeros: no 16·N fill per query)
    floors = np.empty((n_clips, d.shape[1]))
    n_admitted = 0
    tests = 0
    by_bound = 0
    for c in range(n_clips):
        node = 0
        estimate[:] = np.nan
        floor[:] = 0.0
        while node_leaf[node] < 0:
            j = node_joint[node]
            v = d[c, j]
            if np.isnan(v):
                a0, n = qoff[j], qoff[j + 1] - qoff[j]
                b0, m = loff[j, c], loff[j, c + 1] - loff[j, c]
                # D_j ≤ τ_j? ∞ exactly, or decided by the bounds: no DTW; else the DTW
                # abandoned at τ_j (∞ past it: D_j > τ_j, its value not known).
                # Written out here: a helper taking the rows as well was slower (their refcounts).
                upper, lower, exact, k = _bounds(qflat, a0, n, lflat, b0, m, threshold, normalise)
                cells += k
                tests += 1
                estimate[j] = upper
                floor[j] = lower
                if exact:
                    d[c, j] = upper
                    similar = upper <= taus[j]
                    by_bound += 1
                elif upper <= taus[j] or lower > taus[j]:
                    similar = upper <= taus[j]
                    by_bound += 1
                else:
                    v, k = _symmetric(
                        qflat, a0, n, lflat, b0, m, threshold, normalise, taus[j], prev, cur
                    )
                    cells += k
                    similar = v <= taus[j]
                    if similar:
                        d[c, j] = estimate[j] = v
                    else:
                        floor[j] = taus[j]  # abandoned: D_j > τ_j ≥ the boundary cells' cost
            else:
                similar = v <= taus[j]
            node = node_sim[node] if similar else node_diff[node]
        if node_leaf[node] == 0:
            skipped[node_depth[node]] += 1
            continue
        # the ranked distance bounded: from below by the joints known, from above by
        # the straight paths of the others (exact where a boundary makes a joint ∞)
        low = 0.0
        high = 0.0
        for r in range(order.shape[0]):
            j = order[r]
            v = d[c, j]
            if np.isnan(v) and np.isnan(estimate[j]) and r < n_bounded:
                estimate[j], floor[j], exact, n = _bounds(
                    qflat, qoff[j], qoff[j + 1] - qoff[j], lflat, loff[j, c],
                    loff[j, c + 1] - loff[j, c], threshold, normalise,
                )  # fmt: skip
                cells += n
                if exact:
                    v = d[c, j] = estimate[j]
            if not np.isnan(v):
                low += weights[j] * min(v, cap)
                high += weights[j] * min(v, cap)
            else:
                # a light joint without bounds counts at the cap above and 0 below
                high += weights[j] * (cap if np.isnan(estimate[j]) else min(estimate[j], cap))
                low += weights[j] * min(floor[j], cap)
                floors[n_admitted, j] = floor[j]
        admitted[n_admitted] = c
        known[n_admitted] = low
        uppers[n_admitted] = high
        n_admitted += 1
    stats[WALK_CELLS] = cells  # the node tests' and the bounds'; the rest is the ranking's
    stats[NODE_TESTS] = tests
    stats[BY_BOUND] = by_bound
    # rank the most promising first, so that the k-th best tightens early and the
    # rest abandon after a joint or two; ties in clip order, as `all` breaks them.
    # Before K clips are ranked, the K-th smallest upper bound caps the K-th best.
    by_upper = np.argsort(uppers[:n_admitted], kind="mergesort")
    ceiling = uppers[by_upper[top - 1]] if n_admitted >= top else np.inf
    count = 0
    ranked = 0
    for k in by_upper:
        c = admitted[k]
        kth = best_d[top - 1] if count == top else ceiling
        if known[k] > kth + 1e-9:
            continue
        ranked += 1
        total, n, m = _rank_clip(
            c,
            qflat,
            qoff,
            lflat,
            loff,
            d,
            floors[k],
            order,
            weights,
            cap,
            threshold,
            normalise,
            kth,
            prev,
            cur,
        )
        cells += n
        computed += m
        if total < np.inf:
            count = _insert(best_d, best_c, count, top, total, c)
    stats[CELLS] = cells
    stats[COMPUTED] = computed
    stats[ADMITTED] = n_admitted
    stats[RANKED] = ranked
    return count


@kernel
def _exact_kernel(query, library, plan, bounds, settings, out):  # pragma: no cover
    """The exact top-K of one query, its arguments in tuples as :func:`_cascade_kernel`'s:
    ``plan`` (weights, order), ``bounds`` (lb, lb_total, by_bound), ``out`` (d, best_d,
    best_c, stats)."""
    qflat, qoff = query
    lflat, loff = library
    weights, order = plan
    lb, lb_total, by_bound = bounds
    cap, threshold, normalise, top = settings
    d, best_d, best_c, stats = out
    prev, cur = _rows(qoff, loff)
    count = 0
    cells = 0
    computed = 0
    entered = 0
    for c in by_bound:  # clips in lower-bound order
        kth = best_d[top - 1] if count == top else np.inf
        if lb_total[c] > kth + 1e-9:
            break  # no later clip can enter the top-K
        entered += 1
        total, n, k = _rank_clip(
            c,
            qflat,
            qoff,
            lflat,
            loff,
            d,
            lb[c],
            order,
            weights,
            cap,
            threshold,
            normalise,
            kth,
            prev,
            cur,
        )
        cells += n
        computed += k
        if total < np.inf:
            count = _insert(best_d, best_c, count, top, total, c)
    stats[CELLS] = cells
    stats[COMPUTED] = computed
    stats[ADMITTED] = entered
    return count


@kernel
def _insert(best_d, best_c, count, top, total, clip):  # pragma: no cover
    """Insert (total, clip) into the top-K arrays ordered by (total, clip), as `all` orders
    equal totals; returns the new count."""
    if count == top and (
        total > best_d[top - 1] or (total == best_d[top - 1] and clip > best_c[top - 1])
    ):
        return count
    k = count if count < top else top - 1
    while k > 0 and (best_d[k - 1] > total or (best_d[k - 1] == total and best_c[k - 1] > clip)):
        if k < top:
            best_d[k] = best_d[k - 1]
            best_c[k] = best_c[k - 1]
        k -= 1
    best_d[k] = total
    best_c[k] = clip
    return count + 1 if count < top else count


@kernel
def _gather_packed(  # the indexed search's candidates (mocaprec.engine.retrieval)
    codes, durations, starts, counts, clips, scale, bits, flat, offsets, flat_codes, masks
):  # pragma: no cover
    """The rows of ``clips`` from a library's elements packed clip by clip
    (:class:`mocaprec.engine.packed.Packed`) into ``flat``, joint after joint, scaled, with their
    codes, each clip's start in ``offsets`` (16, k + 1) and its set of codes in ``masks``
    (16, k); returns the rows written."""
    n_joints = counts.shape[1]
    k = clips.shape[0]
    at = np.zeros(n_joints, dtype=np.int64)
    for i in range(k):  # each joint's rows, to know where the next joint's start
        for j in range(n_joints):
            at[j] += counts[clips[i], j]
    total = 0
    for j in range(n_joints):
        rows = at[j]
        at[j] = total
        total += rows
    for i in range(k):
        c = clips[i]
        r = starts[c]
        for j in range(n_joints):
            offsets[j, i] = at[j]
            mask = 0
            for _ in range(counts[c, j]):
                code = codes[r]
                for f in range(4):
                    flat[at[j], f] = bits[code, f] * scale[f]
                flat[at[j], 4] = durations[r] * scale[4]
                flat_codes[at[j]] = code
                mask |= 1 << code
                at[j] += 1
                r += 1
            masks[j, i] = mask
    for j in range(n_joints):
        offsets[j, k] = at[j]
    return total


def flat_library(library) -> tuple[np.ndarray, np.ndarray]:
    """All joints' scaled elements in one array and ``(16, n + 1)`` offsets into it (cached)."""
    cached = library.cache.get("flat")
    if cached is None:
        parts = [library.scaled(j) for j in range(N_MODEL)]
        starts = np.concatenate([[0], np.cumsum([len(p) for p in parts])])
        flat = (
            np.ascontiguousarray(np.concatenate(parts)) if starts[-1] else np.zeros((0, N_FEATURES))
        )
        offsets = np.ascontiguousarray(library.offsets + starts[:-1, None])
        cached = library.cache["flat"] = (flat, offsets)
    return cached
