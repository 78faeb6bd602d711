"""Slow, obviously correct references for the fast kernels (plain Python loops).

Each follows the text of the paper / DESIGN.md directly, without sharing code
with the kernels it checks.
"""

from __future__ import annotations

import itertools
import math
import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np


def rot(axis: str, degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)


def forward_kinematics(names, parents, offsets, channels, values) -> np.ndarray:
    """World positions of every node, frame by frame, joint by joint (paper eq. 1)."""
    n_frames = len(values)
    out = np.zeros((n_frames, len(names), 3))
    for f in range(n_frames):
        world = [None] * len(names)
        col = 0
        for j in range(len(names)):
            t = list(offsets[j])
            r = np.eye(3)
            for ch in channels[j]:
                v = values[f][col]
                col += 1
                axis, kind = ch[0].upper(), ch[1:].lower()
                if kind == "position":
                    t["XYZ".index(axis)] = v
                else:
                    r = r @ rot(axis, v)
            p = parents[j]
            if p < 0:
                world[j] = r
                out[f, j] = t
            else:
                world[j] = world[p] @ r
                out[f, j] = out[f, p] + world[p] @ np.array(t)
    return out


def unit(v):
    n = math.sqrt(sum(x * x for x in v))
    return [x / n for x in v]


def dot(a, b):
    return sum(x * y for x, y in zip(a, b, strict=True))


def cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def sub(a, b):
    return [x - y for x, y in zip(a, b, strict=True)]


def horizontal(v, up):
    d = dot(v, up)
    return [x - d * u for x, u in zip(v, up, strict=True)]


def space_codes(pos, up, scale, fps, scheme) -> np.ndarray:
    """The four rules of DESIGN.md per joint per frame, in plain Python."""
    from mocaprec.engine.skeleton import MODEL_INDEX as I

    pos = [[list(map(float, p)) for p in frame] for frame in pos]
    up = list(map(float, up))
    high = {j: r for j, r in scheme.high_ref}
    far = {j: (r, lam) for j, r, lam in scheme.far_ref}
    w = max(1, round(scheme.root_window * fps))
    wt = max(1, round(scheme.root_turn_window * fps))
    span = max(1, round(scheme.root_turn_smooth * fps))

    def left_of(t):
        return unit(horizontal(sub(pos[t][I["l_hip"]], pos[t][I["r_hip"]]), up))

    def heading_of(t):
        left = left_of(t)
        if scheme.root_heading == "hips":
            return left
        shoulders = horizontal(sub(pos[t][I["l_shoulder"]], pos[t][I["r_shoulder"]]), up)
        return [a + b for a, b in zip(left, unit(shoulders), strict=True)]

    out = np.zeros((len(pos), 16), dtype=np.uint8)
    for t in range(len(pos)):
        left = left_of(t)
        fwd = cross(left, up)
        root = pos[t][0]
        for name, j in I.items():
            if name == "root":
                continue
            rel = sub(pos[t][j], root)
            m = scheme.lean_margin * scale if name in scheme.lean_joints else 0.0
            front = dot(rel, fwd) > m
            lft = dot(rel, left) > m
            hi = dot(sub(pos[t][j], pos[t][I[high[name]]]), up) > 0
            ref, lam = far[name]
            d = sub(pos[t][j], pos[t][I[ref]])
            fr = dot(d, d) > (lam * scale) ** 2
            out[t, j] = 8 * front + 4 * lft + 2 * hi + fr
        code = 0
        s = max(0, t - w)
        if s < t:
            dt = (t - s) / fps
            v = [x / (dt * scale) for x in sub(root, pos[s][0])]
            if dot(v, fwd) > scheme.root_forward_speed:
                code += 8
            h = horizontal(v, up)
            if dot(v, up) > scheme.root_rise_speed or math.sqrt(dot(h, h)) > scheme.root_fast_speed:
                code += 1
        s = max(0, t - wt)
        if s < t:
            # each heading the mean of the heading's directions over the `count` frames up to it
            count = min(span, s + 1)
            a = [sum(heading_of(u)[k] for u in range(s - count + 1, s + 1)) for k in range(3)]
            b = [sum(heading_of(v)[k] for v in range(t - count + 1, t + 1)) for k in range(3)]
            turn = math.atan2(dot(cross(a, b), up), dot(a, b))
            rate = turn * fps / (t - s)
            if rate > scheme.root_turn_rate:
                code += 4
            elif rate < -scheme.root_turn_rate:
                code += 2
        out[t, 0] = code
    return out


def leg_length(pos) -> float:
    """Median over frames and legs of hip-knee plus knee-foot (model joint order)."""
    legs = []
    for frame in pos:
        for hip, knee, foot in ((10, 11, 12), (13, 14, 15)):
            legs.append(math.dist(frame[hip], frame[knee]) + math.dist(frame[knee], frame[foot]))
    legs.sort()
    mid = len(legs) // 2
    return legs[mid] if len(legs) % 2 else (legs[mid - 1] + legs[mid]) / 2


def up_axis(pos) -> str:
    """The axis of the summed unit root->head directions, with its sign."""
    total = [0.0, 0.0, 0.0]
    for frame in pos:
        trunk = sub(frame[3], frame[0])
        norm = math.sqrt(dot(trunk, trunk))
        for k in range(3):
            total[k] += trunk[k] / norm
    i = max(range(3), key=lambda k: abs(total[k]))
    return ("+" if total[i] >= 0 else "-") + "xyz"[i]


def knee_bends(pos, up, limit) -> tuple[int, int]:
    """Knees (per frame and leg) more than ``limit`` in front of / behind the hip–ankle line,
    forward being (l_hip − r_hip, horizontal) × up."""
    from mocaprec.engine.skeleton import MODEL_INDEX as I

    forward = backward = 0
    up = list(up)
    for frame in np.asarray(pos).tolist():
        left = horizontal(sub(frame[I["l_hip"]], frame[I["r_hip"]]), up)
        if math.sqrt(dot(left, left)) == 0:
            continue
        ahead_dir = cross(unit(left), up)
        for side in "lr":
            hip, knee, ankle = (frame[I[f"{side}_{j}"]] for j in ("hip", "knee", "foot"))
            axis = unit(sub(ankle, hip))
            thigh = sub(knee, hip)
            along = dot(thigh, axis)
            off = [t - along * a for t, a in zip(thigh, axis, strict=True)]
            ahead = dot(off, ahead_dir)
            forward += ahead > limit
            backward += ahead < -limit
    return forward, backward


def support_steps(pos, up, margin, vertical=False) -> np.ndarray:
    """Per frame t ≥ 1, the horizontal step (the whole step if ``vertical``) from t − 1 to t
    of the supporting foot: the lower foot, the support changing only when the other is
    lower by more than ``margin``."""
    from mocaprec.engine.skeleton import MODEL_INDEX as I

    feet = (I["l_foot"], I["r_foot"])
    up = list(up)
    frames = np.asarray(pos).tolist()
    steps, k = [], None
    for t, frame in enumerate(frames):
        h = [dot(frame[f], up) for f in feet]
        if k is None:
            k = 0 if h[0] <= h[1] else 1
        elif h[1 - k] < h[k] - margin:
            k = 1 - k
        if t > 0:
            step = sub(frame[feet[k]], frames[t - 1][feet[k]])
            steps.append(step if vertical else horizontal(step, up))
    return np.array(steps).reshape(-1, 3)


def phase_sums(pos, up, margin, min_frames) -> list[float]:
    """Over the support phases (runs of frames with the same supporting foot, as
    :func:`support_steps` picks it) of at least ``min_frames`` steps, summed: the supporting
    foot's and the root's horizontal displacement from the phase's first frame to its
    last, the steps, the phases; then the root's squared horizontal second differences
    and their count."""
    from mocaprec.engine.skeleton import MODEL_INDEX as I

    feet = (I["l_foot"], I["r_foot"])
    up = list(up)
    frames = np.asarray(pos).tolist()
    support, k = [], None
    for frame in frames:
        h = [dot(frame[f], up) for f in feet]
        if k is None:
            k = 0 if h[0] <= h[1] else 1
        elif h[1 - k] < h[k] - margin:
            k = 1 - k
        support.append(k)
    out = [0.0] * 6
    start = 0
    for t in range(1, len(frames) + 1):
        if t < len(frames) and support[t] == support[start]:
            continue
        if t - 1 - start >= min_frames:
            for joint, slot in ((feet[support[start]], 0), (I["root"], 1)):
                d = horizontal(sub(frames[t - 1][joint], frames[start][joint]), up)
                out[slot] += math.sqrt(dot(d, d))
            out[2] += t - 1 - start
            out[3] += 1
        start = t
    for t in range(1, len(frames) - 1):
        r = [frames[t + u][I["root"]] for u in (-1, 0, 1)]
        d = horizontal([a - 2 * b + c for a, b, c in zip(*r, strict=True)], up)
        out[4] += dot(d, d)
        out[5] += 1
    return out


def runs(seq):
    """Runs of equal values as [code, start, length] lists."""
    out = []
    for i, c in enumerate(seq):
        if out and out[-1][0] == c:
            out[-1][2] += 1
        else:
            out.append([int(c), i, 1])
    return out


def absorbed(seq, min_frames):
    """Kept runs (>= min_frames), first starting at 0, equal neighbours merged, lengths to the next."""
    kept = [r for r in runs(seq) if r[2] >= min_frames]
    merged = []
    for code, start, _ in kept:
        if merged and merged[-1][0] == code:
            continue
        merged.append([code, 0 if not merged else start])
    out = []
    for i, (code, start) in enumerate(merged):
        end = merged[i + 1][1] if i + 1 < len(merged) else len(seq)
        out.append([code, start, end - start])
    return out


def bvhio_positions(plain: Path) -> tuple[np.ndarray, list[str]]:
    """World positions of every joint of a plain .bvh by bvhio (the independent reference)."""
    with warnings.catch_warnings():
        # PyGLM (bvhio's maths) announces a rename of its import; not ours to fix
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        import bvhio
    root = bvhio.readAsHierarchy(str(plain))
    layout = root.layout()
    frames = root.getKeyframeRange()[1] + 1
    out = np.zeros((frames, len(layout), 3))
    for f in range(frames):
        root.loadPose(f)
        for k, (joint, _, _) in enumerate(layout):
            out[f, k] = joint.PositionWorld
    return out, [j.Name for j, _, _ in layout]


def _distance_and_ends(a, b, w, threshold):
    """d(i, j) of the paper and DA's (b, e): the first j within threshold of A's first
    element and the last within it of A's last; (None, None) where either is missing."""

    def d(i, j):
        return math.sqrt(sum(wk * (x - y) ** 2 for wk, x, y in zip(w, a[i], b[j], strict=True)))

    starts = [j for j in range(len(b)) if d(0, j) <= threshold]
    ends = [j for j in range(len(b)) if d(len(a) - 1, j) <= threshold]
    return d, (starts[0], ends[-1]) if starts and ends else (None, None)


def dtw_da(a, b, w, threshold, normalise):
    """DA(A→B) of the paper by a full matrix, no shortcuts."""
    n, m = len(a), len(b)
    d, (b0, e) = _distance_and_ends(a, b, w, threshold)
    if b0 is None:
        return math.inf
    big = [[math.inf] * m for _ in range(n)]
    big[0][b0] = d(0, b0)
    for i in range(1, n):
        for j in range(m):
            prev = min(big[i - 1][k] for k in (j, j - 1, j - 2) if k >= 0)
            if prev < math.inf:
                big[i][j] = d(i, j) + prev
    value = big[0][b0] if n == 1 else big[n - 1][e]
    return value / n if normalise else value


def straight_path_da(a, b, w, threshold, normalise):
    """DA(A→B) along the path from (0, b) to (N−1, e) nearest the straight line (rounded
    half up, in exact fractions); ∞ where DA is; asserts every step is one of DA's."""
    n = len(a)
    d, (b0, e) = _distance_and_ends(a, b, w, threshold)
    if b0 is None:
        return math.inf
    if n == 1:
        return d(0, b0) / (n if normalise else 1)
    if not b0 <= e <= b0 + 2 * (n - 1):
        return math.inf
    cols = [b0 + math.floor(Fraction(i * (e - b0), n - 1) + Fraction(1, 2)) for i in range(n)]
    assert cols[0] == b0 and cols[-1] == e
    assert all(0 <= y - x <= 2 for x, y in itertools.pairwise(cols))
    value = sum(d(i, j) for i, j in enumerate(cols))
    return value / n if normalise else value


def ends_da(a, b, w, threshold, normalise):
    """The cost of DA(A→B)'s boundary cells (0, b) and (N−1, e) alone; ∞ where DA is."""
    n = len(a)
    d, (b0, e) = _distance_and_ends(a, b, w, threshold)
    if b0 is None or (n > 1 and not b0 <= e <= b0 + 2 * (n - 1)):
        return math.inf
    value = d(0, b0) + (d(n - 1, e) if n > 1 else 0.0)
    return value / n if normalise else value


def dtw(a, b, w, threshold, normalise=True):
    """D = ½ (DA(A→B) + DA(B→A)); empty against empty is 0, against anything else ∞."""
    if len(a) == 0 or len(b) == 0:
        return 0.0 if len(a) == len(b) else math.inf
    return 0.5 * (dtw_da(a, b, w, threshold, normalise) + dtw_da(b, a, w, threshold, normalise))


def id3(rows, classes, attributes):
    """Plain ID3 of the paper: rows are dicts attribute -> value (0 similar / 1 different)."""

    def ent(ys):
        if not ys:
            return 0.0
        p = sum(ys) / len(ys)
        return -sum(q * math.log2(q) for q in (p, 1 - p) if q > 0)

    if not rows:
        return {"leaf": "different"}
    if all(classes) or not any(classes):
        return {"leaf": "same" if classes[0] else "different"}
    if not attributes:
        return {"leaf": "same" if sum(classes) / len(classes) > 0.5 else "different"}
    best, best_gain = None, -1.0
    for a in attributes:
        g = ent(classes)
        for v in (0, 1):
            ys = [y for r, y in zip(rows, classes, strict=True) if r[a] == v]
            g -= len(ys) / len(classes) * ent(ys)
        if g > best_gain + 1e-12:
            best, best_gain = a, g
    node = {"joint": best, "branches": {}}
    for v, name in ((0, "similar"), (1, "different")):
        sub = [(r, y) for r, y in zip(rows, classes, strict=True) if r[best] == v]
        node["branches"][name] = id3(
            [r for r, _ in sub], [y for _, y in sub], [a for a in attributes if a != best]
        )
    return node


def embedding(
    sequences, weights, duration_weight, bins=4, count_weight=1.0, along="elements"
) -> np.ndarray:
    """mocaprec.engine.embedding's vector, joint by joint: each bit's share of each of ``bins``
    equal parts of the sequence (of its elements, or of its time), the log2 count, the
    mean log duration."""
    out = []
    for seq, w in zip(sequences, weights, strict=True):
        scale = math.sqrt(w)
        part = [0.0] * (4 * bins + 2)
        if len(seq) == 0:
            part[4 * bins] = -count_weight * scale
            out += part
            continue
        durations = [math.exp(e[4]) if along == "time" else 1.0 for e in seq]
        width = sum(durations) / bins
        t = 0.0
        for e, s in zip(seq, durations, strict=True):
            for q in range(bins):
                overlap = min(t + s, (q + 1) * width) - max(t, q * width)
                if overlap > 0:
                    for f in range(4):
                        part[4 * q + f] += (overlap / width) * e[f] * scale
            t += s
        part[4 * bins] = count_weight * math.log2(len(seq)) * scale
        part[4 * bins + 1] = duration_weight * sum(e[4] for e in seq) / len(seq) * scale
        out += part
    return np.array(out)


def packed_clips(elements, offsets):
    """Clip after clip, a clip's joints in order: (code, duration) rows and the counts."""
    n = offsets.shape[1] - 1
    rows, counts = [], np.zeros((n, 16), dtype=np.int32)
    for c in range(n):
        for j in range(16):
            for e in elements[j][offsets[j, c] : offsets[j, c + 1]]:
                rows.append((int(8 * e[0] + 4 * e[1] + 2 * e[2] + e[3]), e[4]))
                counts[c, j] += 1
    return rows, counts


def motion_distance(a: np.ndarray, b: np.ndarray) -> float:
    """mocaprec.engine.motion's distance of two entries' stored features ``(frames, 51)``, as its
    docstring says it: each made posture-free (the 48 position columns at 1/64 leg lengths
    less their mean) with the travel at 1/16 a step times 0.2; a DTW of squared Euclidean
    frame costs in a band of a fifth of the longer (at least the length difference); the
    root of the path's sum over n + m."""

    def made(x):
        rows = [[v / 64.0 for v in r[:48]] for r in x.tolist()]
        mean = [sum(col) / len(rows) for col in zip(*rows, strict=True)]
        return [
            [v - m for v, m in zip(r, mean, strict=True)] + [v / 16.0 * 0.2 for v in t[48:]]
            for r, t in zip(rows, x.tolist(), strict=True)
        ]

    p, q = made(a), made(b)
    n, m = len(p), len(q)
    band = max(abs(n - m), math.ceil(0.2 * max(n, m)))
    big = [[math.inf] * (m + 1) for _ in range(n + 1)]
    big[0][0] = 0.0
    for i in range(1, n + 1):
        for j in range(max(1, i - band), min(m, i + band) + 1):
            cost = sum((x - y) ** 2 for x, y in zip(p[i - 1], q[j - 1], strict=True))
            big[i][j] = cost + min(big[i - 1][j - 1], big[i - 1][j], big[i][j - 1])
    return math.sqrt(big[n][m] / (n + m))
