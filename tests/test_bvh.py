"""BVH parsing: real clips, the grammar's variations, and every kind of broken file."""

from __future__ import annotations

import gzip
import logging

import numpy as np
import pytest

from mocaprec.engine import BvhError, MocapError, load_bvh, parse_bvh, parse_hierarchy
from mocaprec.engine.bvh import fps_from_frame_time

from conftest import DATA, clips

WALK = DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz"


def walk_text() -> str:
    return gzip.decompress(WALK.read_bytes()).decode()


def test_real_clip_of_each_dataset(data_dir):
    for path in (WALK, DATA / "dataset-1" / "dataset-1_kick_normal_001.bvh.gz"):
        m = load_bvh(path)
        assert m.names[:3] == ["joint_Root", "Hips", "Spine"]
        assert len(m.names) == 22  # end sites excluded
        assert m.positions.shape == (m.n_frames, 22, 3)
        assert m.positions.dtype == np.float64
        assert m.channels.shape == (m.n_frames, 22 * 6)
        assert m.fps == 30.0
        assert m.hierarchy.channels[1] == (
            "Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation",
        )  # fmt: skip
        assert int(m.hierarchy.is_end_site.sum()) == 5


def test_plain_and_gzip_give_the_same(tmp_path, data_dir):
    plain = tmp_path / "walk.bvh"
    plain.write_text(walk_text())
    a, b = load_bvh(plain), load_bvh(WALK)
    assert a.n_frames == b.n_frames == 273
    np.testing.assert_array_equal(a.positions, b.positions)


def test_frame_count_matches_manifest(data_dir):
    for path in clips("run", n=5) + clips("bow", dataset="dataset-1", n=3):
        m = load_bvh(path)
        from conftest import manifest

        row = next(r for r in manifest() if DATA / r["path"] == path)
        assert m.n_frames == int(row["frames"])


def test_fps_snaps_rounded_frame_times():
    assert fps_from_frame_time(0.0333333) == 30.0
    assert fps_from_frame_time(0.008333) == 120.0
    assert fps_from_frame_time(1 / 60) == 60.0
    assert fps_from_frame_time(0.04) == 25.0
    assert fps_from_frame_time(0.03) == pytest.approx(33.3333, rel=1e-4)


TINY = """HIERARCHY
ROOT Hips {
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Bip01 L Thigh
  {
    OFFSET 1 0 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 -2 0
    }
  }
  JOINT Spine
  {
    OFFSET 0 1 0
    CHANNELS 3 Yrotation Xrotation Zrotation
    End Site { OFFSET 0 1 0 }
  }
}
MOTION
Frames: 2
Frame Time: 0.008333
0 0 0 0 0 0 0 0 0 0 0 0
1 2 3 90 0 0 0 0 90 0 0 0
"""


def test_grammar_variations_and_hand_computed_positions():
    m = parse_bvh(TINY, "tiny")
    assert m.names == ["Hips", "Bip01 L Thigh", "Spine"]  # names with spaces
    assert m.fps == 120.0
    assert m.hierarchy.n_channels == 12
    np.testing.assert_allclose(m.positions[0], [[0, 0, 0], [1, 0, 0], [0, 1, 0]], atol=1e-12)
    # frame 1: root at (1,2,3) rotated 90° about Z: x -> y, y -> -x
    np.testing.assert_allclose(m.positions[1], [[1, 2, 3], [1, 3, 3], [0, 2, 3]], atol=1e-12)
    ends = m.end_site_positions()
    assert ends.shape == (2, 5, 3)
    # thigh rotated 90° about its Z after the root's 90° about Z: foot end (0,-2,0) -> (2,0,0) -> (0,2,0)
    np.testing.assert_allclose(
        ends[1, 2], [1, 3, 3] + np.array([2, 0, 0]) @ [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12
    )


def test_zero_frames_and_windows_and_mac_line_endings(tmp_path, data_dir):
    text = walk_text()
    empty = text.split("MOTION")[0] + "MOTION\nFrames: 0\nFrame Time: 0.0333333\n"
    m = parse_bvh(empty, "empty-motion")
    assert m.n_frames == 0 and m.positions.shape == (0, 22, 3)
    crlf = tmp_path / "crlf.bvh"
    crlf.write_bytes(text.replace("\n", "\r\n").encode())
    np.testing.assert_array_equal(load_bvh(crlf).positions, load_bvh(WALK).positions)
    cr = tmp_path / "cr.bvh"  # classic Mac OS line ends
    cr.write_bytes(text.replace("\n", "\r").encode())
    np.testing.assert_array_equal(load_bvh(cr).positions, load_bvh(WALK).positions)


def test_a_byte_order_mark_and_tabs_in_the_motion_header_are_read(tmp_path):
    text = walk_text()
    head, motion = text.split("MOTION\n")
    tabbed = motion.replace("Frame Time:", "Frame\tTime:\t", 1).replace("Frames: ", "Frames:\t", 1)
    for name, data in (
        ("bom", b"\xef\xbb\xbf" + text.encode()),
        ("bom-str", "\ufeff" + text),
        ("tabs", head + "MOTION\n" + tabbed),
    ):
        path = tmp_path / f"{name}.bvh"
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        m = load_bvh(path)
        assert m.fps == 30.0 and m.n_frames == load_bvh(WALK).n_frames, name
        np.testing.assert_array_equal(m.positions, load_bvh(WALK).positions)
    assert parse_hierarchy("\ufeff" + head)[0].names[0] == "joint_Root"


def test_hierarchy_alone_parses():
    text = TINY.split("MOTION")[0]
    h, motion_line = parse_hierarchy(text)
    assert motion_line is None
    assert h.joint_names == ["Hips", "Bip01 L Thigh", "Spine"]
    assert list(h.joint_parents()) == [-1, 0, 0]


# --- broken files: each names the file, the line and what was expected ---------------


def broken_cases() -> dict[str, tuple[str, int | None, str]]:
    """name -> (text, expected line or None, words the message must contain)."""
    text = walk_text()
    lines = text.split("\n")
    motion = lines.index("MOTION")
    first_row = motion + 3  # 0-based index of the first motion row
    cases: dict[str, tuple[str, int | None, str]] = {}
    cases["empty"] = ("", 1, "empty file")
    cases["whitespace only"] = ("  \n\n", 1, "empty file")
    cases["not a bvh"] = ("hello world\n", 1, "expected 'HIERARCHY'")
    cases["missing MOTION"] = ("\n".join(lines[:motion]) + "\n", None, "expected MOTION")
    trunc = lines[: first_row + 10]
    cases["truncated motion"] = (
        "\n".join(trunc) + "\n",
        None,
        "truncated motion: expected 273 frames",
    )
    short = list(lines)
    short[first_row + 5] = " ".join(short[first_row + 5].split()[:-1])
    cases["row with too few values"] = (
        "\n".join(short),
        first_row + 6,
        "expected 132 values in frame 5, found 131",
    )
    long = list(lines)
    long[first_row + 7] += " 1.0"
    cases["row with too many values"] = (
        "\n".join(long),
        first_row + 8,
        "expected 132 values in frame 7, found 133",
    )
    word = list(lines)
    vals = word[first_row + 2].split()
    vals[10] = "abc"
    word[first_row + 2] = " ".join(vals)
    cases["non-numeric value"] = (
        "\n".join(word),
        first_row + 3,
        "value 10 of frame 2, found 'abc'",
    )
    for bad in ("nan", "inf", "-inf"):
        nan = list(lines)
        vals = nan[first_row + 4].split()
        vals[3] = bad
        nan[first_row + 4] = " ".join(vals)
        cases[f"{bad} value"] = (
            "\n".join(nan),
            first_row + 5,
            f"finite number for value 3 of frame 4, found '{bad}'",
        )
    chan = list(lines)
    i = next(k for k, ln in enumerate(chan) if "CHANNELS" in ln)
    chan[i] = chan[i].replace("Zrotation", "Wrotation", 1)
    cases["unknown channel"] = ("\n".join(chan), i + 1, "found 'Wrotation'")
    brace = list(lines)
    del brace[motion - 1]  # the root's closing brace
    cases["unbalanced braces (missing)"] = ("\n".join(brace), motion, "expected '}' to close")
    extra = list(lines)
    extra.insert(motion, "}")
    cases["unbalanced braces (extra)"] = ("\n".join(extra), motion + 1, "unmatched '}'")
    for ft in ("0", "-0.033", "nan"):
        zero = list(lines)
        zero[motion + 2] = f"Frame Time:\t{ft}"
        cases[f"frame time {ft}"] = ("\n".join(zero), motion + 3, "frame time > 0")
    frames = list(lines)
    frames[motion + 1] = "Frames: many"
    cases["bad frame count"] = ("\n".join(frames), motion + 2, "whole number of frames")
    more = list(lines)  # more rows than counted are read, so a bad one there is named too
    more[motion + 1] = "Frames: 200"
    more[first_row + 210] = more[first_row + 210].replace(" ", " x ", 1)
    cases["a bad row past the counted ones"] = ("\n".join(more), first_row + 211, "in frame 210")
    offset = list(lines)
    j = next(k for k, ln in enumerate(offset) if "OFFSET" in ln)
    offset[j] = "\tOFFSET 0.0 0.0"
    cases["short OFFSET"] = ("\n".join(offset), j + 1, "OFFSET x y z")
    count = list(lines)
    count[i] = count[i].replace("CHANNELS 6", "CHANNELS 5", 1)
    cases["channel count mismatch"] = ("\n".join(count), i + 1, "expected 5 channel names")
    # finite numbers whose positions overflow: named at the first frame they put out of range
    huge = [
        "HIERARCHY", "ROOT Hips", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition Zposition",
        "JOINT Leg", "{", "OFFSET 0 -1e300 0", "CHANNELS 3 Zrotation Xrotation Yrotation",
        "End Site", "{", "OFFSET 0 -1 0", "}", "}", "}", "MOTION", "Frames: 1",
        "Frame Time: 0.0333333", "0 0 0 0 0 0",
    ]  # fmt: skip
    cases["huge OFFSET"] = ("\n".join(huge), len(huge), "frame 0: joint positions beyond")
    far = list(lines)
    far.insert(first_row + 3, "")  # a blank line is not a row
    vals = far[first_row + 4].split()
    vals[0] = "1e12"  # the root's x position
    far[first_row + 4] = " ".join(vals)
    cases["position out of range"] = ("\n".join(far), first_row + 5, "frame 3: joint positions")
    return cases


@pytest.mark.parametrize("name", list(broken_cases()))
def test_broken_file_names_file_line_and_expectation(name, tmp_path, data_dir):
    text, line, words = broken_cases()[name]
    path = tmp_path / "broken.bvh"
    path.write_text(text)
    with pytest.raises(BvhError) as info:
        load_bvh(path)
    err = info.value
    assert isinstance(err, MocapError)
    assert err.source == str(path)
    assert words in str(err), str(err)
    if line is not None:
        assert err.line == line, str(err)
        assert str(err).startswith(f"{path}:{line}: ")
    else:
        assert str(err).startswith(f"{path}")


def test_more_rows_than_frames_says_are_read_with_a_warning(tmp_path, data_dir, caplog):
    """Rokoko's BVH exports (among others) count one row fewer than they write."""
    src = DATA / "dataset-2" / "dataset-2_walk_normal_001.bvh.gz"
    whole = load_bvh(src)
    lines = gzip.decompress(src.read_bytes()).decode().split("\n")
    at = next(k for k, ln in enumerate(lines) if ln.startswith("Frames:"))
    lines[at] = f"Frames: {whole.n_frames - 1}"
    path = tmp_path / "one-more.bvh"
    path.write_text("\n".join(lines))
    with caplog.at_level(logging.WARNING, logger="mocaprec.bvh"):
        m = load_bvh(path)
    assert m.n_frames == whole.n_frames
    np.testing.assert_array_equal(m.channels, whole.channels)
    assert f"{path}: 'Frames:' says {whole.n_frames - 1}, the motion has {whole.n_frames} rows" in (
        caplog.text
    )
    # fewer rows than it says is a truncated file, as before
    lines[at] = f"Frames: {whole.n_frames + 1}"
    path.write_text("\n".join(lines))
    with pytest.raises(BvhError, match="truncated motion"):
        load_bvh(path)


def test_broken_gzip_and_missing_file(tmp_path):
    bad = tmp_path / "bad.bvh.gz"
    bad.write_bytes(gzip.compress(b"HIERARCHY\nROOT a\n")[:-6])
    with pytest.raises(BvhError, match="gzip"):
        load_bvh(bad)
    with pytest.raises(BvhError, match="cannot read the file"):
        load_bvh(tmp_path / "nothere.bvh")
