"""Per-joint keyspace DTW against the paper's recursion by full matrix, and by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocaprec.engine import load_clip
from mocaprec.engine.dtw import (
    DtwSettings,
    _bounds,
    _nearest_bits,
    dtw_batch,
    dtw_distance,
    element_codes,
    element_features,
    hamming_rings,
    lower_bounds,
)

import naive
from conftest import DATA


def elements(codes_and_frames, fps=30.0):
    rows, start = [], 0
    for code, length in codes_and_frames:
        rows.append((code, start, length))
        start += length
    return element_features(np.array(rows), fps)


def weights(s: DtwSettings):
    return [s.bit_weight] * 4 + [s.duration_weight]


def test_identical_sequences_are_zero_and_one_bit_costs_its_weight():
    s = DtwSettings()
    a = elements([(8, 10), (0, 10), (8, 10)])
    assert dtw_distance(a, a, s) == 0.0
    b = elements(
        [(9, 10), (1, 10), (9, 10)]
    )  # the far bit differs everywhere, within the threshold
    assert dtw_distance(a, b, s) == pytest.approx(1.0)


def test_hand_computed_warping():
    """A = [x, y], B = [x, x, y] in one dimension of bits: DA(A→B) and DA(B→A) by hand."""
    s = DtwSettings(duration_weight=0.0, normalise=False)
    a = elements([(8, 3), (0, 3)])
    b = elements([(8, 3), (8, 3), (0, 3)])
    # A→B: b=0, e=2; path (0,0) -> (1,2) via the skip step: 0 + 0 = 0
    # B→A: rows x, x, y over columns x, y: (0,0) (1,0) (2,1): 0
    assert dtw_distance(a, b, s) == 0.0
    c = elements([(8, 3), (4, 3), (0, 3)])  # a middle element one bit away from both
    # A→C: (0,0) then (1,2) skips c's middle: 0; C→A: (0,0),(1,?),(2,1): middle costs
    # min(d(4, 8), d(4, 0)) = sqrt(2) and sqrt(1): 1 -> DA = 1, D = 0.5
    assert dtw_distance(a, c, s) == pytest.approx(0.5)
    assert dtw_distance(a, c, DtwSettings(duration_weight=0.0)) == pytest.approx(0.5 * (0 + 1 / 3))


def test_no_boundary_within_threshold_is_infinite():
    s = DtwSettings(threshold=1.0)
    a = elements([(15, 10), (15, 10)])
    b = elements([(15, 10), (0, 10), (15, 10)])
    assert math.isinf(dtw_distance(a, elements([(0, 10), (3, 10)]), s))
    assert math.isinf(dtw_distance(elements([(15, 5)]), elements([(0, 5)]), s))
    assert math.isfinite(dtw_distance(a, b, s))
    # too unequal: 2 elements cannot span 5 (at most 2n - 1 = 3)
    long = elements([(0, 5), (1, 5), (0, 5), (1, 5), (0, 5)])
    assert math.isinf(dtw_distance(elements([(0, 5), (0, 5)]), long, s))
    # empty sequences
    empty = np.zeros((0, 5))
    assert dtw_distance(empty, empty, s) == 0.0 and math.isinf(dtw_distance(empty, a, s))


def random_seq(rng, n):
    codes = rng.integers(0, 4, n) * 5 % 16
    return elements([(int(c), int(rng.integers(2, 40))) for c in codes])


def random_pairs(rng, count):
    """``count`` pairs: short ones, then (the second half) long and unequal ones, whose b and
    e narrow the band the most."""
    for k in range(count):
        top = 9 if k < count // 2 else 25
        yield random_seq(rng, rng.integers(1, top)), random_seq(rng, rng.integers(1, top))


@pytest.mark.parametrize("normalise", [True, False])
def test_equals_reference_on_random_sequences(normalise):
    rng = np.random.default_rng(11)
    s = DtwSettings(threshold=1.5, normalise=normalise)
    finite = 0
    for a, b in random_pairs(rng, 400):
        ref = naive.dtw(a.tolist(), b.tolist(), weights(s), s.threshold, normalise)
        got = dtw_distance(a, b, s)
        if math.isinf(ref):
            assert math.isinf(got)
        else:
            finite += 1
            assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)
    assert finite > 100


@pytest.mark.parametrize("normalise", [True, False])
def test_the_bounds_equal_the_reference(normalise):
    """:func:`_bounds`: the straight paths' cost ≥ D ≥ the boundary cells' cost, and both
    exactly ∞ where D is; it reads its sequences at their offsets in larger arrays, as the
    cascade passes them."""
    rng = np.random.default_rng(23)
    s = DtwSettings(threshold=1.5, normalise=normalise)
    tight = tight_below = 0
    for a, b in random_pairs(rng, 300):
        w = weights(s)
        ref = naive.dtw(a.tolist(), b.tolist(), w, s.threshold, normalise)
        path = 0.5 * (
            naive.straight_path_da(a.tolist(), b.tolist(), w, s.threshold, normalise)
            + naive.straight_path_da(b.tolist(), a.tolist(), w, s.threshold, normalise)
        )
        ends = 0.5 * (
            naive.ends_da(a.tolist(), b.tolist(), w, s.threshold, normalise)
            + naive.ends_da(b.tolist(), a.tolist(), w, s.threshold, normalise)
        )
        pad = random_seq(rng, 3) * s.scale()
        flat_a = np.concatenate([pad, a * s.scale(), pad])
        flat_b = np.concatenate([pad[:1], b * s.scale()])
        upper, lower, exact, _ = _bounds(
            flat_a, 3, len(a), flat_b, 1, len(b), s.threshold, normalise
        )
        assert exact == math.isinf(ref)
        if exact:
            assert math.isinf(upper) and math.isinf(lower)
            continue
        assert upper == pytest.approx(path, rel=1e-12) and upper >= ref - 1e-12
        assert lower == pytest.approx(ends, rel=1e-12) and lower <= ref + 1e-12
        tight += upper <= ref * (1 + 1e-12)
        tight_below += lower >= ref * (1 - 1e-12)
    # each bound is D itself on some pairs (sequences of one or two elements), not on all
    assert 0 < tight < 300 and 0 < tight_below < 300


def test_equals_reference_on_real_clips(data_dir):
    s = DtwSettings()
    clips = [load_clip(DATA / "dataset-2" / f"dataset-2_{n}.bvh.gz") for n in
             ("walk_normal_001", "walk_active_002", "run_normal_001", "walk-turn-left_normal_001")]  # fmt: skip
    compared = 0
    for x in clips:
        for y in clips:
            for joint in ("l_foot", "r_hand", "root", "l_knee"):
                a = element_features(x.keyspaces[joint].absorbed, 30.0)
                b = element_features(y.keyspaces[joint].absorbed, 30.0)
                ref = naive.dtw(a.tolist(), b.tolist(), weights(s), s.threshold)
                got = dtw_distance(a, b, s)
                assert (math.isinf(ref) and math.isinf(got)) or got == pytest.approx(ref, rel=1e-12)
                compared += math.isfinite(ref)
    assert compared > 20


def test_batch_equals_single_and_abandons_against_bounds():
    rng = np.random.default_rng(5)
    s = DtwSettings(threshold=2.5)
    seqs = [random_seq(rng, rng.integers(8, 30)) for _ in range(60)]
    lib = np.concatenate(seqs) * s.scale()
    offsets = np.concatenate([[0], np.cumsum([len(q) for q in seqs])])
    query = seqs[3]
    single = np.array([dtw_distance(query, q, s) for q in seqs])
    cand = np.arange(60)
    got, cells = dtw_batch(query * s.scale(), lib, offsets, cand, s)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(single))
    np.testing.assert_allclose(got[np.isfinite(got)], single[np.isfinite(single)], rtol=1e-12)
    assert got[3] == 0.0 and cells > 0
    # with a bound every result at or under it is exact, every other one is ∞, and fewer cells
    bound = np.nanmedian(np.where(np.isfinite(single), single, np.nan))
    capped, fewer = dtw_batch(query * s.scale(), lib, offsets, cand, s, np.full(60, bound))
    keep = single <= bound
    np.testing.assert_allclose(capped[keep], single[keep], rtol=1e-12)
    assert np.isinf(capped[~keep]).all()
    assert fewer < cells
    with pytest.raises(ValueError, match="candidates"):
        dtw_batch(query, lib, offsets, np.array([60]), s)
    with pytest.raises(ValueError, match=r"\(k, 5\)"):
        dtw_distance(np.zeros((3, 4)), query, s)


@pytest.mark.parametrize("normalise", [True, False])
def test_the_exact_modes_lower_bound_is_below_d_and_infinite_where_d_is(normalise):
    """:func:`lower_bounds` over a packed library (flat rows + offsets, as the exact mode
    passes them): never above D, exactly ∞ where D is, and above 0 on some pairs."""
    rng = np.random.default_rng(5)
    s = DtwSettings(threshold=1.5, normalise=normalise)
    seqs = [random_seq(rng, rng.integers(1, 12)) for _ in range(120)]
    offsets = np.concatenate([[0], np.cumsum([len(q) for q in seqs])])
    flat = np.concatenate(seqs)
    codes = element_codes(flat)
    masks = np.array([np.bitwise_or.reduce(1 << element_codes(q)) for q in seqs])
    every = np.arange(len(seqs))
    positive = 0
    for query in seqs[:20]:
        d, _ = dtw_batch(query * s.scale(), flat * s.scale(), offsets, every, s)
        lb = lower_bounds(query * s.scale(), flat * s.scale(), codes, offsets, masks, every, s)
        assert np.array_equal(np.isinf(lb), np.isinf(d))
        finite = np.isfinite(d)
        assert (lb[finite] <= d[finite] + 1e-12).all()
        positive += int((lb[finite] > 0).sum())
    assert positive > 0


def test_the_fewest_differing_bits_to_a_code_set():
    rng = np.random.default_rng(2)
    rings = hamming_rings()
    for mask in [0, 1, 1 << 15, 0xFFFF, *rng.integers(1, 1 << 16, 300).tolist()]:
        present = [x for x in range(16) if mask >> x & 1]
        for code in range(16):
            want = min((bin(code ^ x).count("1") for x in present), default=4)
            assert _nearest_bits(code, mask, rings) == want
