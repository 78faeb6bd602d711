"""Forward kinematics against bvhio (independent reference), a plain-Python reference, and by hand."""

from __future__ import annotations

import gzip
import itertools
import math

import numpy as np
import pytest

from mocaprec.engine import forward_kinematics, load_bvh, parse_bvh

import naive
from conftest import DATA, manifest


def reference_clips() -> list:
    """22 short real clips from both datasets and many contents (bvhio is slow)."""
    rows = manifest()
    chosen = []
    for dataset, per_content in (("dataset-1", 1), ("dataset-2", 2)):
        seen: dict[str, int] = {}
        for r in rows:
            if r["dataset"] != dataset or int(r["frames"]) > 140:
                continue
            if seen.get(r["content"], 0) < per_content:
                seen[r["content"]] = seen.get(r["content"], 0) + 1
                chosen.append(DATA / r["path"])
    return chosen


def bvhio_positions(path, tmp_path):
    plain = tmp_path / path.name.replace(".gz", "")
    plain.write_bytes(gzip.decompress(path.read_bytes()))
    return naive.bvhio_positions(plain)


def test_equals_bvhio_on_real_clips(tmp_path, data_dir):
    paths = reference_clips()
    assert len(paths) >= 20
    assert {p.parent.name for p in paths} == {"dataset-1", "dataset-2"}
    for path in paths:
        ours = load_bvh(path)
        ref, names = bvhio_positions(path, tmp_path)
        assert names == ours.names
        assert ref.shape == ours.positions.shape
        # bvhio computes in float32 (glm): 1e-6 of the clip's extent is its precision
        err = np.abs(ours.positions - ref).max()
        assert err <= 1e-6 * np.abs(ref).max(), f"{path.name}: {err}"


def test_equals_plain_python_reference(data_dir):
    rows = [r for r in manifest() if r["dataset"] == "dataset-1"][:2]
    for r in rows:
        m = load_bvh(DATA / r["path"])
        h = m.hierarchy
        values = m.channels[:40]
        ref = naive.forward_kinematics(h.names, h.parents, h.offsets, h.channels, values)
        np.testing.assert_allclose(m.end_site_positions()[:40], ref, rtol=0, atol=1e-9)


def matrix_to_euler(r: np.ndarray, order: str) -> tuple[float, float, float]:
    """Intrinsic Tait–Bryan angles (degrees) with R = R_a · R_b · R_c for order 'abc'."""
    i, j, k = ("XYZ".index(a) for a in order)
    sign = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    b = math.asin(max(-1.0, min(1.0, sign * r[i, k])))
    a = math.atan2(-sign * r[j, k], r[k, k])
    c = math.atan2(-sign * r[i, j], r[i, i])
    return math.degrees(a), math.degrees(b), math.degrees(c)


def rewrite(m, orders: dict[str, str], frames: int) -> str:
    """The clip as a new BVH: each joint's rotation re-expressed in another channel order,
    3 rotation channels below the top two joints, 6 on them."""
    h = m.hierarchy
    out = ["HIERARCHY"]
    depth_of = {}
    local_r = []
    for idx in range(len(h.names)):
        mats = []
        for f in range(frames):
            r = np.eye(3)
            for ch, v in zip(h.channels[idx], m.channels[f, h.channel_start[idx] :], strict=False):
                if ch.endswith("rotation"):
                    r = r @ naive.rot(ch[0], v)
            mats.append(r)
        local_r.append(mats)
    rows = [[] for _ in range(frames)]

    def emit(idx: int, depth: int) -> None:
        pad = "  " * depth
        name = h.names[idx]
        if h.is_end_site[idx]:
            out.append(
                f"{pad}End Site\n{pad}{{\n{pad}  OFFSET {' '.join(map(str, h.offsets[idx]))}\n{pad}}}"
            )
            return
        kw = "ROOT" if h.parents[idx] < 0 else "JOINT"
        order = orders[name]
        top = depth_of.setdefault(idx, depth) <= 1
        chans = (["Xposition", "Yposition", "Zposition"] if top else []) + [
            f"{a}rotation" for a in order
        ]
        out.append(f"{pad}{kw} {name}\n{pad}{{\n{pad}  OFFSET {' '.join(map(str, h.offsets[idx]))}")
        out.append(f"{pad}  CHANNELS {len(chans)} {' '.join(chans)}")
        for f in range(frames):
            if top:
                start = h.channel_start[idx]
                rows[f].extend(float(x) for x in m.channels[f, start : start + 3])
            rows[f].extend(matrix_to_euler(local_r[idx][f], order))
        for child in np.flatnonzero(h.parents == idx):
            emit(int(child), depth + 1)
        out.append(f"{pad}}}")

    emit(0, 0)
    out.append(f"MOTION\nFrames: {frames}\nFrame Time: {m.frame_time}")
    out.extend(" ".join(f"{v:.12f}" for v in row) for row in rows)
    return "\n".join(out) + "\n"


def test_any_rotation_order_and_three_channel_joints(data_dir):
    m = load_bvh(DATA / "dataset-2" / "dataset-2_run_normal_001.bvh.gz")
    orders = ["".join(p) for p in itertools.permutations("XYZ")]
    rng = np.random.default_rng(7)
    mapping = {name: orders[rng.integers(len(orders))] for name in m.names}
    frames = 30
    text = rewrite(m, mapping, frames)
    again = parse_bvh(text, "rewritten")
    assert again.hierarchy.channels[5] == tuple(f"{a}rotation" for a in mapping[again.names[5]])
    # the rewrite drops the position channels below the top two joints, which in
    # the Bandai clips equal the OFFSETs only to 1e-6: expect the OFFSETs there
    h = m.hierarchy
    values = m.channels[:frames].copy()
    for idx in range(2, len(h.names)):
        for k, ch in enumerate(h.channels[idx]):
            if ch.endswith("position"):
                values[:, h.channel_start[idx] + k] = h.offsets[idx]["XYZ".index(ch[0])]
    expected = forward_kinematics(h, values)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(again.positions, expected, rtol=0, atol=1e-9 * scale)


def test_position_channels_on_non_root_joints_are_honoured():
    text = """HIERARCHY
ROOT a
{
  OFFSET 0 0 0
  CHANNELS 3 Xposition Yposition Zposition
  JOINT b
  {
    OFFSET 1 0 0
    CHANNELS 4 Yposition Zrotation Xposition Zposition
    End Site { OFFSET 1 0 0 }
  }
}
MOTION
Frames: 1
Frame Time: 0.1
10 0 0  5 90 2 0
"""
    m = parse_bvh(text)
    # b's translation is (2, 5, 0) from its channels, not its OFFSET (1, 0, 0)
    np.testing.assert_allclose(m.positions[0], [[10, 0, 0], [12, 5, 0]], atol=1e-12)
    # the end site hangs off b, rotated 90° about Z: (1,0,0) -> (0,1,0)
    np.testing.assert_allclose(m.end_site_positions()[0, 2], [12, 6, 0], atol=1e-12)


@pytest.mark.parametrize("order", ["XYZ", "ZXY", "YZX"])
def test_order_matters_by_hand(order):
    angles = {"X": 90.0, "Y": 90.0, "Z": 0.0}
    chans = " ".join(f"{a}rotation" for a in order)
    text = f"""HIERARCHY
ROOT a
{{
  OFFSET 0 0 0
  CHANNELS 3 {chans}
  JOINT b
  {{
    OFFSET 0 0 1
    End Site {{ OFFSET 0 0 1 }}
  }}
}}
MOTION
Frames: 1
Frame Time: 0.1
{" ".join(str(angles[a]) for a in order)}
"""
    m = parse_bvh(text)
    r = np.eye(3)
    for a in order:
        r = r @ naive.rot(a, angles[a])
    np.testing.assert_allclose(m.positions[0, 1], r @ [0, 0, 1], atol=1e-12)
